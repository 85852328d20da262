//! The merge of training shard exports (`shards`): each split's episodes re-read in export
//! order, renumbered and rolled over into shard files at the single process's sizes, with the
//! training split's statistics recomputed and the manifest rebuilt.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{Array, ArrayRef, Int64Array};
use arrow::datatypes::SchemaRef;
use arrow::record_batch::RecordBatch;

use super::rows::{
    bools, column, file_schema, numeric_rows, push_rows, read_row_group, rebatch, sum_pixels,
};
use super::{ExportMergeOptions, MergedEpisode, ShardIn};
use crate::images::GLOBAL_BYTES;
use crate::stats::ExactStats;
use crate::{parquet_props, shards, write_json, write_rolling, Ordered};
use gazeline_base::error::{Error, Result};
use gazeline_formats::dataset::Split;

pub(super) fn merge_shards(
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
    let mut state = ExactStats::new(gazeline_formats::frame_table::STATE_DIM);
    let mut action = ExactStats::new(gazeline_formats::frame_table::STATE_DIM);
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
