//! LeRobot datasets with camera frames as `image` features (the stored JPEG/PNG bytes in
//! `struct<bytes: binary, path: string>`, no video): v3.0 for lerobot >= 0.4 and v2.1 for
//! lerobot 0.3.x, openpi and GR00T's flavour. The rules are those LeRobot's loaders apply:
//! every column declared in `info.json` and every declared non-video feature a column of the
//! exact Arrow type (an extra column fails the load), vectors as `fixed_size_list<float32>`,
//! v2.1's `huggingface` schema metadata with datasets-3.6 `Sequence` features, v3's
//! `tasks.parquet` with `task` as its pandas index, timestamps on the fps grid (v2.1 refuses a
//! step off 1/fps by more than 1e-4 s), no `/` in feature names and no `image` in non-image
//! ones, and statistics for every feature (images per channel, shaped (3, 1, 1)).
//!
//! Features (`info.json`), in column order:
//! - `observation.images.left|right` (image, `[H, W, 3]`), `observation.state` and `action`
//!   (float32 `[10]`, names declared): what policies take.
//! - `gaze.left_px`, `gaze.valid` (and the right eye's when the dataset has it),
//!   `aux.action_is_pad`, the raw clock times and the stale flags `aux.*`: outside `observation.*`/`action*`,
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

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Float64Array,
    Float64Builder, Int64Array, Int64Builder, ListBuilder, StringArray, StringBuilder, StructArray,
};
use arrow::datatypes::{DataType, Field, Fields, Schema, SchemaRef};
use arrow::record_batch::RecordBatch;
use serde::de::IgnoredAny;
use serde::Deserialize;
use serde_json::{json, Value};

use super::stats::{ExactStats, PixelStats};
use super::{
    load_episode, parquet_props, read_json, write_json, write_rolling, ExportFormat, ExportOptions,
    LoadedEpisode, Ordered, PlannedEpisode, WrittenFile,
};
use crate::dataset::{DatasetManifest, Split};
use crate::frame_table::{GAZE_NAMES, STATE_DIM};
use gazeline_base::error::{Error, Result};
use gazeline_base::fsutil::write_atomic;
use gazeline_base::stats::FeatureStats;
use gazeline_session::episode::{Frame, STATE_NAMES};
use gazeline_session::ImageEncoding;

/// `robot_type` in `info.json`.
pub const ROBOT_TYPE: &str = "ur5";
/// v2.1: episodes per chunk folder; v3.0: files per chunk folder.
pub const CHUNKS_SIZE: usize = 1000;
/// The folder of the data files (`data/chunk-NNN/...`).
pub const DATA_DIR: &str = "data";
/// The folder of the metadata files.
pub const META_DIR: &str = "meta";
/// The dataset's declaration: version, counts, fps, splits, features.
pub const INFO_FILE: &str = "meta/info.json";
/// Statistics over all episodes (v3 reads it; v2.1 aggregates `episodes_stats.jsonl`).
pub const STATS_FILE: &str = "meta/stats.json";
/// The side file with the episode lists of each split.
pub const SPLITS_FILE: &str = "meta/splits.json";
/// v2.1: one line per task.
pub const TASKS_JSONL_FILE: &str = "meta/tasks.jsonl";
/// v2.1: one line per episode (index, tasks, length).
pub const EPISODES_JSONL_FILE: &str = "meta/episodes.jsonl";
/// v2.1: one line per episode with its statistics.
pub const EPISODES_STATS_JSONL_FILE: &str = "meta/episodes_stats.jsonl";
/// v3: the tasks, `task` the pandas index.
pub const TASKS_PARQUET_FILE: &str = "meta/tasks.parquet";
/// v3: one row per episode: where its rows are, its statistics, its subtasks.
pub const EPISODES_PARQUET_FILE: &str = "meta/episodes/chunk-000/file-000.parquet";
/// The schema-metadata key of pandas' own metadata (v3 `tasks.parquet`).
pub const PANDAS_METADATA_KEY: &str = "pandas";
/// Schema-metadata key Hugging Face `datasets` reads the features from.
pub const HF_METADATA_KEY: &str = "huggingface";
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
    CameraFrameAge,
    CameraStale,
    StateAge,
    StateStale,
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
        f(
            "aux.camera_frame_age_s",
            Source::CameraFrameAge,
            Kind::F64,
            None,
        ),
        f("aux.camera_stale", Source::CameraStale, Kind::Bool, None),
        f("aux.state_age_s", Source::StateAge, Kind::F64, None),
        f("aux.state_stale", Source::StateStale, Kind::Bool, None),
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
        Source::CameraFrameAge => (vec![f.camera_frame_age_s], true),
        Source::CameraStale => (vec![b(f.camera_stale)], true),
        Source::StateAge => (vec![f.state_age_s], true),
        Source::StateStale => (vec![b(f.state_stale)], true),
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
        (Source::CameraFrameAge, _) => Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.camera_frame_age_s),
        )),
        (Source::StateAge, _) => Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.state_age_s),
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
) -> Result<(Vec<(String, u64)>, Vec<(String, PixelStats)>)> {
    let version = opts.format;
    let features = features(manifest, version);
    let tasks = task_strings(manifest);
    let data = write_data(dataset_dir, manifest, plan, out, opts, &features, &tasks)?;
    let mut written: Vec<(String, u64)> = data
        .files
        .iter()
        .map(|f| (f.rel_path.clone(), f.bytes))
        .collect();

    let splits = split_ranges(plan);
    let info = info_json(
        version,
        manifest,
        opts,
        InfoCounts {
            episodes: plan.len(),
            frames: data.total_frames,
            tasks: tasks.len(),
        },
        &splits,
        info_features(&features, manifest),
    );
    written.push(write_json(out, INFO_FILE, &info)?);
    // v3 reads stats.json; v2.1 aggregates episodes_stats.jsonl and ignores it (harmless, and
    // where openpi-style tools and the quantile normalizers find q01..q99).
    written.push(write_json(
        out,
        STATS_FILE,
        &stats_map(&features, &data.global, true),
    )?);
    written.push(write_splits(out, &data.records, &splits)?);

    match version {
        ExportFormat::LerobotV21 => {
            written.extend(write_v21_meta(out, &features, &tasks, &data.records)?);
        }
        _ => {
            written.push(write_tasks_parquet(out, &tasks)?);
            written.push(write_episodes_parquet(
                out,
                &features,
                &data.records,
                &data.files,
                manifest.fps,
                version == ExportFormat::LerobotV3,
            )?);
        }
    }
    // The image features' pixel histograms over all episodes, for `export::merge`.
    let pixels = (features.iter().zip(&data.global))
        .filter_map(|(f, a)| match a {
            Acc::Pixels(p) => Some((f.key.to_string(), p.clone())),
            Acc::Numeric(_) => None,
        })
        .collect();
    Ok((written, pixels))
}

/// What writing the data files leaves for the metadata.
struct DataFiles {
    files: Vec<WrittenFile>,
    records: Vec<EpisodeRecord>,
    /// Every feature's statistics over all episodes.
    global: Vec<Acc>,
    total_frames: i64,
}

/// The data files, `data/chunk-NNN/...` in the version's layout: v2.1 one file per episode,
/// v3 files of up to `data_file_size_mb`; episodes in plan order, `index` contiguous.
fn write_data(
    dataset_dir: &Path,
    manifest: &DatasetManifest,
    plan: &[PlannedEpisode],
    out: &Path,
    opts: &ExportOptions,
    features: &[Feature],
    tasks: &[String],
) -> Result<DataFiles> {
    let (schema, hf_json) = data_schema(features);
    let image_columns: Vec<String> = features
        .iter()
        .filter(|f| f.kind == Kind::Image)
        .flat_map(|f| [format!("{}.bytes", f.key)])
        .collect();
    let image_refs: Vec<&str> = image_columns.iter().map(String::as_str).collect();
    let props = parquet_props(&image_refs, vec![(HF_METADATA_KEY.into(), hf_json)]);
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
        let accs = episode_stats(features, &loaded, &ctx)?;
        for (g, a) in global.iter_mut().zip(&accs) {
            g.absorb(a);
        }
        let batches = episode_batches(&schema, features, &ctx, &loaded.parquet_path)?;
        records.push(episode_record(p, &loaded, &ctx, tasks, &accs));
        next_index += ctx.frames.len() as i64;
        bar.inc(1);
        Ok(batches)
    };

    let estimate = |p: &PlannedEpisode| {
        std::fs::metadata(dataset_dir.join(&p.entry.parquet))
            .map(|m| m.len())
            .unwrap_or(0)
    };
    let files = match opts.format {
        ExportFormat::LerobotV21 => write_rolling(
            out,
            |n| {
                format!(
                    "{DATA_DIR}/chunk-{:03}/episode_{n:06}.parquet",
                    n / CHUNKS_SIZE
                )
            },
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
                    "{DATA_DIR}/chunk-{:03}/file-{:03}.parquet",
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
    Ok(DataFiles {
        files,
        records,
        global,
        total_frames: next_index,
    })
}

/// One episode's rows in batches of [`BATCH_ROWS`].
fn episode_batches(
    schema: &SchemaRef,
    features: &[Feature],
    ctx: &RowContext,
    parquet_path: &Path,
) -> Result<Vec<RecordBatch>> {
    let n = ctx.frames.len();
    let mut batches = Vec::new();
    for start in (0..n).step_by(BATCH_ROWS) {
        let rows = start..(start + BATCH_ROWS).min(n);
        let columns = features
            .iter()
            .map(|f| column(f, ctx, rows.clone()))
            .collect();
        batches.push(RecordBatch::try_new(schema.clone(), columns).map_err(|e| {
            Error::invalid(
                parquet_path,
                format!("building LeRobot rows (a gazeline bug): {e}"),
            )
        })?);
    }
    Ok(batches)
}

/// What the metadata files keep of a written episode: its subtask spans, its tasks (the
/// dataset's task first, LeRobot's eval_split groups by it, then the subtasks its frames
/// point at, in task order) and its statistics.
fn episode_record(
    p: &PlannedEpisode,
    loaded: &LoadedEpisode,
    ctx: &RowContext,
    tasks: &[String],
    accs: &[Acc],
) -> EpisodeRecord {
    let n = ctx.frames.len();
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
    EpisodeRecord {
        index: p.index,
        id: p.entry.id.clone(),
        split: p.split,
        length: n as u64,
        tasks: ep_tasks,
        from_index: ctx.first_index,
        subtasks,
        stats: accs.iter().map(Acc::finish).collect(),
    }
}

/// `splits` of `info.json`: train episodes `0:K`, val `K:N` (plan order is train first).
fn split_ranges(plan: &[PlannedEpisode]) -> Ordered<Value> {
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
struct InfoCounts {
    episodes: usize,
    frames: i64,
    tasks: usize,
}

/// `meta/info.json` in the version's key order.
fn info_json(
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
            info.push("total_videos", json!(0));
            info.push("total_chunks", json!(n.episodes.div_ceil(CHUNKS_SIZE)));
            info.push("chunks_size", json!(CHUNKS_SIZE));
            info.push("fps", json!(manifest.fps));
            info.push("splits", json!(splits));
            info.push(
                "data_path",
                json!("data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"),
            );
            info.push("video_path", Value::Null);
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
            info.push("video_files_size_in_mb", json!(200));
            info.push("fps", json!(manifest.fps));
            info.push("splits", json!(splits));
            info.push(
                "data_path",
                json!("data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"),
            );
            info.push("video_path", Value::Null);
            info.push("features", json!(features));
        }
    }
    info
}

/// v2.1's line files: `tasks.jsonl`, `episodes.jsonl`, `episodes_stats.jsonl`.
fn write_v21_meta(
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
                    m.push(f.key, stats_json(s, f.kind == Kind::Image, false));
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
fn write_episodes_parquet(
    out: &Path,
    features: &[Feature],
    records: &[EpisodeRecord],
    files: &[WrittenFile],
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
        for name in &stat_names {
            let values =
                |r: &EpisodeRecord| stats_of(r, fi).map(|s| get(s, name)).unwrap_or_default();
            let array = if f.kind == Kind::Image {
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

// ---------------------------------------------------------------------------------------------
// Reading back: the parts of a LeRobot dataset's metadata that `verify` and `inspect` check,
// from any LeRobot dataset (gazeline's or not): unknown keys are ignored, absent ones `None`.

/// `meta/info.json`, as far as gazeline reads it back.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Info {
    pub codebase_version: Option<String>,
    pub fps: Option<f64>,
    pub total_episodes: Option<u64>,
    pub total_frames: Option<u64>,
    /// Split name -> `"start:end"` episode range, in file order.
    pub splits: Option<Ordered<String>>,
    /// By name (sorted).
    #[serde(default)]
    pub features: BTreeMap<String, InfoFeature>,
}

/// One feature of `info.json`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct InfoFeature {
    /// `image`, `video`, `float32`, ...
    pub dtype: Option<String>,
}

/// Read `meta/info.json` (the path of the file).
pub fn read_info(path: &Path) -> Result<Info> {
    read_json(path, "a LeRobot meta/info.json")
}

/// Only `codebase_version` of `info.json`, `None` when it does not read: how a LeRobot folder
/// is recognised, even with an `info.json` damaged elsewhere.
pub(crate) fn read_codebase_version(path: &Path) -> Option<String> {
    #[derive(Deserialize)]
    struct VersionOnly {
        codebase_version: String,
    }
    let text = std::fs::read_to_string(path).ok()?;
    serde_json::from_str::<VersionOnly>(&text)
        .ok()
        .map(|v| v.codebase_version)
}

/// The feature names `meta/stats.json` has entries for.
pub fn read_stats_keys(path: &Path) -> Result<std::collections::BTreeSet<String>> {
    let stats: BTreeMap<String, IgnoredAny> = read_json(path, "a LeRobot meta/stats.json")?;
    Ok(stats.into_keys().collect())
}

/// One line of v2.1 `meta/tasks.jsonl`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct TaskLine {
    pub task: Option<String>,
}

/// One line of v2.1 `meta/episodes.jsonl`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct EpisodeLine {
    pub episode_index: Option<i64>,
    pub length: Option<u64>,
}

/// The non-blank lines of a `.jsonl` file's text, each read as `T` (or why not).
pub fn jsonl_lines<'a, T: serde::de::DeserializeOwned + 'a>(
    text: &'a str,
) -> impl Iterator<Item = serde_json::Result<T>> + 'a {
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(serde_json::from_str)
}

/// The [`PANDAS_METADATA_KEY`] schema metadata of v3 `tasks.parquet`, as far as gazeline reads it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct PandasMeta {
    #[serde(default)]
    index_columns: Vec<IndexColumn>,
}

/// pandas names an index column by its name, or describes a range index with an object.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
enum IndexColumn {
    Name(String),
    Other(IgnoredAny),
}

impl PandasMeta {
    /// Parse the metadata's JSON text; `None` when it is not the pandas metadata object.
    pub fn parse(text: &str) -> Option<PandasMeta> {
        serde_json::from_str(text).ok()
    }

    /// The columns that make the DataFrame index, by name.
    pub fn index_columns(&self) -> Vec<String> {
        self.index_columns
            .iter()
            .filter_map(|c| match c {
                IndexColumn::Name(n) => Some(n.clone()),
                IndexColumn::Other(_) => None,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn info_reads_back_what_the_writer_declares() {
        let tmp = tempfile::tempdir().unwrap();
        let mut splits = Ordered::default();
        splits.push("train", json!("0:2"));
        splits.push("val", json!("2:3"));
        let mut features = Ordered::default();
        features.push(
            "timestamp",
            json!({"dtype": "float32", "shape": [1], "names": null}),
        );
        features.push(
            "observation.images.left",
            json!({"dtype": "image", "shape": [2, 2, 3]}),
        );
        let mut info = Ordered::default();
        info.push("codebase_version", json!("v3.0"));
        info.push("total_episodes", json!(3));
        info.push("total_frames", json!(30));
        info.push("fps", json!(5));
        info.push("splits", json!(splits));
        info.push("features", json!(features));
        write_json(tmp.path(), INFO_FILE, &info).unwrap();
        let path = tmp.path().join(INFO_FILE);
        let read = read_info(&path).unwrap();
        assert_eq!(read.codebase_version.as_deref(), Some("v3.0"));
        assert_eq!(
            (read.total_episodes, read.total_frames, read.fps),
            (Some(3), Some(30), Some(5.0))
        );
        let ranges: Vec<(&str, &str)> = read
            .splits
            .as_ref()
            .unwrap()
            .iter()
            .map(|(k, v)| (k, v.as_str()))
            .collect();
        assert_eq!(ranges, [("train", "0:2"), ("val", "2:3")]);
        // By name, sorted.
        let names: Vec<&str> = read.features.keys().map(String::as_str).collect();
        assert_eq!(names, ["observation.images.left", "timestamp"]);
        assert_eq!(read.features["timestamp"].dtype.as_deref(), Some("float32"));
        assert_eq!(read_codebase_version(&path).as_deref(), Some("v3.0"));
    }

    #[test]
    fn malformed_metadata_names_the_file() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("info.json");
        std::fs::write(
            &path,
            "{\n  \"codebase_version\": \"v2.1\",\n  \"total_frames\": \"many\"\n}\n",
        )
        .unwrap();
        let err = read_info(&path).unwrap_err().to_string();
        assert!(err.starts_with(&format!("{}:3:", path.display())), "{err}");
        assert!(err.contains("expected a LeRobot meta/info.json"), "{err}");
        // The version alone still reads: the folder is recognised.
        assert_eq!(read_codebase_version(&path).as_deref(), Some("v2.1"));

        let stats = tmp.path().join("stats.json");
        std::fs::write(&stats, "[1, 2]\n").unwrap();
        let err = read_stats_keys(&stats).unwrap_err().to_string();
        assert!(err.starts_with(&format!("{}:1:", stats.display())), "{err}");
        std::fs::write(&stats, "{\"action\": {\"min\": [0]}, \"index\": 3}\n").unwrap();
        let keys: Vec<String> = read_stats_keys(&stats).unwrap().into_iter().collect();
        assert_eq!(keys, ["action", "index"]);
    }

    #[test]
    fn line_files_and_pandas_metadata() {
        let text = "{\"episode_index\": 0, \"length\": 7}\n\n{\"episode_index\": 1}\nnot json\n";
        let lines: Vec<serde_json::Result<EpisodeLine>> = jsonl_lines(text).collect();
        assert_eq!(lines.len(), 3);
        let first = lines[0].as_ref().unwrap();
        assert_eq!((first.episode_index, first.length), (Some(0), Some(7)));
        assert_eq!(lines[1].as_ref().unwrap().length, None);
        assert!(lines[2].is_err());

        let pandas = PandasMeta::parse(
            "{\"index_columns\": [{\"kind\": \"range\"}, \"task\"], \"columns\": []}",
        )
        .unwrap();
        assert_eq!(pandas.index_columns(), ["task"]);
        assert!(PandasMeta::parse("{}").unwrap().index_columns().is_empty());
        assert_eq!(PandasMeta::parse("{\"index_columns\": 3}"), None);
    }
}
