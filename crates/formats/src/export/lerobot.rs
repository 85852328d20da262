//! LeRobot datasets, v3.0 for lerobot >= 0.4 and v2.1 for lerobot 0.3.x, openpi and GR00T's
//! flavour, with camera frames as `image` features (the stored JPEG/PNG bytes in
//! `struct<bytes: binary, path: string>`) or, with `--video`, as `video` features (MP4 files
//! beside the data, written by [`super::video`]). The rules are those LeRobot's loaders apply:
//! every column declared in `info.json` and every declared non-video feature a column of the
//! exact Arrow type (an extra column fails the load), vectors as `fixed_size_list<float32>`,
//! v2.1's `huggingface` schema metadata with datasets-3.6 `Sequence` features, v3's
//! `tasks.parquet` with `task` as its pandas index, timestamps on the fps grid (v2.1 refuses a
//! step off 1/fps by more than 1e-4 s), no `/` in feature names and no `image` in non-image
//! ones, and statistics for every feature (images per channel, shaped (3, 1, 1)).
//!
//! Features (`info.json`), in column order:
//! - `observation.images.left|right` (image or video, `[H, W, 3]`), `observation.state` and
//!   `action` (float32 `[10]`, names declared): what policies take.
//! - `gaze.left_px`, `gaze.left_norm`, `gaze.valid` (and the right eye's when the dataset has
//!   it), `aux.action_is_pad`, the raw clock times and the stale flags `aux.*`: outside
//!   `observation.*`/`action*`, so LeRobot policies never take them as inputs. Invalid gaze is
//!   written as (0, 0) with `gaze.valid = false` (LeRobot columns cannot be null). With
//!   [`GazeNames::AvAloha`] the gaze is `left_eye`/`right_eye` instead, the AV-ALOHA layout.
//! - Subtasks: `language_persistent`/`language_events` for lerobot >= 0.6, else
//!   `annotation.human.subtask` (GR00T style, an index into the tasks).
//! - The five required columns: `timestamp` (float32 = frame_index / fps), `frame_index`,
//!   `episode_index`, `index`, `task_index`, contiguous across the dataset.
//!
//! Tasks: each episode's task is its instruction (`session.toml`), or the dataset's task name
//! when it has none; every frame's `task_index` points at it, so `ds[i]["task"]` is the
//! sentence a language-conditioned policy trains on. For releases without language columns
//! the subtask names follow the instructions in the task list, for `annotation.human.subtask`
//! to point at. Statistics are exact over all episodes (as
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
use super::video::{CameraVideo, VideoLayout, VideoLocation};
use super::{
    load_episode, parquet_props, read_json, write_json, write_rolling, ExportFormat, ExportOptions,
    GazeNames, LerobotRelease, LoadedEpisode, Ordered, PlannedEpisode, WrittenFile,
};
use crate::dataset::{DatasetManifest, Split};
use crate::frame_table::{GAZE_NAMES, STATE_DIM};
use gazeline_base::error::{Error, Result};
use gazeline_base::fsutil::write_atomic;
use gazeline_base::stats::FeatureStats;
use gazeline_base::video::{EncodeSettings, VideoCodec};
use gazeline_session::episode::{Frame, STATE_NAMES};
use gazeline_session::ImageEncoding;

/// `robot_type` in `info.json`.
pub const ROBOT_TYPE: &str = "ur5";
/// v2.1: episodes per chunk folder; v3.0: files per chunk folder.
pub const CHUNKS_SIZE: usize = 1000;
/// The folder of the data files (`data/chunk-NNN/...`).
pub const DATA_DIR: &str = "data";
/// The folder of the video files (`--video`).
pub const VIDEOS_DIR: &str = "videos";
/// gazeline's side file: the dataset's task name, the release targeted, the gaze layout, and
/// the video settings with the pixel error they gave.
pub const GAZELINE_FILE: &str = "meta/gazeline.json";
/// LeRobot's column of subtask, plan and memory rows, repeated on every frame of an episode.
pub const LANGUAGE_PERSISTENT: &str = "language_persistent";
/// LeRobot's column of rows that happen at one frame (none from gazeline).
pub const LANGUAGE_EVENTS: &str = "language_events";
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
/// Names of a normalized gaze point's two values.
const NORM_NAMES: [&str; 2] = ["x_norm", "y_norm"];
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
    GazeLeftNorm,
    GazeRightNorm,
    /// AV-ALOHA: normalized, filled across invalid frames.
    EyeLeft,
    EyeRight,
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
    LanguagePersistent,
    LanguageEvents,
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
    /// A camera as MP4 files: declared in `info.json`, not a column.
    Video,
    /// `language_persistent` (rows with a timestamp) / `language_events` (without): lists of
    /// rows, no statistics.
    Language {
        persistent: bool,
    },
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
    /// A camera, stored as images or video: statistics per channel.
    fn is_camera(self) -> bool {
        matches!(self, Kind::Image | Kind::Video)
    }

    fn dtype(self) -> &'static str {
        match self {
            Kind::Image => "image",
            Kind::Video => "video",
            Kind::Language { .. } => "language",
            Kind::Vector(_) | Kind::F32 => "float32",
            Kind::F64 => "float64",
            Kind::I64 => "int64",
            Kind::Bool => "bool",
        }
    }

    fn arrow(self) -> DataType {
        match self {
            Kind::Image => DataType::Struct(image_fields()),
            // Never a column; declared for completeness.
            Kind::Video => DataType::Null,
            Kind::Language { persistent } => DataType::List(Arc::new(Field::new_list_field(
                DataType::Struct(language_row_fields(persistent)),
                true,
            ))),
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
            Kind::Video => Value::Null,
            Kind::Language { persistent } => {
                json!({"feature": language_row_hf(persistent), "_type": "List"})
            }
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

/// LeRobot's language row: `role`, `content`, `style`, `timestamp` (persistent rows only),
/// `camera`, `tool_calls` (a list of JSON values, Arrow's `arrow.json` extension type).
fn language_row_fields(with_timestamp: bool) -> Fields {
    let json_item = Field::new_list_field(DataType::Utf8, true).with_metadata(HashMap::from([
        ("ARROW:extension:name".to_string(), "arrow.json".to_string()),
        ("ARROW:extension:metadata".to_string(), String::new()),
    ]));
    let mut f = vec![
        Field::new("role", DataType::Utf8, false),
        Field::new("content", DataType::Utf8, true),
        Field::new("style", DataType::Utf8, true),
    ];
    if with_timestamp {
        f.push(Field::new("timestamp", DataType::Float32, false));
    }
    f.push(Field::new("camera", DataType::Utf8, true));
    f.push(Field::new(
        "tool_calls",
        DataType::List(Arc::new(json_item)),
        true,
    ));
    Fields::from(f)
}

fn language_row_hf(with_timestamp: bool) -> Value {
    let v = |t: &str| json!({"dtype": t, "_type": "Value"});
    let mut m = Ordered::default();
    m.push("role", v("string"));
    m.push("content", v("string"));
    m.push("style", v("string"));
    if with_timestamp {
        m.push("timestamp", v("float32"));
    }
    m.push("camera", v("string"));
    m.push(
        "tool_calls",
        json!({"feature": {"_type": "Json"}, "_type": "List"}),
    );
    json!(m)
}

/// Hugging Face `Image` storage: `struct<bytes: binary, path: string>`, in that order.
fn image_fields() -> Fields {
    Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ])
}

/// What decides the features of an export.
#[derive(Debug, Clone, Copy)]
struct Layout {
    version: ExportFormat,
    release: LerobotRelease,
    video: bool,
    gaze: GazeNames,
    right_gaze: bool,
}

impl Layout {
    fn of(manifest: &DatasetManifest, opts: &ExportOptions) -> Layout {
        Layout {
            version: opts.format,
            release: opts.lerobot_release,
            video: opts.video.is_some(),
            gaze: opts.gaze_names,
            right_gaze: manifest
                .stats
                .contains_key(crate::frame_table::col::GAZE_RIGHT_PX),
        }
    }

    /// Subtasks as language rows (lerobot >= 0.6, v3), else as `annotation.human.subtask`.
    fn language_columns(self) -> bool {
        self.version == ExportFormat::LerobotV3 && self.release.has_language_columns()
    }
}

/// Gaze in [-1, 1] of the eye's image: `2 x / W - 1`, `2 y / H - 1` (AV-ALOHA's formula).
fn normalize(px: [f32; 2], width: u32, height: u32) -> [f32; 2] {
    [
        (2.0 * f64::from(px[0]) / f64::from(width) - 1.0) as f32,
        (2.0 * f64::from(px[1]) / f64::from(height) - 1.0) as f32,
    ]
}

/// One eye's normalized gaze on every frame, filled across invalid frames as AV-ALOHA's
/// recorder fills between eye samples: linearly between the valid frames around a gap, held
/// before the first and after the last, the image centre (0, 0) when none is valid.
fn filled_eye(values: &[Option<[f32; 2]>]) -> Vec<[f32; 2]> {
    let valid: Vec<(usize, [f32; 2])> = values
        .iter()
        .enumerate()
        .filter_map(|(i, v)| v.map(|v| (i, v)))
        .collect();
    if valid.is_empty() {
        return vec![[0.0; 2]; values.len()];
    }
    let mut out = Vec::with_capacity(values.len());
    let mut k = 0usize;
    for i in 0..values.len() {
        while k + 1 < valid.len() && valid[k + 1].0 <= i {
            k += 1;
        }
        let (i0, v0) = valid[k];
        let v = if i <= i0 || k + 1 == valid.len() {
            v0
        } else {
            let (i1, v1) = valid[k + 1];
            let t = (i - i0) as f64 / (i1 - i0) as f64;
            [0, 1].map(|d| (f64::from(v0[d]) + t * (f64::from(v1[d]) - f64::from(v0[d]))) as f32)
        };
        out.push(v);
    }
    out
}

fn features(layout: Layout) -> Vec<Feature> {
    let names = |n: &[&str]| Some(json!(n));
    let image_names = names(&["height", "width", "channels"]);
    let f = |key, source, kind, names| Feature {
        key,
        source,
        kind,
        names,
    };
    let camera = if layout.video {
        Kind::Video
    } else {
        Kind::Image
    };
    let av = layout.gaze == GazeNames::AvAloha;
    let (left_key, right_key) = if av {
        (
            "observation.images.zed_cam_left",
            "observation.images.zed_cam_right",
        )
    } else {
        ("observation.images.left", "observation.images.right")
    };
    let right_gaze = layout.right_gaze;
    let mut out = vec![
        f(left_key, Source::ImageLeft, camera, image_names.clone()),
        f(right_key, Source::ImageRight, camera, image_names),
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
    ];
    if av {
        // Their layout: both eyes always, names null; validity and pixels kept under aux.
        out.extend([
            f("left_eye", Source::EyeLeft, Kind::Vector(2), None),
            f("right_eye", Source::EyeRight, Kind::Vector(2), None),
            f(
                "aux.gaze_left_px",
                Source::GazeLeft,
                Kind::Vector(2),
                names(&GAZE_NAMES),
            ),
            f("aux.gaze_valid", Source::GazeValid, Kind::Bool, None),
        ]);
        if right_gaze {
            out.extend([
                f(
                    "aux.gaze_right_px",
                    Source::GazeRight,
                    Kind::Vector(2),
                    names(&GAZE_NAMES),
                ),
                f(
                    "aux.gaze_right_valid",
                    Source::GazeRightValid,
                    Kind::Bool,
                    None,
                ),
            ]);
        }
    } else {
        out.extend([
            f(
                "gaze.left_px",
                Source::GazeLeft,
                Kind::Vector(2),
                names(&GAZE_NAMES),
            ),
            f(
                "gaze.left_norm",
                Source::GazeLeftNorm,
                Kind::Vector(2),
                names(&NORM_NAMES),
            ),
        ]);
        if right_gaze {
            out.extend([
                f(
                    "gaze.right_px",
                    Source::GazeRight,
                    Kind::Vector(2),
                    names(&GAZE_NAMES),
                ),
                f(
                    "gaze.right_norm",
                    Source::GazeRightNorm,
                    Kind::Vector(2),
                    names(&NORM_NAMES),
                ),
            ]);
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
    if layout.language_columns() {
        out.push(f(
            LANGUAGE_PERSISTENT,
            Source::LanguagePersistent,
            Kind::Language { persistent: true },
            None,
        ));
        out.push(f(
            LANGUAGE_EVENTS,
            Source::LanguageEvents,
            Kind::Language { persistent: false },
            None,
        ));
    } else {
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

fn info_features(
    features: &[Feature],
    manifest: &DatasetManifest,
    layout: Layout,
    video: Option<&EncodeSettings>,
) -> Ordered<Value> {
    let mut out = Ordered::default();
    for f in features {
        let shape = match f.kind {
            Kind::Image | Kind::Video => json!([manifest.height_px, manifest.width_px, 3]),
            Kind::Vector(n) => json!([n]),
            _ => json!([1]),
        };
        let mut m = Ordered::default();
        m.push("dtype", json!(f.kind.dtype()));
        m.push("shape", shape);
        m.push("names", json!(f.names));
        if let (Kind::Video, Some(v)) = (f.kind, video) {
            m.push("info", json!(video_info(manifest, layout, v)));
        }
        out.push(f.key, json!(m));
    }
    out
}

/// A video feature's `info`, as the targeted release's own `get_video_info` writes it: the
/// stream's size, codec, pixel format, rate and channels, and since 0.6 the encoder settings
/// (`video.g`, `video.crf`, ...) that its re-encoding and aggregation read back.
fn video_info(manifest: &DatasetManifest, layout: Layout, v: &EncodeSettings) -> Ordered<Value> {
    let mut i = Ordered::default();
    let depth_key = if layout.release.has_language_columns() {
        "is_depth_map"
    } else {
        "video.is_depth_map"
    };
    if layout.version == ExportFormat::LerobotV21 {
        i.push("video.fps", json!(manifest.fps));
        i.push("video.height", json!(manifest.height_px));
        i.push("video.width", json!(manifest.width_px));
        i.push("video.channels", json!(3));
        i.push("video.codec", json!(v.codec.name()));
        i.push("video.pix_fmt", json!(v.pix_fmt));
        i.push(depth_key, json!(false));
        i.push("has_audio", json!(false));
        return i;
    }
    i.push("video.height", json!(manifest.height_px));
    i.push("video.width", json!(manifest.width_px));
    i.push("video.codec", json!(v.codec.name()));
    i.push("video.pix_fmt", json!(v.pix_fmt));
    if !layout.release.has_language_columns() {
        i.push(depth_key, json!(false));
    }
    i.push("video.fps", json!(manifest.fps));
    i.push("video.channels", json!(3));
    i.push("has_audio", json!(false));
    if layout.release.has_language_columns() {
        i.push("video.g", json!(v.gop));
        i.push("video.crf", json!(v.crf));
        let preset = match (&v.preset, v.codec) {
            (Some(p), VideoCodec::Av1) => p.parse::<i64>().map(|n| json!(n)).unwrap_or(json!(p)),
            (Some(p), _) => json!(p),
            (None, _) => Value::Null,
        };
        i.push("video.preset", preset);
        i.push("video.fast_decode", json!(0));
        i.push("video.video_backend", json!("pyav"));
        i.push("video.extra_options", json!({}));
        i.push(depth_key, json!(false));
    }
    i
}

/// The data files' schema, with the `huggingface` metadata v2.1 needs (v3 accepts it).
fn data_schema(features: &[Feature]) -> (SchemaRef, String) {
    let mut hf = Ordered::default();
    for f in features.iter().filter(|f| f.kind != Kind::Video) {
        hf.push(f.key, f.kind.hf_feature());
    }
    let hf_json = json!({"info": {"features": hf}}).to_string();
    let fields: Vec<Field> = features
        .iter()
        .filter(|f| f.kind != Kind::Video)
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
    /// The episode's task (its instruction) in the task list.
    task_index: i64,
    /// Task index of subtask `k` (`annotation.human.subtask`); unsegmented frames point at
    /// the episode's task.
    subtask_tasks: &'a [i64],
    /// The frame size, for normalized gaze.
    width_px: u32,
    height_px: u32,
    /// AV-ALOHA's filled eyes, per frame (empty unless that layout).
    eyes: [Vec<[f32; 2]>; 2],
    /// (start frame, subtask name) of each subtask, for the language rows.
    subtask_starts: Vec<(u32, String)>,
}

impl RowContext<'_> {
    fn subtask_task(&self, f: &Frame) -> i64 {
        f.subtask_index
            .and_then(|s| self.subtask_tasks.get(usize::from(s)).copied())
            .unwrap_or(self.task_index)
    }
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
        Source::GazeLeftNorm => match f.gaze_left_px {
            Some(px) => (v(&normalize(px, ctx.width_px, ctx.height_px)), true),
            None => (vec![0.0; 2], false),
        },
        Source::GazeRightNorm => match f.gaze_right_px {
            Some(px) => (v(&normalize(px, ctx.width_px, ctx.height_px)), true),
            None => (vec![0.0; 2], false),
        },
        Source::EyeLeft => (v(&ctx.eyes[0][row]), true),
        Source::EyeRight => (v(&ctx.eyes[1][row]), true),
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
        Source::Subtask => (vec![ctx.subtask_task(f) as f64], true),
        Source::TaskIndex => (vec![ctx.task_index as f64], true),
        // The column holds float32: the statistics are of the stored value.
        Source::Timestamp => (vec![f64::from(f.timestamp_s(ctx.fps) as f32)], true),
        Source::FrameIndex => (vec![f64::from(f.frame_index)], true),
        Source::EpisodeIndex => (vec![ctx.episode_index as f64], true),
        Source::Index => (vec![(ctx.first_index + row as i64) as f64], true),
        Source::ImageLeft
        | Source::ImageRight
        | Source::LanguagePersistent
        | Source::LanguageEvents => (Vec::new(), false),
    }
}

/// The language column of `rows`: every frame of an episode carries the episode's subtask
/// rows (`role` assistant, `style` subtask, `content` the subtask's name, `timestamp` its first
/// frame's), LeRobot's "persistent" state; `language_events` is an empty list on every frame.
fn language_column(ctx: &RowContext, rows: usize, persistent: bool) -> ArrayRef {
    let fields = language_row_fields(persistent);
    let per_frame = if persistent {
        ctx.subtask_starts.len()
    } else {
        0
    };
    let n = rows * per_frame;
    let mut role = StringBuilder::new();
    let mut content = StringBuilder::new();
    let mut style = StringBuilder::new();
    let mut timestamp = Vec::with_capacity(n);
    let mut camera = StringBuilder::new();
    let starts: &[(u32, String)] = if persistent { &ctx.subtask_starts } else { &[] };
    for _ in 0..rows {
        for (start, name) in starts {
            role.append_value("assistant");
            content.append_value(name);
            style.append_value("subtask");
            // The first frame's own timestamp, float32 as the `timestamp` column stores it.
            timestamp.push((f64::from(*start) / f64::from(ctx.fps)) as f32);
            camera.append_null();
        }
    }
    let json_item = match fields[fields.len() - 1].data_type() {
        DataType::List(item) => item.clone(),
        _ => Arc::new(Field::new_list_field(DataType::Utf8, true)),
    };
    let tool_calls = arrow::array::ListArray::new_null(json_item, n);
    let mut children: Vec<ArrayRef> = vec![
        Arc::new(role.finish()),
        Arc::new(content.finish()),
        Arc::new(style.finish()),
    ];
    if persistent {
        children.push(Arc::new(Float32Array::from(timestamp)));
    }
    children.push(Arc::new(camera.finish()));
    children.push(Arc::new(tool_calls));
    let rows_array = StructArray::new(fields.clone(), children, None);
    let offsets = arrow::buffer::OffsetBuffer::from_lengths(std::iter::repeat_n(per_frame, rows));
    Arc::new(arrow::array::ListArray::new(
        Arc::new(Field::new_list_field(DataType::Struct(fields), true)),
        offsets,
        Arc::new(rows_array),
        None,
    ))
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
        (Source::LanguagePersistent, _) => language_column(ctx, frames.len(), true),
        (Source::LanguageEvents, _) => language_column(ctx, frames.len(), false),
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
        (Source::Subtask, _) => Arc::new(Int64Array::from_iter_values(
            frames.iter().map(|f| ctx.subtask_task(f)),
        )),
        (Source::TaskIndex, _) => Arc::new(Int64Array::from_iter_values(
            frames.iter().map(|_| ctx.task_index),
        )),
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
    /// Language columns: LeRobot keeps no statistics of them.
    None,
}

impl Acc {
    fn new(f: &Feature) -> Acc {
        match f.kind {
            Kind::Image | Kind::Video => Acc::Pixels(PixelStats::default()),
            Kind::Language { .. } => Acc::None,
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
            Acc::None => None,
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
            Acc::None => {}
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
pub(crate) fn stats_json(s: &FeatureStats, image: bool, quantiles: bool) -> Value {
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
            out.push(f.key, stats_json(&s, f.kind.is_camera(), quantiles));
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

/// The task list and where each episode and subtask points in it.
struct TaskTable {
    tasks: Vec<String>,
    /// Per episode id: the episode's task.
    episode_task: std::collections::HashMap<String, i64>,
    /// Per subtask (dataset order): its task, for `annotation.human.subtask` (empty with
    /// language columns).
    subtask_tasks: Vec<i64>,
}

/// Tasks: the episodes' instructions in export order of first use (the dataset's task name
/// for an episode without one), then, for releases without language columns, the subtask
/// names. Reads only each episode file's header.
fn task_table(dataset_dir: &Path, manifest: &DatasetManifest, layout: Layout) -> Result<TaskTable> {
    let mut tasks: Vec<String> = Vec::new();
    let index_of = |t: &str, tasks: &mut Vec<String>| -> i64 {
        match tasks.iter().position(|x| x == t) {
            Some(i) => i as i64,
            None => {
                tasks.push(t.to_string());
                (tasks.len() - 1) as i64
            }
        }
    };
    // The task list of the whole export, whichever share `plan` is: every shard of a sharded
    // export then carries the same tasks (what `gazeline merge` requires).
    let (whole, _) = super::plan(manifest);
    let mut by_id = std::collections::HashMap::new();
    for p in &whole {
        let meta = crate::frame_table::read_episode_meta(&dataset_dir.join(&p.entry.parquet))?;
        let instruction = meta
            .instruction
            .as_deref()
            .map(str::trim)
            .filter(|t| !t.is_empty())
            .unwrap_or(&manifest.task)
            .to_string();
        by_id.insert(p.entry.id.clone(), index_of(&instruction, &mut tasks));
    }
    let episode_task = by_id;
    let subtask_tasks = if layout.language_columns() {
        Vec::new()
    } else {
        manifest
            .subtask_names
            .iter()
            .map(|n| index_of(n, &mut tasks))
            .collect()
    };
    Ok(TaskTable {
        tasks,
        episode_task,
        subtask_tasks,
    })
}

/// What a LeRobot export wrote, and what the user should know about it.
pub(crate) struct Written {
    pub files: Vec<(String, u64)>,
    pub notes: Vec<String>,
    /// The camera features' pixel histograms, for the record of an export shard.
    pub pixels: Vec<(String, PixelStats)>,
}

pub(crate) fn write(
    dataset_dir: &Path,
    manifest: &DatasetManifest,
    plan: &[PlannedEpisode],
    out: &Path,
    opts: &ExportOptions,
) -> Result<Written> {
    let version = opts.format;
    let layout = Layout::of(manifest, opts);
    let features = features(layout);
    let table = task_table(dataset_dir, manifest, layout)?;
    let tasks = &table.tasks;
    let mut videos: Vec<CameraVideo> = match &opts.video {
        None => Vec::new(),
        Some(settings) => {
            let video_layout = match version {
                ExportFormat::LerobotV21 => VideoLayout::V21,
                _ => VideoLayout::V3 {
                    limit_bytes: opts.video_file_size_mb * 1024 * 1024,
                },
            };
            features
                .iter()
                .filter(|f| f.kind == Kind::Video)
                .map(|f| {
                    let eye = usize::from(f.source == Source::ImageRight);
                    CameraVideo::new(f.key, eye, video_layout, settings, plan.len())
                })
                .collect()
        }
    };
    let data = write_data(
        dataset_dir,
        manifest,
        plan,
        out,
        opts,
        &features,
        &table,
        &mut videos,
    )?;
    let mut written: Vec<(String, u64)> = data
        .files
        .iter()
        .map(|f| (f.rel_path.clone(), f.bytes))
        .collect();
    for v in &videos {
        written.extend(v.files.iter().map(|f| (f.rel_path.clone(), f.bytes)));
    }
    let mut notes = Vec::new();
    for v in &videos {
        let e = &v.error;
        notes.push(format!(
            "{}: {} video file(s), {:.1} MB, PSNR {:.2} dB against the stored frames (worst frame {:.2} dB)",
            v.key,
            v.files.len(),
            v.files.iter().map(|f| f.bytes).sum::<u64>() as f64 / 1e6,
            e.psnr_db(),
            e.min_frame_psnr_db.unwrap_or(f64::INFINITY)
        ));
    }
    if layout.gaze == GazeNames::AvAloha && !layout.right_gaze {
        notes.push(
            "right_eye repeats left_eye: the dataset has no right-eye gaze (AV-ALOHA's layout \
             needs both)"
                .into(),
        );
    }

    let splits = split_ranges(plan);
    let info = info_json(
        version,
        manifest,
        opts,
        InfoCounts {
            episodes: plan.len(),
            frames: data.total_frames,
            tasks: tasks.len(),
            videos: videos.iter().map(|v| v.files.len()).sum(),
        },
        &splits,
        info_features(&features, manifest, layout, opts.video.as_ref()),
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
    written.push(write_gazeline_meta(out, manifest, layout, opts, &videos)?);

    match version {
        ExportFormat::LerobotV21 => {
            written.extend(write_v21_meta(out, &features, tasks, &data.records)?);
        }
        _ => {
            written.push(write_tasks_parquet(out, tasks)?);
            written.push(write_episodes_parquet(
                out,
                &features,
                &data.records,
                &data.files,
                &videos,
                manifest.fps,
                version == ExportFormat::LerobotV3,
            )?);
        }
    }
    // The camera features' pixel histograms over all episodes, for `export::merge`.
    let pixels = (features.iter().zip(&data.global))
        .filter_map(|(f, a)| match a {
            Acc::Pixels(p) => Some((f.key.to_string(), p.clone())),
            _ => None,
        })
        .collect();
    Ok(Written {
        files: written,
        notes,
        pixels,
    })
}

/// `meta/gazeline.json`: what LeRobot's own metadata has no place for.
fn write_gazeline_meta(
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

/// What writing the data files leaves for the metadata.
struct DataFiles {
    files: Vec<WrittenFile>,
    records: Vec<EpisodeRecord>,
    /// Every feature's statistics over all episodes.
    global: Vec<Acc>,
    total_frames: i64,
}

/// The data files, `data/chunk-NNN/...` in the version's layout: v2.1 one file per episode,
/// v3 files of up to `data_file_size_mb`; episodes in plan order, `index` contiguous. The
/// cameras' videos are encoded as the episodes pass.
#[allow(clippy::too_many_arguments)]
fn write_data(
    dataset_dir: &Path,
    manifest: &DatasetManifest,
    plan: &[PlannedEpisode],
    out: &Path,
    opts: &ExportOptions,
    features: &[Feature],
    table: &TaskTable,
    videos: &mut [CameraVideo],
) -> Result<DataFiles> {
    let tasks = &table.tasks;
    let av = opts.gaze_names == GazeNames::AvAloha;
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
        let frames = &loaded.table.frames;
        let (w, h) = (manifest.width_px, manifest.height_px);
        let eyes = if av {
            let left: Vec<_> = frames
                .iter()
                .map(|f| f.gaze_left_px.map(|g| normalize(g, w, h)))
                .collect();
            let right: Vec<_> = if frames.iter().any(|f| f.gaze_right_px.is_some()) {
                frames
                    .iter()
                    .map(|f| f.gaze_right_px.map(|g| normalize(g, w, h)))
                    .collect()
            } else {
                left.clone()
            };
            [filled_eye(&left), filled_eye(&right)]
        } else {
            [Vec::new(), Vec::new()]
        };
        let ctx = RowContext {
            fps: manifest.fps,
            episode_index: p.index as i64,
            first_index: next_index,
            frames,
            encoding: loaded.table.meta.image_encoding,
            task_index: table.episode_task[&p.entry.id],
            subtask_tasks: &table.subtask_tasks,
            width_px: w,
            height_px: h,
            eyes,
            subtask_starts: loaded
                .table
                .meta
                .subtasks
                .iter()
                .map(|b| (b.start_frame, b.subtask.clone()))
                .collect(),
        };
        for v in videos.iter_mut() {
            v.add_episode(
                out,
                dataset_dir,
                manifest,
                plan,
                p.index,
                frames,
                &loaded.parquet_path,
            )?;
        }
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

    let with_video = opts.video.is_some();
    let estimate = |p: &PlannedEpisode| {
        if with_video {
            // Without the frames a row is a few hundred bytes.
            return u64::from(p.entry.frames) * 400;
        }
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
    for v in videos.iter_mut() {
        v.finish(out, dataset_dir, manifest, plan)?;
    }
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
            .filter(|f| f.kind != Kind::Video)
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

/// What the metadata files keep of a written episode: its subtask spans, its task (the
/// instruction every frame points at; LeRobot's eval_split groups by it) and its statistics.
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
    let ep_tasks = tasks
        .get(ctx.task_index as usize)
        .cloned()
        .into_iter()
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
    /// Video files written (0 without `--video`).
    videos: usize,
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
    #[test]
    fn av_aloha_eyes_are_filled_linearly_across_gaps_and_held_at_the_ends() {
        let some = |x: f32, y: f32| Some([x, y]);
        let filled = filled_eye(&[None, some(0.0, 1.0), None, None, some(0.6, -0.5), None]);
        let want = [
            [0.0, 1.0],
            [0.0, 1.0],
            [0.2, 0.5],
            [0.4, 0.0],
            [0.6, -0.5],
            [0.6, -0.5],
        ];
        for (got, want) in filled.iter().zip(want) {
            assert!((got[0] - want[0]).abs() < 1e-6 && (got[1] - want[1]).abs() < 1e-6);
        }
        assert_eq!(
            filled_eye(&[None, None]),
            vec![[0.0; 2]; 2],
            "no gaze: centre"
        );
        assert_eq!(normalize([0.0, 256.0], 256, 256), [-1.0, 1.0]);
        assert_eq!(normalize([128.0, 64.0], 256, 256), [0.0, -0.5]);
    }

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
