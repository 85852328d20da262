//! The shard side of a sharded export: which episodes `export --shard K/N` writes, and the
//! record it leaves beside them ([`EXPORT_SHARD_FILE`]), which a merge reads back. The record's
//! fields are a file format of their own, kept apart from the merge that consumes them.

use std::path::Path;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::{EXPORT_SHARD_FILE, EXPORT_SHARD_FORMAT};
use crate::stats::PixelStats;
use crate::{read_json, write_json, ExportFormat, ExportOptions, PlannedEpisode};
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_base::fsutil::sha256_file;
use gazeline_base::shard::Shard;
use gazeline_formats::dataset::{self, Split};

/// This shard's episodes, renumbered from 0 (each shard is an export of its own), and the
/// position of the first in the whole.
pub(crate) fn select(shard: Shard, plan: &[PlannedEpisode]) -> (Vec<PlannedEpisode>, usize) {
    let range = shard.range(plan.len());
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
    shard: Shard,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shares_cover_the_export_once() {
        for len in [0usize, 1, 3, 10, 37] {
            for n in 1..=6u32 {
                let mut next = 0;
                for k in 1..=n {
                    let r = Shard { k, n }.range(len);
                    assert_eq!(r.start, next, "len {len} {k}/{n}");
                    next = r.end;
                }
                assert_eq!(next, len);
            }
        }
    }
}
