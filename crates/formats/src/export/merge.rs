//! Sharded exports and their merge: `export --shard K/N` writes the K-th contiguous share of
//! the export order (train episodes by id, then val by id) as a complete export of its own,
//! plus [`EXPORT_SHARD_FILE`]; `gazeline merge OUT SHARD...` joins such shards into the export a
//! single process writes, byte for byte (tested), for `shards` and `lerobot-v3`:
//!
//! - rows: each episode's row group is read back and written again in export order, in the
//!   writer's own batches, with `episode_index` and `index` renumbered; files roll over at the
//!   same sizes because the record keeps each episode's source size (the writer's estimate);
//! - numeric statistics are recomputed from the merged rows (every value, as the writer keeps
//!   them), so count, min, max, mean, std and the quantiles are the single process's exactly;
//! - image statistics come from the per-channel 256-bin pixel histograms each shard records
//!   (the export's statistics are of uint8 pixels, so a histogram is all of them): summed, they
//!   are the whole export's histograms, and every statistic, quantiles included, is exact.
//! - LeRobot v3 metadata: `info.json` totals and splits, `stats.json`, `splits.json`,
//!   `meta/episodes` (episode index, data chunk and file, dataset from/to index, and the
//!   per-episode statistics of `episode_index` and `index`, which depend on the position) are
//!   rebuilt; `tasks.parquet` is the same in every shard (one dataset, one task list) and copied.
//!
//! Shards must come from the same `dataset.json` (its SHA-256 is recorded), the same format,
//! options and gazeline; every file a shard wrote is checked against its recorded SHA-256.

use std::collections::{BTreeMap, HashMap};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Float64Builder,
    Int64Array, Int64Builder, ListBuilder,
};
use arrow::datatypes::{DataType, Schema, SchemaRef};
use arrow::record_batch::RecordBatch;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use super::images::GLOBAL_BYTES;
use super::stats::{ExactStats, PixelStats};
use super::{
    lerobot, parquet_props, read_json, shards, write_json, write_rolling, ExportFormat,
    ExportOptions, ExportSummary, Ordered, PlannedEpisode, EXPORT_IN_PROGRESS_FILE,
};
use crate::dataset::{self, Split};
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_base::fsutil::sha256_file;
use gazeline_base::stats::FeatureStats;

/// The record a shard export leaves in its folder.
pub const EXPORT_SHARD_FILE: &str = "export-shard.json";
/// Its `format`.
pub const EXPORT_SHARD_FORMAT: &str = "gazeline-export-shard/1";
/// Rows per batch, as the writers write them (a page boundary depends on it).
const BATCH_ROWS: usize = 256;

/// `--shard K/N` of `export` (1-based K).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExportShard {
    pub k: u32,
    pub n: u32,
}

impl ExportShard {
    /// The share of `len` episodes in export order: a contiguous range, the shares as equal as
    /// can be.
    pub fn range(&self, len: usize) -> Range<usize> {
        let (k, n) = (self.k as usize, self.n as usize);
        len * (k - 1) / n..len * k / n
    }

    /// This shard's episodes, renumbered from 0 (each shard is an export of its own), and the
    /// position of the first in the whole.
    pub(crate) fn select(&self, plan: &[PlannedEpisode]) -> (Vec<PlannedEpisode>, usize) {
        let range = self.range(plan.len());
        let first = range.start;
        let mine = plan[range]
            .iter()
            .enumerate()
            .map(|(i, p)| PlannedEpisode {
                index: i,
                ..p.clone()
            })
            .collect();
        (mine, first)
    }
}

/// `export-shard.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExportShardRecord {
    /// Always [`EXPORT_SHARD_FORMAT`].
    pub format: String,
    pub gazeline_version: String,
    pub shard_index: u32,
    pub shard_count: u32,
    pub export_format: String,
    /// SHA-256 of the source `dataset.json`: every shard must come from the same one.
    pub source_dataset_sha256: String,
    pub shard_target_bytes: u64,
    pub data_file_size_mb: u64,
    /// Episodes in the whole export.
    pub plan_episodes: usize,
    /// This shard's episodes, in its own export order.
    pub episodes: Vec<ShardEpisode>,
    /// Pixel histograms of the image features (shards: training split; LeRobot: all episodes).
    pub pixels: Vec<PixelRecord>,
    /// Every file the shard export wrote, with its hash.
    pub files: Vec<FileHash>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardEpisode {
    /// Position in the whole export.
    pub plan_index: usize,
    pub id: String,
    pub split: Split,
    pub frames: u32,
    /// Size of the source episode's Parquet file: the writers' file-size estimate uses it.
    pub source_parquet_bytes: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PixelRecord {
    pub feature: String,
    pub frames: u64,
    /// R, G, B: the count of each value 0..=255.
    pub histograms: Vec<Vec<u64>>,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileHash {
    pub path: String,
    pub sha256: String,
    pub bytes: u64,
}

/// Where a shard's episodes sit in the whole export.
pub(crate) struct ShardPlan<'a> {
    pub full: usize,
    pub first: usize,
    pub plan: &'a [PlannedEpisode],
}

/// Write `export-shard.json` after a shard export; returns (relative path, bytes).
pub(crate) fn write_shard_record(
    dataset_dir: &Path,
    out: &Path,
    opts: &ExportOptions,
    shard: ExportShard,
    plan: ShardPlan,
    pixels: &[(String, PixelStats)],
    written: &[(String, u64)],
) -> Result<(String, u64)> {
    let (source_sha, _) = sha256_file(&dataset_dir.join(dataset::MANIFEST_FILE))?;
    let episodes = plan
        .plan
        .iter()
        .map(|p| {
            let path = dataset_dir.join(&p.entry.parquet);
            let bytes = std::fs::metadata(&path).at(&path)?.len();
            Ok(ShardEpisode {
                plan_index: plan.first + p.index,
                id: p.entry.id.clone(),
                split: p.split,
                frames: p.entry.frames,
                source_parquet_bytes: bytes,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let files = written
        .par_iter()
        .map(|(rel, _)| {
            let (sha256, bytes) = sha256_file(&out.join(rel))?;
            Ok(FileHash {
                path: rel.clone(),
                sha256,
                bytes,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let record = ExportShardRecord {
        format: EXPORT_SHARD_FORMAT.into(),
        gazeline_version: env!("CARGO_PKG_VERSION").into(),
        shard_index: shard.k,
        shard_count: shard.n,
        export_format: opts.format.as_str().into(),
        source_dataset_sha256: source_sha,
        shard_target_bytes: opts.shard_target_bytes,
        data_file_size_mb: opts.data_file_size_mb,
        plan_episodes: plan.full,
        episodes,
        pixels: pixels
            .iter()
            .map(|(feature, p)| PixelRecord {
                feature: feature.clone(),
                frames: p.frames(),
                histograms: p.histograms().iter().map(|h| h.to_vec()).collect(),
            })
            .collect(),
        files,
    };
    write_json(out, EXPORT_SHARD_FILE, &record)
}

/// Whether `dir` holds a shard export.
pub fn is_export_shard(dir: &Path) -> bool {
    dir.join(EXPORT_SHARD_FILE).is_file()
}

/// The export format a shard record names (`None` without a readable one).
pub(crate) fn record_format(dir: &Path) -> Option<ExportFormat> {
    let record = read_record(dir).ok()?;
    record.export_format.parse().ok()
}

/// Read a shard export's record.
pub fn read_record(dir: &Path) -> Result<ExportShardRecord> {
    let path = dir.join(EXPORT_SHARD_FILE);
    let record: ExportShardRecord = read_json(
        &path,
        &format!("a {EXPORT_SHARD_FORMAT} {EXPORT_SHARD_FILE}"),
    )?;
    if record.format != EXPORT_SHARD_FORMAT {
        return Err(Error::invalid(
            &path,
            format!(
                "format `{}`, expected `{EXPORT_SHARD_FORMAT}`",
                record.format
            ),
        ));
    }
    Ok(record)
}

/// Options of an export merge.
#[derive(Debug, Clone, Default)]
pub struct ExportMergeOptions {
    /// Merge an incomplete set of shards (refused by default).
    pub allow_missing_shards: bool,
    pub progress: bool,
}

/// One shard as read.
struct ShardIn {
    dir: PathBuf,
    record: ExportShardRecord,
}

/// One episode of the merged export.
#[derive(Debug, Clone)]
struct MergedEpisode {
    /// Which input shard, and its position in that shard's export.
    shard: usize,
    local: usize,
    plan_index: usize,
    id: String,
    split: Split,
    frames: u32,
    source_bytes: u64,
}

/// Merge shard exports into `out`. See the module docs.
pub fn merge_exports(
    shard_dirs: &[PathBuf],
    out: &Path,
    opts: &ExportMergeOptions,
) -> Result<ExportSummary> {
    if shard_dirs.is_empty() {
        return Err(Error::Usage("merge needs at least one shard folder".into()));
    }
    let inputs = shard_dirs
        .iter()
        .map(|dir| {
            Ok(ShardIn {
                dir: dir.clone(),
                record: read_record(dir)?,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    check_same(&inputs)?;
    check_indices(&inputs, opts)?;
    let episodes = merged_order(&inputs, opts)?;
    check_files(&inputs)?;
    let format: ExportFormat = inputs[0]
        .record
        .export_format
        .parse()
        .map_err(|e: String| Error::invalid(inputs[0].dir.join(EXPORT_SHARD_FILE), e))?;
    if format == ExportFormat::LerobotV21 {
        return Err(Error::Usage(
            "merging lerobot-v2.1 shard exports is not supported: export the merged dataset as \
             lerobot-v2.1 in one process, or merge lerobot-v3 shards and convert"
                .into(),
        ));
    }
    super::prepare_out(out, format)?;
    let marker = out.join(EXPORT_IN_PROGRESS_FILE);
    gazeline_base::fsutil::write_bytes_atomic(&marker, format!("{format}\n").as_bytes())?;
    let files = match format {
        ExportFormat::Shards => merge_shards(&inputs, &episodes, out, opts)?,
        _ => merge_lerobot_v3(&inputs, &episodes, out, opts)?,
    };
    std::fs::remove_file(&marker).at(&marker)?;
    let val = episodes.iter().filter(|e| e.split == Split::Val).count();
    Ok(ExportSummary {
        format,
        out: out.to_path_buf(),
        episodes: episodes.len(),
        train_episodes: episodes.len() - val,
        val_episodes: val,
        frames: episodes.iter().map(|e| u64::from(e.frames)).sum(),
        files,
        notes: vec![format!("merged from {} shard exports", inputs.len())],
    })
}

fn check_same(inputs: &[ShardIn]) -> Result<()> {
    let a = &inputs[0].record;
    for other in &inputs[1..] {
        let b = &other.record;
        let pairs: [(&str, String, String); 6] = [
            (
                "gazeline_version",
                a.gazeline_version.clone(),
                b.gazeline_version.clone(),
            ),
            (
                "export_format",
                a.export_format.clone(),
                b.export_format.clone(),
            ),
            (
                "source_dataset_sha256 (the dataset.json exported)",
                a.source_dataset_sha256.clone(),
                b.source_dataset_sha256.clone(),
            ),
            (
                "shard_count",
                a.shard_count.to_string(),
                b.shard_count.to_string(),
            ),
            (
                "the file size options",
                format!("{} / {} MB", a.shard_target_bytes, a.data_file_size_mb),
                format!("{} / {} MB", b.shard_target_bytes, b.data_file_size_mb),
            ),
            (
                "plan_episodes",
                a.plan_episodes.to_string(),
                b.plan_episodes.to_string(),
            ),
        ];
        for (field, x, y) in pairs {
            if x != y {
                return Err(Error::invalid(
                    other.dir.join(EXPORT_SHARD_FILE),
                    format!(
                        "{field} is {y}, but {} has {x}: shard exports merge only when they come \
                         from the same dataset.json with the same format, options and gazeline",
                        inputs[0].dir.display()
                    ),
                ));
            }
        }
    }
    Ok(())
}

fn check_indices(inputs: &[ShardIn], opts: &ExportMergeOptions) -> Result<()> {
    check_shard_indices(
        "export shard",
        inputs[0].record.shard_count,
        inputs
            .iter()
            .map(|s| (s.record.shard_index, s.dir.as_path())),
        opts.allow_missing_shards,
        "run those array tasks",
    )
}

/// Each shard index of `1..=count` given once (`what` names the kind of shard in the
/// messages); a missing one is an error saying `hint`, unless `allow_missing`. Shared by the
/// merge of dataset shards and of export shards.
pub fn check_shard_indices<'a>(
    what: &str,
    count: u32,
    shards: impl IntoIterator<Item = (u32, &'a Path)>,
    allow_missing: bool,
    hint: &str,
) -> Result<()> {
    let mut seen: BTreeMap<u32, &Path> = BTreeMap::new();
    for (k, dir) in shards {
        if let Some(before) = seen.insert(k, dir) {
            return Err(Error::Usage(format!(
                "{what} {k}/{count} is given twice: {} and {}",
                before.display(),
                dir.display()
            )));
        }
    }
    let missing: Vec<String> = (1..=count)
        .filter(|k| !seen.contains_key(k))
        .map(|k| format!("{k}/{count}"))
        .collect();
    if !missing.is_empty() && !allow_missing {
        return Err(Error::Usage(format!(
            "{what}(s) {} missing: {hint}",
            missing.join(", ")
        )));
    }
    Ok(())
}

/// The episodes in export order; each position of the whole exactly once.
fn merged_order(inputs: &[ShardIn], opts: &ExportMergeOptions) -> Result<Vec<MergedEpisode>> {
    let mut all: Vec<MergedEpisode> = inputs
        .iter()
        .enumerate()
        .flat_map(|(shard, s)| {
            s.record
                .episodes
                .iter()
                .enumerate()
                .map(move |(local, e)| MergedEpisode {
                    shard,
                    local,
                    plan_index: e.plan_index,
                    id: e.id.clone(),
                    split: e.split,
                    frames: e.frames,
                    source_bytes: e.source_parquet_bytes,
                })
        })
        .collect();
    all.sort_by_key(|e| e.plan_index);
    for w in all.windows(2) {
        if w[0].plan_index == w[1].plan_index {
            return Err(Error::invalid(
                inputs[w[1].shard].dir.join(EXPORT_SHARD_FILE),
                format!(
                    "export position {} (`{}`) is also in {}: the shards overlap",
                    w[1].plan_index,
                    w[1].id,
                    inputs[w[0].shard].dir.display()
                ),
            ));
        }
    }
    let expected = inputs[0].record.plan_episodes;
    if all.len() != expected && !opts.allow_missing_shards {
        return Err(Error::Usage(format!(
            "the shards hold {} of the export's {expected} episodes",
            all.len()
        )));
    }
    // The merged export is numbered from 0 whatever is missing.
    Ok(all)
}

/// Every file each shard recorded has its recorded SHA-256 and size.
fn check_files(inputs: &[ShardIn]) -> Result<()> {
    let jobs: Vec<(&Path, &FileHash)> = inputs
        .iter()
        .flat_map(|s| s.record.files.iter().map(move |f| (s.dir.as_path(), f)))
        .collect();
    jobs.par_iter().try_for_each(|(dir, f)| {
        if f.path.split('/').any(|c| c == ".." || c.is_empty()) {
            return Err(Error::invalid(
                dir.join(EXPORT_SHARD_FILE),
                format!("file `{}`: expected a path inside the export", f.path),
            ));
        }
        let path = dir.join(&f.path);
        let (sha, bytes) = sha256_file(&path)?;
        if sha != f.sha256 || bytes != f.bytes {
            return Err(Error::invalid(
                &path,
                format!(
                    "sha256 {} ({bytes} bytes), but {EXPORT_SHARD_FILE} records {} ({} bytes): \
                     the file was damaged or changed after the shard was exported; re-run that \
                     shard's export",
                    &sha[..12],
                    &f.sha256[..f.sha256.len().min(12)],
                    f.bytes
                ),
            ));
        }
        Ok(())
    })
}

/// One episode's rows as written by a shard: its row group, read back whole.
fn read_row_group(path: &Path, row_group: usize) -> Result<RecordBatch> {
    let file = std::fs::File::open(path).at(path)?;
    let err = |e: parquet::errors::ParquetError| {
        Error::invalid(path, format!("reading Parquet row group {row_group}: {e}"))
    };
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(err)?;
    let rows = builder
        .metadata()
        .row_groups()
        .get(row_group)
        .map(|rg| rg.num_rows() as usize)
        .ok_or_else(|| Error::invalid(path, format!("has no row group {row_group}")))?;
    let schema = builder.schema().clone();
    let reader = builder
        .with_row_groups(vec![row_group])
        .with_batch_size(rows.max(1))
        .build()
        .map_err(err)?;
    let batches = reader
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|e| Error::invalid(path, format!("reading Parquet: {e}")))?;
    arrow::compute::concat_batches(&schema, &batches)
        .map_err(|e| Error::invalid(path, format!("reading Parquet: {e}")))
}

/// The Arrow schema (with its metadata) of a Parquet file.
fn file_schema(path: &Path) -> Result<SchemaRef> {
    let file = std::fs::File::open(path).at(path)?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| Error::invalid(path, format!("reading Parquet: {e}")))?;
    Ok(builder.schema().clone())
}

/// `batch` with the columns named in `replace` swapped, under `schema`, cut into the writers'
/// batches.
fn rebatch(
    path: &Path,
    schema: &SchemaRef,
    batch: &RecordBatch,
    replace: &[(&str, ArrayRef)],
) -> Result<Vec<RecordBatch>> {
    let mut columns: Vec<ArrayRef> = batch.columns().to_vec();
    for (name, array) in replace {
        let i = schema
            .index_of(name)
            .map_err(|_| Error::invalid(path, format!("no column `{name}`")))?;
        columns[i] = array.clone();
    }
    let whole = RecordBatch::try_new(schema.clone(), columns)
        .map_err(|e| Error::invalid(path, format!("rows do not fit the export schema: {e}")))?;
    let n = whole.num_rows();
    Ok((0..n)
        .step_by(BATCH_ROWS)
        .map(|start| whole.slice(start, BATCH_ROWS.min(n - start)))
        .collect())
}

fn column<'a>(path: &Path, batch: &'a RecordBatch, name: &str) -> Result<&'a ArrayRef> {
    batch
        .column_by_name(name)
        .ok_or_else(|| Error::invalid(path, format!("no column `{name}`")))
}

/// A column's rows as f64 vectors (the values the writers' statistics see), for the numeric
/// types the exports write.
fn numeric_rows(path: &Path, name: &str, array: &ArrayRef) -> Result<Vec<Vec<f64>>> {
    let bad = || Error::invalid(path, format!("column `{name}`: not a numeric column"));
    let any = array.as_any();
    let rows = if let Some(list) = any.downcast_ref::<FixedSizeListArray>() {
        let n = list.value_length() as usize;
        let values = list
            .values()
            .as_any()
            .downcast_ref::<Float32Array>()
            .ok_or_else(bad)?;
        (0..list.len())
            .map(|r| {
                let start = list.value_offset(r) as usize;
                (0..n).map(|d| f64::from(values.value(start + d))).collect()
            })
            .collect()
    } else if let Some(a) = any.downcast_ref::<Float32Array>() {
        a.values().iter().map(|v| vec![f64::from(*v)]).collect()
    } else if let Some(a) = any.downcast_ref::<Float64Array>() {
        a.values().iter().map(|v| vec![*v]).collect()
    } else if let Some(a) = any.downcast_ref::<Int64Array>() {
        a.values().iter().map(|v| vec![*v as f64]).collect()
    } else if let Some(a) = any.downcast_ref::<BooleanArray>() {
        (0..a.len())
            .map(|i| vec![if a.value(i) { 1.0 } else { 0.0 }])
            .collect()
    } else {
        return Err(bad());
    };
    Ok(rows)
}

fn bools(path: &Path, name: &str, array: &ArrayRef) -> Result<Vec<bool>> {
    let a = array
        .as_any()
        .downcast_ref::<BooleanArray>()
        .ok_or_else(|| Error::invalid(path, format!("column `{name}`: not a bool column")))?;
    Ok((0..a.len()).map(|i| a.value(i)).collect())
}

fn push_rows(stats: &mut ExactStats, path: &Path, name: &str, rows: &[Vec<f64>]) -> Result<()> {
    for (r, v) in rows.iter().enumerate() {
        stats.push(v).map_err(|d| {
            Error::invalid(
                path,
                format!("column `{name}`, row {r}, dimension {d}: expected a finite number"),
            )
        })?;
    }
    Ok(())
}

fn sum_pixels(inputs: &[ShardIn], feature: &str, path: &Path) -> Result<Option<PixelStats>> {
    let mut total: Option<PixelStats> = None;
    for s in inputs {
        let Some(p) = s.record.pixels.iter().find(|p| p.feature == feature) else {
            continue;
        };
        let mut hist = [[0u64; 256]; 3];
        if p.histograms.len() != 3 || p.histograms.iter().any(|h| h.len() != 256) {
            return Err(Error::invalid(
                s.dir.join(EXPORT_SHARD_FILE),
                format!("pixels of `{feature}`: expected 3 histograms of 256 counts"),
            ));
        }
        for (c, h) in p.histograms.iter().enumerate() {
            hist[c].copy_from_slice(h);
        }
        let stats = PixelStats::from_histograms(hist, p.frames);
        match &mut total {
            None => total = Some(stats),
            Some(t) => t.absorb(&stats),
        }
    }
    let _ = path;
    Ok(total)
}

// ---------------------------------------------------------------------------------------------
// Training shards.

fn merge_shards(
    inputs: &[ShardIn],
    episodes: &[MergedEpisode],
    out: &Path,
    opts: &ExportMergeOptions,
) -> Result<Vec<(String, u64)>> {
    let manifests = inputs
        .iter()
        .map(|s| shards::read_manifest(&s.dir.join(shards::MANIFEST_FILE)))
        .collect::<Result<Vec<_>>>()?;
    // Where each shard's episodes are: id -> (file, row group).
    let mut location: Vec<HashMap<String, (PathBuf, usize)>> = Vec::new();
    for (s, m) in inputs.iter().zip(&manifests) {
        let mut here = HashMap::new();
        for info in &m.shards {
            for (rg, id) in info.episodes.iter().enumerate() {
                here.insert(id.clone(), (s.dir.join(&info.path), rg));
            }
        }
        location.push(here);
    }
    let first = &manifests[0];
    let bar = gazeline_base::progress::bar(episodes.len() as u64, "merge", opts.progress);
    let mut state = ExactStats::new(crate::frame_table::STATE_DIM);
    let mut action = ExactStats::new(crate::frame_table::STATE_DIM);
    let mut gaze = [ExactStats::new(2), ExactStats::new(2)];
    let mut shard_infos = Vec::new();
    let mut splits = Ordered::default();
    for split in [Split::Train, Split::Val] {
        let eps: Vec<(usize, &MergedEpisode)> = episodes
            .iter()
            .enumerate()
            .filter(|(_, e)| e.split == split)
            .collect();
        let locate = |e: &MergedEpisode| -> Result<(PathBuf, usize)> {
            location[e.shard].get(&e.id).cloned().ok_or_else(|| {
                Error::invalid(
                    inputs[e.shard].dir.join(shards::MANIFEST_FILE),
                    format!("does not list episode `{}`", e.id),
                )
            })
        };
        let mut files = Vec::new();
        if let Some((_, e)) = eps.first() {
            let (path, _) = locate(e)?;
            let source = file_schema(&path)?;
            let header = shards::ShardHeader::from_metadata(&path, source.metadata())?;
            let header = serde_json::to_string(&header)
                .map_err(|e| Error::Usage(format!("shard header does not serialize: {e}")))?;
            let schema: SchemaRef = Arc::new(shards::shard_schema().with_metadata(HashMap::from(
                [(shards::METADATA_KEY.into(), header.clone())],
            )));
            let props = parquet_props(
                &shards::IMAGE_FEATURES,
                vec![(shards::METADATA_KEY.into(), header)],
            );
            let mut index = 0i64;
            files = write_rolling(
                out,
                |n| format!("{}/shard-{n:05}.parquet", split.as_str()),
                &eps,
                inputs[0].record.shard_target_bytes,
                |(_, e)| e.source_bytes + u64::from(e.frames) * 2 * GLOBAL_BYTES as u64,
                &schema,
                &props,
                |(position, e)| {
                    let (path, rg) = locate(e)?;
                    let batch = read_row_group(&path, rg)?;
                    let n = batch.num_rows() as i64;
                    if split == Split::Train {
                        add_shard_train_stats(&path, &batch, &mut state, &mut action, &mut gaze)?;
                    }
                    let replace: [(&str, ArrayRef); 2] = [
                        (
                            shards::col::EPISODE_INDEX,
                            Arc::new(Int64Array::from(vec![*position as i64; n as usize])),
                        ),
                        (
                            shards::col::INDEX,
                            Arc::new(Int64Array::from_iter_values(index..index + n)),
                        ),
                    ];
                    index += n;
                    bar.inc(1);
                    rebatch(&path, &schema, &batch, &replace)
                },
            )?;
        }
        for f in &files {
            shard_infos.push(shards::ShardInfo {
                path: f.rel_path.clone(),
                split: split.as_str().to_string(),
                episodes: f.items.iter().map(|&i| eps[i].1.id.clone()).collect(),
                rows: f.rows,
                bytes: f.bytes,
                sha256: f.sha256.clone(),
            });
        }
        splits.push(
            split.as_str(),
            shards::SplitInfo {
                episodes: eps.iter().map(|(_, e)| e.id.clone()).collect(),
                frames: eps.iter().map(|(_, e)| u64::from(e.frames)).sum(),
                shards: files.len(),
            },
        );
    }
    bar.finish_and_clear();

    let mut features = Ordered::default();
    for (name, s) in [
        (shards::col::STATE, state.finish()),
        (shards::col::ACTION, action.finish()),
        (shards::col::GAZE_LEFT_PX, gaze[0].finish()),
        (shards::col::GAZE_RIGHT_PX, gaze[1].finish()),
    ] {
        if let Some(s) = s {
            features.push(name, s);
        }
    }
    for name in shards::IMAGE_FEATURES {
        if let Some(p) = sum_pixels(inputs, name, out)? {
            if let Some(s) = p.finish() {
                features.push(name, s);
            }
        }
    }
    let train: Vec<&MergedEpisode> = episodes
        .iter()
        .filter(|e| e.split == Split::Train)
        .collect();
    let stats = shards::ShardsStats {
        format: shards::SHARDS_FORMAT.into(),
        split: Split::Train.as_str().into(),
        episodes: train.len(),
        frames: train.iter().map(|e| u64::from(e.frames)).sum(),
        features,
    };
    let manifest = shards::ShardsManifest {
        splits,
        shards: shard_infos,
        ..first.clone()
    };
    let mut written: Vec<(String, u64)> = manifest
        .shards
        .iter()
        .map(|s| (s.path.clone(), s.bytes))
        .collect();
    written.push(write_json(out, shards::STATS_FILE, &stats)?);
    written.push(write_json(out, shards::MANIFEST_FILE, &manifest)?);
    Ok(written)
}

/// The training split's numeric statistics from one episode's shard rows: state (all frames),
/// action (not padding), gaze (not null).
fn add_shard_train_stats(
    path: &Path,
    batch: &RecordBatch,
    state: &mut ExactStats,
    action: &mut ExactStats,
    gaze: &mut [ExactStats; 2],
) -> Result<()> {
    use shards::col;
    let states = numeric_rows(path, col::STATE, column(path, batch, col::STATE)?)?;
    push_rows(state, path, col::STATE, &states)?;
    let pad = bools(
        path,
        col::ACTION_IS_PAD,
        column(path, batch, col::ACTION_IS_PAD)?,
    )?;
    let actions = numeric_rows(path, col::ACTION, column(path, batch, col::ACTION)?)?;
    let kept: Vec<Vec<f64>> = actions
        .into_iter()
        .zip(&pad)
        .filter(|(_, p)| !**p)
        .map(|(a, _)| a)
        .collect();
    push_rows(action, path, col::ACTION, &kept)?;
    for (acc, name) in gaze.iter_mut().zip([col::GAZE_LEFT_PX, col::GAZE_RIGHT_PX]) {
        let array = column(path, batch, name)?;
        let rows = numeric_rows(path, name, array)?;
        let valid: Vec<Vec<f64>> = rows
            .into_iter()
            .enumerate()
            .filter(|(i, _)| array.is_valid(*i))
            .map(|(_, r)| r)
            .collect();
        push_rows(acc, path, name, &valid)?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// LeRobot v3.

/// What selects the frames a LeRobot feature's statistics are over (the writer's rule): the
/// bool column that must be true, or the one that must be false.
fn selection(key: &str) -> Option<(&'static str, bool)> {
    match key {
        "action" => Some(("aux.action_is_pad", false)),
        "gaze.left_px" => Some(("gaze.valid", true)),
        "gaze.right_px" => Some(("gaze.right_valid", true)),
        _ => None,
    }
}

/// `meta/info.json`'s features, in order, as far as the merge needs them.
#[derive(Debug, Clone, Deserialize)]
struct InfoFeatures {
    features: Ordered<FeatureDecl>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
struct FeatureDecl {
    dtype: String,
}

fn merge_lerobot_v3(
    inputs: &[ShardIn],
    episodes: &[MergedEpisode],
    out: &Path,
    opts: &ExportMergeOptions,
) -> Result<Vec<(String, u64)>> {
    let info_path = inputs[0].dir.join(lerobot::INFO_FILE);
    let info: Ordered<Value> = read_json(&info_path, "a LeRobot meta/info.json")?;
    let decl: InfoFeatures = read_json(&info_path, "a LeRobot meta/info.json")?;
    let features: Vec<(String, String)> = decl
        .features
        .iter()
        .map(|(k, f)| (k.to_string(), f.dtype.clone()))
        .collect();
    for (key, dtype) in &features {
        if !matches!(
            dtype.as_str(),
            "image" | "float32" | "float64" | "int64" | "bool" | "language"
        ) {
            return Err(Error::invalid(
                &info_path,
                format!(
                    "feature `{key}` has dtype {dtype}: merge knows image, numeric and language \
                     features (merge video exports by exporting the merged dataset with --video)"
                ),
            ));
        }
    }
    let tasks_bytes = same_file(inputs, lerobot::TASKS_PARQUET_FILE)?;
    // The task name, release and gaze layout: one export, one file.
    let gazeline_bytes = same_file(inputs, lerobot::GAZELINE_FILE)?;
    for s in &inputs[1..] {
        let other: Ordered<Value> =
            read_json(&s.dir.join(lerobot::INFO_FILE), "a LeRobot meta/info.json")?;
        let strip = |o: &Ordered<Value>| -> Vec<(String, Value)> {
            o.0.iter()
                .filter(|(k, _)| {
                    !matches!(k.as_str(), "total_episodes" | "total_frames" | "splits")
                })
                .cloned()
                .collect()
        };
        if strip(&other) != strip(&info) {
            return Err(Error::invalid(
                s.dir.join(lerobot::INFO_FILE),
                format!(
                    "declares other features or settings than {}: not shards of one export",
                    info_path.display()
                ),
            ));
        }
    }
    // Each shard's meta/episodes table, and where each of its episodes' rows are.
    let mut tables = Vec::new();
    let mut location: Vec<Vec<(PathBuf, usize)>> = Vec::new();
    for s in inputs {
        if s.record.episodes.is_empty() {
            tables.push(None);
            location.push(Vec::new());
            continue;
        }
        let path = s.dir.join(lerobot::EPISODES_PARQUET_FILE);
        let table = read_whole(&path)?;
        let chunk = int_column(&path, &table, "data/chunk_index")?;
        let file = int_column(&path, &table, "data/file_index")?;
        if table.num_rows() != s.record.episodes.len() {
            return Err(Error::invalid(
                &path,
                format!(
                    "{} episodes, {EXPORT_SHARD_FILE} lists {}",
                    table.num_rows(),
                    s.record.episodes.len()
                ),
            ));
        }
        let mut here = Vec::new();
        let mut row_group = 0usize;
        for i in 0..table.num_rows() {
            if i > 0 && (chunk[i], file[i]) != (chunk[i - 1], file[i - 1]) {
                row_group = 0;
            }
            let rel = format!("data/chunk-{:03}/file-{:03}.parquet", chunk[i], file[i]);
            here.push((s.dir.join(rel), row_group));
            row_group += 1;
        }
        tables.push(Some(table));
        location.push(here);
    }

    let first_data = episodes
        .first()
        .map(|e| location[e.shard][e.local].0.clone())
        .ok_or_else(|| Error::Usage("no episodes to merge".into()))?;
    let schema = file_schema(&first_data)?;
    // `info.json` lists the features by name; the writer's order (`stats.json`) is the data
    // files' column order.
    let mut features = features;
    features.sort_by_key(|(key, _)| schema.index_of(key).unwrap_or(usize::MAX));
    let hf = schema
        .metadata()
        .get(lerobot::HF_METADATA_KEY)
        .cloned()
        .unwrap_or_default();
    let image_columns: Vec<String> = features
        .iter()
        .filter(|(_, d)| d == "image")
        .map(|(k, _)| format!("{k}.bytes"))
        .collect();
    let image_refs: Vec<&str> = image_columns.iter().map(String::as_str).collect();
    let props = parquet_props(&image_refs, vec![(lerobot::HF_METADATA_KEY.into(), hf)]);

    let bar = gazeline_base::progress::bar(episodes.len() as u64, "merge", opts.progress);
    // Language columns (lists of rows) pass through; LeRobot keeps no statistics of them.
    let numeric: Vec<&(String, String)> = features
        .iter()
        .filter(|(_, d)| d != "image" && d != "language")
        .collect();
    let mut global: Vec<ExactStats> = Vec::new();
    let mut per_episode_index_stats: Vec<[Option<FeatureStats>; 2]> = Vec::new();
    let mut next_index = 0i64;
    let items: Vec<(usize, &MergedEpisode)> = episodes.iter().enumerate().collect();
    let files = write_rolling(
        out,
        |n| {
            format!(
                "{}/chunk-{:03}/file-{:03}.parquet",
                lerobot::DATA_DIR,
                n / lerobot::CHUNKS_SIZE,
                n % lerobot::CHUNKS_SIZE
            )
        },
        &items,
        inputs[0].record.data_file_size_mb * 1024 * 1024,
        |(_, e)| e.source_bytes,
        &schema,
        &props,
        |(position, e)| {
            let (path, rg) = &location[e.shard][e.local];
            let batch = read_row_group(path, *rg)?;
            let n = batch.num_rows() as i64;
            let episode_index: ArrayRef =
                Arc::new(Int64Array::from(vec![*position as i64; n as usize]));
            let index: ArrayRef =
                Arc::new(Int64Array::from_iter_values(next_index..next_index + n));
            let replace = [("episode_index", episode_index), ("index", index)];
            let rebatched = rebatch(path, &schema, &batch, &replace)?;
            let whole = RecordBatch::try_new(schema.clone(), {
                let mut c = batch.columns().to_vec();
                for (name, a) in &replace {
                    if let Ok(i) = schema.index_of(name) {
                        c[i] = a.clone();
                    }
                }
                c
            })
            .map_err(|e| Error::invalid(path, format!("rows do not fit the export schema: {e}")))?;
            let accs = episode_numeric_stats(path, &whole, &numeric)?;
            if global.is_empty() {
                global = accs.iter().map(|a| ExactStats::new(a.dim())).collect();
            }
            let mut index_stats = [None, None];
            for (i, ((key, _), acc)) in numeric.iter().zip(&accs).enumerate() {
                global[i].absorb(acc);
                if key == "episode_index" {
                    index_stats[0] = acc.finish();
                } else if key == "index" {
                    index_stats[1] = acc.finish();
                }
            }
            per_episode_index_stats.push(index_stats);
            next_index += n;
            bar.inc(1);
            Ok(rebatched)
        },
    )?;
    bar.finish_and_clear();
    let mut written: Vec<(String, u64)> = files
        .iter()
        .map(|f| (f.rel_path.clone(), f.bytes))
        .collect();

    // meta/info.json: the totals and splits of the whole.
    let splits = split_ranges(episodes);
    let mut info = info;
    for (key, value) in info.0.iter_mut() {
        match key.as_str() {
            "total_episodes" => *value = json!(episodes.len()),
            "total_frames" => *value = json!(next_index),
            "splits" => *value = json!(splits),
            _ => {}
        }
    }
    written.push(write_json(out, lerobot::INFO_FILE, &info)?);

    // meta/stats.json, in the features' order.
    let mut stats = Ordered::default();
    let mut numeric_at = 0usize;
    for (key, dtype) in &features {
        if dtype == "language" {
            continue;
        }
        let s = if dtype == "image" {
            sum_pixels(inputs, key, out)?.and_then(|p| p.finish())
        } else {
            let s = global.get(numeric_at).and_then(|g| g.finish());
            numeric_at += 1;
            s
        };
        if let Some(s) = s {
            stats.push(
                key.as_str(),
                lerobot::stats_json(&s, dtype == "image", true),
            );
        }
    }
    written.push(write_json(out, lerobot::STATS_FILE, &stats)?);
    written.push(write_splits(out, episodes, &splits)?);
    let tasks_path = out.join(lerobot::TASKS_PARQUET_FILE);
    gazeline_base::fsutil::write_bytes_atomic(&tasks_path, &tasks_bytes)?;
    written.push((lerobot::TASKS_PARQUET_FILE.into(), tasks_bytes.len() as u64));
    let gazeline_path = out.join(lerobot::GAZELINE_FILE);
    gazeline_base::fsutil::write_bytes_atomic(&gazeline_path, &gazeline_bytes)?;
    written.push((lerobot::GAZELINE_FILE.into(), gazeline_bytes.len() as u64));
    written.push(write_episodes_table(
        out,
        &tables,
        episodes,
        &files,
        &per_episode_index_stats,
    )?);
    Ok(written)
}

/// The statistics of every numeric feature over one episode's rows, with the writer's rule:
/// the selected frames, or all when none is selected.
fn episode_numeric_stats(
    path: &Path,
    batch: &RecordBatch,
    numeric: &[&(String, String)],
) -> Result<Vec<ExactStats>> {
    let mut out = Vec::with_capacity(numeric.len());
    for (key, _) in numeric {
        let rows = numeric_rows(path, key, column(path, batch, key)?)?;
        let dim = rows.first().map_or(1, Vec::len);
        let mut all = ExactStats::new(dim);
        push_rows(&mut all, path, key, &rows)?;
        let acc = match selection(key) {
            None => all,
            Some((flag, wanted)) => {
                let keep = bools(path, flag, column(path, batch, flag)?)?;
                let mut selected = ExactStats::new(dim);
                let chosen: Vec<Vec<f64>> = rows
                    .into_iter()
                    .zip(&keep)
                    .filter(|(_, k)| **k == wanted)
                    .map(|(r, _)| r)
                    .collect();
                push_rows(&mut selected, path, key, &chosen)?;
                if selected.count() == 0 {
                    all
                } else {
                    selected
                }
            }
        };
        out.push(acc);
    }
    Ok(out)
}

/// `splits` of `info.json`: train `0:K`, val `K:N`.
fn split_ranges(episodes: &[MergedEpisode]) -> Ordered<Value> {
    let n = episodes.len();
    let k = episodes.iter().filter(|e| e.split == Split::Train).count();
    let mut splits = Ordered::default();
    splits.push("train", json!(format!("0:{k}")));
    if k < n {
        splits.push("val", json!(format!("{k}:{n}")));
    }
    splits
}

/// `meta/splits.json`, as the LeRobot writer makes it.
fn write_splits(
    out: &Path,
    episodes: &[MergedEpisode],
    splits: &Ordered<Value>,
) -> Result<(String, u64)> {
    let of = |s: Split| -> Vec<usize> {
        (episodes.iter().enumerate())
            .filter(|(_, e)| e.split == s)
            .map(|(i, _)| i)
            .collect()
    };
    let list: Vec<Value> = episodes
        .iter()
        .enumerate()
        .map(|(i, e)| {
            json!({"episode_index": i, "episode_id": e.id, "split": e.split.as_str(), "length": u64::from(e.frames)})
        })
        .collect();
    let mut m = Ordered::default();
    m.push("format", json!("gazeline-lerobot-splits/1"));
    m.push("splits", json!(splits));
    m.push("train", json!(of(Split::Train)));
    m.push("val", json!(of(Split::Val)));
    m.push("episodes", json!(list));
    write_json(out, lerobot::SPLITS_FILE, &m)
}

/// v3 `meta/episodes`: the shards' rows in export order, with the columns that depend on the
/// position rebuilt.
fn write_episodes_table(
    out: &Path,
    tables: &[Option<RecordBatch>],
    episodes: &[MergedEpisode],
    files: &[super::WrittenFile],
    index_stats: &[[Option<FeatureStats>; 2]],
) -> Result<(String, u64)> {
    let path = out.join(lerobot::EPISODES_PARQUET_FILE);
    let mut rows = Vec::with_capacity(episodes.len());
    for e in episodes {
        let table = tables[e.shard]
            .as_ref()
            .ok_or_else(|| Error::invalid(&path, "a shard with episodes has no meta/episodes"))?;
        rows.push(table.slice(e.local, 1));
    }
    let schema = rows[0].schema();
    let merged = arrow::compute::concat_batches(&schema, &rows)
        .map_err(|e| Error::invalid(&path, format!("joining meta/episodes: {e}")))?;
    let n = episodes.len();
    let mut location = vec![(0i64, 0i64); n];
    for (file_no, f) in files.iter().enumerate() {
        for &i in &f.items {
            location[i] = (
                (file_no / lerobot::CHUNKS_SIZE) as i64,
                (file_no % lerobot::CHUNKS_SIZE) as i64,
            );
        }
    }
    let mut from = Vec::with_capacity(n);
    let mut next = 0i64;
    for e in episodes {
        from.push(next);
        next += i64::from(e.frames);
    }
    let ints = |f: &dyn Fn(usize) -> i64| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values((0..n).map(f)))
    };
    let mut replace: Vec<(String, ArrayRef)> = vec![
        ("episode_index".into(), ints(&|i| i as i64)),
        ("data/chunk_index".into(), ints(&|i| location[i].0)),
        ("data/file_index".into(), ints(&|i| location[i].1)),
        ("dataset_from_index".into(), ints(&|i| from[i])),
        (
            "dataset_to_index".into(),
            ints(&|i| from[i] + i64::from(episodes[i].frames)),
        ),
    ];
    for (slot, key) in ["episode_index", "index"].iter().enumerate() {
        for stat in [
            "min", "max", "mean", "std", "q01", "q10", "q50", "q90", "q99",
        ] {
            let mut b = ListBuilder::new(Float64Builder::new());
            for s in index_stats {
                if let Some(s) = &s[slot] {
                    let v = match stat {
                        "min" => &s.min,
                        "max" => &s.max,
                        "mean" => &s.mean,
                        "std" => &s.std,
                        "q01" => &s.q01,
                        "q10" => &s.q10,
                        "q50" => &s.q50,
                        "q90" => &s.q90,
                        _ => &s.q99,
                    };
                    for x in v {
                        b.values().append_value(*x);
                    }
                }
                b.append(true);
            }
            replace.push((format!("stats/{key}/{stat}"), Arc::new(b.finish())));
        }
        let mut b = ListBuilder::new(Int64Builder::new());
        for s in index_stats {
            if let Some(s) = &s[slot] {
                b.values().append_value(s.count as i64);
            }
            b.append(true);
        }
        replace.push((format!("stats/{key}/count"), Arc::new(b.finish())));
    }
    let mut columns = merged.columns().to_vec();
    for (name, array) in replace {
        if let Ok(i) = schema.index_of(&name) {
            columns[i] = array;
        }
    }
    let batch = RecordBatch::try_new(Arc::new(Schema::new(schema.fields().clone())), columns)
        .map_err(|e| Error::invalid(&path, format!("building meta/episodes: {e}")))?;
    let props = parquet_props(&[], Vec::new());
    gazeline_base::fsutil::write_atomic(&path, |w| {
        let err = |e: parquet::errors::ParquetError| {
            Error::invalid(&path, format!("writing Parquet: {e}"))
        };
        let mut writer =
            parquet::arrow::ArrowWriter::try_new(w, batch.schema(), Some(props)).map_err(err)?;
        writer.write(&batch).map_err(err)?;
        writer.close().map_err(err)?;
        Ok(())
    })?;
    let bytes = std::fs::metadata(&path).at(&path)?.len();
    Ok((lerobot::EPISODES_PARQUET_FILE.into(), bytes))
}

/// A whole (small) Parquet file as one batch.
fn read_whole(path: &Path) -> Result<RecordBatch> {
    let file = std::fs::File::open(path).at(path)?;
    let err =
        |e: parquet::errors::ParquetError| Error::invalid(path, format!("reading Parquet: {e}"));
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(err)?;
    let schema = builder.schema().clone();
    let rows = builder.metadata().file_metadata().num_rows().max(1) as usize;
    let batches = builder
        .with_batch_size(rows)
        .build()
        .map_err(err)?
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|e| Error::invalid(path, format!("reading Parquet: {e}")))?;
    arrow::compute::concat_batches(&schema, &batches)
        .map_err(|e| Error::invalid(path, format!("reading Parquet: {e}")))
}

fn int_column(path: &Path, batch: &RecordBatch, name: &str) -> Result<Vec<i64>> {
    let a = column(path, batch, name)?;
    match a.data_type() {
        DataType::Int64 => Ok(a
            .as_any()
            .downcast_ref::<Int64Array>()
            .map(|a| a.values().to_vec())
            .unwrap_or_default()),
        _ => Err(Error::invalid(
            path,
            format!("column `{name}`: expected int64"),
        )),
    }
}

/// A file that must be the same in every shard that has episodes; its bytes.
fn same_file(inputs: &[ShardIn], rel: &str) -> Result<Vec<u8>> {
    let mut first: Option<(PathBuf, Vec<u8>)> = None;
    for s in inputs.iter().filter(|s| !s.record.episodes.is_empty()) {
        let path = s.dir.join(rel);
        let bytes = std::fs::read(&path).at(&path)?;
        match &first {
            None => first = Some((path, bytes)),
            Some((p, b)) if *b != bytes => {
                return Err(Error::invalid(
                    &path,
                    format!("differs from {}: not shards of one export", p.display()),
                ))
            }
            Some(_) => {}
        }
    }
    first
        .map(|(_, b)| b)
        .ok_or_else(|| Error::Usage("no shard holds any episode".into()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shares_cover_the_export_once() {
        for len in [0usize, 1, 3, 10, 37] {
            for n in 1..=6u32 {
                let mut next = 0;
                for k in 1..=n {
                    let r = ExportShard { k, n }.range(len);
                    assert_eq!(r.start, next, "len {len} {k}/{n}");
                    next = r.end;
                }
                assert_eq!(next, len);
            }
        }
    }
}
