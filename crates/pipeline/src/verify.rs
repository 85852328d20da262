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

use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use serde::Serialize;

use gazeline_base::error::{Error, IoContext, Result};
use gazeline_export::{self as export, lerobot, shards};
use gazeline_formats::dataset::{self, DatasetManifest, EpisodeEntry, Split};
/// The MCAP check lives with the format; `verify` and the fuzz target run it.
use gazeline_formats::mcap::check::check_mcap_bytes;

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

/// Why `file` did not read, in words: "cannot read: ..." when the OS refused, else [`detail`]
/// (a JSON file's line and what it should have held).
fn read_failure(e: &Error, file: &Path) -> String {
    match e {
        Error::Io { path, source } if path == file => format!("cannot read: {source}"),
        other => detail(other, file),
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
                &root.join(dataset::entry_rel_path(&e.id)),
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
                format!(
                    "episode `{}` is listed but {} is missing",
                    e.id,
                    dataset::entry_rel_path(&e.id)
                ),
            ),
            Some(entry) if *entry != e => report.fail(
                Check::Entries,
                &root.join(dataset::entry_rel_path(&e.id)),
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
    match crate::report::EpisodeReport::read(&report_path) {
        Err(e) => report.fail(Check::Files, &report_path, read_failure(&e, &report_path)),
        Ok(r) => check_source_files(Some(&r.session_dir), entry, report),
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

fn verify_shards(root: &Path, report: &mut VerifyReport) {
    let manifest_path = root.join(shards::MANIFEST_FILE);
    report.count("manifest");
    let m = match shards::read_manifest(&manifest_path) {
        Ok(m) => m,
        Err(e) => {
            let why = read_failure(&e, &manifest_path);
            return report.fail(Check::Manifest, &manifest_path, why);
        }
    };
    let schema = shards::shard_schema();
    let mut listed: BTreeSet<PathBuf> = BTreeSet::new();
    let mut per_split: BTreeMap<String, SplitTally> = BTreeMap::new();
    for (i, s) in m.shards.iter().enumerate() {
        let path = root.join(&s.path);
        listed.insert(path.clone());
        let tally = per_split.entry(s.split.clone()).or_default();
        tally.episodes.extend(s.episodes.iter().cloned());
        tally.rows += s.rows;
        tally.shards += 1;
        if !s.path.starts_with(&format!("{}/", s.split)) {
            report.fail(
                Check::Split,
                &manifest_path,
                format!(
                    "shards[{i}]: `{}` is listed under split `{}`",
                    s.path, s.split
                ),
            );
        }
        verify_shard(&path, s, &schema, report);
    }
    check_shard_splits(&manifest_path, &m.splits, per_split, report);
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
    if let Err(e) = shards::read_stats(&stats) {
        report.fail(Check::Files, &stats, read_failure(&e, &stats));
    }
}

/// What the shards of one split hold, as the manifest lists them.
#[derive(Default)]
struct SplitTally {
    episodes: Vec<String>,
    rows: u64,
    shards: usize,
}

/// One shard against its manifest entry: hash and size, then read to the end against the
/// format's schema, its rows and its episodes in row order.
fn verify_shard(
    path: &Path,
    s: &shards::ShardInfo,
    schema: &arrow::datatypes::Schema,
    report: &mut VerifyReport,
) {
    report.count("sha256");
    match dataset::sha256_file(path) {
        Err(e) => return report.fail(Check::Files, path, detail(&e, path)),
        Ok((got, n)) => {
            if got != s.sha256 || n != s.bytes {
                report.fail(
                    Check::Sha256,
                    path,
                    format!(
                        "sha256 {got} ({n} bytes), manifest.json says {} ({} bytes); export again",
                        s.sha256, s.bytes
                    ),
                );
            }
        }
    }
    report.count("parquet");
    let batches = match read_parquet(path, Some(schema)) {
        Err(e) => return report.fail(Check::Parquet, path, e),
        Ok((n, batches)) => {
            if n != s.rows {
                report.fail(
                    Check::Counts,
                    path,
                    format!("{n} rows, manifest.json says {}", s.rows),
                );
            }
            batches
        }
    };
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
    if ids != s.episodes {
        report.fail(
            Check::Counts,
            path,
            format!(
                "holds episodes {ids:?} in row order, manifest.json says {:?}",
                s.episodes
            ),
        );
    }
}

/// The manifest's `splits` section against the shards listed under each split.
fn check_shard_splits(
    manifest_path: &Path,
    splits: &export::Ordered<shards::SplitInfo>,
    mut per_split: BTreeMap<String, SplitTally>,
    report: &mut VerifyReport,
) {
    // By name, as the failures name them.
    let mut splits: Vec<(&str, &shards::SplitInfo)> = splits.iter().collect();
    splits.sort_by_key(|(name, _)| *name);
    let mut seen: BTreeMap<&str, &str> = BTreeMap::new();
    for (name, info) in splits {
        let tally = per_split.remove(name).unwrap_or_default();
        if tally.episodes != info.episodes || tally.rows != info.frames {
            report.fail(
                Check::Counts,
                manifest_path,
                format!(
                    "split `{name}`: {} episodes / {} frames listed, its shards hold {} / {}",
                    info.episodes.len(),
                    info.frames,
                    tally.episodes.len(),
                    tally.rows
                ),
            );
        }
        if info.shards != tally.shards {
            report.fail(
                Check::Counts,
                manifest_path,
                format!("split `{name}`: shard count differs from the shards listed"),
            );
        }
        for e in &info.episodes {
            if let Some(other) = seen.insert(e, name) {
                report.fail(
                    Check::Split,
                    manifest_path,
                    format!("episode `{e}` is in both `{other}` and `{name}`"),
                );
            }
        }
    }
    for name in per_split.keys() {
        report.fail(
            Check::Split,
            manifest_path,
            format!("shards of split `{name}` that the `splits` section does not list"),
        );
    }
}

fn verify_lerobot(root: &Path, report: &mut VerifyReport) {
    let info_path = root.join(lerobot::INFO_FILE);
    report.count("manifest");
    let info = match lerobot::read_info(&info_path) {
        Ok(i) => i,
        Err(e) => {
            let why = read_failure(&e, &info_path);
            return report.fail(Check::Manifest, &info_path, why);
        }
    };
    let (rows, episodes) = lerobot_data(root, report);
    let (total_frames, total_episodes) = (info.total_frames, info.total_episodes);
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
    if let Some(splits) = &info.splits {
        let mut covered: Vec<i64> = Vec::new();
        for (name, range) in splits.iter() {
            let parsed = range
                .split_once(':')
                .and_then(|(a, b)| Some((a.parse::<i64>().ok()?, b.parse::<i64>().ok()?)));
            match parsed {
                Some((a, b)) if a <= b => covered.extend(a..b),
                _ => report.fail(
                    Check::Split,
                    &info_path,
                    format!("split `{name}`: {range:?}, expected \"start:end\""),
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

/// The data files read to the end: their rows, and the `episode_index` values they hold.
fn lerobot_data(root: &Path, report: &mut VerifyReport) -> (u64, BTreeSet<i64>) {
    let data_files: Vec<PathBuf> = files_below(&root.join(lerobot::DATA_DIR))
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
    (rows, episodes)
}
