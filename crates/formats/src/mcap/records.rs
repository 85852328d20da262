//! Reading MCAP files back: a [`McapSummary`] for `inspect` and tests, and a streaming message
//! iterator whose payloads decode through [`crate::ros2`]'s CDR types.
//!
//! Everything comes from one linear pass over the records (bounded memory, chunk CRCs checked),
//! so files without a summary section (a recorder that crashed, a hand-made bag) read the same
//! as complete ones; message counts are the messages actually present, not the statistics.
//! That pass is [`walk_records`], the one record loop of the crate: [`super::check`] runs it over
//! a file's bytes with the same bounds checks.

use std::collections::BTreeMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use serde::Serialize;

use crate::ros2::RosMessage;
use gazeline_base::error::{Error, IoContext, Result};

/// One channel of an MCAP file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ChannelSummary {
    pub id: u16,
    pub topic: String,
    /// Empty for a schemaless channel.
    pub schema_name: String,
    pub schema_encoding: String,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
    pub message_count: u64,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct AttachmentSummary {
    pub name: String,
    pub media_type: String,
    pub size_bytes: u64,
    pub log_time_ns: u64,
}

/// What an MCAP file holds, as `inspect` shows it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct McapSummary {
    pub path: PathBuf,
    pub profile: String,
    pub library: String,
    /// By channel id.
    pub channels: Vec<ChannelSummary>,
    /// Metadata records in file order: (name, key -> value).
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    pub attachments: Vec<AttachmentSummary>,
    pub message_count: u64,
    /// First and last message log time (ns), `None` without messages.
    pub log_time_range_ns: Option<(u64, u64)>,
    /// Whether the file has a summary section with statistics (a complete, indexed file).
    pub has_summary_section: bool,
    /// Whether messages appear in non-decreasing log-time order.
    pub log_time_ordered: bool,
}

impl McapSummary {
    pub fn channel(&self, topic: &str) -> Option<&ChannelSummary> {
        self.channels.iter().find(|c| c.topic == topic)
    }

    /// The first metadata record named `name`.
    pub fn metadata(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        self.metadata
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, m)| m)
    }
}

/// One message with its channel, as read from a file.
#[derive(Debug, Clone, PartialEq)]
pub struct McapMessage {
    pub topic: String,
    pub schema_name: String,
    pub sequence: u32,
    pub log_time_ns: u64,
    pub publish_time_ns: u64,
    pub data: Vec<u8>,
}

impl McapMessage {
    /// Decode the CDR payload as `T`, checking that the schema name matches first.
    pub fn decode<T: RosMessage>(&self) -> Result<T> {
        let same = |a: &str, b: &str| a.replace("/msg/", "/") == b.replace("/msg/", "/");
        if !same(&self.schema_name, T::TYPE_NAME) {
            return Err(Error::Usage(format!(
                "message on {} is {:?}, not {}",
                self.topic,
                self.schema_name,
                T::TYPE_NAME
            )));
        }
        T::decode(&self.data).map_err(|e| {
            Error::Usage(format!(
                "message {} on {} (log time {} ns): {e}",
                self.sequence, self.topic, self.log_time_ns
            ))
        })
    }
}

#[derive(Debug, Clone)]
struct ChannelInfo {
    topic: String,
    schema_id: u16,
    message_encoding: String,
    metadata: BTreeMap<String, String>,
}

/// What a record visitor wants next (a visitor returning `()` always continues).
pub enum Visit {
    Continue,
    Stop,
}

impl From<()> for Visit {
    fn from(_: ()) -> Visit {
        Visit::Continue
    }
}

/// The largest decompressed chunk accepted: gazeline writes chunks of a few MB, and a damaged
/// `uncompressed_size` must not make the reader allocate exabytes.
const MAX_CHUNK_BYTES: u64 = 4 << 30;

/// `mcap::parse_record`, after checking what it slices without checking: an attachment body
/// must hold its header, its declared data and the CRC (fuzz finding: a short one panicked
/// inside the crate).
pub(crate) fn parse_record<'a>(path: &Path, opcode: u8, body: &'a [u8]) -> Result<Record<'a>> {
    let bad = |what: String| Error::invalid(path, format!("not a readable MCAP file: {what}"));
    if opcode == 0x09 {
        let u32_at = |at: usize| -> Option<u64> {
            let b = body.get(at..at.checked_add(4)?)?;
            Some(u64::from(u32::from_le_bytes(b.try_into().ok()?)))
        };
        let u64_at = |at: usize| -> Option<u64> {
            let b = body.get(at..at.checked_add(8)?)?;
            Some(u64::from_le_bytes(b.try_into().ok()?))
        };
        // log_time, create_time, name, media_type, data_len, data, crc
        let fits = (|| {
            let name_len = u32_at(16)?;
            let media_at = 20u64.checked_add(name_len)?;
            let media_len = u32_at(usize::try_from(media_at).ok()?)?;
            let data_len_at = media_at.checked_add(4)?.checked_add(media_len)?;
            let data_len = u64_at(usize::try_from(data_len_at).ok()?)?;
            let end = data_len_at
                .checked_add(8)?
                .checked_add(data_len)?
                .checked_add(4)?;
            (end <= body.len() as u64).then_some(())
        })();
        if fits.is_none() {
            return Err(bad(format!(
                "attachment record of {} bytes is shorter than its header and data say",
                body.len()
            )));
        }
    }
    mcap::parse_record(opcode, body).map_err(|e| bad(e.to_string()))
}

/// Linear-reader settings: every CRC checked, and no record (a record inside a chunk
/// included) longer than any chunk of a file this size can hold, so a damaged length field is
/// an error instead of an allocation of that many bytes.
fn reader_options(file_len: u64) -> LinearReaderOptions {
    let limit = file_len
        .saturating_mul(4096)
        .saturating_add(1 << 20)
        .min(MAX_CHUNK_BYTES);
    LinearReaderOptions::default()
        .with_validate_chunk_crcs(true)
        .with_validate_data_section_crc(true)
        .with_validate_summary_section_crc(true)
        .with_record_length_limit(usize::try_from(limit).unwrap_or(usize::MAX))
}

/// Walk the top-level records (opcode, length, body) and check each chunk's declared
/// `uncompressed_size` before the mcap crate allocates a buffer of that size: at most
/// [`MAX_CHUNK_BYTES`] and at most 4096 times its compressed size (plus 1 MiB), equal to it
/// when uncompressed. A record cut off by the end of the file ends the walk (the reader then
/// reports the truncation). Returns each chunk's (offset, record length with opcode and
/// length field), for checking the chunk indexes against.
fn check_chunk_sizes<R: Read + Seek>(
    r: &mut R,
    file_len: u64,
    path: &Path,
) -> Result<Vec<(u64, u64)>> {
    let mut chunks = Vec::new();
    let read_exact = |r: &mut R, buf: &mut [u8]| -> Option<()> { r.read_exact(buf).ok() };
    let mut pos = 8u64; // after the magic
    while pos.saturating_add(9) <= file_len {
        r.seek(SeekFrom::Start(pos)).at(path)?;
        let mut head = [0u8; 9];
        if read_exact(r, &mut head).is_none() {
            break;
        }
        let opcode = head[0];
        let len = u64::from_le_bytes(head[1..9].try_into().unwrap_or_default());
        let body_start = pos + 9;
        let Some(end) = body_start.checked_add(len).filter(|&e| e <= file_len) else {
            break;
        };
        if opcode == 0x02 {
            break; // footer
        }
        if opcode == 0x06 {
            // message_start_time, message_end_time, uncompressed_size, uncompressed_crc
            let mut fixed = [0u8; 28];
            let mut clen = [0u8; 4];
            if len < 36 || read_exact(r, &mut fixed).is_none() || read_exact(r, &mut clen).is_none()
            {
                return Err(Error::invalid(
                    path,
                    format!(
                        "not a readable MCAP file: chunk at byte {pos} is too short for its header"
                    ),
                ));
            }
            let uncompressed = u64::from_le_bytes(fixed[16..24].try_into().unwrap_or_default());
            let compression_len = u64::from(u32::from_le_bytes(clen));
            let mut compression = vec![0u8; compression_len.min(len) as usize];
            let records_len_at = 36u64.saturating_add(compression_len);
            let mut rl = [0u8; 8];
            if records_len_at.saturating_add(8) > len
                || read_exact(r, &mut compression).is_none()
                || read_exact(r, &mut rl).is_none()
            {
                return Err(Error::invalid(
                    path,
                    format!("not a readable MCAP file: chunk at byte {pos} has a header longer than the chunk"),
                ));
            }
            let compressed = u64::from_le_bytes(rl);
            let bound = if compression.is_empty() {
                compressed
            } else {
                compressed.saturating_mul(4096).saturating_add(1 << 20)
            };
            if uncompressed > bound.min(MAX_CHUNK_BYTES) {
                return Err(Error::invalid(
                    path,
                    format!(
                        "not a readable MCAP file: chunk at byte {pos} claims {uncompressed} bytes uncompressed from {compressed} bytes ({}); the file is damaged",
                        String::from_utf8_lossy(&compression)
                    ),
                ));
            }
            chunks.push((pos, end - pos));
        }
        pos = end;
    }
    Ok(chunks)
}

/// The one record loop of every MCAP read (files and byte slices alike): the chunk sizes are
/// checked first, then every record streams through the sans-io reader (chunks decompressed,
/// CRCs checked), never asking `source` for more than its `len` bytes, and `visit` sees each
/// until it asks to stop. Returns the chunks' (offset, record length) from the size check.
pub(crate) fn walk_records<R: Read + Seek, V: Into<Visit>>(
    source: &mut R,
    len: u64,
    path: &Path,
    mut visit: impl FnMut(Record<'_>) -> Result<V>,
) -> Result<Vec<(u64, u64)>> {
    let chunks = check_chunk_sizes(source, len, path)?;
    source.rewind().at(path)?;
    let mut left = len;
    let mut reader = LinearReader::new_with_options(reader_options(len));
    let bad = |e: mcap::McapError| Error::invalid(path, format!("not a readable MCAP file: {e}"));
    while let Some(event) = reader.next_event() {
        match event.map_err(bad)? {
            LinearReadEvent::ReadRequest(n) => {
                // A record length read from the file can claim more than the file holds: never
                // allocate past its end (the reader then reports the file as cut off).
                let n = n.min(usize::try_from(left).unwrap_or(usize::MAX));
                let got = source.read(reader.insert(n)).at(path)?;
                left = left.saturating_sub(got as u64);
                reader.notify_read(got);
            }
            LinearReadEvent::Record { data, opcode } => {
                let record = parse_record(path, opcode, data)?;
                if let Visit::Stop = visit(record)?.into() {
                    break;
                }
            }
        }
    }
    Ok(chunks)
}

/// Streams every record of a file through [`walk_records`], calling `visit` for each until it
/// asks to stop.
pub fn for_each_record<V: Into<Visit>>(
    path: &Path,
    visit: impl FnMut(Record<'_>) -> Result<V>,
) -> Result<()> {
    let mut file = std::fs::File::open(path).at(path)?;
    let len = file.metadata().at(path)?.len();
    walk_records(&mut file, len, path, visit).map(drop)
}

/// Read an MCAP file's profile, channels with message counts, metadata, attachments and time
/// range, scanning every record (works without a summary section).
pub fn summarize(path: &Path) -> Result<McapSummary> {
    let mut s = McapSummary {
        path: path.to_path_buf(),
        profile: String::new(),
        library: String::new(),
        channels: vec![],
        metadata: vec![],
        attachments: vec![],
        message_count: 0,
        log_time_range_ns: None,
        has_summary_section: false,
        log_time_ordered: true,
    };
    let mut schemas: BTreeMap<u16, (String, String)> = BTreeMap::new();
    let mut channels: BTreeMap<u16, ChannelInfo> = BTreeMap::new();
    let mut counts: BTreeMap<u16, u64> = BTreeMap::new();
    let mut last_log_time = 0u64;
    for_each_record(path, |record| {
        match record {
            Record::Header(h) => {
                s.profile = h.profile;
                s.library = h.library;
            }
            Record::Schema { header, .. } => {
                schemas.insert(header.id, (header.name, header.encoding));
            }
            Record::Channel(c) => {
                channels.insert(
                    c.id,
                    ChannelInfo {
                        topic: c.topic,
                        schema_id: c.schema_id,
                        message_encoding: c.message_encoding,
                        metadata: c.metadata,
                    },
                );
            }
            Record::Message { header, .. } => {
                s.message_count += 1;
                *counts.entry(header.channel_id).or_insert(0) += 1;
                let t = header.log_time;
                if t < last_log_time {
                    s.log_time_ordered = false;
                }
                last_log_time = t;
                s.log_time_range_ns = Some(match s.log_time_range_ns {
                    None => (t, t),
                    Some((a, b)) => (a.min(t), b.max(t)),
                });
            }
            Record::Metadata(m) => s.metadata.push((m.name, m.metadata)),
            Record::Attachment { header, data, .. } => s.attachments.push(AttachmentSummary {
                name: header.name,
                media_type: header.media_type,
                size_bytes: data.len() as u64,
                log_time_ns: header.log_time,
            }),
            Record::Statistics(_) => s.has_summary_section = true,
            _ => {}
        }
        Ok(())
    })?;
    s.channels = channels
        .into_iter()
        .map(|(id, c)| {
            let (schema_name, schema_encoding) =
                schemas.get(&c.schema_id).cloned().unwrap_or_default();
            ChannelSummary {
                id,
                topic: c.topic,
                schema_name,
                schema_encoding,
                message_encoding: c.message_encoding,
                metadata: c.metadata,
                message_count: counts.get(&id).copied().unwrap_or(0),
            }
        })
        .collect();
    Ok(s)
}

/// Every message on `topics` (all topics when empty), in file order, with payloads copied.
/// For tests and small files; `inspect` uses [`summarize`].
pub fn read_messages(path: &Path, topics: &[&str]) -> Result<Vec<McapMessage>> {
    let mut schemas: BTreeMap<u16, Arc<str>> = BTreeMap::new();
    let mut channels: BTreeMap<u16, (Arc<str>, u16)> = BTreeMap::new();
    let mut out = Vec::new();
    for_each_record(path, |record| {
        match record {
            Record::Schema { header, .. } => {
                schemas.insert(header.id, header.name.into());
            }
            Record::Channel(c) => {
                channels.insert(c.id, (c.topic.into(), c.schema_id));
            }
            Record::Message { header, data } => {
                let Some((topic, schema_id)) = channels.get(&header.channel_id) else {
                    return Err(Error::invalid(
                        path,
                        format!(
                            "message {} refers to unknown channel {}",
                            header.sequence, header.channel_id
                        ),
                    ));
                };
                if topics.is_empty() || topics.contains(&topic.as_ref()) {
                    out.push(McapMessage {
                        topic: topic.to_string(),
                        schema_name: schemas
                            .get(schema_id)
                            .map(|s| s.to_string())
                            .unwrap_or_default(),
                        sequence: header.sequence,
                        log_time_ns: header.log_time,
                        publish_time_ns: header.publish_time,
                        data: data.into_owned(),
                    });
                }
            }
            _ => {}
        }
        Ok(())
    })?;
    Ok(out)
}

/// The data of the first attachment named `name`.
pub fn read_attachment(path: &Path, name: &str) -> Result<Option<Vec<u8>>> {
    let mut found = None;
    for_each_record(path, |record| {
        if let Record::Attachment { header, data, .. } = record {
            if found.is_none() && header.name == name {
                found = Some(data.into_owned());
            }
        }
        Ok(())
    })?;
    Ok(found)
}
