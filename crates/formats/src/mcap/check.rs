//! Checking an MCAP file against itself (`gazeline verify`, the MCAP fuzz target): every record
//! read with its CRC checked, through the same record loop as every other MCAP read
//! ([`records::walk_records`]), then the summary section against the records it indexes:
//! statistics, chunk indexes (offset, length, time range, per-channel message indexes),
//! attachment and metadata indexes.

use std::collections::BTreeMap;
use std::path::Path;

use mcap::records::{ChunkIndex, Record};

use super::records;
use gazeline_base::error::{Error, Result};

/// What [`check_mcap_bytes`] found beyond CRC-valid records.
#[derive(Debug, Default)]
pub struct McapCheck {
    pub messages: u64,
    /// Each index that disagrees with the records, in words.
    pub index_problems: Vec<String>,
    /// The `episode` metadata record, when the file has one.
    pub episode_metadata: Option<BTreeMap<String, String>>,
}

/// Read an MCAP file's bytes linearly with every CRC checked (an error when a record does not
/// read or a CRC fails), then check its summary section against what the records hold.
pub fn check_mcap_bytes(path: &Path, bytes: &[u8]) -> Result<McapCheck> {
    let mut out = McapCheck::default();
    let mut per_channel: BTreeMap<u16, u64> = BTreeMap::new();
    let mut saw_footer = false;
    let chunks = records::walk_records(
        &mut std::io::Cursor::new(bytes),
        bytes.len() as u64,
        path,
        |record| {
            match record {
                Record::Message { header, .. } => {
                    out.messages += 1;
                    *per_channel.entry(header.channel_id).or_insert(0) += 1;
                }
                Record::Metadata(m) if m.name == super::METADATA_EPISODE => {
                    out.episode_metadata.get_or_insert(m.metadata);
                }
                Record::Footer(_) => saw_footer = true,
                _ => {}
            }
            Ok(())
        },
    )?;
    if !saw_footer {
        return Err(Error::invalid(
            path,
            "MCAP file ends before its footer (truncated: the writer did not finish)",
        ));
    }
    check_summary(
        bytes,
        &chunks,
        &per_channel,
        out.messages,
        &mut out.index_problems,
    );
    Ok(out)
}

/// `mcap::Summary::read`, but never asking the reader for more bytes than the file has left
/// (a bad record length in the summary section would make it allocate that much).
fn read_summary(bytes: &[u8]) -> mcap::McapResult<Option<mcap::Summary>> {
    use mcap::sans_io::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
    use std::io::{Read, Seek};
    let mut cursor = std::io::Cursor::new(bytes);
    let mut reader = SummaryReader::new_with_options(
        SummaryReaderOptions::default().with_file_size(bytes.len() as u64),
    );
    while let Some(event) = reader.next_event() {
        match event? {
            SummaryReadEvent::ReadRequest(n) => {
                let left = bytes.len().saturating_sub(cursor.position() as usize);
                let got = cursor.read(reader.insert(n.min(left)))?;
                reader.notify_read(got);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = cursor.seek(to)?;
                reader.notify_seeked(pos);
            }
        }
    }
    Ok(reader.finish())
}

/// The one record at `offset` spanning `length` bytes (opcode and length field included),
/// parsed with the checks of [`records::parse_record`].
fn record_at(bytes: &[u8], offset: u64, length: u64) -> Option<Record<'_>> {
    let start = usize::try_from(offset).ok()?;
    let end = usize::try_from(offset.checked_add(length)?).ok()?;
    let rec = bytes.get(start..end)?;
    let (&opcode, rest) = rec.split_first()?;
    let len = u64::from_le_bytes(rest.get(..8)?.try_into().ok()?);
    let body = rest.get(8..)?;
    if len != body.len() as u64 {
        return None;
    }
    records::parse_record(Path::new(""), opcode, body).ok()
}

/// The summary section against the records: `chunks` are the chunk records the walk found,
/// `per_channel` and `messages` the messages it counted.
fn check_summary(
    bytes: &[u8],
    chunks: &[(u64, u64)],
    per_channel: &BTreeMap<u16, u64>,
    messages: u64,
    problems: &mut Vec<String>,
) {
    let summary = match read_summary(bytes) {
        Ok(Some(s)) => s,
        Ok(None) => {
            problems.push("no summary section (no indexes): the file was not closed".into());
            return;
        }
        Err(e) => {
            problems.push(format!("summary section does not read: {e}"));
            return;
        }
    };
    check_statistics(&summary, per_channel, messages, problems);
    let mut indexed_messages = 0u64;
    for (i, idx) in summary.chunk_indexes.iter().enumerate() {
        indexed_messages += check_chunk_index(bytes, &summary, chunks, i, idx, problems);
    }
    if !summary.chunk_indexes.is_empty() && indexed_messages != messages {
        problems.push(format!(
            "chunk indexes reach {indexed_messages} messages, the file holds {messages}"
        ));
    }
    check_record_indexes(bytes, &summary, problems);
}

/// The statistics record: message count, per-channel counts, chunk count.
fn check_statistics(
    summary: &mcap::Summary,
    per_channel: &BTreeMap<u16, u64>,
    messages: u64,
    problems: &mut Vec<String>,
) {
    let Some(st) = &summary.stats else {
        problems.push("summary section has no statistics record".into());
        return;
    };
    if st.message_count != messages {
        problems.push(format!(
            "statistics say {} messages, the file holds {messages}",
            st.message_count
        ));
    }
    fn nonzero(counts: &BTreeMap<u16, u64>) -> BTreeMap<u16, u64> {
        counts
            .iter()
            .map(|(k, v)| (*k, *v))
            .filter(|(_, v)| *v > 0)
            .collect()
    }
    let counted = nonzero(&st.channel_message_counts);
    let actual = nonzero(per_channel);
    if counted != actual {
        problems.push(format!(
            "statistics' per-channel message counts {counted:?} differ from the file's {actual:?}"
        ));
    }
    if u64::from(st.chunk_count) != summary.chunk_indexes.len() as u64 {
        problems.push(format!(
            "statistics say {} chunks, the summary indexes {}",
            st.chunk_count,
            summary.chunk_indexes.len()
        ));
    }
}

/// Chunk index `i` against its chunk: a chunk record the walk found, whose messages span the
/// index's time range and match its message indexes. Returns the messages the chunk holds (0
/// when it does not read).
fn check_chunk_index(
    bytes: &[u8],
    summary: &mcap::Summary,
    chunks: &[(u64, u64)],
    i: usize,
    idx: &ChunkIndex,
    problems: &mut Vec<String>,
) -> u64 {
    let len = bytes.len() as u64;
    // Only offsets of chunks the record walk found: the mcap crate slices the file and
    // sizes its buffers from what it finds there.
    if !chunks.contains(&(idx.chunk_start_offset, idx.chunk_length)) {
        problems.push(format!(
            "chunk index {i}: offset {} length {} is not a chunk record in this {len}-byte file",
            idx.chunk_start_offset, idx.chunk_length
        ));
        return 0;
    }
    let Some(mut times) = chunk_message_times(bytes, summary, i, idx, problems) else {
        return 0;
    };
    let n: u64 = times.values().map(|v| v.len() as u64).sum();
    let (lo, hi) = times
        .values()
        .flatten()
        .fold((u64::MAX, 0), |(lo, hi), &t| (lo.min(t), hi.max(t)));
    if n > 0 && (lo, hi) != (idx.message_start_time, idx.message_end_time) {
        problems.push(format!(
            "chunk index {i}: time range {}..{} ns, its messages span {lo}..{hi}",
            idx.message_start_time, idx.message_end_time
        ));
    }
    let offsets_ok = idx
        .message_index_offsets
        .values()
        .all(|&o| o.checked_add(15).is_some_and(|end| end <= len));
    if !offsets_ok {
        problems.push(format!(
            "chunk index {i}: a message index offset points past the end of the file"
        ));
        return n;
    }
    // A chunk of only schemas and channels has no message indexes (the crate calls
    // that a bad index); messages without any are reported.
    if idx.message_index_offsets.is_empty() {
        if n > 0 {
            problems.push(format!(
                "chunk index {i}: the chunk holds {n} messages but has no message indexes"
            ));
        }
        return n;
    }
    check_message_indexes(bytes, summary, i, idx, n, &mut times, problems);
    n
}

/// The log times of the chunk's messages by channel, or `None` (with the problem) when the
/// chunk or one of its messages does not read.
fn chunk_message_times(
    bytes: &[u8],
    summary: &mcap::Summary,
    i: usize,
    idx: &ChunkIndex,
    problems: &mut Vec<String>,
) -> Option<BTreeMap<u16, Vec<u64>>> {
    let stream = match summary.stream_chunk(bytes, idx) {
        Ok(s) => s,
        Err(e) => {
            problems.push(format!("chunk index {i}: chunk does not read: {e}"));
            return None;
        }
    };
    let mut times: BTreeMap<u16, Vec<u64>> = BTreeMap::new();
    for m in stream {
        match m {
            Ok(m) => times.entry(m.channel.id).or_default().push(m.log_time),
            Err(e) => {
                problems.push(format!("chunk index {i}: message does not read: {e}"));
                return None;
            }
        }
    }
    Some(times)
}

/// The chunk's message indexes list exactly its `n` messages, at their log times.
fn check_message_indexes(
    bytes: &[u8],
    summary: &mcap::Summary,
    i: usize,
    idx: &ChunkIndex,
    n: u64,
    times: &mut BTreeMap<u16, Vec<u64>>,
    problems: &mut Vec<String>,
) {
    match summary.read_message_indexes(bytes, idx) {
        Err(e) => problems.push(format!("chunk index {i}: message indexes: {e}")),
        Ok(indexes) => {
            let mut got: BTreeMap<u16, Vec<u64>> = BTreeMap::new();
            for (channel, entries) in indexes {
                let mut t: Vec<u64> = entries.iter().map(|e| e.log_time).collect();
                t.sort_unstable();
                got.insert(channel.id, t);
            }
            for v in times.values_mut() {
                v.sort_unstable();
            }
            got.retain(|_, v| !v.is_empty());
            if got != *times {
                problems.push(format!(
                    "chunk index {i}: message indexes list {} messages, the chunk holds {n} (or their times differ)",
                    got.values().map(Vec::len).sum::<usize>()
                ));
            }
        }
    }
}

/// Attachment and metadata indexes point at a record of their kind and name.
fn check_record_indexes(bytes: &[u8], summary: &mcap::Summary, problems: &mut Vec<String>) {
    let len = bytes.len() as u64;
    let in_file = |offset: u64, length: u64| offset.checked_add(length).is_some_and(|e| e <= len);
    for idx in &summary.attachment_indexes {
        let ok = in_file(idx.offset, idx.length)
            && matches!(
                record_at(bytes, idx.offset, idx.length),
                Some(Record::Attachment { header, .. }) if header.name == idx.name
            );
        if !ok {
            problems.push(format!(
                "attachment index `{}` at offset {} does not point at that attachment",
                idx.name, idx.offset
            ));
        }
    }
    for idx in &summary.metadata_indexes {
        let ok = in_file(idx.offset, idx.length)
            && matches!(
                record_at(bytes, idx.offset, idx.length),
                Some(Record::Metadata(m)) if m.name == idx.name
            );
        if !ok {
            problems.push(format!(
                "metadata index `{}` at offset {} does not point at that metadata record",
                idx.name, idx.offset
            ));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small indexed file: one channel, three messages, the `episode` metadata.
    fn small_file() -> Vec<u8> {
        let mut out = std::io::Cursor::new(Vec::new());
        {
            let mut w = mcap::WriteOptions::new().create(&mut out).unwrap();
            let channel = w.add_channel(0, "/t", "cdr", &BTreeMap::new()).unwrap();
            for t in 1..=3u64 {
                let header = mcap::records::MessageHeader {
                    channel_id: channel,
                    sequence: t as u32,
                    log_time: t,
                    publish_time: t,
                };
                w.write_to_known_channel(&header, &[1, 2, 3]).unwrap();
            }
            w.write_metadata(&mcap::records::Metadata {
                name: super::super::METADATA_EPISODE.into(),
                metadata: BTreeMap::from([("split".to_string(), "val".to_string())]),
            })
            .unwrap();
            w.finish().unwrap();
        }
        out.into_inner()
    }

    #[test]
    fn a_whole_file_checks_clean() {
        let check = check_mcap_bytes(Path::new("ok.mcap"), &small_file()).unwrap();
        assert_eq!(check.messages, 3);
        assert!(
            check.index_problems.is_empty(),
            "{:?}",
            check.index_problems
        );
        assert_eq!(check.episode_metadata.unwrap()["split"], "val");
    }

    #[test]
    fn a_cut_or_damaged_file_is_an_error_naming_it() {
        let bytes = small_file();
        let err = check_mcap_bytes(Path::new("cut.mcap"), &bytes[..bytes.len() / 2])
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("cut.mcap: "), "{err}");
        // A message record claiming more bytes than the file has: never allocated.
        let mut long = bytes[..8].to_vec();
        long.push(0x05);
        long.extend_from_slice(&u64::MAX.to_le_bytes());
        let err = check_mcap_bytes(Path::new("long.mcap"), &long)
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("long.mcap: "), "{err}");
    }
}
