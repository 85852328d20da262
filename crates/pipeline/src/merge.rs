//! `gazeline merge` for datasets: the folders of a sharded ingest (`ingest --shard K/N`, one per
//! array task) into one dataset folder equal to what a single-process ingest of all the
//! sessions writes.
//!
//! Each shard folder holds a [`ShardRecord`] (`shard.json`, written last by the sharded ingest):
//! the shard `K/N`, the options that shape the bytes (sync options, split settings, gazeline
//! version) and the SHA-256 and size of every file of every episode in the folder. The merge
//!
//! 1. reads every record and `dataset.json`, and refuses shards that disagree on any setting
//!    (naming the field and both shards), a missing or repeated index, or a shard with failed
//!    sessions (unless allowed);
//! 2. takes each episode once: an id in two shards must have the same bytes in every file,
//!    otherwise it is refused;
//! 3. copies every file into the output while hashing it, and refuses a file whose hash or
//!    size differs from its record (a damaged or changed file: re-run that shard);
//! 4. assigns the split over the whole, as a single-process ingest does ([`crate::split::run`]
//!    with the recorded settings: the same sides, the MCAPs relabelled to the same bytes), which
//!    rebuilds `dataset.json` from the entries;
//! 5. writes the shard history, `merge.json`, beside it.
//!
//! Episodes, reports and `dataset.json` are then byte-identical to a single-process ingest of
//! the same sessions with the same options (tested). A merge is idempotent: run again into the
//! same folder, it gives the same bytes.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::shard_record::{
    read_shard_record, to_json, FileHash, RecordedOptions, ShardIndex, ShardRecord,
};
use gazeline_base::error::{Error, IoContext, Result, ResultContext};
use gazeline_base::fsutil::{sha256_file, write_atomic, write_bytes_atomic};
use gazeline_formats::dataset::{self, DatasetManifest};

/// The `format` of `merge.json`.
pub const MERGE_FORMAT: &str = "gazeline-merge/1";
/// Written into the output before the first file is copied and removed after `merge.json`: a
/// killed merge leaves it, and the next merge takes the folder over.
pub const MERGE_IN_PROGRESS_FILE: &str = ".gazeline-merge-in-progress";

/// `DATASET/merge.json`: where the merged folder came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MergeRecord {
    /// Always [`MERGE_FORMAT`].
    pub format: String,
    pub gazeline_version: String,
    pub episodes: usize,
    /// Episodes found in more than one shard with the same bytes, taken once.
    pub duplicates: Vec<String>,
    pub shards: Vec<MergedShard>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MergedShard {
    /// The folder as given to `merge`.
    pub dir: String,
    pub shard: ShardIndex,
    pub episodes: usize,
    /// SHA-256 of the shard's `shard.json`.
    pub record_sha256: String,
}

/// What [`merge_datasets`] did.
#[derive(Debug, Clone)]
pub struct MergeSummary {
    pub out: PathBuf,
    pub shards: usize,
    pub episodes: usize,
    pub frames: u64,
    pub train: usize,
    pub val: usize,
    pub duplicates: Vec<String>,
    pub bytes_copied: u64,
}

/// Read `merge.json` of a merged folder.
pub fn read_merge_record(dir: &Path) -> Result<MergeRecord> {
    let path = dir.join(dataset::MERGE_FILE);
    let text = std::fs::read_to_string(&path).at(&path)?;
    serde_json::from_str(&text).map_err(|e| {
        Error::parse(
            &path,
            e.line() as u64,
            format!("expected a {MERGE_FORMAT} record: {e}"),
        )
    })
}

/// Whether `dir` is a shard folder of a sharded ingest.
pub fn is_dataset_shard(dir: &Path) -> bool {
    dir.join(dataset::SHARD_FILE).is_file()
}

/// Options of a dataset merge.
#[derive(Debug, Clone, Default)]
pub struct MergeOptions {
    /// Merge shards whose record lists failed sessions (they are simply missing).
    pub allow_failures: bool,
    /// Accept an incomplete set of shard indices (refused by default: a task that did not run).
    pub allow_missing_shards: bool,
    pub progress: bool,
}

/// One shard as read.
struct ShardIn {
    dir: PathBuf,
    record: ShardRecord,
    record_sha256: String,
    manifest: Option<DatasetManifest>,
}

/// Merge the shard folders `shards` into `out`. See the module docs.
pub fn merge_datasets(shards: &[PathBuf], out: &Path, opts: &MergeOptions) -> Result<MergeSummary> {
    if shards.is_empty() {
        return Err(Error::Usage("merge needs at least one shard folder".into()));
    }
    let inputs = read_shards(shards)?;
    check_same_settings(&inputs)?;
    check_indices(&inputs, opts)?;
    check_failures(&inputs, opts)?;
    let (plan, duplicates) = plan_files(&inputs)?;

    prepare_out(out)?;
    let marker = out.join(MERGE_IN_PROGRESS_FILE);
    write_bytes_atomic(&marker, b"merge\n")?;
    let bar = gazeline_base::progress::bar(plan.len() as u64, "merge", opts.progress);
    let bytes_copied: u64 = plan
        .par_iter()
        .map(|(rel, (src, hash))| {
            let r = copy_checked(src, &out.join(rel), hash);
            bar.inc(1);
            r
        })
        .collect::<Result<Vec<u64>>>()?
        .into_iter()
        .sum();
    bar.finish_and_clear();

    let split = &inputs[0].record.split;
    let sides = crate::split::run(
        out,
        split.val_fraction,
        split.seed,
        split.stratify.as_deref(),
    )?;
    let manifest = dataset::load_manifest(out)?;
    let history = MergeRecord {
        format: MERGE_FORMAT.into(),
        gazeline_version: env!("CARGO_PKG_VERSION").into(),
        episodes: manifest.episodes.len(),
        duplicates: duplicates.clone(),
        shards: inputs
            .iter()
            .map(|s| MergedShard {
                dir: s.dir.display().to_string(),
                shard: s.record.shard,
                episodes: s.manifest.as_ref().map_or(0, |m| m.episodes.len()),
                record_sha256: s.record_sha256.clone(),
            })
            .collect(),
    };
    let path = out.join(dataset::MERGE_FILE);
    write_bytes_atomic(&path, to_json(&path, &history)?.as_bytes())?;
    std::fs::remove_file(&marker).at(&marker)?;
    let val = sides
        .values()
        .filter(|s| **s == crate::split::Side::Val)
        .count();
    Ok(MergeSummary {
        out: out.to_path_buf(),
        shards: inputs.len(),
        episodes: manifest.episodes.len(),
        frames: manifest.episodes.iter().map(|e| u64::from(e.frames)).sum(),
        train: manifest.episodes.len() - val,
        val,
        duplicates,
        bytes_copied,
    })
}

fn read_shards(dirs: &[PathBuf]) -> Result<Vec<ShardIn>> {
    let mut inputs = Vec::with_capacity(dirs.len());
    for dir in dirs {
        let record = read_shard_record(dir)?;
        let (record_sha256, _) = sha256_file(&dir.join(dataset::SHARD_FILE))?;
        let manifest = if record.files.is_empty() {
            None
        } else {
            Some(dataset::load_manifest(dir)?)
        };
        if let Some(m) = &manifest {
            let in_manifest: Vec<String> = m.episodes.iter().map(|e| e.id.clone()).collect();
            let mut in_record: Vec<String> = record
                .files
                .iter()
                .filter_map(|f| {
                    f.path
                        .strip_prefix(&format!("{}/", dataset::EPISODES_DIR))
                        .and_then(|p| p.strip_suffix(".json"))
                        .map(str::to_string)
                })
                .collect();
            in_record.sort();
            if in_manifest != in_record {
                return Err(Error::invalid(
                    dir.join(dataset::MANIFEST_FILE),
                    format!(
                        "lists {} episodes, {} lists {}: the folder changed after the shard was \
                         written; re-run `gazeline ingest ... --shard {}/{}` into it",
                        in_manifest.len(),
                        dataset::SHARD_FILE,
                        in_record.len(),
                        record.shard.index,
                        record.shard.count
                    ),
                ));
            }
        }
        inputs.push(ShardIn {
            dir: dir.clone(),
            record,
            record_sha256,
            manifest,
        });
    }
    Ok(inputs)
}

/// Every setting that shapes the bytes must be the same in all shards.
fn check_same_settings(inputs: &[ShardIn]) -> Result<()> {
    let first = &inputs[0];
    for other in &inputs[1..] {
        let differ = |field: &str, a: String, b: String| -> Result<()> {
            if a == b {
                return Ok(());
            }
            Err(Error::invalid(
                other.dir.join(dataset::SHARD_FILE),
                format!(
                    "{field} is {b}, but {} has {a}: shards of one dataset must be made with the \
                     same gazeline and the same options; re-run this shard with the others' \
                     settings",
                    first.dir.display()
                ),
            ))
        };
        let (a, b) = (&first.record, &other.record);
        differ(
            "gazeline_version",
            a.gazeline_version.clone(),
            b.gazeline_version.clone(),
        )?;
        differ(
            "the shard count",
            a.shard.count.to_string(),
            b.shard.count.to_string(),
        )?;
        for (field, x, y) in options_fields(&a.options, &b.options) {
            differ(&format!("option `{field}`"), x, y)?;
        }
        differ(
            "the split settings",
            format!("{:?}", a.split),
            format!("{:?}", b.split),
        )?;
        if let (Some(ma), Some(mb)) = (&first.manifest, &other.manifest) {
            let fields: [(&str, String, String); 8] = [
                ("dataset.json `task`", ma.task.clone(), mb.task.clone()),
                (
                    "dataset.json `subtask_names`",
                    format!("{:?}", ma.subtask_names),
                    format!("{:?}", mb.subtask_names),
                ),
                ("dataset.json `fps`", ma.fps.to_string(), mb.fps.to_string()),
                (
                    "dataset.json frame size",
                    format!("{}x{}", ma.width_px, ma.height_px),
                    format!("{}x{}", mb.width_px, mb.height_px),
                ),
                (
                    "dataset.json `image_encoding`",
                    ma.image_encoding.as_str().to_string(),
                    mb.image_encoding.as_str().to_string(),
                ),
                (
                    "dataset.json `euler_convention`",
                    ma.euler_convention.clone(),
                    mb.euler_convention.clone(),
                ),
                (
                    "dataset.json `gazeline_version`",
                    ma.gazeline_version.clone(),
                    mb.gazeline_version.clone(),
                ),
                (
                    "dataset.json `features`",
                    format!("{:?}", ma.features),
                    format!("{:?}", mb.features),
                ),
            ];
            for (field, x, y) in fields {
                differ(field, x, y)?;
            }
        }
    }
    Ok(())
}

fn options_fields(a: &RecordedOptions, b: &RecordedOptions) -> Vec<(&'static str, String, String)> {
    let o = |x: Option<f64>| format!("{x:?}");
    vec![
        ("fps", a.fps.to_string(), b.fps.to_string()),
        (
            "camera_tolerance_s",
            o(a.camera_tolerance_s),
            o(b.camera_tolerance_s),
        ),
        (
            "state_tolerance_s",
            o(a.state_tolerance_s),
            o(b.state_tolerance_s),
        ),
        (
            "max_stall_s",
            a.max_stall_s.to_string(),
            b.max_stall_s.to_string(),
        ),
        ("stall", format!("{:?}", a.stall), format!("{:?}", b.stall)),
        (
            "gaze_window_s",
            a.gaze_window_s.to_string(),
            b.gaze_window_s.to_string(),
        ),
        (
            "gaze_fill_max_s",
            a.gaze_fill_max_s.to_string(),
            b.gaze_fill_max_s.to_string(),
        ),
        (
            "frame size",
            format!("{}x{}", a.width_px, a.height_px),
            format!("{}x{}", b.width_px, b.height_px),
        ),
    ]
}

/// Indices `1..=N` each exactly once (all of them unless allowed otherwise).
fn check_indices(inputs: &[ShardIn], opts: &MergeOptions) -> Result<()> {
    gazeline_base::shard::check_indices(
        "shard",
        inputs[0].record.shard.count,
        inputs
            .iter()
            .map(|s| (s.record.shard.index, s.dir.as_path())),
        opts.allow_missing_shards,
        "run those array tasks (or pass --allow-missing-shards to merge what is there)",
    )
}

fn check_failures(inputs: &[ShardIn], opts: &MergeOptions) -> Result<()> {
    for s in inputs {
        if let Some(f) = s.record.failures.first() {
            if !opts.allow_failures {
                return Err(Error::invalid(
                    s.dir.join(dataset::SHARD_FILE),
                    format!(
                        "{} session(s) failed in this shard (first: {}: {}); fix them and re-run \
                         shard {}/{}, or pass --allow-failures to merge without them",
                        s.record.failures.len(),
                        f.dir,
                        f.error,
                        s.record.shard.index,
                        s.record.shard.count
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Relative path -> (source file, recorded hash), each episode once. An episode in several
/// shards must have the same bytes in each; the ids taken once are returned.
#[allow(clippy::type_complexity)]
fn plan_files(inputs: &[ShardIn]) -> Result<(BTreeMap<String, (PathBuf, FileHash)>, Vec<String>)> {
    let mut plan: BTreeMap<String, (PathBuf, FileHash)> = BTreeMap::new();
    let mut owner: BTreeMap<String, &Path> = BTreeMap::new();
    let mut duplicates = std::collections::BTreeSet::new();
    for s in inputs {
        for f in &s.record.files {
            check_rel_path(&s.dir, &f.path)?;
            match plan.get(&f.path) {
                None => {
                    plan.insert(f.path.clone(), (s.dir.join(&f.path), f.clone()));
                    owner.insert(f.path.clone(), &s.dir);
                }
                Some((_, before)) if before.sha256 == f.sha256 && before.bytes == f.bytes => {
                    duplicates.insert(episode_of(&f.path));
                }
                Some((_, before)) => {
                    return Err(Error::invalid(
                        s.dir.join(&f.path),
                        format!(
                            "episode `{}` is also in {} with different bytes (sha256 {} here, {} \
                             there): the same episode was made twice differently (other inputs \
                             or options); remove one of the two",
                            episode_of(&f.path),
                            owner[&f.path].display(),
                            short(&f.sha256),
                            short(&before.sha256)
                        ),
                    ));
                }
            }
        }
    }
    Ok((plan, duplicates.into_iter().collect()))
}

fn short(sha: &str) -> &str {
    &sha[..sha.len().min(12)]
}

/// `episodes/<id>.mcap` -> `<id>`.
fn episode_of(rel: &str) -> String {
    Path::new(rel)
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or(rel)
        .to_string()
}

/// A recorded path is `episodes/<name>` or `reports/<name>`, nothing else.
fn check_rel_path(dir: &Path, rel: &str) -> Result<()> {
    let ok = rel.split_once('/').is_some_and(|(folder, name)| {
        (folder == dataset::EPISODES_DIR || folder == dataset::REPORTS_DIR)
            && !name.is_empty()
            && !name.contains('/')
            && !name.starts_with('.')
    });
    if ok {
        Ok(())
    } else {
        Err(Error::invalid(
            dir.join(dataset::SHARD_FILE),
            format!("file `{rel}`: expected a path under episodes/ or reports/"),
        ))
    }
}

/// The output must be new, empty, or an earlier (or interrupted) merge, whose files are then
/// replaced.
fn prepare_out(out: &Path) -> Result<()> {
    if !out.exists() {
        return std::fs::create_dir_all(out).at(out);
    }
    if !out.is_dir() {
        return Err(Error::invalid(out, "exists and is not a folder"));
    }
    let mut others = false;
    for item in std::fs::read_dir(out).at(out)? {
        let name = item.at(out)?.file_name();
        let name = name.to_string_lossy();
        if name != gazeline_base::lock::LOCK_FILE
            && !name.starts_with(gazeline_base::fsutil::TEMP_PREFIX)
        {
            others = true;
        }
    }
    if !others {
        return Ok(());
    }
    let earlier_merge =
        out.join(dataset::MERGE_FILE).is_file() || out.join(MERGE_IN_PROGRESS_FILE).is_file();
    if !earlier_merge {
        return Err(Error::invalid(
            out,
            "exists, is not empty and is not an earlier merge; choose another output folder",
        ));
    }
    for name in [dataset::EPISODES_DIR, dataset::REPORTS_DIR] {
        let p = out.join(name);
        if p.is_dir() {
            std::fs::remove_dir_all(&p).at(&p)?;
        }
    }
    for name in [dataset::MANIFEST_FILE, dataset::MERGE_FILE] {
        let p = out.join(name);
        if p.is_file() {
            std::fs::remove_file(&p).at(&p)?;
        }
    }
    Ok(())
}

/// Copy `src` to `dst` atomically, hashing on the way; a hash or size other than `expected`
/// removes the copy and is refused. Returns the bytes copied.
fn copy_checked(src: &Path, dst: &Path, expected: &FileHash) -> Result<u64> {
    let mut hasher = Sha256::new();
    let mut bytes = 0u64;
    let mut file = std::fs::File::open(src).at(src)?;
    write_atomic(dst, |w| {
        let mut buf = vec![0u8; 1 << 16];
        loop {
            let n = file.read(&mut buf).at(src)?;
            if n == 0 {
                break;
            }
            hasher.update(&buf[..n]);
            w.write_all(&buf[..n]).at(dst)?;
            bytes += n as u64;
        }
        Ok(())
    })?;
    let sha: String = hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    if sha != expected.sha256 || bytes != expected.bytes {
        let _ = std::fs::remove_file(dst);
        return Err(Error::invalid(
            src,
            format!(
                "sha256 {} ({bytes} bytes), but {} records {} ({} bytes): the file was damaged or \
                 changed after the shard was written; re-run that shard",
                short(&sha),
                dataset::SHARD_FILE,
                short(&expected.sha256),
                expected.bytes
            ),
        ));
    }
    Ok(bytes)
}

/// What [`run`] merged.
#[derive(Debug)]
pub enum Merged {
    /// Dataset shards of `ingest --shard`.
    Dataset(MergeSummary),
    /// Export shards of `export --shard`.
    Export(gazeline_export::ExportSummary),
}

impl Merged {
    /// The one-screen summary.
    pub fn render(&self) -> String {
        match self {
            Merged::Dataset(s) => render_summary(s),
            Merged::Export(s) => gazeline_export::render_summary(s),
        }
    }
}

/// `gazeline merge`: dataset shards or export shards, told apart by the record each holds
/// (`shard.json` or `export-shard.json`); a mix is refused.
pub fn run(shards: &[PathBuf], out: &Path, opts: &MergeOptions) -> Result<Merged> {
    let export_shard = shards
        .iter()
        .any(|d| gazeline_export::merge::is_export_shard(d));
    let dataset_shard = shards.iter().any(|d| is_dataset_shard(d));
    match (dataset_shard, export_shard) {
        (true, true) => Err(Error::Usage(format!(
            "the folders mix dataset shards (shard.json) and export shards ({}): merge one kind at a time",
            gazeline_export::merge::EXPORT_SHARD_FILE
        ))),
        (false, true) => {
            let opts = gazeline_export::merge::ExportMergeOptions {
                allow_missing_shards: opts.allow_missing_shards,
                progress: opts.progress,
            };
            gazeline_export::merge::merge_exports(shards, out, &opts)
                .map(Merged::Export)
                .context(|| format!("merging export shards into {}", out.display()))
        }
        _ => merge_datasets(shards, out, opts)
            .map(Merged::Dataset)
            .context(|| format!("merging dataset shards into {}", out.display())),
    }
}

/// The one-screen summary of a dataset merge.
pub fn render_summary(s: &MergeSummary) -> String {
    let mut text = format!(
        "merged {} shards into {}\nepisodes {} ({} train, {} val), {} frames, {:.1} MB copied\n",
        s.shards,
        s.out.display(),
        s.episodes,
        s.train,
        s.val,
        s.frames,
        s.bytes_copied as f64 / 1e6
    );
    if !s.duplicates.is_empty() {
        text += &format!(
            "note: {} episode(s) were in more than one shard with the same bytes, taken once\n",
            s.duplicates.len()
        );
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recorded_paths_stay_inside_the_dataset() {
        let dir = Path::new("shard");
        assert!(check_rel_path(dir, "episodes/a.mcap").is_ok());
        assert!(check_rel_path(dir, "reports/a.json").is_ok());
        for bad in [
            "../x",
            "episodes/../../x",
            "other/a",
            "episodes/.hidden",
            "/abs",
        ] {
            assert!(check_rel_path(dir, bad).is_err(), "{bad}");
        }
    }
}
