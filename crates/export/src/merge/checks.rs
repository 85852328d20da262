//! The checks of a set of shards before a merge writes anything: the same dataset, format,
//! options and gazeline; a complete set of shard indices; each export position exactly once;
//! every recorded file with its recorded SHA-256.

use std::path::Path;

use rayon::prelude::*;

use super::{ExportMergeOptions, FileHash, MergedEpisode, ShardIn, EXPORT_SHARD_FILE};
use gazeline_base::error::{Error, Result};
use gazeline_base::fsutil::sha256_file;
use gazeline_base::shard;

pub(super) fn check_same(inputs: &[ShardIn]) -> Result<()> {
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

pub(super) fn check_indices(inputs: &[ShardIn], opts: &ExportMergeOptions) -> Result<()> {
    shard::check_indices(
        "export shard",
        inputs[0].record.shard_count,
        inputs
            .iter()
            .map(|s| (s.record.shard_index, s.dir.as_path())),
        opts.allow_missing_shards,
        "run those array tasks",
    )
}

/// The episodes in export order; each position of the whole exactly once.
pub(super) fn merged_order(
    inputs: &[ShardIn],
    opts: &ExportMergeOptions,
) -> Result<Vec<MergedEpisode>> {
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
pub(super) fn check_files(inputs: &[ShardIn]) -> Result<()> {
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
