//! The features of an export, in column order: where each column's values come from
//! ([`Source`]), its type ([`Kind`]), what decides them ([`Layout`]), and how they are
//! declared: the data files' Arrow schema with its `huggingface` metadata, and `info.json`'s
//! `features`. Its own file because every other part reads the feature list, and the list is
//! what a reader checks against LeRobot's loaders.

use std::collections::HashMap;
use std::sync::Arc;

use arrow::datatypes::{DataType, Field, Fields, Schema, SchemaRef};
use serde_json::{json, Value};

use super::layout::{HF_METADATA_KEY, LANGUAGE_EVENTS, LANGUAGE_PERSISTENT};
use crate::{ExportFormat, ExportOptions, GazeNames, LerobotRelease, Ordered};
use gazeline_base::video::{EncodeSettings, VideoCodec};
use gazeline_formats::dataset::DatasetManifest;
use gazeline_formats::frame_table::{GAZE_NAMES, STATE_DIM};
use gazeline_session::episode::STATE_NAMES;

/// Names of a normalized gaze point's two values.
const NORM_NAMES: [&str; 2] = ["x_norm", "y_norm"];

/// Where a column's values come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Source {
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
pub(super) enum Kind {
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
pub(super) struct Feature {
    pub(super) key: &'static str,
    pub(super) source: Source,
    pub(super) kind: Kind,
    pub(super) names: Option<Value>,
}

impl Kind {
    /// A camera, stored as images or video: statistics per channel.
    pub(super) fn is_camera(self) -> bool {
        matches!(self, Kind::Image | Kind::Video)
    }

    pub(super) fn dtype(self) -> &'static str {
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

pub(super) fn list_item() -> Field {
    Field::new_list_field(DataType::Float32, true)
}

/// LeRobot's language row: `role`, `content`, `style`, `timestamp` (persistent rows only),
/// `camera`, `tool_calls` (a list of JSON values, Arrow's `arrow.json` extension type).
pub(super) fn language_row_fields(with_timestamp: bool) -> Fields {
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
pub(super) fn image_fields() -> Fields {
    Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ])
}

/// What decides the features of an export.
#[derive(Debug, Clone, Copy)]
pub(super) struct Layout {
    pub(super) version: ExportFormat,
    pub(super) release: LerobotRelease,
    pub(super) video: bool,
    pub(super) gaze: GazeNames,
    pub(super) right_gaze: bool,
}

impl Layout {
    pub(super) fn of(manifest: &DatasetManifest, opts: &ExportOptions) -> Layout {
        Layout {
            version: opts.format,
            release: opts.lerobot_release,
            video: opts.video.is_some(),
            gaze: opts.gaze_names,
            right_gaze: manifest
                .stats
                .contains_key(gazeline_formats::frame_table::col::GAZE_RIGHT_PX),
        }
    }

    /// Subtasks as language rows (lerobot >= 0.6, v3), else as `annotation.human.subtask`.
    pub(super) fn language_columns(self) -> bool {
        self.version == ExportFormat::LerobotV3 && self.release.has_language_columns()
    }
}

pub(super) fn features(layout: Layout) -> Vec<Feature> {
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

pub(super) fn info_features(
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
pub(super) fn data_schema(features: &[Feature]) -> (SchemaRef, String) {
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
