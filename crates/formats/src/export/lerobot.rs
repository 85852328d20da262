//! LeRobot datasets with camera frames as `image` features (the stored JPEG/PNG bytes in
//! `struct<bytes: binary, path: string>`, no video): v3.0 for lerobot >= 0.4 and v2.1 for
//! lerobot 0.3.x, openpi and GR00T's flavour. Every rule here is from
//! `reference/lerobot-and-datasets.md` (sections 0, 1.2-1.10, 2, 5, 6).
//!
//! Features (`info.json`), in column order:
//! - `observation.images.left|right` (image, `[H, W, 3]`), `observation.state` and `action`
//!   (float32 `[10]`, names declared): what policies take.
//! - `gaze.left_px`, `gaze.valid` (and the right eye's when the dataset has it),
//!   `aux.action_is_pad` and the raw clock times `aux.*`: outside `observation.*`/`action*`,
//!   so LeRobot policies never take them as inputs. Invalid gaze is written as (0, 0) with
//!   `gaze.valid = false` (LeRobot columns cannot be null).
//! - v2.1 only: `annotation.human.subtask` (GR00T style, an index into `tasks.jsonl`).
//! - The five required columns: `timestamp` (float32 = frame_index / fps), `frame_index`,
//!   `episode_index`, `index`, `task_index`, contiguous across the dataset.
//!
//! Tasks: 0 is the dataset's task (frames of unsegmented episodes), 1.. the subtask names; each
//! frame's `task_index` points at its subtask. Statistics are exact over all episodes (as
//! LeRobot computes them): state, timestamps, indices over every frame; `action` over frames
//! whose action is not padding; gaze over frames where it is valid; images per channel of
//! pixel / 255 over every pixel of every frame.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Float64Array,
    Float64Builder, Int64Array, Int64Builder, ListBuilder, StringArray, StringBuilder, StructArray,
};
use arrow::datatypes::{DataType, Field, Fields, Schema, SchemaRef};
use arrow::record_batch::RecordBatch;
use serde_json::{json, Value};

use super::stats::{ExactStats, PixelStats};
use super::{
    load_episode, parquet_props, write_json, write_rolling, ExportFormat, ExportOptions,
    LoadedEpisode, Ordered, PlannedEpisode,
};
use crate::dataset::{DatasetManifest, Split};
use gazeline_session::episode::{Frame, STATE_NAMES};
use gazeline_base::error::{Error, Result};
use gazeline_base::fsutil::write_atomic;
use gazeline_session::ImageEncoding;
use gazeline_base::stats::FeatureStats;
use crate::frame_table::{GAZE_NAMES, STATE_DIM};

/// `robot_type` in `info.json`.
pub const ROBOT_TYPE: &str = "ur5";
/// v2.1: episodes per chunk folder; v3.0: files per chunk folder.
pub const CHUNKS_SIZE: usize = 1000;
/// The side file with the episode lists of each split.
pub const SPLITS_FILE: &str = "meta/splits.json";
/// Schema-metadata key Hugging Face `datasets` reads the features from.
const HF_METADATA_KEY: &str = "huggingface";
const BATCH_ROWS: usize = 256;
const STAT_NAMES: [&str; 4] = ["min", "max", "mean", "std"];
const QUANTILE_NAMES: [&str; 5] = ["q01", "q10", "q50", "q90", "q99"];

/// Where a column's values come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Source {
    ImageLeft,
    ImageRight,
    State,
    Action,
    GazeLeft,
    GazeRight,
    GazeValid,
    GazeRightValid,
    ActionIsPad,
    TSession,
    CameraFrameIndex,
    TCameraDevice,
    TCameraSession,
    Subtask,
    Timestamp,
    FrameIndex,
    EpisodeIndex,
    Index,
    TaskIndex,
}

/// The Arrow/`info.json` type of a column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Image,
    Vector(usize),
    F32,
    F64,
    I64,
    Bool,
}

#[derive(Debug, Clone)]
struct Feature {
    key: &'static str,
    source: Source,
    kind: Kind,
    names: Option<Value>,
}

impl Kind {
    fn dtype(self) -> &'static str {
        match self {
            Kind::Image => "image",
            Kind::Vector(_) | Kind::F32 => "float32",
            Kind::F64 => "float64",
            Kind::I64 => "int64",
            Kind::Bool => "bool",
        }
    }

    fn arrow(self) -> DataType {
        match self {
            Kind::Image => DataType::Struct(image_fields()),
            Kind::Vector(n) => DataType::FixedSizeList(Arc::new(list_item()), n as i32),
            Kind::F32 => DataType::Float32,
            Kind::F64 => DataType::Float64,
            Kind::I64 => DataType::Int64,
            Kind::Bool => DataType::Boolean,
        }
    }

    /// The `datasets` feature, as datasets 3.6 (lerobot 0.3.3) writes it: `Sequence`, never
    /// datasets 4's `List`, which 3.6 cannot read.
    fn hf_feature(self) -> Value {
        match self {
            Kind::Image => json!({"_type": "Image"}),
            Kind::Vector(n) => json!({
                "feature": {"dtype": "float32", "_type": "Value"},
                "length": n,
                "_type": "Sequence"
            }),
            other => json!({"dtype": other.dtype(), "_type": "Value"}),
        }
    }
}

fn list_item() -> Field {
    Field::new_list_field(DataType::Float32, true)
}

/// Hugging Face `Image` storage: `struct<bytes: binary, path: string>`, in that order.
fn image_fields() -> Fields {
    Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ])
}

fn features(manifest: &DatasetManifest, version: ExportFormat) -> Vec<Feature> {
    let names = |n: &[&str]| Some(json!(n));
    let image_names = names(&["height", "width", "channels"]);
    let f = |key, source, kind, names| Feature {
        key,
        source,
        kind,
        names,
    };
    let right_gaze = manifest
        .stats
        .contains_key(crate::frame_table::col::GAZE_RIGHT_PX);
    let mut out = vec![
        f(
            "observation.images.left",
            Source::ImageLeft,
            Kind::Image,
            image_names.clone(),
        ),
        f(
            "observation.images.right",
            Source::ImageRight,
            Kind::Image,
            image_names,
        ),
        f(
            "observation.state",
            Source::State,
            Kind::Vector(STATE_DIM),
            names(&STATE_NAMES),
        ),
        f(
            "action",
            Source::Action,
            Kind::Vector(STATE_DIM),
            names(&STATE_NAMES),
        ),
        f(
            "gaze.left_px",
            Source::GazeLeft,
            Kind::Vector(2),
            names(&GAZE_NAMES),
        ),
    ];
    if right_gaze {
        out.push(f(
            "gaze.right_px",
            Source::GazeRight,
            Kind::Vector(2),
            names(&GAZE_NAMES),
        ));
    }
    out.push(f("gaze.valid", Source::GazeValid, Kind::Bool, None));
    if right_gaze {
        out.push(f(
            "gaze.right_valid",
            Source::GazeRightValid,
            Kind::Bool,
            None,
        ));
    }
    out.extend([
        f("aux.action_is_pad", Source::ActionIsPad, Kind::Bool, None),
        f("aux.t_session_s", Source::TSession, Kind::F64, None),
        f(
            "aux.camera_frame_index",
            Source::CameraFrameIndex,
            Kind::I64,
            None,
        ),
        f(
            "aux.t_camera_device_s",
            Source::TCameraDevice,
            Kind::F64,
            None,
        ),
        f(
            "aux.t_camera_session_s",
            Source::TCameraSession,
            Kind::F64,
            None,
        ),
    ]);
    if version == ExportFormat::LerobotV21 {
        out.push(f(
            "annotation.human.subtask",
            Source::Subtask,
            Kind::I64,
            None,
        ));
    }
    out.extend([
        f("timestamp", Source::Timestamp, Kind::F32, None),
        f("frame_index", Source::FrameIndex, Kind::I64, None),
        f("episode_index", Source::EpisodeIndex, Kind::I64, None),
        f("index", Source::Index, Kind::I64, None),
        f("task_index", Source::TaskIndex, Kind::I64, None),
    ]);
    out
}

fn info_features(features: &[Feature], manifest: &DatasetManifest) -> Ordered<Value> {
    let mut out = Ordered::default();
    for f in features {
        let shape = match f.kind {
            Kind::Image => json!([manifest.height_px, manifest.width_px, 3]),
            Kind::Vector(n) => json!([n]),
            _ => json!([1]),
        };
        out.push(
            f.key,
            json!({"dtype": f.kind.dtype(), "shape": shape, "names": f.names}),
        );
    }
    out
}

/// The data files' schema, with the `huggingface` metadata v2.1 needs (v3 accepts it).
fn data_schema(features: &[Feature]) -> (SchemaRef, String) {
    let mut hf = Ordered::default();
    for f in features {
        hf.push(f.key, f.kind.hf_feature());
    }
    let hf_json = json!({"info": {"features": hf}}).to_string();
    let fields: Vec<Field> = features
        .iter()
        .map(|f| Field::new(f.key, f.kind.arrow(), true))
        .collect();
    let schema = Schema::new(fields)
        .with_metadata(HashMap::from([(HF_METADATA_KEY.into(), hf_json.clone())]));
    (Arc::new(schema), hf_json)
}

/// The per-episode context of a row.
struct RowContext<'a> {
    fps: u32,
    episode_index: i64,
    first_index: i64,
    frames: &'a [Frame],
    encoding: ImageEncoding,
}

fn task_index(f: &Frame) -> i64 {
    f.subtask_index.map(|s| i64::from(s) + 1).unwrap_or(0)
}

/// One numeric value vector of `source` at row `row`, and whether it enters the statistics.
fn numeric(source: Source, f: &Frame, ctx: &RowContext, row: usize) -> (Vec<f64>, bool) {
    let v = |x: &[f32]| x.iter().map(|&v| f64::from(v)).collect::<Vec<_>>();
    let b = |x: bool| if x { 1.0 } else { 0.0 };
    match source {
        Source::State => (v(&f.state), true),
        Source::Action => (v(&f.action), !f.action_is_pad),
        Source::GazeLeft => (
            v(&f.gaze_left_px.unwrap_or([0.0; 2])),
            f.gaze_left_px.is_some(),
        ),
        Source::GazeRight => (
            v(&f.gaze_right_px.unwrap_or([0.0; 2])),
            f.gaze_right_px.is_some(),
        ),
        Source::GazeValid => (vec![b(f.gaze_left_px.is_some())], true),
        Source::GazeRightValid => (vec![b(f.gaze_right_px.is_some())], true),
        Source::ActionIsPad => (vec![b(f.action_is_pad)], true),
        Source::TSession => (vec![f.t_session_s], true),
        Source::CameraFrameIndex => (vec![f.camera_frame_index as f64], true),
        Source::TCameraDevice => (vec![f.t_camera_device_s], true),
        Source::TCameraSession => (vec![f.t_camera_session_s], true),
        Source::Subtask | Source::TaskIndex => (vec![task_index(f) as f64], true),
        // The column holds float32: the statistics are of the stored value.
        Source::Timestamp => (vec![f64::from(f.timestamp_s(ctx.fps) as f32)], true),
        Source::FrameIndex => (vec![f64::from(f.frame_index)], true),
        Source::EpisodeIndex => (vec![ctx.episode_index as f64], true),
        Source::Index => (vec![(ctx.first_index + row as i64) as f64], true),
        Source::ImageLeft | Source::ImageRight => (Vec::new(), false),
    }
}

fn column(feature: &Feature, ctx: &RowContext, rows: std::ops::Range<usize>) -> ArrayRef {
    let frames = &ctx.frames[rows.clone()];
    let ext = match ctx.encoding {
        ImageEncoding::Jpeg => "jpg",
        ImageEncoding::Png => "png",
    };
    let image = |get: fn(&Frame) -> &[u8]| -> ArrayRef {
        let bytes = BinaryArray::from_iter_values(frames.iter().map(get));
        let paths = StringArray::from_iter_values(
            frames
                .iter()
                .map(|f| format!("frame_{:06}.{ext}", f.frame_index)),
        );
        // Two columns of equal length and the declared types: cannot fail.
        Arc::new(StructArray::new(
            image_fields(),
            vec![Arc::new(bytes), Arc::new(paths)],
            None,
        ))
    };
    match (feature.source, feature.kind) {
        (Source::ImageLeft, _) => image(|f| &f.image_left),
        (Source::ImageRight, _) => image(|f| &f.image_right),
        (source, Kind::Vector(n)) => {
            let values: Vec<f32> = rows
                .clone()
                .zip(frames)
                .flat_map(|(row, f)| numeric(source, f, ctx, row).0)
                .map(|v| v as f32)
                .collect();
            Arc::new(FixedSizeListArray::new(
                Arc::new(list_item()),
                n as i32,
                Arc::new(Float32Array::from(values)),
                None,
            ))
        }
        (Source::Timestamp, _) => Arc::new(Float32Array::from_iter_values(
            frames.iter().map(|f| f.timestamp_s(ctx.fps) as f32),
        )),
        (source, Kind::Bool) => Arc::new(BooleanArray::from_iter(
            rows.clone()
                .zip(frames)
                .map(|(row, f)| Some(numeric(source, f, ctx, row).0[0] != 0.0)),
        )),
        (Source::TSession, _) => Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.t_session_s),
        )),
        (Source::TCameraDevice, _) => Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.t_camera_device_s),
        )),
        (Source::TCameraSession, _) => Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.t_camera_session_s),
        )),
        (Source::CameraFrameIndex, _) => Arc::new(Int64Array::from_iter_values(
            frames.iter().map(|f| f.camera_frame_index as i64),
        )),
        (Source::Subtask | Source::TaskIndex, _) => {
            Arc::new(Int64Array::from_iter_values(frames.iter().map(task_index)))
        }
        (Source::FrameIndex, _) => Arc::new(Int64Array::from_iter_values(
            frames.iter().map(|f| i64::from(f.frame_index)),
        )),
        (Source::EpisodeIndex, _) => Arc::new(Int64Array::from_iter_values(
            frames.iter().map(|_| ctx.episode_index),
        )),
        (Source::Index, _) => Arc::new(Int64Array::from_iter_values(
            rows.map(|r| ctx.first_index + r as i64),
        )),
        // Every other source is a vector or a bool, handled above.
        (_, _) => Arc::new(Float64Array::from(vec![0.0; frames.len()])),
    }
}

/// Statistics of one feature: numeric values or image pixels.
#[derive(Debug, Clone)]
enum Acc {
    Numeric(ExactStats),
    Pixels(PixelStats),
}

impl Acc {
    fn new(f: &Feature) -> Acc {
        match f.kind {
            Kind::Image => Acc::Pixels(PixelStats::default()),
            Kind::Vector(n) => Acc::Numeric(ExactStats::new(n)),
            _ => Acc::Numeric(ExactStats::new(1)),
        }
    }

    fn absorb(&mut self, other: &Acc) {
        match (self, other) {
            (Acc::Numeric(a), Acc::Numeric(b)) => a.absorb(b),
            (Acc::Pixels(a), Acc::Pixels(b)) => a.absorb(b),
            _ => {}
        }
    }

    fn finish(&self) -> Option<FeatureStats> {
        match self {
            Acc::Numeric(a) => a.finish(),
            Acc::Pixels(p) => p.finish(),
        }
    }
}

/// One episode's statistics for every feature. A feature whose rule selects no frame of the
/// episode (no valid gaze at all) gets the statistics of the values written instead, so that
/// every episode has every feature (LeRobot v2.1 aggregates per episode).
fn episode_stats(
    features: &[Feature],
    loaded: &LoadedEpisode,
    ctx: &RowContext,
) -> Result<Vec<Acc>> {
    let mut out = Vec::with_capacity(features.len());
    for f in features {
        let mut acc = Acc::new(f);
        match &mut acc {
            Acc::Pixels(p) => {
                let eye = usize::from(f.source == Source::ImageRight);
                for imgs in &loaded.images {
                    p.absorb(&imgs[eye].stats);
                }
            }
            Acc::Numeric(s) => {
                let mut all = ExactStats::new(match f.kind {
                    Kind::Vector(n) => n,
                    _ => 1,
                });
                for (row, frame) in ctx.frames.iter().enumerate() {
                    let (values, selected) = numeric(f.source, frame, ctx, row);
                    let bad = |d: usize| {
                        Error::invalid(
                            &loaded.parquet_path,
                            format!(
                                "row {row}: `{}` dimension {d} is not a finite number",
                                f.key
                            ),
                        )
                    };
                    all.push(&values).map_err(bad)?;
                    if selected {
                        s.push(&values).map_err(bad)?;
                    }
                }
                if s.count() == 0 {
                    *s = all;
                }
            }
        }
        out.push(acc);
    }
    Ok(out)
}

/// LeRobot's JSON form of one feature's statistics: vectors per dimension, scalars `[x]`,
/// images `(3, 1, 1)` nested lists, `count` `[n]`; quantiles only when asked (v3).
fn stats_json(s: &FeatureStats, image: bool, quantiles: bool) -> Value {
    let shape = |v: &[f64]| -> Value {
        if image {
            json!(v.iter().map(|x| json!([[x]])).collect::<Vec<_>>())
        } else {
            json!(v)
        }
    };
    let mut out = Ordered::default();
    out.push("min", shape(&s.min));
    out.push("max", shape(&s.max));
    out.push("mean", shape(&s.mean));
    out.push("std", shape(&s.std));
    out.push("count", json!([s.count]));
    if quantiles {
        for (name, v) in [
            ("q01", &s.q01),
            ("q10", &s.q10),
            ("q50", &s.q50),
            ("q90", &s.q90),
            ("q99", &s.q99),
        ] {
            out.push(name, shape(v));
        }
    }
    json!(out)
}

fn stats_map(features: &[Feature], accs: &[Acc], quantiles: bool) -> Ordered<Value> {
    let mut out = Ordered::default();
    for (f, acc) in features.iter().zip(accs) {
        if let Some(s) = acc.finish() {
            out.push(f.key, stats_json(&s, f.kind == Kind::Image, quantiles));
        }
    }
    out
}

/// What the metadata files need of one written episode.
struct EpisodeRecord {
    index: usize,
    id: String,
    split: Split,
    length: u64,
    tasks: Vec<String>,
    from_index: i64,
    /// (start frame, end frame exclusive, subtask name).
    subtasks: Vec<(u32, u32, String)>,
    stats: Vec<Option<FeatureStats>>,
}

/// The task strings: 0 the dataset's task, then the subtask names.
fn task_strings(manifest: &DatasetManifest) -> Vec<String> {
    std::iter::once(manifest.task.clone())
        .chain(manifest.subtask_names.iter().cloned())
        .collect()
}

pub(crate) fn write(
    dataset_dir: &Path,
    manifest: &DatasetManifest,
    plan: &[PlannedEpisode],
    out: &Path,
    opts: &ExportOptions,
) -> Result<Vec<(String, u64)>> {
    let version = opts.format;
    let features = features(manifest, version);
    let (schema, hf_json) = data_schema(&features);
    let image_columns: Vec<String> = features
        .iter()
        .filter(|f| f.kind == Kind::Image)
        .flat_map(|f| [format!("{}.bytes", f.key)])
        .collect();
    let image_refs: Vec<&str> = image_columns.iter().map(String::as_str).collect();
    let props = parquet_props(&image_refs, vec![(HF_METADATA_KEY.into(), hf_json)]);
    let tasks = task_strings(manifest);
    let bar = gazeline_base::progress::bar(plan.len() as u64, "export", opts.progress);

    let mut global: Vec<Acc> = features.iter().map(Acc::new).collect();
    let mut records: Vec<EpisodeRecord> = Vec::with_capacity(plan.len());
    let mut next_index = 0i64;
    let mut make_batches = |p: &PlannedEpisode| -> Result<Vec<RecordBatch>> {
        let loaded = load_episode(dataset_dir, manifest, p, false)?;
        let ctx = RowContext {
            fps: manifest.fps,
            episode_index: p.index as i64,
            first_index: next_index,
            frames: &loaded.table.frames,
            encoding: loaded.table.meta.image_encoding,
        };
        let accs = episode_stats(&features, &loaded, &ctx)?;
        for (g, a) in global.iter_mut().zip(&accs) {
            g.absorb(a);
        }
        let n = ctx.frames.len();
        let mut batches = Vec::new();
        for start in (0..n).step_by(BATCH_ROWS) {
            let rows = start..(start + BATCH_ROWS).min(n);
            let columns = features
                .iter()
                .map(|f| column(f, &ctx, rows.clone()))
                .collect();
            batches.push(RecordBatch::try_new(schema.clone(), columns).map_err(|e| {
                Error::invalid(
                    &loaded.parquet_path,
                    format!("building LeRobot rows (a gazeline bug): {e}"),
                )
            })?);
        }
        let boundaries = &loaded.table.meta.subtasks;
        let subtasks = boundaries
            .iter()
            .enumerate()
            .map(|(i, b)| {
                let end = boundaries
                    .get(i + 1)
                    .map_or(n as u32, |next| next.start_frame);
                (b.start_frame, end, b.subtask.clone())
            })
            .collect::<Vec<_>>();
        // The dataset's task first (LeRobot's eval_split groups by it), then the subtasks
        // the frames point at, in task order.
        let mut used: Vec<i64> = ctx.frames.iter().map(task_index).collect();
        used.sort_unstable();
        used.dedup();
        let ep_tasks = std::iter::once(tasks[0].clone())
            .chain(
                used.iter()
                    .filter(|&&t| t > 0)
                    .filter_map(|&t| tasks.get(t as usize).cloned()),
            )
            .collect();
        records.push(EpisodeRecord {
            index: p.index,
            id: p.entry.id.clone(),
            split: p.split,
            length: n as u64,
            tasks: ep_tasks,
            from_index: next_index,
            subtasks,
            stats: accs.iter().map(Acc::finish).collect(),
        });
        next_index += n as i64;
        bar.inc(1);
        Ok(batches)
    };

    let estimate = |p: &PlannedEpisode| {
        std::fs::metadata(dataset_dir.join(&p.entry.parquet))
            .map(|m| m.len())
            .unwrap_or(0)
    };
    let files = match version {
        ExportFormat::LerobotV21 => write_rolling(
            out,
            |n| format!("data/chunk-{:03}/episode_{n:06}.parquet", n / CHUNKS_SIZE),
            plan,
            0,
            estimate,
            &schema,
            &props,
            &mut make_batches,
        )?,
        _ => write_rolling(
            out,
            |n| {
                format!(
                    "data/chunk-{:03}/file-{:03}.parquet",
                    n / CHUNKS_SIZE,
                    n % CHUNKS_SIZE
                )
            },
            plan,
            opts.data_file_size_mb * 1024 * 1024,
            estimate,
            &schema,
            &props,
            &mut make_batches,
        )?,
    };
    bar.finish_and_clear();
    let mut written: Vec<(String, u64)> = files
        .iter()
        .map(|f| (f.rel_path.clone(), f.bytes))
        .collect();

    let n_episodes = plan.len();
    let k_train = plan.iter().filter(|p| p.split == Split::Train).count();
    let mut splits = Ordered::default();
    splits.push("train", json!(format!("0:{k_train}")));
    if k_train < n_episodes {
        splits.push("val", json!(format!("{k_train}:{n_episodes}")));
    }
    let info_feats = info_features(&features, manifest);
    let total_frames = next_index;
    let mut info = Ordered::default();
    match version {
        ExportFormat::LerobotV21 => {
            info.push("codebase_version", json!("v2.1"));
            info.push("robot_type", json!(ROBOT_TYPE));
            info.push("total_episodes", json!(n_episodes));
            info.push("total_frames", json!(total_frames));
            info.push("total_tasks", json!(tasks.len()));
            info.push("total_videos", json!(0));
            info.push("total_chunks", json!(n_episodes.div_ceil(CHUNKS_SIZE)));
            info.push("chunks_size", json!(CHUNKS_SIZE));
            info.push("fps", json!(manifest.fps));
            info.push("splits", json!(splits));
            info.push(
                "data_path",
                json!("data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"),
            );
            info.push("video_path", Value::Null);
            info.push("features", json!(info_feats));
        }
        _ => {
            info.push("codebase_version", json!("v3.0"));
            info.push("robot_type", json!(ROBOT_TYPE));
            info.push("total_episodes", json!(n_episodes));
            info.push("total_frames", json!(total_frames));
            info.push("total_tasks", json!(tasks.len()));
            info.push("chunks_size", json!(CHUNKS_SIZE));
            info.push("data_files_size_in_mb", json!(opts.data_file_size_mb));
            info.push("video_files_size_in_mb", json!(200));
            info.push("fps", json!(manifest.fps));
            info.push("splits", json!(splits));
            info.push(
                "data_path",
                json!("data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"),
            );
            info.push("video_path", Value::Null);
            info.push("features", json!(info_feats));
        }
    }
    written.push(write_json(out, "meta/info.json", &info)?);
    let quantiles = version == ExportFormat::LerobotV3;
    // v3 reads stats.json; v2.1 aggregates episodes_stats.jsonl and ignores it (harmless, and
    // where openpi-style tools and the quantile normalizers find q01..q99).
    written.push(write_json(
        out,
        "meta/stats.json",
        &stats_map(&features, &global, true),
    )?);
    written.push(write_splits(out, &records, &splits)?);

    match version {
        ExportFormat::LerobotV21 => {
            let tasks_lines: Vec<Value> = tasks
                .iter()
                .enumerate()
                .map(|(i, t)| json!({"task_index": i, "task": t}))
                .collect();
            written.push(write_jsonl(out, "meta/tasks.jsonl", &tasks_lines)?);
            let episodes_lines: Vec<Value> = records
                .iter()
                .map(|r| json!({"episode_index": r.index, "tasks": r.tasks, "length": r.length}))
                .collect();
            written.push(write_jsonl(out, "meta/episodes.jsonl", &episodes_lines)?);
            let stats_lines: Vec<Value> = records
                .iter()
                .map(|r| {
                    let mut m = Ordered::default();
                    for (f, s) in features.iter().zip(&r.stats) {
                        if let Some(s) = s {
                            m.push(f.key, stats_json(s, f.kind == Kind::Image, false));
                        }
                    }
                    json!({"episode_index": r.index, "stats": m})
                })
                .collect();
            written.push(write_jsonl(out, "meta/episodes_stats.jsonl", &stats_lines)?);
        }
        _ => {
            written.push(write_tasks_parquet(out, &tasks)?);
            written.push(write_episodes_parquet(
                out,
                &features,
                &records,
                &files,
                manifest.fps,
                quantiles,
            )?);
        }
    }
    Ok(written)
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
fn write_splits(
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
fn write_tasks_parquet(out: &Path, tasks: &[String]) -> Result<(String, u64)> {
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
    .with_metadata(HashMap::from([("pandas".to_string(), pandas.clone())]));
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
        "meta/tasks.parquet",
        &batch,
        vec![("pandas".into(), pandas)],
    )
}

/// v3 `meta/episodes/chunk-000/file-000.parquet`: one row per episode in episode_index order
/// with where its rows are, its statistics (`stats/<feature>/<stat>`), and SARM-style subtask
/// lists; plus gazeline's `episode_id` and `split`.
fn write_episodes_parquet(
    out: &Path,
    features: &[Feature],
    records: &[EpisodeRecord],
    files: &[super::WrittenFile],
    fps: u32,
    quantiles: bool,
) -> Result<(String, u64)> {
    let mut location = vec![(0i64, 0i64); records.len()];
    for (file_no, f) in files.iter().enumerate() {
        for &i in &f.items {
            location[i] = (
                (file_no / CHUNKS_SIZE) as i64,
                (file_no % CHUNKS_SIZE) as i64,
            );
        }
    }
    let mut fields: Vec<Field> = Vec::new();
    let mut columns: Vec<ArrayRef> = Vec::new();
    let mut add = |name: &str, array: ArrayRef| {
        fields.push(Field::new(name, array.data_type().clone(), true));
        columns.push(array);
    };
    let ints = |f: &dyn Fn(usize, &EpisodeRecord) -> i64| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(
            records.iter().enumerate().map(|(i, r)| f(i, r)),
        ))
    };
    let strings = |f: &dyn Fn(&EpisodeRecord) -> Vec<String>| -> ArrayRef {
        let mut b = ListBuilder::new(StringBuilder::new());
        for r in records {
            for s in f(r) {
                b.values().append_value(s);
            }
            b.append(true);
        }
        Arc::new(b.finish())
    };
    let int_lists = |f: &dyn Fn(&EpisodeRecord) -> Vec<i64>| -> ArrayRef {
        let mut b = ListBuilder::new(Int64Builder::new());
        for r in records {
            for v in f(r) {
                b.values().append_value(v);
            }
            b.append(true);
        }
        Arc::new(b.finish())
    };
    let float_lists = |f: &dyn Fn(&EpisodeRecord) -> Vec<f64>| -> ArrayRef {
        let mut b = ListBuilder::new(Float64Builder::new());
        for r in records {
            for v in f(r) {
                b.values().append_value(v);
            }
            b.append(true);
        }
        Arc::new(b.finish())
    };
    add("episode_index", ints(&|_, r| r.index as i64));
    add("tasks", strings(&|r| r.tasks.clone()));
    add("length", ints(&|_, r| r.length as i64));
    add("data/chunk_index", ints(&|i, _| location[i].0));
    add("data/file_index", ints(&|i, _| location[i].1));
    add("dataset_from_index", ints(&|_, r| r.from_index));
    add(
        "dataset_to_index",
        ints(&|_, r| r.from_index + r.length as i64),
    );
    let mut stat_names: Vec<&str> = STAT_NAMES.to_vec();
    if quantiles {
        stat_names.extend(QUANTILE_NAMES);
    }
    for (fi, f) in features.iter().enumerate() {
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
        for name in &stat_names {
            let col_name = format!("stats/{}/{name}", f.key);
            if f.kind == Kind::Image {
                let mut b =
                    ListBuilder::new(ListBuilder::new(ListBuilder::new(Float64Builder::new())));
                for r in records {
                    if let Some(Some(s)) = r.stats.get(fi) {
                        for v in get(s, name) {
                            b.values().values().values().append_value(v);
                            b.values().values().append(true);
                            b.values().append(true);
                        }
                    }
                    b.append(true);
                }
                add(&col_name, Arc::new(b.finish()));
            } else {
                add(
                    &col_name,
                    float_lists(&|r| {
                        r.stats
                            .get(fi)
                            .and_then(|s| s.as_ref())
                            .map(|s| get(s, name))
                            .unwrap_or_default()
                    }),
                );
            }
        }
        add(
            &format!("stats/{}/count", f.key),
            int_lists(&|r| {
                r.stats
                    .get(fi)
                    .and_then(|s| s.as_ref())
                    .map(|s| vec![s.count as i64])
                    .unwrap_or_default()
            }),
        );
    }
    add("meta/episodes/chunk_index", ints(&|_, _| 0));
    add("meta/episodes/file_index", ints(&|_, _| 0));
    let fps = f64::from(fps);
    add(
        "subtask_names",
        strings(&|r| r.subtasks.iter().map(|s| s.2.clone()).collect()),
    );
    add(
        "subtask_start_frames",
        int_lists(&|r| r.subtasks.iter().map(|s| i64::from(s.0)).collect()),
    );
    add(
        "subtask_end_frames",
        int_lists(&|r| r.subtasks.iter().map(|s| i64::from(s.1)).collect()),
    );
    add(
        "subtask_start_times",
        float_lists(&|r| r.subtasks.iter().map(|s| f64::from(s.0) / fps).collect()),
    );
    add(
        "subtask_end_times",
        float_lists(&|r| r.subtasks.iter().map(|s| f64::from(s.1) / fps).collect()),
    );
    add(
        "episode_id",
        Arc::new(StringArray::from_iter_values(
            records.iter().map(|r| r.id.as_str()),
        )),
    );
    add(
        "split",
        Arc::new(StringArray::from_iter_values(
            records.iter().map(|r| r.split.as_str()),
        )),
    );
    let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), columns)
        .map_err(|e| Error::Usage(format!("building meta/episodes (a gazeline bug): {e}")))?;
    write_parquet(
        out,
        "meta/episodes/chunk-000/file-000.parquet",
        &batch,
        Vec::new(),
    )
}
