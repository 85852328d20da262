//! Lab Streaming Layer recordings (XDF, as LabRecorder writes them): every stream of a
//! recording in one file, each with the clock-offset measurements that put it on the
//! recorder's clock.
//!
//! The file is `XDF:` then chunks: a length-prefixed tag and content. Tag 1 is the file
//! header (XML), 2 a stream header (stream id, XML `<info>`: name, type, channel count and
//! format, nominal rate, `desc` with the channel labels), 3 samples, 4 a clock offset
//! (collection time, offset value), 5 a boundary marker to resync after damage, 6 a stream
//! footer (XML: `sample_count`, ...). [`read`] parses all of it; [`XdfStream::synchronized`]
//! maps a stream's time stamps onto the recorder's clock as pyxdf's `load_xdf` does by default
//! (a robust Huber line through the offsets, per clock segment, clock resets detected), without
//! its dejittering: gazeline keeps each sample's own time.
//!
//! A session names an XDF file as the source of its gaze ([`read_gaze`]), robot
//! ([`read_robot`]) or camera frame times ([`read_camera_times`]), each by the stream's name or
//! type. After synchronization all streams of one file share the recorder's clock, so their
//! `clock` maps in `session.toml` are the same.

use std::path::{Path, PathBuf};

use gazeline_base::clock::ClockMap;
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_session::config::{GazeUnits, TcpSource};
use gazeline_session::{DropReason, GazeSample, GazeStream, RobotStream, StreamReport};

/// The first four bytes of every XDF file.
pub const XDF_MAGIC: &[u8] = b"XDF:";
/// The 16 bytes of a boundary chunk (the XDF specification's UUID).
pub const BOUNDARY_UUID: [u8; 16] = [
    0x43, 0xA5, 0x46, 0xDC, 0xCB, 0xF5, 0x41, 0x0F, 0xB3, 0x0E, 0xD5, 0x46, 0x73, 0x83, 0xCB, 0xE4,
];

/// How pyxdf's `load_xdf` defaults segment a clock and scale its fit; kept so that gazeline's
/// times match pyxdf's on the same file.
const RESET_TIME_STDS: f64 = 5.0;
const RESET_TIME_SECS: f64 = 5.0;
const RESET_VALUE_STDS: f64 = 10.0;
const RESET_VALUE_SECS: f64 = 1.0;
const WINSOR_THRESHOLD: f64 = 1e-4;
const HUBER_ITERATIONS: usize = 1000;

/// The value type of a stream's channels (`channel_format`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ChannelFormat {
    Int8,
    Int16,
    Int32,
    Int64,
    Float32,
    Double64,
    String,
}

impl ChannelFormat {
    fn parse(s: &str) -> Option<ChannelFormat> {
        Some(match s {
            "int8" => ChannelFormat::Int8,
            "int16" => ChannelFormat::Int16,
            "int32" => ChannelFormat::Int32,
            "int64" => ChannelFormat::Int64,
            "float32" => ChannelFormat::Float32,
            "double64" => ChannelFormat::Double64,
            "string" => ChannelFormat::String,
            _ => return None,
        })
    }

    /// The name XDF headers use.
    pub fn as_str(self) -> &'static str {
        match self {
            ChannelFormat::Int8 => "int8",
            ChannelFormat::Int16 => "int16",
            ChannelFormat::Int32 => "int32",
            ChannelFormat::Int64 => "int64",
            ChannelFormat::Float32 => "float32",
            ChannelFormat::Double64 => "double64",
            ChannelFormat::String => "string",
        }
    }

    /// Bytes of one value (0 for strings, which carry their own length).
    fn size(self) -> usize {
        match self {
            ChannelFormat::Int8 => 1,
            ChannelFormat::Int16 => 2,
            ChannelFormat::Int32 | ChannelFormat::Float32 => 4,
            ChannelFormat::Int64 | ChannelFormat::Double64 => 8,
            ChannelFormat::String => 0,
        }
    }
}

/// What a stream header says about its stream.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StreamInfo {
    pub name: String,
    /// LSL's content type (`Gaze`, `EEG`, `Markers`, ...).
    #[serde(rename = "type")]
    pub kind: String,
    pub channel_count: usize,
    /// Samples per second; 0 for an irregular stream.
    pub nominal_srate: f64,
    pub channel_format: ChannelFormat,
    pub source_id: String,
    /// `desc/channels/channel/label`, one per channel when the header has them.
    pub labels: Vec<String>,
    /// `desc/channels/channel/unit`, beside `labels`.
    pub units: Vec<String>,
}

/// A stream's values, one row of `channel_count` per sample.
#[derive(Debug, Clone, PartialEq)]
pub enum Values {
    /// Row-major; integers are widened to f64 (exact up to 2^53).
    Numeric(Vec<f64>),
    Strings(Vec<Vec<String>>),
}

/// One clock-offset measurement: at `time_s` (stream clock), recorder clock = stream clock +
/// `value_s`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ClockOffset {
    pub time_s: f64,
    pub value_s: f64,
}

/// One stream of the file as recorded (time stamps on the stream's own clock).
#[derive(Debug, Clone, PartialEq)]
pub struct XdfStream {
    pub id: u32,
    pub info: StreamInfo,
    /// Per sample, on the sending machine's LSL clock (deduced stamps filled in).
    pub time_s: Vec<f64>,
    pub values: Values,
    pub clock_offsets: Vec<ClockOffset>,
    /// `sample_count` of the stream footer, when there is one.
    pub footer_sample_count: Option<u64>,
    /// Samples in chunks that could not be read (their count is known from the chunk), with a
    /// message for the first few.
    pub unreadable_samples: u64,
    pub problems: Vec<String>,
}

/// A whole XDF file.
#[derive(Debug, Clone, PartialEq)]
pub struct XdfFile {
    pub path: PathBuf,
    /// The file header's XML.
    pub header: Option<String>,
    /// In the order of their stream headers.
    pub streams: Vec<XdfStream>,
    /// Damage found outside any one stream (bytes skipped to a boundary, unknown chunks).
    pub problems: Vec<String>,
}

/// Read and parse an XDF file.
pub fn read(path: &Path) -> Result<XdfFile> {
    let bytes = std::fs::read(path).at(path)?;
    parse(&bytes, path)
}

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

    /// Number of samples read.
    pub fn len(&self) -> usize {
        self.time_s.len()
    }

    pub fn is_empty(&self) -> bool {
        self.time_s.is_empty()
    }

    /// Sample `k`'s numeric values (empty for a string stream).
    pub fn row(&self, k: usize) -> &[f64] {
        match &self.values {
            Values::Numeric(v) => {
                let n = self.info.channel_count;
                &v[k * n..(k + 1) * n]
            }
            Values::Strings(_) => &[],
        }
    }

    /// The time stamps on the recorder's clock, as pyxdf's `load_xdf` gives them by default
    /// (clock offsets fitted per clock segment, resets detected; no dejittering).
    pub fn synchronized(&self) -> Synchronized {
        synchronize(self)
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

// ------------------------------------------------------------------------- clock sync

/// One stretch of a stream on one clock, and the line that maps it to the recorder's clock.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ClockSegment {
    /// First and last sample (inclusive).
    pub samples: (usize, usize),
    /// recorder = stream + `offset_s` + `slope` * stream.
    pub offset_s: f64,
    pub slope: f64,
}

/// A stream's time stamps on the recorder's clock.
#[derive(Debug, Clone, PartialEq)]
pub struct Synchronized {
    /// One per kept sample (the first `time_s.len()` samples of the stream).
    pub time_s: Vec<f64>,
    pub segments: Vec<ClockSegment>,
    /// Samples after the footer's `sample_count` dropped with a garbage last clock offset
    /// (liblsl's extra-sample bug, pylsl#67), as pyxdf drops them.
    pub dropped_extra: usize,
    /// Notes (a segment with no samples, offsets that could not be fitted).
    pub notes: Vec<String>,
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let n = s.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

/// pyxdf's glitch test: a difference further than `stds` MADs and `secs` seconds from the median.
fn glitches(diff: &[f64], stds: f64, secs: f64) -> Vec<bool> {
    let m = median(diff);
    let dev: Vec<f64> = diff.iter().map(|d| (d - m).abs()).collect();
    let mad = median(&dev) + f64::EPSILON;
    dev.iter().map(|&d| d / mad > stds && d > secs).collect()
}

/// The last offset looks like liblsl's garbage one: its interval or value far off the rest.
fn last_offset_corrupted(offsets: &[ClockOffset]) -> bool {
    if offsets.len() < 3 {
        return false;
    }
    let times: Vec<f64> = offsets.iter().map(|o| o.time_s).collect();
    let values: Vec<f64> = offsets.iter().map(|o| o.value_s).collect();
    let intervals: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    let median_interval = median(&intervals[..intervals.len() - 1]);
    let last_interval = intervals[intervals.len() - 1].abs();
    let time_ratio = if median_interval > 0.0 {
        last_interval / median_interval
    } else if last_interval > 0.0 {
        f64::INFINITY
    } else {
        1.0
    };
    let head = &values[..values.len() - 1];
    let mv = median(head);
    let mad = median(&head.iter().map(|v| (v - mv).abs()).collect::<Vec<_>>());
    let z = if mad > f64::EPSILON {
        (values[values.len() - 1] - mv).abs() / (1.4826 * mad)
    } else {
        0.0
    };
    time_ratio > 10.0 || z > 10.0
}

/// Robust line `y ≈ a + b x` minimizing the Huber loss (threshold 1 in the scaled units), by
/// ADMM with rho = 1 for a fixed number of iterations: the method and settings pyxdf uses, so
/// the fitted offsets agree with it. `None` when the times do not span a line.
fn huber_line(x: &[f64], y: &[f64]) -> Option<(f64, f64)> {
    let n = x.len();
    let x0 = x.iter().cloned().fold(f64::INFINITY, f64::min);
    let xs: Vec<f64> = x.iter().map(|v| v - x0).collect();
    // A^T A for A = [1, xs], and its Cholesky factor L = [[l11, 0], [l21, l22]].
    let (s0, s1, s2) = (
        n as f64,
        xs.iter().sum::<f64>(),
        xs.iter().map(|v| v * v).sum::<f64>(),
    );
    let l11 = s0.sqrt();
    let l21 = s1 / l11;
    let l22sq = s2 - l21 * l21;
    if l22sq.is_nan() || l22sq <= 0.0 || !l22sq.is_finite() {
        return None;
    }
    let l22 = l22sq.sqrt();
    let solve = |b0: f64, b1: f64| {
        // L w = b, then L^T p = w.
        let w0 = b0 / l11;
        let w1 = (b1 - l21 * w0) / l22;
        let p1 = w1 / l22;
        let p0 = (w0 - l21 * p1) / l11;
        (p0, p1)
    };
    let aty = (
        y.iter().sum::<f64>(),
        xs.iter().zip(y).map(|(a, b)| a * b).sum::<f64>(),
    );
    let rho = 1.0;
    let mut z = vec![0.0; n];
    let mut u = vec![0.0; n];
    let mut p = (0.0, 0.0);
    for _ in 0..HUBER_ITERATIONS {
        let (mut b0, mut b1) = aty;
        for i in 0..n {
            let r = z[i] - u[i];
            b0 += r;
            b1 += xs[i] * r;
        }
        p = solve(b0, b1);
        for i in 0..n {
            let d = p.0 + p.1 * xs[i] - y[i] + u[i];
            let shrink = if d != 0.0 {
                (1.0 - (1.0 + 1.0 / rho) / d.abs()).max(0.0)
            } else {
                0.0
            };
            z[i] = rho / (1.0 + rho) * d + 1.0 / (1.0 + rho) * shrink * d;
            u[i] = d - z[i];
        }
    }
    Some((p.0 - p.1 * x0, p.1))
}

fn synchronize(s: &XdfStream) -> Synchronized {
    let mut out = Synchronized {
        time_s: s.time_s.clone(),
        segments: Vec::new(),
        dropped_extra: 0,
        notes: Vec::new(),
    };
    let mut offsets: &[ClockOffset] = &s.clock_offsets;
    // liblsl's extra sample with a garbage last offset (pylsl#67): both signs are needed.
    if let Some(count) = s.footer_sample_count {
        if out.time_s.len() as u64 > count && last_offset_corrupted(offsets) {
            out.dropped_extra = out.time_s.len() - count as usize;
            out.time_s.truncate(count as usize);
            offsets = &offsets[..offsets.len() - 1];
            out.notes.push(format!(
                "{} samples past the footer's sample_count {count}, with an anomalous last clock offset (liblsl's extra-sample bug): dropped",
                out.dropped_extra
            ));
        }
    }
    let n = out.time_s.len();
    if n == 0 || offsets.is_empty() {
        if n > 0 {
            out.segments.push(ClockSegment {
                samples: (0, n - 1),
                offset_s: 0.0,
                slope: 0.0,
            });
        }
        return out;
    }
    // Clock segments of the offset series: breaks where the collection time goes back, or a
    // time glitch and a value glitch coincide (a restarted machine).
    let mut ranges: Vec<(usize, usize)> = Vec::new();
    if offsets.len() > 1 {
        let td: Vec<f64> = offsets
            .windows(2)
            .map(|w| w[1].time_s - w[0].time_s)
            .collect();
        let vd: Vec<f64> = offsets
            .windows(2)
            .map(|w| w[1].value_s - w[0].value_s)
            .collect();
        let tg = glitches(&td, RESET_TIME_STDS, RESET_TIME_SECS);
        let vg = glitches(&vd, RESET_VALUE_STDS, RESET_VALUE_SECS);
        let mut start = 0;
        for i in 0..td.len() {
            if td[i] < 0.0 || (tg[i] && vg[i]) {
                ranges.push((start, i));
                start = i + 1;
            }
        }
        ranges.push((start, offsets.len() - 1));
    } else {
        ranges.push((0, 0));
    }
    let coefs: Vec<(f64, f64)> = ranges
        .iter()
        .map(|&(a, b)| {
            if a == b {
                return (offsets[a].value_s, 0.0);
            }
            let x: Vec<f64> = offsets[a..=b]
                .iter()
                .map(|o| o.time_s / WINSOR_THRESHOLD)
                .collect();
            let y: Vec<f64> = offsets[a..=b]
                .iter()
                .map(|o| o.value_s / WINSOR_THRESHOLD)
                .collect();
            match huber_line(&x, &y) {
                Some((i, slope)) => (i * WINSOR_THRESHOLD, slope),
                None => {
                    out.notes.push(format!(
                        "clock offsets {a}..{b} all at one time: not used for synchronization"
                    ));
                    (0.0, 0.0)
                }
            }
        })
        .collect();
    let t = &mut out.time_s;
    // Each sample goes with the segment whose last offset time is nearer than the next one's
    // first (the stamps are in recording order); one segment takes every sample.
    let mut start = 0;
    for (k, (&(_, end), &(a, b))) in ranges.iter().zip(&coefs).enumerate() {
        let stop = if end + 1 < offsets.len() {
            let cur = offsets[end].time_s;
            let next = offsets[end + 1].time_s;
            let first_far = t[start..]
                .iter()
                .position(|v| (v - cur).abs() >= (v - next).abs());
            match first_far {
                Some(i) => start + i,
                None => n,
            }
        } else {
            n
        };
        if stop == start {
            out.notes.push(format!(
                "no samples in clock segment {k} (offsets {}..{end})",
                ranges[k].0
            ));
            continue;
        }
        for v in &mut t[start..stop] {
            *v += a + b * *v;
        }
        out.segments.push(ClockSegment {
            samples: (start, stop - 1),
            offset_s: a,
            slope: b,
        });
        start = stop;
    }
    // pyxdf leaves samples after the last segment's stop unmapped only when a segment was
    // empty; none remain here because the last segment runs to the end.
    out
}

// ------------------------------------------------------------------------- streams to roles

/// The stream that `selector` names: by name, else by type; exactly one must match.
pub fn find_stream<'a>(file: &'a XdfFile, selector: &str, role: &str) -> Result<&'a XdfStream> {
    let by_name: Vec<&XdfStream> = file
        .streams
        .iter()
        .filter(|s| s.info.name == selector)
        .collect();
    let found = if by_name.is_empty() {
        file.streams
            .iter()
            .filter(|s| s.info.kind == selector)
            .collect()
    } else {
        by_name
    };
    match found.as_slice() {
        [one] => Ok(one),
        [] => Err(Error::invalid(
            &file.path,
            format!(
                "no stream named or typed {selector:?} for the {role}; the file has: {}",
                list_streams(file)
            ),
        )),
        many => Err(Error::invalid(
            &file.path,
            format!(
                "{} streams match {selector:?} for the {role} (ids {}): name one by its name; the file has: {}",
                many.len(),
                many.iter()
                    .map(|s| s.id.to_string())
                    .collect::<Vec<_>>()
                    .join(", "),
                list_streams(file)
            ),
        )),
    }
}

fn list_streams(file: &XdfFile) -> String {
    if file.streams.is_empty() {
        return "no streams".into();
    }
    file.streams
        .iter()
        .map(|s| {
            format!(
                "{:?} (type {:?}, {} x {})",
                s.info.name,
                s.info.kind,
                s.info.channel_count,
                s.info.channel_format.as_str()
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// The selector a role needs (`gaze.stream`, ...), or the error saying to add it.
pub fn required_selector<'a>(
    selector: Option<&'a str>,
    key: &str,
    session_file: &Path,
    xdf: &Path,
) -> Result<&'a str> {
    selector.ok_or_else(|| {
        let streams = read(xdf)
            .map(|f| format!("; the file has: {}", list_streams(&f)))
            .unwrap_or_default();
        Error::invalid(
            session_file,
            format!(
                "{key} is required for an XDF source: the name or type of the LSL stream{streams}"
            ),
        )
    })
}

/// A stream's report: every sample read is a record; unreadable chunks' samples and the
/// samples dropped with a garbage clock offset are counted; the file's damage is warned.
fn report_for(file: &XdfFile, s: &XdfStream, sync: &Synchronized) -> StreamReport {
    let mut report = StreamReport::new(&file.path);
    report.records = s.len() as u64 + s.unreadable_samples;
    if s.unreadable_samples > 0 {
        *report.dropped.entry(DropReason::Truncated).or_insert(0) += s.unreadable_samples;
    }
    for p in file.problems.iter().chain(&s.problems) {
        report.warn_file(p);
    }
    for k in s.len() - sync.dropped_extra..s.len() {
        report.drop_record(
            DropReason::Malformed,
            k as u64 + 1,
            format!(
                "stream {:?} sample {}: past the footer's sample_count with an anomalous last clock offset (liblsl's extra-sample bug)",
                s.info.name,
                k + 1
            ),
        );
    }
    for n in &sync.notes {
        report.warn_file(format!("stream {:?}: {n}", s.info.name));
    }
    report
}

fn numeric<'a>(file: &XdfFile, s: &'a XdfStream, role: &str) -> Result<&'a XdfStream> {
    if s.info.channel_format == ChannelFormat::String {
        return Err(Error::invalid(
            &file.path,
            format!(
                "stream {:?} holds strings; the {role} needs a numeric stream",
                s.info.name
            ),
        ));
    }
    Ok(s)
}

/// Positions of `names` among the stream's channel labels.
fn label_positions(s: &XdfStream, names: &[&str]) -> Option<Vec<usize>> {
    names
        .iter()
        .map(|n| s.info.labels.iter().position(|l| l == n))
        .collect()
}

/// Which channels hold the gaze point: `x, y` (one point) or `left_x, left_y, right_x,
/// right_y` (the mean of the valid eyes).
fn gaze_channels(file: &XdfFile, s: &XdfStream, channels: Option<&[String]>) -> Result<Vec<usize>> {
    let err = |msg: String| Error::invalid(&file.path, format!("stream {:?}: {msg}", s.info.name));
    if let Some(names) = channels {
        if names.len() != 2 && names.len() != 4 {
            return Err(err(format!(
                "gaze.channels has {} names; expected 2 (x, y) or 4 (left x, left y, right x, right y)",
                names.len()
            )));
        }
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        return label_positions(s, &refs).ok_or_else(|| {
            err(format!(
                "gaze.channels {names:?} are not all channel labels; the labels are {:?}",
                s.info.labels
            ))
        });
    }
    if let Some(p) = label_positions(s, &["x", "y"]) {
        return Ok(p);
    }
    if let Some(p) = label_positions(s, &["left_x", "left_y", "right_x", "right_y"]) {
        return Ok(p);
    }
    if s.info.channel_count == 2 {
        return Ok(vec![0, 1]);
    }
    Err(err(format!(
        "cannot tell which of its {} channels are the gaze point (labels {:?}): name them as gaze.channels = [\"x\", \"y\"] (or the four of both eyes)",
        s.info.channel_count, s.info.labels
    )))
}

/// The gaze stream that `selector` names. Units: `units` when given, else pixels when the
/// point's channel unit says pixels (Pupil Labs' LSL relay), else normalized to the displayed
/// image (LSL's Tobii Pro app: the display area). A NaN coordinate is a lost sample (eye).
pub fn read_gaze(
    path: &Path,
    selector: &str,
    channels: Option<&[String]>,
    units: Option<GazeUnits>,
    image_size_px: [u32; 2],
    clock: &ClockMap,
) -> Result<GazeStream> {
    let file = read(path)?;
    let s = numeric(&file, find_stream(&file, selector, "gaze")?, "gaze")?;
    let cols = gaze_channels(&file, s, channels)?;
    let px =
        match units {
            Some(u) => u == GazeUnits::Px,
            None => s.info.units.get(cols[0]).is_some_and(|u| {
                matches!(u.to_ascii_lowercase().as_str(), "pixels" | "px" | "pixel")
            }),
        };
    let scale = if px {
        [
            1.0 / image_size_px[0].max(1) as f64,
            1.0 / image_size_px[1].max(1) as f64,
        ]
    } else {
        [1.0, 1.0]
    };
    let sync = s.synchronized();
    let mut report = report_for(&file, s, &sync);
    let mut samples: Vec<GazeSample> = Vec::with_capacity(sync.time_s.len());
    for (k, &t) in sync.time_s.iter().enumerate() {
        let line = k as u64 + 1;
        let row = s.row(k);
        let eye = |i: usize| {
            let (x, y) = (row[cols[i]], row[cols[i + 1]]);
            (x.is_finite() && y.is_finite()).then_some([x * scale[0], y * scale[1]])
        };
        let point = if cols.len() == 2 {
            eye(0).map(|in_norm| gazeline_session::GazePoint {
                in_norm,
                left_eye_seen: true,
                right_eye_seen: true,
            })
        } else {
            crate::gaze_csv::combine(eye(0), eye(2))
        };
        if !t.is_finite() {
            report.drop_record(
                DropReason::NonFinite,
                line,
                format!("time stamp {t} is not finite"),
            );
            continue;
        }
        crate::push_gaze_sample(&mut samples, &mut report, line, t, clock, point);
    }
    Ok(crate::gaze_stream(samples, report))
}

/// The robot stream that `selector` names: channels labelled as RTDE fields
/// (`actual_TCP_pose_0..5` and/or `actual_q_0..5`, and the gripper column when it is in this
/// stream), each sample's time its synchronized time stamp.
pub fn read_robot(
    path: &Path,
    selector: &str,
    clock: &ClockMap,
    gripper_column: Option<&str>,
    tcp: TcpSource,
) -> Result<RobotStream> {
    let file = read(path)?;
    let s = numeric(&file, find_stream(&file, selector, "robot")?, "robot")?;
    if s.info.labels.len() != s.info.channel_count {
        return Err(Error::invalid(
            path,
            format!(
                "stream {:?} has {} channel labels for {} channels: the robot stream's channels must be labelled as RTDE fields (actual_TCP_pose_0 ... or actual_q_0 ...) in desc/channels",
                s.info.name,
                s.info.labels.len(),
                s.info.channel_count
            ),
        ));
    }
    let sync = s.synchronized();
    let report = report_for(&file, s, &sync);
    let rows = sync
        .time_s
        .iter()
        .enumerate()
        .map(|(k, &t)| (k as u64 + 1, t, s.row(k)));
    crate::rtde::read_numeric_rows(
        path,
        &format!("stream {:?}", s.info.name),
        &s.info.labels,
        rows,
        clock,
        gripper_column,
        tcp,
        report,
    )
}

/// One camera frame time from an XDF stream: the frame index and its time on the recorder's
/// clock (both eyes at once).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTime {
    /// 1-based sample number in the stream.
    pub sample: u64,
    pub frame_index: Option<u64>,
    pub t_s: f64,
}

/// The frame times of the stream that `selector` names: one sample per frame pair, the frame
/// index in the channel labelled `frame_index` (else the first channel; strings are parsed),
/// the time its synchronized time stamp. Also the stream's report so far.
pub fn read_camera_times(path: &Path, selector: &str) -> Result<(Vec<FrameTime>, StreamReport)> {
    let file = read(path)?;
    let s = find_stream(&file, selector, "camera frame times")?;
    if s.info.channel_count == 0 {
        return Err(Error::invalid(
            path,
            format!(
                "stream {:?} has no channels: expected the frame index in a channel (labelled frame_index, or the first)",
                s.info.name
            ),
        ));
    }
    let col = s
        .info
        .labels
        .iter()
        .position(|l| l == "frame_index")
        .unwrap_or(0);
    let sync = s.synchronized();
    let report = report_for(&file, s, &sync);
    let frames = sync
        .time_s
        .iter()
        .enumerate()
        .map(|(k, &t)| {
            let frame_index = match &s.values {
                Values::Numeric(_) => {
                    let v = s.row(k)[col];
                    (v.is_finite() && v >= 0.0 && v.fract() == 0.0 && v < 9.0e15)
                        .then_some(v as u64)
                }
                Values::Strings(rows) => rows[k][col].trim().parse().ok(),
            };
            FrameTime {
                sample: k as u64 + 1,
                frame_index,
                t_s: t,
            }
        })
        .collect();
    Ok((frames, report))
}

/// A summary of each stream for `inspect`: what it is, how many samples, its clock.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StreamSummary {
    pub id: u32,
    #[serde(flatten)]
    pub info: StreamInfo,
    pub samples: usize,
    pub unreadable_samples: u64,
    pub footer_sample_count: Option<u64>,
    pub clock_offsets: usize,
    /// First and last time stamp on the recorder's clock.
    pub first_time_s: Option<f64>,
    pub last_time_s: Option<f64>,
    /// Samples per second over the synchronized stamps (regular streams with 2+ samples).
    pub effective_srate: Option<f64>,
    pub clock_segments: Vec<SegmentSummary>,
    pub dropped_extra: usize,
}

/// One clock segment of a stream: its mapping and its first and last time on the recorder's
/// clock.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SegmentSummary {
    #[serde(flatten)]
    pub segment: ClockSegment,
    pub first_time_s: f64,
    pub last_time_s: f64,
}

impl XdfFile {
    pub fn summaries(&self) -> Vec<StreamSummary> {
        self.streams
            .iter()
            .map(|s| {
                let sync = s.synchronized();
                let t = &sync.time_s;
                let segments: Vec<SegmentSummary> = sync
                    .segments
                    .iter()
                    .map(|&segment| SegmentSummary {
                        segment,
                        first_time_s: t[segment.samples.0],
                        last_time_s: t[segment.samples.1],
                    })
                    .collect();
                // Over each clock segment, as pyxdf counts it: a reset's gap is not a pause.
                let (gaps, span) = segments.iter().fold((0usize, 0.0), |(n, d), g| {
                    (
                        n + g.segment.samples.1 - g.segment.samples.0,
                        d + g.last_time_s - g.first_time_s,
                    )
                });
                let effective_srate =
                    (s.info.nominal_srate > 0.0 && span > 0.0).then(|| gaps as f64 / span);
                StreamSummary {
                    id: s.id,
                    info: s.info.clone(),
                    samples: t.len(),
                    unreadable_samples: s.unreadable_samples,
                    footer_sample_count: s.footer_sample_count,
                    clock_offsets: s.clock_offsets.len(),
                    first_time_s: t.first().copied(),
                    last_time_s: t.last().copied(),
                    effective_srate,
                    clock_segments: segments,
                    dropped_extra: sync.dropped_extra,
                }
            })
            .collect()
    }
}
