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

mod checks;
mod lerobot_v3;
mod record;
mod rows;
mod training;

use std::path::{Path, PathBuf};

use super::{ExportFormat, ExportSummary, EXPORT_IN_PROGRESS_FILE};
use checks::{check_files, check_indices, check_same, merged_order};
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_formats::dataset::Split;
use lerobot_v3::merge_lerobot_v3;
use training::merge_shards;

pub use record::{
    is_export_shard, read_record, ExportShardRecord, FileHash, PixelRecord, ShardEpisode,
};
pub(crate) use record::{record_format, select, write_shard_record, ShardPlan};

/// The record a shard export leaves in its folder.
pub const EXPORT_SHARD_FILE: &str = "export-shard.json";
/// Its `format`.
pub const EXPORT_SHARD_FORMAT: &str = "gazeline-export-shard/1";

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
