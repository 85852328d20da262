//! `gazeline verify DATASET_OR_EXPORT`: re-reads everything a dataset or export folder claims
//! and names each thing that does not hold. Nothing is trusted: hashes are recomputed, MCAP
//! CRCs and indexes are checked against the records they index, Parquet files are read to the
//! last row against their schema and the manifest's counts, and the split and subtask labels
//! are checked against each other wherever they are written twice.
//!
//! Checks never stop at the first failure: a report lists every one, so a user sees the whole
//! extent of a damaged folder at once.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use serde::Serialize;

use gazeline_formats::dataset::{self, DatasetManifest, EpisodeEntry, Split};
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_formats::export;

/// The kinds of check, as named in a failure (`[mcap-crc]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Check {
    /// The manifest (`dataset.json`, `manifest.json`, `meta/info.json`) reads and is consistent.
    Manifest,
    /// `episodes/<id>.json` entries agree with `dataset.json`.
    Entries,
    /// A file's SHA-256 or size differs from the one the manifest records.
    Sha256,
    /// An MCAP record or chunk fails to read or its CRC does not match.
    McapCrc,
    /// An MCAP summary, statistics, chunk, message, attachment or metadata index disagrees
    /// with the records it indexes.
    McapIndex,
    /// A Parquet file does not read to the end, or its schema is not the expected one.
    Parquet,
    /// Row, frame or episode counts differ from the manifest.
    Counts,
    /// Split sides: missing, different in two places, or an episode on both sides.
    Split,
    /// Subtask boundaries and per-frame subtask labels disagree.
    Subtasks,
    /// A temp file or an interrupted-export marker: a writer is running or was killed.
    PartialWrite,
    /// A file the manifest names is missing, or a data file it does not name is present.
    Files,
}

impl Check {
    /// What to do about a failure of this kind in a folder of `kind` (`dataset`, `shards`, ...).
    pub fn remedy(self, kind: &str) -> &'static str {
        let dataset = kind == "dataset";
        match self {
            Check::Manifest | Check::Entries | Check::Split if dataset => {
                "rebuild dataset.json from the episode entries with `gazeline split DATASET` (same --val/--seed as before)"
            }
            Check::Subtasks if dataset => "relabel with `gazeline segment DATASET`",
            Check::PartialWrite => "run the interrupted command again; it takes over the folder and finishes",
            _ if dataset => {
                "the episode's files are damaged: ingest its session again (`gazeline ingest SESSION --out DATASET`)"
            }
            _ => "the export is damaged or was edited: run the same `gazeline export` again",
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Check::Manifest => "manifest",
            Check::Entries => "entries",
            Check::Sha256 => "sha256",
            Check::McapCrc => "mcap-crc",
            Check::McapIndex => "mcap-index",
            Check::Parquet => "parquet",
            Check::Counts => "counts",
            Check::Split => "split",
            Check::Subtasks => "subtasks",
            Check::PartialWrite => "partial-write",
            Check::Files => "files",
        }
    }
}

/// One thing that does not hold.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Failure {
    pub check: Check,
    /// Relative to the verified folder.
    pub file: PathBuf,
    pub message: String,
}

/// What `verify` found.
#[derive(Debug, Clone, Serialize)]
pub struct VerifyReport {
    pub path: PathBuf,
    /// `dataset`, `shards`, `lerobot-v3` or `lerobot-v2.1`.
    pub kind: String,
    /// How many files were checked, by kind (`mcap`, `parquet`, `sha256`, ...).
    pub checked: BTreeMap<String, u64>,
    pub failures: Vec<Failure>,
}

impl VerifyReport {
    pub fn ok(&self) -> bool {
        self.failures.is_empty()
    }

    fn fail(&mut self, check: Check, file: &Path, message: impl Into<String>) {
        let file = file.strip_prefix(&self.path).unwrap_or(file).to_path_buf();
        self.failures.push(Failure {
            check,
            file,
            message: message.into(),
        });
    }

    fn count(&mut self, what: &str) {
        *self.checked.entry(what.to_string()).or_insert(0) += 1;
    }
}

impl std::fmt::Display for VerifyReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let checked: Vec<String> = self
            .checked
            .iter()
            .map(|(k, n)| format!("{n} {k}"))
            .collect();
        writeln!(f, "verify   {} ({})", self.path.display(), self.kind)?;
        writeln!(f, "checked  {}", checked.join(", "))?;
        for x in &self.failures {
            writeln!(
                f,
                "FAIL     [{}] {}: {}",
                x.check.as_str(),
                x.file.display(),
                x.message
            )?;
        }
        if self.ok() {
            return writeln!(f, "ok       every check holds");
        }
        let kinds: BTreeSet<Check> = self.failures.iter().map(|x| x.check).collect();
        for check in kinds {
            writeln!(
                f,
                "fix      [{}] {}",
                check.as_str(),
                check.remedy(&self.kind)
            )?;
        }
        writeln!(f, "{} check(s) failed", self.failures.len())
    }
}

/// Verify a dataset folder (with `dataset.json`) or an export folder (shards, LeRobot).
pub fn verify(path: &Path) -> Result<VerifyReport> {
    if !path.is_dir() {
        return Err(Error::invalid(
            path,
            "expected a dataset folder (with dataset.json) or an export folder (shards manifest.json, LeRobot meta/info.json)",
        ));
    }
    // A dataset whose ingest was killed before dataset.json still has its episodes folder.
    let kind = if path.join(dataset::MANIFEST_FILE).is_file()
        || path.join(dataset::EPISODES_DIR).is_dir()
    {
        "dataset".to_string()
    } else if let Some(format) = export::detect(path) {
        format.as_str().to_string()
    } else if path.join(export::EXPORT_IN_PROGRESS_FILE).is_file() {
        "interrupted export".to_string()
    } else {
        return Err(Error::invalid(
            path,
            "no dataset.json, shards manifest.json or LeRobot meta/info.json here: expected a dataset or export folder",
        ));
    };
    let mut report = VerifyReport {
        path: path.to_path_buf(),
        kind: kind.clone(),
        checked: BTreeMap::new(),
        failures: Vec::new(),
    };
    partial_writes(path, &mut report)?;
    match kind.as_str() {
        "dataset" => verify_dataset(path, &mut report),
        "shards" => verify_shards(path, &mut report),
        "interrupted export" => {}
        _ => verify_lerobot(path, &mut report),
    }
    report.failures.sort_by(|a, b| {
        (a.file.as_path(), a.check, &a.message).cmp(&(b.file.as_path(), b.check, &b.message))
    });
    Ok(report)
}

/// Temp files of `write_atomic` and the marker of an export that did not finish.
fn partial_writes(root: &Path, report: &mut VerifyReport) -> Result<()> {
    for file in files_below(root)? {
        let name = file.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if name.starts_with(gazeline_base::fsutil::TEMP_PREFIX) {
            report.fail(
                Check::PartialWrite,
                &file,
                "temp file of a writer that is still running or was killed; run the command again to finish (it removes these)",
            );
        } else if name == export::EXPORT_IN_PROGRESS_FILE {
            report.fail(
                Check::PartialWrite,
                &file,
                "the export that wrote this folder did not finish; run the same `gazeline export` again",
            );
        }
    }
    Ok(())
}

/// Every file below `dir`, sorted (folders are walked, not listed).
fn files_below(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for item in std::fs::read_dir(&d).at(&d)? {
            let p = item.at(&d)?.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// An error's text without its path when it names `file` (the failure names it already).
fn detail(e: &Error, file: &Path) -> String {
    match e {
        Error::Io { path, source } if path == file => source.to_string(),
        Error::Parse {
            path,
            line,
            message,
        } if path == file => format!("line {line}: {message}"),
        Error::Invalid { path, message } if path == file => message.clone(),
        other => other.to_string(),
    }
}

// ---------------------------------------------------------------------------------------------
// Dataset folders

fn verify_dataset(root: &Path, report: &mut VerifyReport) {
    let manifest_path = root.join(dataset::MANIFEST_FILE);
    let manifest = match dataset::load_manifest(root) {
        Ok(m) => Some(m),
        Err(e) => {
            report.fail(Check::Manifest, &manifest_path, detail(&e, &manifest_path));
            None
        }
    };
    report.count("manifest");
    // The per-episode entries are the source of truth dataset.json is rebuilt from.
    let entries = match dataset::load_episode_entries(root) {
        Ok(e) => e,
        Err(e) => {
            report.fail(
                Check::Entries,
                &root.join(dataset::EPISODES_DIR),
                e.to_string(),
            );
            Vec::new()
        }
    };
    let Some(manifest) = manifest else { return };
    let by_id: BTreeMap<&str, &EpisodeEntry> = entries.iter().map(|e| (e.id.as_str(), e)).collect();
    let listed: BTreeSet<&str> = manifest.episodes.iter().map(|e| e.id.as_str()).collect();
    for e in &entries {
        if !listed.contains(e.id.as_str()) {
            report.fail(
                Check::Entries,
                &root.join(dataset::EPISODES_DIR).join(format!("{}.json", e.id)),
                format!(
                    "episode `{}` has an entry but is not in dataset.json; run `gazeline split {}` to rebuild it",
                    e.id,
                    root.display()
                ),
            );
        }
    }
    for e in &manifest.episodes {
        match by_id.get(e.id.as_str()) {
            None => report.fail(
                Check::Entries,
                &manifest_path,
                format!("episode `{}` is listed but episodes/{}.json is missing", e.id, e.id),
            ),
            Some(entry) if *entry != e => report.fail(
                Check::Entries,
                &root.join(dataset::EPISODES_DIR).join(format!("{}.json", e.id)),
                format!(
                    "differs from episode `{}` in dataset.json (edited by hand?); run `gazeline split {}` to rebuild dataset.json from the entries",
                    e.id,
                    root.display()
                ),
            ),
            Some(_) => {}
        }
    }
    check_split_sides(root, &manifest, report);
    for e in &manifest.episodes {
        verify_episode(root, &manifest, e, report);
    }
}

fn check_split_sides(root: &Path, manifest: &DatasetManifest, report: &mut VerifyReport) {
    let assigned = manifest
        .episodes
        .iter()
        .filter(|e| e.split.is_some())
        .count();
    if assigned != 0 && assigned != manifest.episodes.len() {
        let missing: Vec<&str> = manifest
            .episodes
            .iter()
            .filter(|e| e.split.is_none())
            .map(|e| e.id.as_str())
            .collect();
        report.fail(
            Check::Split,
            &root.join(dataset::MANIFEST_FILE),
            format!(
                "{} of {} episodes have no split side ({}); run `gazeline split {}`",
                missing.len(),
                manifest.episodes.len(),
                missing.join(", "),
                root.display()
            ),
        );
    }
}

fn verify_episode(
    root: &Path,
    manifest: &DatasetManifest,
    entry: &EpisodeEntry,
    report: &mut VerifyReport,
) {
    // MCAP: CRCs, indexes, and the labels it carries.
    let mcap_path = root.join(&entry.mcap);
    report.count("mcap");
    match std::fs::read(&mcap_path) {
        Err(e) => report.fail(Check::Files, &mcap_path, format!("cannot read: {e}")),
        Ok(bytes) => match check_mcap_bytes(&mcap_path, &bytes) {
            Err(e) => report.fail(Check::McapCrc, &mcap_path, detail(&e, &mcap_path)),
            Ok(m) => {
                for problem in m.index_problems {
                    report.fail(Check::McapIndex, &mcap_path, problem);
                }
                check_mcap_labels(&mcap_path, entry, &m.episode_metadata, report);
            }
        },
    }

    // Parquet: read to the last row (schema, contiguity and timestamps are checked by the
    // reader), then the counts and labels against the entry.
    let parquet_path = root.join(&entry.parquet);
    report.count("parquet");
    match gazeline_formats::frame_table::read_episode(&parquet_path) {
        Err(e) => report.fail(Check::Parquet, &parquet_path, detail(&e, &parquet_path)),
        Ok(table) => {
            if table.frames.len() != entry.frames as usize {
                report.fail(
                    Check::Counts,
                    &parquet_path,
                    format!(
                        "{} rows, dataset.json says frames = {}",
                        table.frames.len(),
                        entry.frames
                    ),
                );
            }
            let m = &table.meta;
            if m.fps != manifest.fps
                || (m.width_px, m.height_px) != (manifest.width_px, manifest.height_px)
                || m.subtask_names != manifest.subtask_names
            {
                report.fail(
                    Check::Manifest,
                    &parquet_path,
                    format!(
                        "header (fps {}, {}x{}, subtasks {:?}) differs from dataset.json (fps {}, {}x{}, subtasks {:?})",
                        m.fps, m.width_px, m.height_px, m.subtask_names,
                        manifest.fps, manifest.width_px, manifest.height_px, manifest.subtask_names
                    ),
                );
            }
            if m.subtasks != entry.subtasks {
                report.fail(
                    Check::Subtasks,
                    &parquet_path,
                    "subtask boundaries in the file header differ from dataset.json",
                );
            }
            let mut episode = table.clone().into_episode();
            crate::segment::apply_boundaries(&mut episode, &entry.subtasks);
            if let Some((got, want)) = table
                .frames
                .iter()
                .zip(&episode.frames)
                .find(|(got, want)| got.subtask_index != want.subtask_index)
            {
                report.fail(
                    Check::Subtasks,
                    &parquet_path,
                    format!(
                        "row {}: subtask_index {:?}, the boundaries in dataset.json give {:?}",
                        got.frame_index, got.subtask_index, want.subtask_index
                    ),
                );
            }
        }
    }

    let report_path = root.join(&entry.report);
    report.count("report");
    match std::fs::read_to_string(&report_path) {
        Err(e) => report.fail(Check::Files, &report_path, format!("cannot read: {e}")),
        Ok(text) => match serde_json::from_str::<serde_json::Value>(&text) {
            Err(e) => report.fail(Check::Files, &report_path, format!("not JSON: {e}")),
            Ok(r) => {
                let session = r
                    .get("session_dir")
                    .and_then(|d| d.as_str())
                    .map(PathBuf::from);
                check_source_files(session.as_deref(), entry, report);
            }
        },
    }
}

/// The raw session files' hashes in the entry, recomputed where the session folder (as the
/// report records it) is still there; counted as skipped where it is not.
fn check_source_files(session: Option<&Path>, entry: &EpisodeEntry, report: &mut VerifyReport) {
    let Some(dir) = session.filter(|d| d.is_dir()) else {
        report.count("source files skipped (session folder not here)");
        return;
    };
    for source in &entry.source_files {
        let path = dir.join(&source.path);
        report.count("sha256");
        match dataset::sha256_file(&path) {
            Err(e) => report.fail(Check::Sha256, &path, detail(&e, &path)),
            Ok((sha, bytes)) if sha != source.sha256 || bytes != source.bytes => report.fail(
                Check::Sha256,
                &path,
                format!(
                    "source file of episode `{}` changed since ingest: sha256 {sha} ({bytes} bytes), dataset.json says {} ({} bytes); ingest it again if the change is intended",
                    entry.id, source.sha256, source.bytes
                ),
            ),
            Ok(_) => {}
        }
    }
}

fn check_mcap_labels(
    path: &Path,
    entry: &EpisodeEntry,
    meta: &Option<BTreeMap<String, String>>,
    report: &mut VerifyReport,
) {
    let Some(meta) = meta else {
        report.fail(
            Check::McapIndex,
            path,
            "no `episode` metadata record (not an episode written by gazeline ingest)",
        );
        return;
    };
    let split = entry.split.map(Split::as_str).unwrap_or("");
    let found = meta.get("split").map(String::as_str).unwrap_or("<none>");
    if found != split {
        report.fail(
            Check::Split,
            path,
            format!("episode metadata split = {found:?}, dataset.json says {split:?}"),
        );
    }
    let subtasks: Option<Vec<gazeline_session::episode::SubtaskBoundary>> = meta
        .get("subtasks")
        .and_then(|s| serde_json::from_str(s).ok());
    if subtasks.as_ref() != Some(&entry.subtasks) {
        report.fail(
            Check::Subtasks,
            path,
            "episode metadata subtasks differ from dataset.json",
        );
    }
}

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
/// read or a CRC fails), then check its summary section against what the records hold:
/// statistics, chunk indexes (offset, length, time range, per-channel message indexes),
/// attachment and metadata indexes.
pub fn check_mcap_bytes(path: &Path, bytes: &[u8]) -> Result<McapCheck> {
    let chunks = gazeline_formats::mcap::records::check_chunk_sizes(
        &mut std::io::Cursor::new(bytes),
        bytes.len() as u64,
        path,
    )?;
    let mut out = McapCheck::default();
    let mut per_channel: BTreeMap<u16, u64> = BTreeMap::new();
    let mut reader =
        LinearReader::new_with_options(gazeline_formats::mcap::records::reader_options(bytes.len() as u64));
    let bad = |e: mcap::McapError| Error::invalid(path, format!("not a readable MCAP file: {e}"));
    let mut rest = bytes;
    let mut saw_footer = false;
    while let Some(event) = reader.next_event() {
        match event.map_err(bad)? {
            LinearReadEvent::ReadRequest(n) => {
                // Never past the end: a bad record length can claim exabytes.
                let k = n.min(rest.len());
                reader.insert(k).copy_from_slice(&rest[..k]);
                reader.notify_read(k);
                rest = &rest[k..];
            }
            LinearReadEvent::Record { data, opcode } => {
                match gazeline_formats::mcap::records::parse_record(path, opcode, data)? {
                    Record::Message { header, .. } => {
                        out.messages += 1;
                        *per_channel.entry(header.channel_id).or_insert(0) += 1;
                    }
                    Record::Metadata(m) if m.name == gazeline_formats::mcap::METADATA_EPISODE => {
                        out.episode_metadata.get_or_insert(m.metadata);
                    }
                    Record::Footer(_) => saw_footer = true,
                    _ => {}
                }
            }
        }
    }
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
/// parsed with the checks of [`gazeline_formats::mcap::records::parse_record`].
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
    gazeline_formats::mcap::records::parse_record(Path::new(""), opcode, body).ok()
}

fn check_summary(
    bytes: &[u8],
    chunks: &[(u64, u64)],
    per_channel: &BTreeMap<u16, u64>,
    messages: u64,
    problems: &mut Vec<String>,
) {
    let len = bytes.len() as u64;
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
    match &summary.stats {
        None => problems.push("summary section has no statistics record".into()),
        Some(st) => {
            if st.message_count != messages {
                problems.push(format!(
                    "statistics say {} messages, the file holds {messages}",
                    st.message_count
                ));
            }
            let counted: BTreeMap<u16, u64> = st
                .channel_message_counts
                .iter()
                .map(|(k, v)| (*k, *v))
                .filter(|(_, v)| *v > 0)
                .collect();
            let actual: BTreeMap<u16, u64> = per_channel
                .iter()
                .map(|(k, v)| (*k, *v))
                .filter(|(_, v)| *v > 0)
                .collect();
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
    }
    let mut indexed_messages = 0u64;
    for (i, idx) in summary.chunk_indexes.iter().enumerate() {
        // Only offsets of chunks the record walk found: the mcap crate slices the file and
        // sizes its buffers from what it finds there.
        let in_file = chunks.contains(&(idx.chunk_start_offset, idx.chunk_length));
        if !in_file {
            problems.push(format!(
                "chunk index {i}: offset {} length {} is not a chunk record in this {len}-byte file",
                idx.chunk_start_offset, idx.chunk_length
            ));
            continue;
        }
        let mut times: BTreeMap<u16, Vec<u64>> = BTreeMap::new();
        let stream = match summary.stream_chunk(bytes, idx) {
            Ok(s) => s,
            Err(e) => {
                problems.push(format!("chunk index {i}: chunk does not read: {e}"));
                continue;
            }
        };
        let mut failed = false;
        for m in stream {
            match m {
                Ok(m) => times.entry(m.channel.id).or_default().push(m.log_time),
                Err(e) => {
                    problems.push(format!("chunk index {i}: message does not read: {e}"));
                    failed = true;
                    break;
                }
            }
        }
        if failed {
            continue;
        }
        let n: u64 = times.values().map(|v| v.len() as u64).sum();
        indexed_messages += n;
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
            continue;
        }
        // A chunk of only schemas and channels has no message indexes (the crate calls
        // that a bad index); messages without any are reported.
        if idx.message_index_offsets.is_empty() {
            if n > 0 {
                problems.push(format!(
                    "chunk index {i}: the chunk holds {n} messages but has no message indexes"
                ));
            }
            continue;
        }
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
                if got != times {
                    problems.push(format!(
                        "chunk index {i}: message indexes list {} messages, the chunk holds {n} (or their times differ)",
                        got.values().map(Vec::len).sum::<usize>()
                    ));
                }
            }
        }
    }
    if !summary.chunk_indexes.is_empty() && indexed_messages != messages {
        problems.push(format!(
            "chunk indexes reach {indexed_messages} messages, the file holds {messages}"
        ));
    }
    for idx in &summary.attachment_indexes {
        let ok = idx.offset.checked_add(idx.length).is_some_and(|e| e <= len)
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
        let ok = idx.offset.checked_add(idx.length).is_some_and(|e| e <= len)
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

// ---------------------------------------------------------------------------------------------
// Export folders

/// Parquet read to the end against an expected schema: the rows, or the failure in words.
fn read_parquet(
    path: &Path,
    expected: Option<&arrow::datatypes::Schema>,
) -> std::result::Result<(u64, Vec<arrow::record_batch::RecordBatch>), String> {
    let file = std::fs::File::open(path).map_err(|e| format!("cannot open: {e}"))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| format!("not a readable Parquet file: {e}"))?;
    if let Some(expected) = expected {
        let got = builder.schema();
        let fields = |s: &arrow::datatypes::Schema| -> Vec<(String, String, bool)> {
            s.fields()
                .iter()
                .map(|f| {
                    (
                        f.name().clone(),
                        format!("{:?}", f.data_type()),
                        f.is_nullable(),
                    )
                })
                .collect()
        };
        let (g, e) = (fields(got), fields(expected));
        if g != e {
            let first = g
                .iter()
                .zip(&e)
                .find(|(a, b)| a != b)
                .map(|(a, b)| {
                    format!(
                        "column {:?} is {} (nullable {}), expected {:?} {} (nullable {})",
                        a.0, a.1, a.2, b.0, b.1, b.2
                    )
                })
                .unwrap_or_else(|| format!("{} columns, expected {}", g.len(), e.len()));
            return Err(format!("schema differs from the format's: {first}"));
        }
    }
    let reader = builder
        .build()
        .map_err(|e| format!("reading Parquet: {e}"))?;
    let mut rows = 0u64;
    let mut batches = Vec::new();
    for batch in reader {
        let batch = batch.map_err(|e| format!("reading Parquet: {e}"))?;
        rows += batch.num_rows() as u64;
        batches.push(batch);
    }
    Ok((rows, batches))
}

fn read_json_value(path: &Path) -> std::result::Result<serde_json::Value, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read: {e}"))?;
    serde_json::from_str(&text).map_err(|e| format!("not JSON: {e}"))
}

fn verify_shards(root: &Path, report: &mut VerifyReport) {
    use gazeline_formats::export::shards;
    let manifest_path = root.join(shards::MANIFEST_FILE);
    report.count("manifest");
    let m = match read_json_value(&manifest_path) {
        Ok(v) => v,
        Err(e) => return report.fail(Check::Manifest, &manifest_path, e),
    };
    let str_list = |v: Option<&serde_json::Value>| -> Vec<String> {
        v.and_then(|v| v.as_array())
            .map(|a| {
                a.iter()
                    .filter_map(|x| x.as_str().map(String::from))
                    .collect()
            })
            .unwrap_or_default()
    };
    let Some(list) = m.get("shards").and_then(|s| s.as_array()) else {
        return report.fail(Check::Manifest, &manifest_path, "no `shards` list");
    };
    let schema = shards::shard_schema();
    let mut listed: BTreeSet<PathBuf> = BTreeSet::new();
    let mut per_split: BTreeMap<String, (Vec<String>, u64, usize)> = BTreeMap::new();
    for (i, s) in list.iter().enumerate() {
        let field = |k: &str| s.get(k);
        let (Some(rel), Some(split), Some(rows), Some(bytes), Some(sha)) = (
            field("path").and_then(|v| v.as_str()),
            field("split").and_then(|v| v.as_str()),
            field("rows").and_then(|v| v.as_u64()),
            field("bytes").and_then(|v| v.as_u64()),
            field("sha256").and_then(|v| v.as_str()),
        ) else {
            report.fail(
                Check::Manifest,
                &manifest_path,
                format!("shards[{i}]: expected path, split, rows, bytes and sha256"),
            );
            continue;
        };
        let episodes = str_list(field("episodes"));
        let path = root.join(rel);
        listed.insert(path.clone());
        let entry = per_split.entry(split.to_string()).or_default();
        entry.0.extend(episodes.iter().cloned());
        entry.1 += rows;
        entry.2 += 1;
        if !rel.starts_with(&format!("{split}/")) {
            report.fail(
                Check::Split,
                &manifest_path,
                format!("shards[{i}]: `{rel}` is listed under split `{split}`"),
            );
        }
        report.count("sha256");
        match dataset::sha256_file(&path) {
            Err(e) => {
                report.fail(Check::Files, &path, detail(&e, &path));
                continue;
            }
            Ok((got, n)) => {
                if got != sha || n != bytes {
                    report.fail(
                        Check::Sha256,
                        &path,
                        format!(
                            "sha256 {got} ({n} bytes), manifest.json says {sha} ({bytes} bytes); export again"
                        ),
                    );
                }
            }
        }
        report.count("parquet");
        match read_parquet(&path, Some(&schema)) {
            Err(e) => report.fail(Check::Parquet, &path, e),
            Ok((n, batches)) => {
                if n != rows {
                    report.fail(
                        Check::Counts,
                        &path,
                        format!("{n} rows, manifest.json says {rows}"),
                    );
                }
                // Episode ids in row order, each run once.
                let mut ids: Vec<String> = Vec::new();
                for b in &batches {
                    if let Some(col) = b
                        .column_by_name(shards::col::EPISODE_ID)
                        .and_then(|c| c.as_any().downcast_ref::<arrow::array::StringArray>())
                    {
                        for v in col.iter().flatten() {
                            if ids.last().map(String::as_str) != Some(v) {
                                ids.push(v.to_string());
                            }
                        }
                    }
                }
                if ids != episodes {
                    report.fail(
                        Check::Counts,
                        &path,
                        format!(
                            "holds episodes {ids:?} in row order, manifest.json says {episodes:?}"
                        ),
                    );
                }
            }
        }
    }
    // The splits section against the shards.
    let splits = m.get("splits").and_then(|s| s.as_object());
    let mut seen: BTreeMap<String, String> = BTreeMap::new();
    for (name, info) in splits.into_iter().flatten() {
        let episodes = str_list(info.get("episodes"));
        let frames = info.get("frames").and_then(|v| v.as_u64()).unwrap_or(0);
        let (in_shards, rows, n_shards) = per_split.remove(name).unwrap_or_default();
        if in_shards != episodes || rows != frames {
            report.fail(
                Check::Counts,
                &manifest_path,
                format!(
                    "split `{name}`: {} episodes / {frames} frames listed, its shards hold {} / {rows}",
                    episodes.len(),
                    in_shards.len()
                ),
            );
        }
        if info.get("shards").and_then(|v| v.as_u64()) != Some(n_shards as u64) {
            report.fail(
                Check::Counts,
                &manifest_path,
                format!("split `{name}`: shard count differs from the shards listed"),
            );
        }
        for e in episodes {
            if let Some(other) = seen.insert(e.clone(), name.clone()) {
                report.fail(
                    Check::Split,
                    &manifest_path,
                    format!("episode `{e}` is in both `{other}` and `{name}`"),
                );
            }
        }
    }
    for name in per_split.keys() {
        report.fail(
            Check::Split,
            &manifest_path,
            format!("shards of split `{name}` that the `splits` section does not list"),
        );
    }
    // Data files that the manifest does not list: leftovers or planted.
    for file in files_below(root).unwrap_or_default() {
        let is_data = file.extension().is_some_and(|e| e == "parquet");
        if is_data && !listed.contains(&file) {
            report.fail(
                Check::Files,
                &file,
                "Parquet file not listed in manifest.json",
            );
        }
    }
    let stats = root.join(shards::STATS_FILE);
    report.count("stats");
    if let Err(e) = read_json_value(&stats) {
        report.fail(Check::Files, &stats, e);
    }
}

fn verify_lerobot(root: &Path, report: &mut VerifyReport) {
    let info_path = root.join("meta").join("info.json");
    report.count("manifest");
    let info = match read_json_value(&info_path) {
        Ok(v) => v,
        Err(e) => return report.fail(Check::Manifest, &info_path, e),
    };
    let total_frames = info.get("total_frames").and_then(|v| v.as_u64());
    let total_episodes = info.get("total_episodes").and_then(|v| v.as_u64());
    let data_files: Vec<PathBuf> = files_below(&root.join("data"))
        .unwrap_or_default()
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
        .collect();
    let mut rows = 0u64;
    let mut episodes: BTreeSet<i64> = BTreeSet::new();
    for f in &data_files {
        report.count("parquet");
        match read_parquet(f, None) {
            Err(e) => report.fail(Check::Parquet, f, e),
            Ok((n, batches)) => {
                rows += n;
                for b in &batches {
                    if let Some(col) = b
                        .column_by_name("episode_index")
                        .and_then(|c| c.as_any().downcast_ref::<arrow::array::Int64Array>())
                    {
                        episodes.extend(col.iter().flatten());
                    }
                }
            }
        }
    }
    if total_frames != Some(rows) {
        report.fail(
            Check::Counts,
            &info_path,
            format!("total_frames = {total_frames:?}, the data files hold {rows} rows"),
        );
    }
    if total_episodes != Some(episodes.len() as u64) {
        report.fail(
            Check::Counts,
            &info_path,
            format!(
                "total_episodes = {total_episodes:?}, the data files hold {} episodes",
                episodes.len()
            ),
        );
    }
    let expected: BTreeSet<i64> = (0..total_episodes.unwrap_or(0) as i64).collect();
    if total_episodes.is_some() && episodes != expected {
        report.fail(
            Check::Counts,
            &info_path,
            "episode_index values are not 0..total_episodes",
        );
    }
    // The split ranges cover each episode once.
    if let Some(splits) = info.get("splits").and_then(|s| s.as_object()) {
        let mut covered: Vec<i64> = Vec::new();
        for (name, range) in splits {
            let parsed = range.as_str().and_then(|r| {
                let (a, b) = r.split_once(':')?;
                Some((a.parse::<i64>().ok()?, b.parse::<i64>().ok()?))
            });
            match parsed {
                Some((a, b)) if a <= b => covered.extend(a..b),
                _ => report.fail(
                    Check::Split,
                    &info_path,
                    format!("split `{name}`: {range}, expected \"start:end\""),
                ),
            }
        }
        covered.sort_unstable();
        if covered != expected.iter().copied().collect::<Vec<_>>() {
            report.fail(
                Check::Split,
                &info_path,
                "split ranges do not cover every episode exactly once",
            );
        }
    }
}
