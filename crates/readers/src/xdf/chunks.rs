//! The XDF file format: chunks 1-6 read into an [`XdfFile`], with variable-length integers,
//! deduced time stamps, boundary resync after damage and cut-off chunks counted. Byte-level
//! parsing only; what the stamps mean on the recorder's clock is `clock_sync`'s job.

use std::path::Path;

use gazeline_base::error::{Error, Result};

use super::{
    ChannelFormat, ClockOffset, StreamInfo, Values, XdfFile, XdfStream, BOUNDARY_UUID, XDF_MAGIC,
};

/// Parse XDF bytes (`path` names the file in messages). Damaged chunks are skipped to the next
/// boundary chunk, as pyxdf does, and said in `problems`; only a file that is not XDF at all, or
/// whose stream headers are unusable, is an error.
pub fn parse(bytes: &[u8], path: &Path) -> Result<XdfFile> {
    if !bytes.starts_with(XDF_MAGIC) {
        return Err(Error::invalid(
            path,
            format!(
                "not an XDF file: expected the magic \"XDF:\" at byte 0, found {:?}",
                String::from_utf8_lossy(&bytes[..bytes.len().min(4)])
            ),
        ));
    }
    let mut file = XdfFile {
        path: path.to_path_buf(),
        header: None,
        streams: Vec::new(),
        problems: Vec::new(),
    };
    let mut pos = XDF_MAGIC.len();
    // Deduced stamps continue from the previous sample of the same stream, across chunks.
    let mut last_stamp: Vec<f64> = Vec::new();
    while pos < bytes.len() {
        let chunk_at = pos;
        let Some((length, after_len)) = varlen(bytes, pos) else {
            file.skip_to_boundary(bytes, &mut pos, "a chunk length (1, 4 or 8 length bytes)");
            continue;
        };
        let body_end = after_len.checked_add(length as usize);
        let Some(body_end) = body_end.filter(|&e| e <= bytes.len() && length >= 2) else {
            file.truncated_chunk(bytes, chunk_at, after_len, length);
            break;
        };
        let tag = u16::from_le_bytes([bytes[after_len], bytes[after_len + 1]]);
        let content = &bytes[after_len + 2..body_end];
        pos = body_end;
        if let Err(msg) = file.chunk(tag, content, &mut last_stamp) {
            let msg = format!("byte {chunk_at}: {msg}");
            file.problems.push(msg);
        }
    }
    Ok(file)
}

/// A varlen integer at `pos` (1 byte of size 1, 4 or 8, then the value), and where it ends.
fn varlen(b: &[u8], pos: usize) -> Option<(u64, usize)> {
    let n = *b.get(pos)? as usize;
    let v = b.get(pos + 1..pos + 1 + n)?;
    let value = match n {
        1 => v[0] as u64,
        4 => u32::from_le_bytes(v.try_into().ok()?) as u64,
        8 => u64::from_le_bytes(v.try_into().ok()?),
        _ => return None,
    };
    Some((value, pos + 1 + n))
}

/// Little-endian reads inside one chunk's content.
struct Cursor<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize, what: &str) -> std::result::Result<&'a [u8], String> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.b.len());
        let Some(end) = end else {
            return Err(format!(
                "{what} runs past the end of the chunk (needs {n} bytes at offset {}, the chunk has {})",
                self.pos,
                self.b.len()
            ));
        };
        let s = &self.b[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn u32(&mut self, what: &str) -> std::result::Result<u32, String> {
        Ok(u32::from_le_bytes(self.take(4, what)?.try_into().unwrap()))
    }
    fn f64(&mut self, what: &str) -> std::result::Result<f64, String> {
        Ok(f64::from_le_bytes(self.take(8, what)?.try_into().unwrap()))
    }
    fn u8(&mut self, what: &str) -> std::result::Result<u8, String> {
        Ok(self.take(1, what)?[0])
    }
    fn varlen(&mut self, what: &str) -> std::result::Result<u64, String> {
        match varlen(self.b, self.pos) {
            Some((v, end)) => {
                self.pos = end;
                Ok(v)
            }
            None => Err(format!(
                "{what}: expected a length of 1, 4 or 8 bytes at offset {}",
                self.pos
            )),
        }
    }
    fn rest(&self) -> &'a [u8] {
        &self.b[self.pos..]
    }
}

impl XdfFile {
    /// The stream with `id`, if its header was read.
    fn stream_mut(&mut self, id: u32) -> Option<(usize, &mut XdfStream)> {
        self.streams
            .iter_mut()
            .enumerate()
            .find(|(_, s)| s.id == id)
    }

    /// One chunk's content by its tag; `Err` says why it was not used.
    fn chunk(
        &mut self,
        tag: u16,
        content: &[u8],
        last_stamp: &mut Vec<f64>,
    ) -> std::result::Result<(), String> {
        let mut c = Cursor { b: content, pos: 0 };
        match tag {
            1 => {
                self.header = Some(String::from_utf8_lossy(content).into_owned());
                Ok(())
            }
            2 => {
                let id = c.u32("the stream id")?;
                if self.stream_mut(id).is_some() {
                    return Err(format!(
                        "a second StreamHeader for stream {id}: the first is kept"
                    ));
                }
                let xml = String::from_utf8_lossy(c.rest());
                let info = parse_stream_header(&xml).map_err(|e| {
                    format!("StreamHeader of stream {id}: {e}; the stream's chunks are skipped")
                })?;
                let values = if info.channel_format == ChannelFormat::String {
                    Values::Strings(Vec::new())
                } else {
                    Values::Numeric(Vec::new())
                };
                self.streams.push(XdfStream {
                    id,
                    info,
                    time_s: Vec::new(),
                    values,
                    clock_offsets: Vec::new(),
                    footer_sample_count: None,
                    unreadable_samples: 0,
                    problems: Vec::new(),
                });
                last_stamp.push(0.0);
                Ok(())
            }
            3 => {
                let id = c.u32("the stream id")?;
                let Some((k, s)) = self.stream_mut(id) else {
                    return Err(format!(
                        "a Samples chunk of stream {id}, which has no StreamHeader before it: skipped"
                    ));
                };
                s.samples_chunk(&mut c, &mut last_stamp[k])
            }
            4 => {
                let id = c.u32("the stream id")?;
                let time_s = c.f64("CollectionTime")?;
                let value_s = c.f64("OffsetValue")?;
                let Some((_, s)) = self.stream_mut(id) else {
                    return Err(format!(
                        "a ClockOffset of stream {id}, which has no StreamHeader before it: skipped"
                    ));
                };
                s.clock_offsets.push(ClockOffset { time_s, value_s });
                Ok(())
            }
            5 => {
                if content != BOUNDARY_UUID {
                    return Err("a Boundary chunk whose UUID is not XDF's".into());
                }
                Ok(())
            }
            6 => {
                let id = c.u32("the stream id")?;
                let xml = String::from_utf8_lossy(c.rest()).into_owned();
                let Some((_, s)) = self.stream_mut(id) else {
                    return Err(format!(
                        "a StreamFooter of stream {id}, which has no StreamHeader before it"
                    ));
                };
                match roxmltree::Document::parse(&xml) {
                    Ok(doc) => {
                        s.footer_sample_count = child_text(doc.root_element(), "sample_count")
                            .and_then(|t| t.trim().parse().ok());
                        Ok(())
                    }
                    Err(e) => Err(format!(
                        "the StreamFooter of stream {id} is not XML ({e}): ignored"
                    )),
                }
            }
            other => Err(format!("a chunk with unknown tag {other}: skipped")),
        }
    }

    /// A damaged length at `pos`: note it and jump past the next boundary chunk (or to the end).
    fn skip_to_boundary(&mut self, bytes: &[u8], pos: &mut usize, expected: &str) {
        let from = *pos;
        let found = bytes[from..]
            .windows(BOUNDARY_UUID.len())
            .position(|w| w == BOUNDARY_UUID);
        match found {
            Some(i) => {
                *pos = from + i + BOUNDARY_UUID.len();
                self.problems.push(format!(
                    "byte {from}: expected {expected}, found byte 0x{:02x}; skipped {} bytes to the next boundary chunk",
                    bytes[from],
                    *pos - from
                ));
            }
            None => {
                *pos = bytes.len();
                self.problems.push(format!(
                    "byte {from}: expected {expected}, found byte 0x{:02x}; no boundary chunk follows, the last {} bytes are unread",
                    bytes[from],
                    bytes.len() - from
                ));
            }
        }
    }

    /// A chunk that the file ends inside (a recording cut off): its samples, when their count
    /// can be read, are counted as truncated.
    fn truncated_chunk(&mut self, bytes: &[u8], at: usize, after_len: usize, length: u64) {
        let have = bytes.len().saturating_sub(after_len);
        let mut msg = format!(
            "byte {at}: the chunk claims {length} bytes, the file ends after {have}: the recording was cut off here"
        );
        let tag = bytes
            .get(after_len..after_len + 2)
            .map(|t| u16::from_le_bytes([t[0], t[1]]));
        if tag == Some(3) {
            let mut c = Cursor {
                b: &bytes[after_len + 2..],
                pos: 0,
            };
            if let (Ok(id), Ok(n)) = (c.u32(""), c.varlen("")) {
                if let Some((_, s)) = self.stream_mut(id) {
                    s.unreadable_samples += n;
                    s.problems
                        .push(format!("{} samples in the chunk cut off at byte {at}", n));
                    msg.push_str(&format!(" ({n} samples of stream {id} lost)"));
                }
            }
        }
        self.problems.push(msg);
    }
}

impl XdfStream {
    /// Append one Samples chunk; a chunk that does not parse to its end is dropped whole (its
    /// sample count kept as unreadable), as pyxdf drops it.
    fn samples_chunk(
        &mut self,
        c: &mut Cursor<'_>,
        last_stamp: &mut f64,
    ) -> std::result::Result<(), String> {
        let n = c.varlen("NumSamples")?;
        let tdiff = if self.info.nominal_srate > 0.0 {
            1.0 / self.info.nominal_srate
        } else {
            0.0
        };
        let channels = self.info.channel_count;
        let format = self.info.channel_format;
        let mut stamps = Vec::new();
        let mut numbers = Vec::new();
        let mut strings = Vec::new();
        let mut last = *last_stamp;
        let parsed: std::result::Result<(), String> = (|| {
            for k in 0..n {
                let what = |x: &str| format!("sample {} of {n}: {x}", k + 1);
                match c.u8(&what("TimeStampBytes"))? {
                    0 => last += tdiff,
                    8 => last = c.f64(&what("TimeStamp"))?,
                    other => {
                        return Err(what(&format!("TimeStampBytes is {other}, expected 0 or 8")))
                    }
                }
                stamps.push(last);
                if format == ChannelFormat::String {
                    let mut row = Vec::with_capacity(channels);
                    for _ in 0..channels {
                        let len = c.varlen(&what("string length"))?;
                        let raw = c.take(len as usize, &what("string value"))?;
                        row.push(String::from_utf8_lossy(raw).into_owned());
                    }
                    strings.push(row);
                } else {
                    let raw = c.take(channels * format.size(), &what("values"))?;
                    numbers.extend(raw.chunks_exact(format.size()).map(|v| number(format, v)));
                }
            }
            if !c.rest().is_empty() {
                return Err(format!(
                    "{} bytes left after the chunk's {n} samples",
                    c.rest().len()
                ));
            }
            Ok(())
        })();
        if let Err(e) = parsed {
            self.unreadable_samples += n;
            return Err(format!(
                "a Samples chunk of stream {} ({:?}) does not parse: {e}; its {n} samples are dropped",
                self.id, self.info.name
            ));
        }
        *last_stamp = last;
        self.time_s.extend(stamps);
        match &mut self.values {
            Values::Numeric(v) => v.extend(numbers),
            Values::Strings(v) => v.extend(strings),
        }
        Ok(())
    }
}

fn number(format: ChannelFormat, v: &[u8]) -> f64 {
    match format {
        ChannelFormat::Int8 => v[0] as i8 as f64,
        ChannelFormat::Int16 => i16::from_le_bytes([v[0], v[1]]) as f64,
        ChannelFormat::Int32 => i32::from_le_bytes(v.try_into().unwrap()) as f64,
        ChannelFormat::Int64 => i64::from_le_bytes(v.try_into().unwrap()) as f64,
        ChannelFormat::Float32 => f32::from_le_bytes(v.try_into().unwrap()) as f64,
        ChannelFormat::Double64 => f64::from_le_bytes(v.try_into().unwrap()),
        ChannelFormat::String => f64::NAN,
    }
}

fn child_text<'a>(node: roxmltree::Node<'a, 'a>, name: &str) -> Option<&'a str> {
    node.children()
        .find(|c| c.has_tag_name(name))
        .and_then(|c| c.text())
}

/// The `<info>` of a stream header.
fn parse_stream_header(xml: &str) -> std::result::Result<StreamInfo, String> {
    let doc = roxmltree::Document::parse(xml).map_err(|e| format!("not XML ({e})"))?;
    let info = doc.root_element();
    let text = |name: &str| child_text(info, name).map(|t| t.trim().to_string());
    let name = text("name").unwrap_or_default();
    let channel_count: usize = text("channel_count")
        .and_then(|t| t.parse().ok())
        .ok_or("expected <channel_count> with a whole number")?;
    let format_text = text("channel_format").unwrap_or_default();
    let channel_format = ChannelFormat::parse(&format_text).ok_or_else(|| {
        format!(
            "<channel_format> is {format_text:?}, expected int8, int16, int32, int64, float32, double64 or string"
        )
    })?;
    let nominal_srate = text("nominal_srate")
        .and_then(|t| t.parse::<f64>().ok())
        .filter(|r| r.is_finite() && *r >= 0.0)
        .unwrap_or(0.0);
    let mut labels = Vec::new();
    let mut units = Vec::new();
    if let Some(channels) = info
        .children()
        .find(|c| c.has_tag_name("desc"))
        .and_then(|d| d.children().find(|c| c.has_tag_name("channels")))
    {
        for ch in channels.children().filter(|c| c.has_tag_name("channel")) {
            labels.push(child_text(ch, "label").unwrap_or("").trim().to_string());
            units.push(child_text(ch, "unit").unwrap_or("").trim().to_string());
        }
    }
    Ok(StreamInfo {
        name,
        kind: text("type").unwrap_or_default(),
        channel_count,
        nominal_srate,
        channel_format,
        source_id: text("source_id").unwrap_or_default(),
        labels,
        units,
    })
}
