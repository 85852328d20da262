//! The metadata files: `info.json` in each version's key order, the split ranges and
//! `splits.json`, gazeline's own `gazeline.json`, v2.1's line files (`tasks.jsonl`,
//! `episodes.jsonl`, `episodes_stats.jsonl`) and v3's `tasks.parquet` and episodes Parquet.
//! Its own file because all of them are written after the data, from the episode records.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    ArrayRef, Float64Array, Float64Builder, Int64Array, Int64Builder, ListBuilder, StringArray,
    StringBuilder,
};
use arrow::datatypes::{DataType, Field, Schema};
use arrow::record_batch::RecordBatch;
use serde_json::{json, Value};

use super::data::EpisodeRecord;
use super::features::{Feature, Kind, Layout};
use super::layout::{
    CHUNKS_SIZE, EPISODES_JSONL_FILE, EPISODES_PARQUET_FILE, EPISODES_STATS_JSONL_FILE,
    GAZELINE_FILE, LANGUAGE_PERSISTENT, PANDAS_METADATA_KEY, ROBOT_TYPE, SPLITS_FILE,
    TASKS_JSONL_FILE, TASKS_PARQUET_FILE,
};
use super::stats::stats_json;
use super::video::{CameraVideo, VideoLocation};
use crate::{
    parquet_props, write_json, ExportFormat, ExportOptions, Ordered, PlannedEpisode, WrittenFile,
};
use gazeline_base::error::{Error, Result};
use gazeline_base::fsutil::write_atomic;
use gazeline_base::stats::FeatureStats;
use gazeline_formats::dataset::{DatasetManifest, Split};

const STAT_NAMES: [&str; 4] = ["min", "max", "mean", "std"];
const QUANTILE_NAMES: [&str; 5] = ["q01", "q10", "q50", "q90", "q99"];

/// `meta/gazeline.json`: what LeRobot's own metadata has no place for.
pub(super) fn write_gazeline_meta(
    out: &Path,
    manifest: &DatasetManifest,
    layout: Layout,
    opts: &ExportOptions,
    videos: &[CameraVideo],
) -> Result<(String, u64)> {
    let mut m = Ordered::default();
    m.push("format", json!("gazeline-lerobot/1"));
    m.push("task_name", json!(manifest.task));
    m.push("subtask_names", json!(manifest.subtask_names));
    m.push("lerobot_release", json!(layout.release.to_string()));
    m.push("gaze_names", json!(layout.gaze.as_str()));
    m.push(
        "subtasks_in",
        json!(if layout.language_columns() {
            LANGUAGE_PERSISTENT
        } else {
            "annotation.human.subtask"
        }),
    );
    if let Some(v) = &opts.video {
        let mut per = Ordered::default();
        for cam in videos {
            let e = &cam.error;
            let rgb = e.channel_psnr_db();
            per.push(
                cam.key.clone(),
                json!({
                    "files": cam.files.len(),
                    "bytes": cam.files.iter().map(|f| f.bytes).sum::<u64>(),
                    "frames": e.frames,
                    "psnr_db": round3(e.psnr_db()),
                    "psnr_rgb_db": rgb.map(round3),
                    "min_frame_psnr_db": e.min_frame_psnr_db.map(round3),
                }),
            );
        }
        m.push(
            "video",
            json!({
                "encoder": v.codec.encoder(), "codec": v.codec.name(), "crf": v.crf,
                "gop": v.gop, "preset": v.preset, "pix_fmt": v.pix_fmt,
                "features": per,
            }),
        );
    }
    write_json(out, GAZELINE_FILE, &m)
}

/// Three decimals (dB): what the figure means, and stable text across platforms' last bits.
fn round3(x: f64) -> Value {
    if x.is_finite() {
        json!((x * 1000.0).round() / 1000.0)
    } else {
        Value::Null
    }
}

/// `splits` of `info.json`: train episodes `0:K`, val `K:N` (plan order is train first).
pub(super) fn split_ranges(plan: &[PlannedEpisode]) -> Ordered<Value> {
    let n_episodes = plan.len();
    let k_train = plan.iter().filter(|p| p.split == Split::Train).count();
    let mut splits = Ordered::default();
    splits.push("train", json!(format!("0:{k_train}")));
    if k_train < n_episodes {
        splits.push("val", json!(format!("{k_train}:{n_episodes}")));
    }
    splits
}

/// The totals `info.json` declares.
pub(super) struct InfoCounts {
    pub(super) episodes: usize,
    pub(super) frames: i64,
    pub(super) tasks: usize,
    /// Video files written (0 without `--video`).
    pub(super) videos: usize,
}

/// `meta/info.json` in the version's key order.
pub(super) fn info_json(
    version: ExportFormat,
    manifest: &DatasetManifest,
    opts: &ExportOptions,
    n: InfoCounts,
    splits: &Ordered<Value>,
    features: Ordered<Value>,
) -> Ordered<Value> {
    let mut info = Ordered::default();
    match version {
        ExportFormat::LerobotV21 => {
            info.push("codebase_version", json!("v2.1"));
            info.push("robot_type", json!(ROBOT_TYPE));
            info.push("total_episodes", json!(n.episodes));
            info.push("total_frames", json!(n.frames));
            info.push("total_tasks", json!(n.tasks));
            info.push("total_videos", json!(n.videos));
            info.push("total_chunks", json!(n.episodes.div_ceil(CHUNKS_SIZE)));
            info.push("chunks_size", json!(CHUNKS_SIZE));
            info.push("fps", json!(manifest.fps));
            info.push("splits", json!(splits));
            info.push(
                "data_path",
                json!("data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"),
            );
            info.push(
                "video_path",
                if opts.video.is_some() {
                    json!("videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4")
                } else {
                    Value::Null
                },
            );
            info.push("features", json!(features));
        }
        _ => {
            info.push("codebase_version", json!("v3.0"));
            info.push("robot_type", json!(ROBOT_TYPE));
            info.push("total_episodes", json!(n.episodes));
            info.push("total_frames", json!(n.frames));
            info.push("total_tasks", json!(n.tasks));
            info.push("chunks_size", json!(CHUNKS_SIZE));
            info.push("data_files_size_in_mb", json!(opts.data_file_size_mb));
            info.push("video_files_size_in_mb", json!(opts.video_file_size_mb));
            info.push("fps", json!(manifest.fps));
            info.push("splits", json!(splits));
            info.push(
                "data_path",
                json!("data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"),
            );
            info.push(
                "video_path",
                if opts.video.is_some() {
                    json!("videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4")
                } else {
                    Value::Null
                },
            );
            info.push("features", json!(features));
        }
    }
    info
}

/// v2.1's line files: `tasks.jsonl`, `episodes.jsonl`, `episodes_stats.jsonl`.
pub(super) fn write_v21_meta(
    out: &Path,
    features: &[Feature],
    tasks: &[String],
    records: &[EpisodeRecord],
) -> Result<Vec<(String, u64)>> {
    let tasks_lines: Vec<Value> = tasks
        .iter()
        .enumerate()
        .map(|(i, t)| json!({"task_index": i, "task": t}))
        .collect();
    let episodes_lines: Vec<Value> = records
        .iter()
        .map(|r| json!({"episode_index": r.index, "tasks": r.tasks, "length": r.length}))
        .collect();
    let stats_lines: Vec<Value> = records
        .iter()
        .map(|r| {
            let mut m = Ordered::default();
            for (f, s) in features.iter().zip(&r.stats) {
                if let Some(s) = s {
                    m.push(f.key, stats_json(s, f.kind.is_camera(), false));
                }
            }
            json!({"episode_index": r.index, "stats": m})
        })
        .collect();
    Ok(vec![
        write_jsonl(out, TASKS_JSONL_FILE, &tasks_lines)?,
        write_jsonl(out, EPISODES_JSONL_FILE, &episodes_lines)?,
        write_jsonl(out, EPISODES_STATS_JSONL_FILE, &stats_lines)?,
    ])
}

fn write_jsonl(out: &Path, rel: &str, lines: &[Value]) -> Result<(String, u64)> {
    let path = out.join(rel);
    let mut text = String::new();
    for l in lines {
        text += &l.to_string();
        text.push('\n');
    }
    gazeline_base::fsutil::write_bytes_atomic(&path, text.as_bytes())?;
    Ok((rel.to_string(), text.len() as u64))
}

/// `meta/splits.json`: the split ranges and, per split, the episode indices (for
/// `--dataset.episodes=[...]`), and every episode's source id.
pub(super) fn write_splits(
    out: &Path,
    records: &[EpisodeRecord],
    splits: &Ordered<Value>,
) -> Result<(String, u64)> {
    let of = |s: Split| -> Vec<usize> {
        records
            .iter()
            .filter(|r| r.split == s)
            .map(|r| r.index)
            .collect()
    };
    let episodes: Vec<Value> = records
        .iter()
        .map(|r| {
            json!({"episode_index": r.index, "episode_id": r.id, "split": r.split.as_str(), "length": r.length})
        })
        .collect();
    let mut m = Ordered::default();
    m.push("format", json!("gazeline-lerobot-splits/1"));
    m.push("splits", json!(splits));
    m.push("train", json!(of(Split::Train)));
    m.push("val", json!(of(Split::Val)));
    m.push("episodes", json!(episodes));
    write_json(out, SPLITS_FILE, &m)
}

fn write_parquet(
    out: &Path,
    rel: &str,
    batch: &RecordBatch,
    kv: Vec<(String, String)>,
) -> Result<(String, u64)> {
    let path = out.join(rel);
    let props = parquet_props(&[], kv);
    write_atomic(&path, |w| {
        let err = |e: parquet::errors::ParquetError| {
            Error::invalid(&path, format!("writing Parquet: {e}"))
        };
        let mut writer =
            parquet::arrow::ArrowWriter::try_new(w, batch.schema(), Some(props)).map_err(err)?;
        writer.write(batch).map_err(err)?;
        writer.close().map_err(err)?;
        Ok(())
    })?;
    let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    Ok((rel.to_string(), bytes))
}

/// v3 `meta/tasks.parquet`: `task_index` plus the task strings as the pandas index (the
/// `pandas` metadata makes `task` the DataFrame index; without it lerobot returns the integer
/// instead of the string, silently). Rows in task_index order.
pub(super) fn write_tasks_parquet(out: &Path, tasks: &[String]) -> Result<(String, u64)> {
    let pandas = json!({
        "index_columns": ["task"],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode",
                            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": null},
            {"name": "task", "field_name": "task", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": null}
        ],
        "creator": {"library": "gazeline", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.3"
    })
    .to_string();
    let schema = Schema::new(vec![
        Field::new("task_index", DataType::Int64, true),
        Field::new("task", DataType::Utf8, true),
    ])
    .with_metadata(HashMap::from([(
        PANDAS_METADATA_KEY.to_string(),
        pandas.clone(),
    )]));
    let batch = RecordBatch::try_new(
        Arc::new(schema),
        vec![
            Arc::new(Int64Array::from_iter_values(0..tasks.len() as i64)),
            Arc::new(StringArray::from_iter_values(tasks)),
        ],
    )
    .map_err(|e| Error::Usage(format!("building tasks.parquet (a gazeline bug): {e}")))?;
    write_parquet(
        out,
        TASKS_PARQUET_FILE,
        &batch,
        vec![(PANDAS_METADATA_KEY.into(), pandas)],
    )
}

/// The columns of a table being built, in order.
#[derive(Default)]
struct Columns {
    fields: Vec<Field>,
    arrays: Vec<ArrayRef>,
}

impl Columns {
    fn add(&mut self, name: &str, array: ArrayRef) {
        self.fields
            .push(Field::new(name, array.data_type().clone(), true));
        self.arrays.push(array);
    }
}

/// Per-episode column makers over the records, in episode_index order.
struct PerEpisode<'a>(&'a [EpisodeRecord]);

impl PerEpisode<'_> {
    fn ints(&self, f: &dyn Fn(usize, &EpisodeRecord) -> i64) -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(
            self.0.iter().enumerate().map(|(i, r)| f(i, r)),
        ))
    }

    fn strings(&self, f: &dyn Fn(&EpisodeRecord) -> Vec<String>) -> ArrayRef {
        let mut b = ListBuilder::new(StringBuilder::new());
        for r in self.0 {
            for s in f(r) {
                b.values().append_value(s);
            }
            b.append(true);
        }
        Arc::new(b.finish())
    }

    fn int_lists(&self, f: &dyn Fn(&EpisodeRecord) -> Vec<i64>) -> ArrayRef {
        let mut b = ListBuilder::new(Int64Builder::new());
        for r in self.0 {
            for v in f(r) {
                b.values().append_value(v);
            }
            b.append(true);
        }
        Arc::new(b.finish())
    }

    fn float_lists(&self, f: &dyn Fn(&EpisodeRecord) -> Vec<f64>) -> ArrayRef {
        let mut b = ListBuilder::new(Float64Builder::new());
        for r in self.0 {
            for v in f(r) {
                b.values().append_value(v);
            }
            b.append(true);
        }
        Arc::new(b.finish())
    }

    /// Images' statistics: one `(3, 1, 1)` nested list per episode.
    fn image_lists(&self, f: &dyn Fn(&EpisodeRecord) -> Vec<f64>) -> ArrayRef {
        let mut b = ListBuilder::new(ListBuilder::new(ListBuilder::new(Float64Builder::new())));
        for r in self.0 {
            for v in f(r) {
                b.values().values().values().append_value(v);
                b.values().values().append(true);
                b.values().append(true);
            }
            b.append(true);
        }
        Arc::new(b.finish())
    }
}

/// v3 `meta/episodes/chunk-000/file-000.parquet`: one row per episode in episode_index order
/// with where its rows are, its statistics (`stats/<feature>/<stat>`), and SARM-style subtask
/// lists; plus gazeline's `episode_id` and `split`.
pub(super) fn write_episodes_parquet(
    out: &Path,
    features: &[Feature],
    records: &[EpisodeRecord],
    files: &[WrittenFile],
    videos: &[CameraVideo],
    fps: u32,
    quantiles: bool,
) -> Result<(String, u64)> {
    let location = episode_locations(files, records.len());
    let per = PerEpisode(records);
    let mut cols = Columns::default();
    cols.add("episode_index", per.ints(&|_, r| r.index as i64));
    cols.add("tasks", per.strings(&|r| r.tasks.clone()));
    cols.add("length", per.ints(&|_, r| r.length as i64));
    cols.add("data/chunk_index", per.ints(&|i, _| location[i].0));
    cols.add("data/file_index", per.ints(&|i, _| location[i].1));
    cols.add("dataset_from_index", per.ints(&|_, r| r.from_index));
    cols.add(
        "dataset_to_index",
        per.ints(&|_, r| r.from_index + r.length as i64),
    );
    for v in videos {
        let at = |r: &EpisodeRecord| -> VideoLocation {
            v.locations[r.index].unwrap_or(VideoLocation {
                chunk: 0,
                file: 0,
                from_s: 0.0,
                to_s: 0.0,
            })
        };
        let key = &v.key;
        cols.add(
            &format!("videos/{key}/chunk_index"),
            per.ints(&|_, r| at(r).chunk),
        );
        cols.add(
            &format!("videos/{key}/file_index"),
            per.ints(&|_, r| at(r).file),
        );
        cols.add(
            &format!("videos/{key}/from_timestamp"),
            Arc::new(Float64Array::from_iter_values(
                records.iter().map(|r| at(r).from_s),
            )),
        );
        cols.add(
            &format!("videos/{key}/to_timestamp"),
            Arc::new(Float64Array::from_iter_values(
                records.iter().map(|r| at(r).to_s),
            )),
        );
    }
    add_stats_columns(&mut cols, &per, features, quantiles);
    cols.add("meta/episodes/chunk_index", per.ints(&|_, _| 0));
    cols.add("meta/episodes/file_index", per.ints(&|_, _| 0));
    add_subtask_columns(&mut cols, &per, fps);
    cols.add(
        "episode_id",
        Arc::new(StringArray::from_iter_values(
            records.iter().map(|r| r.id.as_str()),
        )),
    );
    cols.add(
        "split",
        Arc::new(StringArray::from_iter_values(
            records.iter().map(|r| r.split.as_str()),
        )),
    );
    let batch = RecordBatch::try_new(Arc::new(Schema::new(cols.fields)), cols.arrays)
        .map_err(|e| Error::Usage(format!("building meta/episodes (a gazeline bug): {e}")))?;
    write_parquet(out, EPISODES_PARQUET_FILE, &batch, Vec::new())
}

/// Each episode's data file as (chunk index, file index).
fn episode_locations(files: &[WrittenFile], episodes: usize) -> Vec<(i64, i64)> {
    let mut location = vec![(0i64, 0i64); episodes];
    for (file_no, f) in files.iter().enumerate() {
        for &i in &f.items {
            location[i] = (
                (file_no / CHUNKS_SIZE) as i64,
                (file_no % CHUNKS_SIZE) as i64,
            );
        }
    }
    location
}

/// `stats/<feature>/<stat>` for every feature: min, max, mean, std (and the quantiles when
/// asked), then `count`.
fn add_stats_columns(cols: &mut Columns, per: &PerEpisode, features: &[Feature], quantiles: bool) {
    let mut stat_names: Vec<&str> = STAT_NAMES.to_vec();
    if quantiles {
        stat_names.extend(QUANTILE_NAMES);
    }
    let get = |s: &FeatureStats, name: &str| -> Vec<f64> {
        match name {
            "min" => s.min.clone(),
            "max" => s.max.clone(),
            "mean" => s.mean.clone(),
            "std" => s.std.clone(),
            "q01" => s.q01.clone(),
            "q10" => s.q10.clone(),
            "q50" => s.q50.clone(),
            "q90" => s.q90.clone(),
            _ => s.q99.clone(),
        }
    };
    fn stats_of(r: &EpisodeRecord, fi: usize) -> Option<&FeatureStats> {
        r.stats.get(fi).and_then(|s| s.as_ref())
    }
    for (fi, f) in features.iter().enumerate() {
        if matches!(f.kind, Kind::Language { .. }) {
            continue;
        }
        for name in &stat_names {
            let values =
                |r: &EpisodeRecord| stats_of(r, fi).map(|s| get(s, name)).unwrap_or_default();
            let array = if f.kind.is_camera() {
                per.image_lists(&values)
            } else {
                per.float_lists(&values)
            };
            cols.add(&format!("stats/{}/{name}", f.key), array);
        }
        cols.add(
            &format!("stats/{}/count", f.key),
            per.int_lists(&|r| {
                stats_of(r, fi)
                    .map(|s| vec![s.count as i64])
                    .unwrap_or_default()
            }),
        );
    }
}

/// SARM-style subtask lists: names, start and end frames (end exclusive), and their times.
fn add_subtask_columns(cols: &mut Columns, per: &PerEpisode, fps: u32) {
    let fps = f64::from(fps);
    cols.add(
        "subtask_names",
        per.strings(&|r| r.subtasks.iter().map(|s| s.2.clone()).collect()),
    );
    cols.add(
        "subtask_start_frames",
        per.int_lists(&|r| r.subtasks.iter().map(|s| i64::from(s.0)).collect()),
    );
    cols.add(
        "subtask_end_frames",
        per.int_lists(&|r| r.subtasks.iter().map(|s| i64::from(s.1)).collect()),
    );
    cols.add(
        "subtask_start_times",
        per.float_lists(&|r| r.subtasks.iter().map(|s| f64::from(s.0) / fps).collect()),
    );
    cols.add(
        "subtask_end_times",
        per.float_lists(&|r| r.subtasks.iter().map(|s| f64::from(s.1) / fps).collect()),
    );
}
