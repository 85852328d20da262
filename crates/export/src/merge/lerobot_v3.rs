//! The merge of LeRobot v3 shard exports: the data rows re-read, renumbered and rolled over
//! into files at the single process's sizes; `info.json`, `stats.json`, `splits.json` and
//! `meta/episodes` rebuilt for the whole; the files every shard shares copied once.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Builder, Int64Array, Int64Builder, ListBuilder};
use arrow::datatypes::{DataType, Schema};
use arrow::record_batch::RecordBatch;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use serde::Deserialize;
use serde_json::{json, Value};

use super::rows::{
    bools, column, file_schema, numeric_rows, push_rows, read_row_group, rebatch, sum_pixels,
};
use super::{ExportMergeOptions, MergedEpisode, ShardIn, EXPORT_SHARD_FILE};
use crate::stats::ExactStats;
use crate::{lerobot, parquet_props, read_json, write_json, write_rolling, Ordered};
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_base::stats::FeatureStats;
use gazeline_formats::dataset::Split;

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

pub(super) fn merge_lerobot_v3(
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
    files: &[crate::WrittenFile],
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
