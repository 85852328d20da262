//! The fixed-rate frame table: `DATASET/episodes/<id>.parquet`, one row per grid frame of an
//! [`Episode`], so DuckDB, Polars, pandas and Spark read a dataset without gazeline, and the
//! exporters and `dataset.json` statistics read it back here.
//!
//! Layout: the columns of [`frame_schema`] (vectors as `fixed_size_list<float32>[N]`, what
//! LeRobot and Hugging Face `datasets` expect), zstd, exactly one row group per file, and the
//! episode's header (fps, frame size, encoding, state and subtask names, Euler convention) as JSON
//! under the schema metadata key [`GAZELINE_METADATA_KEY`]. The same input always gives the same
//! bytes. `schemas/frame_table.schema.json` is generated from [`frame_schema_json`].

use std::collections::HashMap;
use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Float64Array,
    Int16Array, Int32Array, Int64Array, StringArray,
};
use arrow::buffer::NullBuffer;
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use arrow::record_batch::RecordBatch;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::{ArrowWriter, ProjectionMask};
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;
use serde::{Deserialize, Serialize};

use gazeline_base::error::{Error, IoContext, Result};
use gazeline_base::fsutil::write_atomic;
use gazeline_base::geometry::EULER_CONVENTION;
use gazeline_session::episode::{Episode, Frame, SubtaskBoundary, STATE_NAMES};
use gazeline_session::ImageEncoding;

/// Schema (and Parquet key-value) metadata key holding the episode header as JSON.
pub const GAZELINE_METADATA_KEY: &str = "gazeline";
/// The `format` value of that header; bumped when the table layout changes incompatibly.
pub const FRAME_TABLE_FORMAT: &str = "gazeline-frame-table/2";
/// Length of `state` and `action`.
pub const STATE_DIM: usize = STATE_NAMES.len();
/// Names of the two gaze dimensions (pixels of the stored image, origin top-left).
pub const GAZE_NAMES: [&str; 2] = ["x_px", "y_px"];

/// Rows per Arrow batch while writing; the file still has one row group. Batching bounds the
/// 2 GiB offset limit of `binary` columns and the writer's peak memory.
const WRITE_BATCH_ROWS: usize = 256;
const ZSTD_LEVEL: i32 = 3;

/// Column names of the frame table, in schema order.
pub mod col {
    pub const EPISODE_ID: &str = "episode_id";
    pub const FRAME_INDEX: &str = "frame_index";
    pub const TIMESTAMP: &str = "timestamp";
    pub const IMAGE_LEFT: &str = "image_left";
    pub const IMAGE_RIGHT: &str = "image_right";
    pub const STATE: &str = "state";
    pub const ACTION: &str = "action";
    pub const ACTION_IS_PAD: &str = "action_is_pad";
    pub const GAZE_LEFT_PX: &str = "gaze_left_px";
    pub const GAZE_RIGHT_PX: &str = "gaze_right_px";
    pub const GAZE_VALID: &str = "gaze_valid";
    pub const GAZE_RIGHT_VALID: &str = "gaze_right_valid";
    pub const GAZE_SAMPLES: &str = "gaze_samples";
    pub const GAZE_FILLED: &str = "gaze_filled";
    pub const SUBTASK_INDEX: &str = "subtask_index";
    pub const SUBTASK: &str = "subtask";
    pub const T_SESSION_S: &str = "t_session_s";
    pub const CAMERA_FRAME_INDEX: &str = "camera_frame_index";
    pub const T_CAMERA_DEVICE_S: &str = "t_camera_device_s";
    pub const T_CAMERA_SESSION_S: &str = "t_camera_session_s";
    pub const CAMERA_FRAME_AGE_S: &str = "camera_frame_age_s";
    pub const CAMERA_STALE: &str = "camera_stale";
    pub const STATE_AGE_S: &str = "state_age_s";
    pub const STATE_STALE: &str = "state_stale";
}

/// One column: its name, type, nullability and what it means. The single source of both the
/// Arrow schema and `schemas/frame_table.schema.json`.
struct ColumnSpec {
    name: &'static str,
    data_type: fn() -> DataType,
    nullable: bool,
    unit: Option<&'static str>,
    names: Option<&'static [&'static str]>,
    description: &'static str,
}

fn vector_type(len: usize) -> DataType {
    // `len` is 2 or 10, far below i32::MAX.
    DataType::FixedSizeList(Arc::new(vector_item_field()), len as i32)
}

fn vector_item_field() -> Field {
    Field::new_list_field(DataType::Float32, false)
}

const STATE_UNIT: &str = "per dimension, see names: tcp_*_m in m (robot base frame); cos_*, sin_* \
                          unitless; gripper_closure in [0, 1], 0 = open";

const COLUMNS: [ColumnSpec; 24] = [
    ColumnSpec {
        name: col::EPISODE_ID,
        data_type: || DataType::Utf8,
        nullable: false,
        unit: None,
        names: None,
        description:
            "Episode id (= the file stem and the id in dataset.json); the same in every row.",
    },
    ColumnSpec {
        name: col::FRAME_INDEX,
        data_type: || DataType::Int64,
        nullable: false,
        unit: Some("frame"),
        names: None,
        description: "Index on the fixed-rate grid, contiguous from 0 within the episode.",
    },
    ColumnSpec {
        name: col::TIMESTAMP,
        data_type: || DataType::Float64,
        nullable: false,
        unit: Some("s"),
        names: None,
        description: "Seconds since the episode start, exactly frame_index / fps.",
    },
    ColumnSpec {
        name: col::IMAGE_LEFT,
        data_type: || DataType::Binary,
        nullable: false,
        unit: None,
        names: None,
        description: "Left-eye frame as stored: encoded JPEG or PNG bytes (encoding and size in \
                      the `gazeline` schema metadata).",
    },
    ColumnSpec {
        name: col::IMAGE_RIGHT,
        data_type: || DataType::Binary,
        nullable: false,
        unit: None,
        names: None,
        description: "Right-eye frame as stored: encoded JPEG or PNG bytes.",
    },
    ColumnSpec {
        name: col::STATE,
        data_type: || vector_type(STATE_DIM),
        nullable: false,
        unit: Some(STATE_UNIT),
        names: Some(&STATE_NAMES),
        description: "Robot state: TCP position in the base frame, cos and sin of roll, pitch, \
                      yaw (Euler convention in the metadata), gripper closure.",
    },
    ColumnSpec {
        name: col::ACTION,
        data_type: || vector_type(STATE_DIM),
        nullable: false,
        unit: Some(STATE_UNIT),
        names: Some(&STATE_NAMES),
        description: "state[t+1] - state[t]; zero on the last frame (see action_is_pad).",
    },
    ColumnSpec {
        name: col::ACTION_IS_PAD,
        data_type: || DataType::Boolean,
        nullable: false,
        unit: None,
        names: None,
        description: "True on the last frame, whose action is zero padding, not a difference.",
    },
    ColumnSpec {
        name: col::GAZE_LEFT_PX,
        data_type: || vector_type(2),
        nullable: true,
        unit: Some("px"),
        names: Some(&GAZE_NAMES),
        description: "Gaze in pixels of the stored left frame, origin top-left; null when invalid.",
    },
    ColumnSpec {
        name: col::GAZE_RIGHT_PX,
        data_type: || vector_type(2),
        nullable: true,
        unit: Some("px"),
        names: Some(&GAZE_NAMES),
        description: "Gaze in pixels of the stored right frame, origin top-left; null when \
                      invalid or when the source has no separate right-eye gaze.",
    },
    ColumnSpec {
        name: col::GAZE_VALID,
        data_type: || DataType::Boolean,
        nullable: false,
        unit: None,
        names: None,
        description: "gaze_left_px is not null.",
    },
    ColumnSpec {
        name: col::GAZE_RIGHT_VALID,
        data_type: || DataType::Boolean,
        nullable: false,
        unit: None,
        names: None,
        description: "gaze_right_px is not null.",
    },
    ColumnSpec {
        name: col::GAZE_SAMPLES,
        data_type: || DataType::Int32,
        nullable: false,
        unit: Some("samples"),
        names: None,
        description: "Valid raw eye-tracker samples aggregated into this frame's gaze (0 when \
                      filled or invalid).",
    },
    ColumnSpec {
        name: col::GAZE_FILLED,
        data_type: || DataType::Boolean,
        nullable: false,
        unit: None,
        names: None,
        description: "The gaze was filled across a short gap (blink), not measured in this window.",
    },
    ColumnSpec {
        name: col::SUBTASK_INDEX,
        data_type: || DataType::Int16,
        nullable: true,
        unit: None,
        names: None,
        description: "Index into subtask_names of the metadata; null when the episode is \
                      unsegmented.",
    },
    ColumnSpec {
        name: col::SUBTASK,
        data_type: || DataType::Utf8,
        nullable: true,
        unit: None,
        names: None,
        description: "subtask_names[subtask_index]; null when the episode is unsegmented.",
    },
    ColumnSpec {
        name: col::T_SESSION_S,
        data_type: || DataType::Float64,
        nullable: false,
        unit: Some("s"),
        names: None,
        description: "Audit: session time of the grid tick.",
    },
    ColumnSpec {
        name: col::CAMERA_FRAME_INDEX,
        data_type: || DataType::Int64,
        nullable: false,
        unit: Some("frame"),
        names: None,
        description: "Audit: index of the source camera frame used for this grid frame.",
    },
    ColumnSpec {
        name: col::T_CAMERA_DEVICE_S,
        data_type: || DataType::Float64,
        nullable: false,
        unit: Some("s"),
        names: None,
        description: "Audit: capture time of that camera frame on the camera's own clock.",
    },
    ColumnSpec {
        name: col::T_CAMERA_SESSION_S,
        data_type: || DataType::Float64,
        nullable: false,
        unit: Some("s"),
        names: None,
        description: "Audit: capture time of that camera frame on the session clock.",
    },
    ColumnSpec {
        name: col::CAMERA_FRAME_AGE_S,
        data_type: || DataType::Float64,
        nullable: false,
        unit: Some("s"),
        names: None,
        description: "t_session_s - t_camera_session_s: how old the image is at the tick \
                      (negative when captured after it).",
    },
    ColumnSpec {
        name: col::CAMERA_STALE,
        data_type: || DataType::Boolean,
        nullable: false,
        unit: None,
        names: None,
        description: "The camera had no frame within its tolerance of the tick (a stall): the \
                      image is the nearest one, camera_frame_age_s away.",
    },
    ColumnSpec {
        name: col::STATE_AGE_S,
        data_type: || DataType::Float64,
        nullable: false,
        unit: Some("s"),
        names: None,
        description: "Distance from the tick to the nearest robot row or gripper sample, \
                      whichever is farther.",
    },
    ColumnSpec {
        name: col::STATE_STALE,
        data_type: || DataType::Boolean,
        nullable: false,
        unit: None,
        names: None,
        description: "The robot or gripper had no sample within its tolerance of the tick: \
                      state (and the actions next to it) interpolate across a gap.",
    },
];

/// Keys of the [`GAZELINE_METADATA_KEY`] JSON, described for the schema file.
const METADATA_KEYS: [(&str, &str); 16] = [
    ("format", "\"gazeline-frame-table/2\""),
    (
        "gazeline_version",
        "Version of gazeline that wrote the file.",
    ),
    ("episode_id", "Episode id, as in the episode_id column."),
    ("session_id", "Source session id."),
    ("task", "Task name (e.g. replace)."),
    ("instruction", "Language instruction, or null."),
    (
        "fps",
        "Grid rate in frames per second; timestamp = frame_index / fps.",
    ),
    ("width_px", "Stored frame width (both eyes)."),
    ("height_px", "Stored frame height (both eyes)."),
    (
        "image_encoding",
        "\"jpeg\" or \"png\": the encoding of image_left and image_right.",
    ),
    (
        "has_right_gaze",
        "Whether the source has a separate right-eye gaze.",
    ),
    ("state_names", "Names of the state and action dimensions."),
    (
        "euler_convention",
        "The Euler convention of the cos/sin state dimensions.",
    ),
    (
        "subtask_names",
        "The task's ordered subtask names; subtask_index indexes them.",
    ),
    (
        "subtasks",
        "Subtask boundaries: [{subtask, start_frame, source: events|manual}].",
    ),
    ("t0_session_s", "Session time of frame 0, in s."),
];

/// The Arrow schema of the frame table, without the per-episode schema metadata (which
/// [`write_episode`] adds under [`GAZELINE_METADATA_KEY`]).
pub fn frame_schema() -> SchemaRef {
    Arc::new(Schema::new(
        COLUMNS.iter().map(column_field).collect::<Vec<_>>(),
    ))
}

fn column_field(spec: &ColumnSpec) -> Field {
    let mut metadata = HashMap::new();
    if let Some(unit) = spec.unit {
        metadata.insert("unit".to_string(), unit.to_string());
    }
    if let Some(names) = spec.names {
        // A list of strings always serializes.
        metadata.insert(
            "names".to_string(),
            serde_json::to_string(names).unwrap_or_default(),
        );
    }
    metadata.insert("description".to_string(), spec.description.to_string());
    Field::new(spec.name, (spec.data_type)(), spec.nullable).with_metadata(metadata)
}

/// The schema as JSON: what `schemas/frame_table.schema.json` holds (a test keeps them equal).
pub fn frame_schema_json() -> serde_json::Value {
    let fields: Vec<serde_json::Value> = COLUMNS
        .iter()
        .map(|spec| {
            let data_type = (spec.data_type)();
            let shape = match &data_type {
                DataType::FixedSizeList(_, n) => vec![*n as i64],
                _ => vec![1],
            };
            serde_json::json!({
                "name": spec.name,
                "type": type_name(&data_type),
                "shape": shape,
                "nullable": spec.nullable,
                "unit": spec.unit,
                "names": spec.names,
                "description": spec.description,
            })
        })
        .collect();
    let metadata_keys: serde_json::Map<String, serde_json::Value> = METADATA_KEYS
        .iter()
        .map(|(k, v)| (k.to_string(), serde_json::Value::from(*v)))
        .collect();
    serde_json::json!({
        "$comment": "Generated by gazeline_formats::frame_table::frame_schema_json(); do not edit. \
                     Regenerate with: GAZELINE_BLESS=1 cargo test -p gazeline-formats --lib \
                     frame_table::tests::committed_schema_file_matches_generated",
        "title": "gazeline frame table",
        "description": "DATASET/episodes/<id>.parquet: one row per fixed-rate grid frame of one \
                        episode, zstd, one row group. Vectors are fixed_size_list<float32>[N] \
                        with non-null items; field metadata carries unit, names and description.",
        "fields": fields,
        "schema_metadata": {
            GAZELINE_METADATA_KEY: {
                "description": "JSON object with the episode header.",
                "keys": metadata_keys,
            }
        }
    })
}

fn type_name(data_type: &DataType) -> String {
    match data_type {
        DataType::Utf8 => "utf8".into(),
        DataType::Binary => "binary".into(),
        DataType::Boolean => "bool".into(),
        DataType::Int16 => "int16".into(),
        DataType::Int32 => "int32".into(),
        DataType::Int64 => "int64".into(),
        DataType::Float32 => "float32".into(),
        DataType::Float64 => "float64".into(),
        DataType::FixedSizeList(item, n) => {
            format!("fixed_size_list<{}>[{n}]", type_name(item.data_type()))
        }
        other => format!("{other:?}"),
    }
}

/// The episode header stored as JSON under [`GAZELINE_METADATA_KEY`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameTableMeta {
    pub format: String,
    pub gazeline_version: String,
    pub episode_id: String,
    pub session_id: String,
    pub task: String,
    pub instruction: Option<String>,
    pub fps: u32,
    pub width_px: u32,
    pub height_px: u32,
    #[serde(with = "image_encoding_serde")]
    pub image_encoding: ImageEncoding,
    pub has_right_gaze: bool,
    pub state_names: Vec<String>,
    pub euler_convention: String,
    pub subtask_names: Vec<String>,
    pub subtasks: Vec<SubtaskBoundary>,
    pub t0_session_s: f64,
}

impl FrameTableMeta {
    pub fn of_episode(episode: &Episode) -> FrameTableMeta {
        FrameTableMeta {
            format: FRAME_TABLE_FORMAT.to_string(),
            gazeline_version: env!("CARGO_PKG_VERSION").to_string(),
            episode_id: episode.id.clone(),
            session_id: episode.session_id.clone(),
            task: episode.task.clone(),
            instruction: episode.instruction.clone(),
            fps: episode.fps,
            width_px: episode.width_px,
            height_px: episode.height_px,
            image_encoding: episode.image_encoding,
            has_right_gaze: episode.has_right_gaze,
            state_names: STATE_NAMES.iter().map(|s| s.to_string()).collect(),
            euler_convention: EULER_CONVENTION.to_string(),
            subtask_names: episode.subtask_names.clone(),
            subtasks: episode.subtasks.clone(),
            t0_session_s: episode.t0_session_s,
        }
    }
}

/// serde for [`ImageEncoding`] as `"jpeg"` / `"png"` (the session type only serializes).
pub(crate) mod image_encoding_serde {
    use serde::{Deserialize, Deserializer, Serializer};

    use gazeline_session::ImageEncoding;

    pub fn serialize<S: Serializer>(e: &ImageEncoding, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(e.as_str())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<ImageEncoding, D::Error> {
        let s = String::deserialize(d)?;
        match s.as_str() {
            "jpeg" => Ok(ImageEncoding::Jpeg),
            "png" => Ok(ImageEncoding::Png),
            other => Err(serde::de::Error::custom(format!(
                "image_encoding `{other}`, expected \"jpeg\" or \"png\""
            ))),
        }
    }
}

/// Write `episode` to `path` (atomically): zstd, one row group, deterministic bytes.
/// Returns the file size in bytes.
pub fn write_episode(path: &Path, episode: &Episode) -> Result<u64> {
    check_writable(path, episode)?;
    let meta_json = serde_json::to_string(&FrameTableMeta::of_episode(episode))
        .map_err(|e| Error::invalid(path, format!("episode header does not serialize: {e}")))?;
    let schema = Arc::new(
        frame_schema()
            .as_ref()
            .clone()
            .with_metadata(HashMap::from([(
                GAZELINE_METADATA_KEY.to_string(),
                meta_json.clone(),
            )])),
    );
    let zstd = ZstdLevel::try_new(ZSTD_LEVEL)
        .map_err(|e| Error::invalid(path, format!("zstd level: {e}")))?;
    let mut props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(zstd))
        .set_max_row_group_row_count(None)
        .set_max_row_group_bytes(None)
        // Also a plain Parquet key, so tools that show only Parquet metadata (DuckDB's
        // parquet_kv_metadata) see the header; Arrow readers get it from the schema.
        .set_key_value_metadata(Some(vec![KeyValue::new(
            GAZELINE_METADATA_KEY.to_string(),
            meta_json,
        )]));
    for image in [col::IMAGE_LEFT, col::IMAGE_RIGHT] {
        // Already-compressed bytes: dictionaries and min/max statistics only cost space.
        props = props
            .set_column_dictionary_enabled(ColumnPath::from(image), false)
            .set_column_statistics_enabled(ColumnPath::from(image), EnabledStatistics::None);
    }
    let props = props.build();

    write_atomic(path, |w| {
        let parquet_err = |e: parquet::errors::ParquetError| {
            Error::invalid(path, format!("writing Parquet: {e}"))
        };
        let mut writer =
            ArrowWriter::try_new(w, schema.clone(), Some(props)).map_err(parquet_err)?;
        for frames in episode.frames.chunks(WRITE_BATCH_ROWS) {
            let batch = frames_batch(path, &schema, episode, frames)?;
            writer.write(&batch).map_err(parquet_err)?;
        }
        writer.close().map_err(parquet_err)?;
        Ok(())
    })?;
    Ok(std::fs::metadata(path).at(path)?.len())
}

/// The invariants of the table that an `Episode` cannot express in its types.
fn check_writable(path: &Path, episode: &Episode) -> Result<()> {
    if episode.frames.is_empty() {
        return Err(Error::invalid(
            path,
            format!("episode {} has no frames; nothing to write", episode.id),
        ));
    }
    if episode.fps == 0 {
        return Err(Error::invalid(path, "episode fps is 0, expected > 0"));
    }
    for (row, frame) in episode.frames.iter().enumerate() {
        if frame.frame_index as usize != row {
            return Err(Error::invalid(
                path,
                format!(
                    "frame {row} has frame_index {}, expected contiguous indices from 0",
                    frame.frame_index
                ),
            ));
        }
        if let Some(i) = frame.subtask_index {
            if usize::from(i) >= episode.subtask_names.len() {
                return Err(Error::invalid(
                    path,
                    format!(
                        "frame {row} has subtask_index {i}, but the task has {} subtask names",
                        episode.subtask_names.len()
                    ),
                ));
            }
        }
    }
    Ok(())
}

fn frames_batch(
    path: &Path,
    schema: &SchemaRef,
    episode: &Episode,
    frames: &[Frame],
) -> Result<RecordBatch> {
    let fps = f64::from(episode.fps);
    let n = frames.len();
    let gaze_samples = frames
        .iter()
        .map(|f| {
            i32::try_from(f.gaze_samples).map_err(|_| {
                Error::invalid(
                    path,
                    format!(
                        "frame {}: gaze_samples {} exceeds int32",
                        f.frame_index, f.gaze_samples
                    ),
                )
            })
        })
        .collect::<Result<Vec<i32>>>()?;
    let camera_frame_index = frames
        .iter()
        .map(|f| {
            i64::try_from(f.camera_frame_index).map_err(|_| {
                Error::invalid(
                    path,
                    format!(
                        "frame {}: camera_frame_index {} exceeds int64",
                        f.frame_index, f.camera_frame_index
                    ),
                )
            })
        })
        .collect::<Result<Vec<i64>>>()?;
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(std::iter::repeat_n(
            episode.id.as_str(),
            n,
        ))),
        Arc::new(Int64Array::from_iter_values(
            frames.iter().map(|f| i64::from(f.frame_index)),
        )),
        Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f64::from(f.frame_index) / fps),
        )),
        Arc::new(BinaryArray::from_iter_values(
            frames.iter().map(|f| f.image_left.as_slice()),
        )),
        Arc::new(BinaryArray::from_iter_values(
            frames.iter().map(|f| f.image_right.as_slice()),
        )),
        vector_array(frames.iter().map(|f| Some(f.state.as_slice())), STATE_DIM),
        vector_array(frames.iter().map(|f| Some(f.action.as_slice())), STATE_DIM),
        Arc::new(BooleanArray::from_iter(
            frames.iter().map(|f| Some(f.action_is_pad)),
        )),
        vector_array(
            frames
                .iter()
                .map(|f| f.gaze_left_px.as_ref().map(|g| g.as_slice())),
            2,
        ),
        vector_array(
            frames
                .iter()
                .map(|f| f.gaze_right_px.as_ref().map(|g| g.as_slice())),
            2,
        ),
        Arc::new(BooleanArray::from_iter(
            frames.iter().map(|f| Some(f.gaze_left_px.is_some())),
        )),
        Arc::new(BooleanArray::from_iter(
            frames.iter().map(|f| Some(f.gaze_right_px.is_some())),
        )),
        Arc::new(Int32Array::from(gaze_samples)),
        Arc::new(BooleanArray::from_iter(
            frames.iter().map(|f| Some(f.gaze_filled)),
        )),
        Arc::new(Int16Array::from_iter(
            frames.iter().map(|f| f.subtask_index.map(i16::from)),
        )),
        Arc::new(StringArray::from_iter(frames.iter().map(|f| {
            f.subtask_index
                .and_then(|i| episode.subtask_names.get(usize::from(i)))
                .map(String::as_str)
        }))),
        Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.t_session_s),
        )),
        Arc::new(Int64Array::from(camera_frame_index)),
        Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.t_camera_device_s),
        )),
        Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.t_camera_session_s),
        )),
        Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.camera_frame_age_s),
        )),
        Arc::new(BooleanArray::from_iter(
            frames.iter().map(|f| Some(f.camera_stale)),
        )),
        Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.state_age_s),
        )),
        Arc::new(BooleanArray::from_iter(
            frames.iter().map(|f| Some(f.state_stale)),
        )),
    ];
    RecordBatch::try_new(schema.clone(), columns)
        .map_err(|e| Error::invalid(path, format!("building the frame batch: {e}")))
}

/// A `fixed_size_list<float32>[len]` column; `None` rows are null (their slots hold zeros).
fn vector_array<'a>(rows: impl Iterator<Item = Option<&'a [f32]>>, len: usize) -> ArrayRef {
    let mut values = Vec::new();
    let mut valid = Vec::new();
    for row in rows {
        match row {
            Some(v) => values.extend_from_slice(v),
            None => values.extend(std::iter::repeat_n(0.0f32, len)),
        }
        valid.push(row.is_some());
    }
    let nulls = if valid.iter().all(|&v| v) {
        None
    } else {
        Some(NullBuffer::from(valid))
    };
    // Every row contributed exactly `len` values above, so the lengths agree.
    Arc::new(FixedSizeListArray::new(
        Arc::new(vector_item_field()),
        len as i32,
        Arc::new(Float32Array::from(values)),
        nulls,
    ))
}

/// A frame table read back: the header and the frames, checked against the schema.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeTable {
    pub meta: FrameTableMeta,
    /// In row order, `frame_index` = position. With [`Images::Skip`] the image bytes are empty.
    pub frames: Vec<Frame>,
}

impl EpisodeTable {
    /// The episode as it was written (only exact when the images were read).
    pub fn into_episode(self) -> Episode {
        let meta = self.meta;
        Episode {
            id: meta.episode_id,
            session_id: meta.session_id,
            task: meta.task,
            instruction: meta.instruction,
            fps: meta.fps,
            width_px: meta.width_px,
            height_px: meta.height_px,
            image_encoding: meta.image_encoding,
            has_right_gaze: meta.has_right_gaze,
            subtask_names: meta.subtask_names,
            subtasks: meta.subtasks,
            t0_session_s: meta.t0_session_s,
            frames: self.frames,
        }
    }
}

/// Whether [`read_episode_with`] loads the image columns (statistics and exports of the
/// numeric columns skip them and read a small fraction of the file).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Images {
    Load,
    Skip,
}

/// Read a frame table written by [`write_episode`], images included.
pub fn read_episode(path: &Path) -> Result<EpisodeTable> {
    read_episode_with(path, Images::Load)
}

/// Only the header of a frame table (reads the footer, not the rows).
pub fn read_episode_meta(path: &Path) -> Result<FrameTableMeta> {
    let builder = open_builder(path)?;
    check_schema(path, builder.schema())?;
    parse_meta(path, builder.schema())
}

/// Read a frame table, validating the schema (every column present with its type) and the
/// rows (contiguous frame_index, timestamp = frame_index / fps, no nulls where not allowed,
/// subtask name = subtask_names[subtask_index]). Errors name the file, the column and the row.
pub fn read_episode_with(path: &Path, images: Images) -> Result<EpisodeTable> {
    let builder = open_builder(path)?;
    let file_schema = builder.schema().clone();
    check_schema(path, &file_schema)?;
    let meta = parse_meta(path, &file_schema)?;

    let wanted: Vec<usize> = COLUMNS
        .iter()
        .filter(|c| images == Images::Load || !is_image(c.name))
        .filter_map(|c| file_schema.index_of(c.name).ok())
        .collect();
    let mask = ProjectionMask::roots(builder.parquet_schema(), wanted);
    let reader = builder
        .with_projection(mask)
        .build()
        .map_err(|e| Error::invalid(path, format!("reading Parquet: {e}")))?;

    let mut frames = Vec::new();
    for batch in reader {
        let batch = batch.map_err(|e| Error::invalid(path, format!("reading Parquet: {e}")))?;
        read_batch(path, &meta, &batch, images, &mut frames)?;
    }
    Ok(EpisodeTable { meta, frames })
}

fn is_image(name: &str) -> bool {
    name == col::IMAGE_LEFT || name == col::IMAGE_RIGHT
}

fn open_builder(path: &Path) -> Result<ParquetRecordBatchReaderBuilder<File>> {
    let file = File::open(path).at(path)?;
    ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| Error::invalid(path, format!("not a readable Parquet file: {e}")))
}

/// Every column of [`frame_schema`] must be present with its type (the name of a list's item
/// field is not compared: other writers call it `element`). Extra columns are ignored.
fn check_schema(path: &Path, file_schema: &Schema) -> Result<()> {
    for expected in frame_schema().fields() {
        let Ok(found) = file_schema.field_with_name(expected.name()) else {
            return Err(Error::invalid(
                path,
                format!(
                    "column `{}`: missing, expected {}",
                    expected.name(),
                    type_name(expected.data_type())
                ),
            ));
        };
        if !same_type(expected.data_type(), found.data_type()) {
            return Err(Error::invalid(
                path,
                format!(
                    "column `{}`: type {}, expected {}",
                    expected.name(),
                    type_name(found.data_type()),
                    type_name(expected.data_type())
                ),
            ));
        }
    }
    Ok(())
}

fn same_type(expected: &DataType, found: &DataType) -> bool {
    match (expected, found) {
        (DataType::FixedSizeList(e, n), DataType::FixedSizeList(f, m)) => {
            n == m && same_type(e.data_type(), f.data_type())
        }
        _ => expected == found,
    }
}

fn parse_meta(path: &Path, file_schema: &Schema) -> Result<FrameTableMeta> {
    let Some(json) = file_schema.metadata().get(GAZELINE_METADATA_KEY) else {
        return Err(Error::invalid(
            path,
            format!(
                "schema metadata `{GAZELINE_METADATA_KEY}`: missing; not a gazeline frame table"
            ),
        ));
    };
    let meta: FrameTableMeta = serde_json::from_str(json).map_err(|e| {
        Error::invalid(
            path,
            format!("schema metadata `{GAZELINE_METADATA_KEY}`: {e}"),
        )
    })?;
    let bad = |field: &str, message: String| {
        Error::invalid(
            path,
            format!("schema metadata `{GAZELINE_METADATA_KEY}`.{field}: {message}"),
        )
    };
    if meta.format != FRAME_TABLE_FORMAT {
        return Err(bad(
            "format",
            format!("`{}`, expected `{FRAME_TABLE_FORMAT}`", meta.format),
        ));
    }
    if meta.fps == 0 {
        return Err(bad("fps", "0, expected > 0".into()));
    }
    if meta.state_names != STATE_NAMES {
        return Err(bad(
            "state_names",
            format!("{:?}, expected {:?}", meta.state_names, STATE_NAMES),
        ));
    }
    Ok(meta)
}

/// Typed access to one batch's columns, with errors that name the file and the column.
struct Columns<'a> {
    path: &'a Path,
    batch: &'a RecordBatch,
}

impl<'a> Columns<'a> {
    fn get<T: Array + 'static>(&self, name: &str) -> Result<&'a T> {
        let array = self
            .batch
            .column_by_name(name)
            .ok_or_else(|| Error::invalid(self.path, format!("column `{name}`: missing")))?;
        array.as_any().downcast_ref::<T>().ok_or_else(|| {
            Error::invalid(
                self.path,
                format!("column `{name}`: type {}", type_name(array.data_type())),
            )
        })
    }

    fn err(&self, name: &str, row: usize, message: impl std::fmt::Display) -> Error {
        Error::invalid(self.path, format!("column `{name}`, row {row}: {message}"))
    }

    fn required(&self, name: &str, array: &dyn Array, i: usize, row: usize) -> Result<()> {
        if array.is_null(i) {
            Err(self.err(name, row, "null, expected a value"))
        } else {
            Ok(())
        }
    }

    /// Row `i` of a `fixed_size_list<float32>[N]` column, `None` when null.
    fn vector<const N: usize>(&self, name: &str, i: usize, row: usize) -> Result<Option<[f32; N]>> {
        let list = self.get::<FixedSizeListArray>(name)?;
        if list.is_null(i) {
            return Ok(None);
        }
        let values = list
            .values()
            .as_any()
            .downcast_ref::<Float32Array>()
            .ok_or_else(|| self.err(name, row, "items are not float32"))?;
        let start = list.value_offset(i) as usize;
        let mut out = [0.0f32; N];
        for (k, slot) in out.iter_mut().enumerate() {
            if values.is_null(start + k) {
                return Err(self.err(name, row, format!("item {k} is null")));
            }
            *slot = values.value(start + k);
        }
        Ok(Some(out))
    }
}

/// Append the rows of one batch to `frames`, each checked (see [`read_episode_with`]).
fn read_batch(
    path: &Path,
    meta: &FrameTableMeta,
    batch: &RecordBatch,
    images: Images,
    frames: &mut Vec<Frame>,
) -> Result<()> {
    let c = Columns { path, batch };
    let arrays = BatchArrays::get(&c, images)?;
    for i in 0..batch.num_rows() {
        let row = frames.len();
        frames.push(arrays.frame(&c, meta, i, row)?);
    }
    Ok(())
}

/// The typed columns of one batch, looked up once for all its rows.
struct BatchArrays<'a> {
    episode_id: &'a StringArray,
    frame_index: &'a Int64Array,
    timestamp: &'a Float64Array,
    /// `None` with [`Images::Skip`].
    images: Option<(&'a BinaryArray, &'a BinaryArray)>,
    action_is_pad: &'a BooleanArray,
    gaze_valid: &'a BooleanArray,
    gaze_right_valid: &'a BooleanArray,
    gaze_samples: &'a Int32Array,
    gaze_filled: &'a BooleanArray,
    subtask_index: &'a Int16Array,
    subtask: &'a StringArray,
    t_session: &'a Float64Array,
    camera_frame_index: &'a Int64Array,
    t_camera_device: &'a Float64Array,
    t_camera_session: &'a Float64Array,
    camera_frame_age: &'a Float64Array,
    camera_stale: &'a BooleanArray,
    state_age: &'a Float64Array,
    state_stale: &'a BooleanArray,
    state: &'a FixedSizeListArray,
    action: &'a FixedSizeListArray,
}

impl<'a> BatchArrays<'a> {
    /// Every column with its type; the first missing or mistyped one is the error.
    fn get(c: &Columns<'a>, images: Images) -> Result<BatchArrays<'a>> {
        Ok(BatchArrays {
            episode_id: c.get::<StringArray>(col::EPISODE_ID)?,
            frame_index: c.get::<Int64Array>(col::FRAME_INDEX)?,
            timestamp: c.get::<Float64Array>(col::TIMESTAMP)?,
            images: match images {
                Images::Load => Some((
                    c.get::<BinaryArray>(col::IMAGE_LEFT)?,
                    c.get::<BinaryArray>(col::IMAGE_RIGHT)?,
                )),
                Images::Skip => None,
            },
            action_is_pad: c.get::<BooleanArray>(col::ACTION_IS_PAD)?,
            gaze_valid: c.get::<BooleanArray>(col::GAZE_VALID)?,
            gaze_right_valid: c.get::<BooleanArray>(col::GAZE_RIGHT_VALID)?,
            gaze_samples: c.get::<Int32Array>(col::GAZE_SAMPLES)?,
            gaze_filled: c.get::<BooleanArray>(col::GAZE_FILLED)?,
            subtask_index: c.get::<Int16Array>(col::SUBTASK_INDEX)?,
            subtask: c.get::<StringArray>(col::SUBTASK)?,
            t_session: c.get::<Float64Array>(col::T_SESSION_S)?,
            camera_frame_index: c.get::<Int64Array>(col::CAMERA_FRAME_INDEX)?,
            t_camera_device: c.get::<Float64Array>(col::T_CAMERA_DEVICE_S)?,
            t_camera_session: c.get::<Float64Array>(col::T_CAMERA_SESSION_S)?,
            camera_frame_age: c.get::<Float64Array>(col::CAMERA_FRAME_AGE_S)?,
            camera_stale: c.get::<BooleanArray>(col::CAMERA_STALE)?,
            state_age: c.get::<Float64Array>(col::STATE_AGE_S)?,
            state_stale: c.get::<BooleanArray>(col::STATE_STALE)?,
            state: c.get::<FixedSizeListArray>(col::STATE)?,
            action: c.get::<FixedSizeListArray>(col::ACTION)?,
        })
    }

    /// Row `i` (frame `row` of the file) as a frame; the first failing check is the error.
    fn frame(&self, c: &Columns<'_>, meta: &FrameTableMeta, i: usize, row: usize) -> Result<Frame> {
        self.check_required(c, i, row)?;
        let index = self.check_grid_position(c, meta, i, row)?;
        let (image_left, image_right) = match self.images {
            Some((left, right)) => {
                c.required(col::IMAGE_LEFT, left, i, row)?;
                c.required(col::IMAGE_RIGHT, right, i, row)?;
                (left.value(i).to_vec(), right.value(i).to_vec())
            }
            None => (Vec::new(), Vec::new()),
        };
        let (gaze_left_px, gaze_right_px) = self.gaze(c, i, row)?;
        let subtask_index = self.subtask_label(c, meta, i, row)?;
        let gaze_samples = u32::try_from(self.gaze_samples.value(i)).map_err(|_| {
            c.err(
                col::GAZE_SAMPLES,
                row,
                format!("{}, expected >= 0", self.gaze_samples.value(i)),
            )
        })?;
        let camera_frame_index = u64::try_from(self.camera_frame_index.value(i)).map_err(|_| {
            c.err(
                col::CAMERA_FRAME_INDEX,
                row,
                format!("{}, expected >= 0", self.camera_frame_index.value(i)),
            )
        })?;
        let frame_index = u32::try_from(index)
            .map_err(|_| c.err(col::FRAME_INDEX, row, format!("{index}, exceeds u32")))?;
        Ok(Frame {
            frame_index,
            image_left,
            image_right,
            // Non-null was checked above.
            state: c
                .vector::<STATE_DIM>(col::STATE, i, row)?
                .unwrap_or_default(),
            action: c
                .vector::<STATE_DIM>(col::ACTION, i, row)?
                .unwrap_or_default(),
            action_is_pad: self.action_is_pad.value(i),
            gaze_left_px,
            gaze_right_px,
            gaze_samples,
            gaze_filled: self.gaze_filled.value(i),
            subtask_index,
            t_session_s: self.t_session.value(i),
            camera_frame_index,
            t_camera_device_s: self.t_camera_device.value(i),
            t_camera_session_s: self.t_camera_session.value(i),
            camera_frame_age_s: self.camera_frame_age.value(i),
            camera_stale: self.camera_stale.value(i),
            state_age_s: self.state_age.value(i),
            state_stale: self.state_stale.value(i),
        })
    }

    /// The columns that may not be null (the images are checked where they are read).
    fn check_required(&self, c: &Columns<'_>, i: usize, row: usize) -> Result<()> {
        let required: [(&str, &dyn Array); 18] = [
            (col::EPISODE_ID, self.episode_id),
            (col::FRAME_INDEX, self.frame_index),
            (col::TIMESTAMP, self.timestamp),
            (col::ACTION_IS_PAD, self.action_is_pad),
            (col::GAZE_VALID, self.gaze_valid),
            (col::GAZE_RIGHT_VALID, self.gaze_right_valid),
            (col::GAZE_SAMPLES, self.gaze_samples),
            (col::GAZE_FILLED, self.gaze_filled),
            (col::T_SESSION_S, self.t_session),
            (col::CAMERA_FRAME_INDEX, self.camera_frame_index),
            (col::T_CAMERA_DEVICE_S, self.t_camera_device),
            (col::T_CAMERA_SESSION_S, self.t_camera_session),
            (col::CAMERA_FRAME_AGE_S, self.camera_frame_age),
            (col::CAMERA_STALE, self.camera_stale),
            (col::STATE_AGE_S, self.state_age),
            (col::STATE_STALE, self.state_stale),
            (col::STATE, self.state),
            (col::ACTION, self.action),
        ];
        for (name, array) in required {
            c.required(name, array, i, row)?;
        }
        Ok(())
    }

    /// The row belongs to this episode at its place on the grid: the metadata's episode id,
    /// `frame_index` = row, `timestamp` = row / fps. Returns the frame index.
    fn check_grid_position(
        &self,
        c: &Columns<'_>,
        meta: &FrameTableMeta,
        i: usize,
        row: usize,
    ) -> Result<i64> {
        if self.episode_id.value(i) != meta.episode_id {
            return Err(c.err(
                col::EPISODE_ID,
                row,
                format!(
                    "`{}`, expected `{}` (the metadata's)",
                    self.episode_id.value(i),
                    meta.episode_id
                ),
            ));
        }
        let index = self.frame_index.value(i);
        if index != row as i64 {
            return Err(c.err(
                col::FRAME_INDEX,
                row,
                format!("{index}, expected {row} (contiguous from 0)"),
            ));
        }
        let expected_t = row as f64 / f64::from(meta.fps);
        if self.timestamp.value(i) != expected_t {
            return Err(c.err(
                col::TIMESTAMP,
                row,
                format!(
                    "{}, expected frame_index / fps = {expected_t}",
                    self.timestamp.value(i)
                ),
            ));
        }
        Ok(index)
    }

    /// Both gaze points, each present exactly when its validity flag says so.
    fn gaze(
        &self,
        c: &Columns<'_>,
        i: usize,
        row: usize,
    ) -> Result<(Option<[f32; 2]>, Option<[f32; 2]>)> {
        let gaze_left_px = c.vector::<2>(col::GAZE_LEFT_PX, i, row)?;
        let gaze_right_px = c.vector::<2>(col::GAZE_RIGHT_PX, i, row)?;
        if self.gaze_valid.value(i) != gaze_left_px.is_some() {
            return Err(c.err(
                col::GAZE_VALID,
                row,
                format!(
                    "{}, but gaze_left_px is {}",
                    self.gaze_valid.value(i),
                    null_word(gaze_left_px.is_some())
                ),
            ));
        }
        if self.gaze_right_valid.value(i) != gaze_right_px.is_some() {
            return Err(c.err(
                col::GAZE_RIGHT_VALID,
                row,
                format!(
                    "{}, but gaze_right_px is {}",
                    self.gaze_right_valid.value(i),
                    null_word(gaze_right_px.is_some())
                ),
            ));
        }
        Ok((gaze_left_px, gaze_right_px))
    }

    /// The subtask index, with the `subtask` name matching `subtask_names[subtask_index]`
    /// (both null for a frame outside every subtask).
    fn subtask_label(
        &self,
        c: &Columns<'_>,
        meta: &FrameTableMeta,
        i: usize,
        row: usize,
    ) -> Result<Option<u8>> {
        let (subtask_index, subtask) = (self.subtask_index, self.subtask);
        if subtask_index.is_null(i) {
            if !subtask.is_null(i) {
                return Err(c.err(col::SUBTASK, row, "set, but subtask_index is null"));
            }
            return Ok(None);
        }
        let value = subtask_index.value(i);
        let name = usize::try_from(value)
            .ok()
            .and_then(|k| meta.subtask_names.get(k))
            .ok_or_else(|| {
                c.err(
                    col::SUBTASK_INDEX,
                    row,
                    format!("{value}, expected 0..{}", meta.subtask_names.len()),
                )
            })?;
        if subtask.is_null(i) || subtask.value(i) != name {
            return Err(c.err(
                col::SUBTASK,
                row,
                format!("expected `{name}` = subtask_names[{value}]"),
            ));
        }
        // Checked against subtask_names above; the writer never has more than 256.
        Ok(Some(u8::try_from(value).map_err(|_| {
            c.err(
                col::SUBTASK_INDEX,
                row,
                format!("{value}, expected 0..=255"),
            )
        })?))
    }
}

fn null_word(present: bool) -> &'static str {
    if present {
        "set"
    } else {
        "null"
    }
}

/// Small hand-built episodes for tests here and in `dataset`.
#[cfg(test)]
pub(crate) mod fixtures {
    use image::ImageEncoder;

    use super::*;
    use gazeline_session::episode::BoundarySource;

    /// An encoded `size`x`size` PNG of one grey level.
    pub fn png(size: u32, grey: u8) -> Vec<u8> {
        let mut out = Vec::new();
        let pixels = vec![grey; (size * size * 3) as usize];
        image::codecs::png::PngEncoder::new(&mut out)
            .write_image(&pixels, size, size, image::ExtendedColorType::Rgb8)
            .expect("encoding a PNG in memory");
        out
    }

    /// `gaze.len()` frames; every state dimension of frame t is `base + t`, so every action
    /// dimension is 1 except the zero pad on the last frame. Subtask 0 on the first half,
    /// 1 on the rest.
    pub fn episode(id: &str, base: f32, gaze: &[Option<[f32; 2]>]) -> Episode {
        let n = gaze.len();
        let split_at = (n / 2) as u32;
        let frames = gaze
            .iter()
            .enumerate()
            .map(|(t, g)| {
                let last = t + 1 == n;
                Frame {
                    frame_index: t as u32,
                    image_left: png(8, t as u8),
                    image_right: png(8, 255 - t as u8),
                    state: [base + t as f32; 10],
                    action: if last { [0.0; 10] } else { [1.0; 10] },
                    action_is_pad: last,
                    gaze_left_px: *g,
                    gaze_right_px: g.map(|[x, y]| [x + 0.5, y]),
                    gaze_samples: if g.is_some() { 3 } else { 0 },
                    gaze_filled: false,
                    subtask_index: Some(u8::from(t as u32 >= split_at)),
                    t_session_s: 12.5 + t as f64 * 0.1,
                    camera_frame_index: 100 + t as u64,
                    t_camera_device_s: 1000.25 + t as f64 * 0.1,
                    t_camera_session_s: 12.5 + t as f64 * 0.1,
                    camera_frame_age_s: 0.0,
                    camera_stale: false,
                    state_age_s: 0.0,
                    state_stale: false,
                }
            })
            .collect();
        Episode {
            id: id.to_string(),
            session_id: format!("session-{id}"),
            task: "replace".to_string(),
            instruction: None,
            fps: 10,
            width_px: 8,
            height_px: 8,
            image_encoding: ImageEncoding::Png,
            has_right_gaze: true,
            subtask_names: vec!["green_pick".to_string(), "green_place".to_string()],
            subtasks: vec![
                SubtaskBoundary {
                    subtask: "green_pick".to_string(),
                    start_frame: 0,
                    source: BoundarySource::Events,
                },
                SubtaskBoundary {
                    subtask: "green_place".to_string(),
                    start_frame: split_at,
                    source: BoundarySource::Manual,
                },
            ],
            t0_session_s: 12.5,
            frames,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Episode {
        let mut e = fixtures::episode(
            "ep-001",
            0.0,
            &[Some([1.0, 2.0]), None, Some([3.5, 4.25]), Some([7.0, 0.0])],
        );
        e.frames[1].gaze_filled = true;
        e.frames[3].subtask_index = None; // an unsegmented tail
        e.frames[2].gaze_right_px = None;
        // 17 significant digits: serde_json's default parser gets such numbers wrong by one
        // unit in the last place; the header must still read back exactly.
        e.t0_session_s = 1_722.000_000_000_000_7;
        e.frames[0].t_session_s = e.t0_session_s;
        e
    }

    #[test]
    fn round_trip_gives_back_the_episode() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ep-001.parquet");
        let episode = sample();
        let bytes = write_episode(&path, &episode).unwrap();
        assert_eq!(bytes, std::fs::metadata(&path).unwrap().len());

        let table = read_episode(&path).unwrap();
        assert_eq!(table.meta.fps, 10);
        assert_eq!(table.meta.euler_convention, EULER_CONVENTION);
        assert_eq!(table.frames[2].gaze_left_px, Some([3.5, 4.25]));
        assert_eq!(table.frames[1].gaze_left_px, None);
        assert_eq!(table.into_episode(), episode);
    }

    #[test]
    fn writes_the_same_bytes_twice_in_one_row_group() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.parquet"), dir.path().join("b.parquet"));
        write_episode(&a, &sample()).unwrap();
        write_episode(&b, &sample()).unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());

        let builder = open_builder(&a).unwrap();
        let md = builder.metadata();
        assert_eq!(md.num_row_groups(), 1);
        assert_eq!(md.file_metadata().num_rows(), 4);
        let column = md.row_group(0).column(0);
        // The level is not stored in the file, only the codec.
        assert!(matches!(column.compression(), Compression::ZSTD(_)));
        let kv = md.file_metadata().key_value_metadata().unwrap();
        assert!(kv.iter().any(|k| k.key == GAZELINE_METADATA_KEY));
    }

    #[test]
    fn file_schema_is_the_frame_schema() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("e.parquet");
        write_episode(&path, &sample()).unwrap();
        let builder = open_builder(&path).unwrap();
        let schema = builder.schema();
        assert_eq!(schema.fields(), frame_schema().fields());
        let state = schema.field_with_name(col::STATE).unwrap();
        assert_eq!(
            state.metadata().get("names").unwrap(),
            &serde_json::to_string(&STATE_NAMES).unwrap()
        );
        let meta: serde_json::Value =
            serde_json::from_str(&schema.metadata()[GAZELINE_METADATA_KEY]).unwrap();
        let keys: Vec<&str> = meta
            .as_object()
            .unwrap()
            .keys()
            .map(|k| k.as_str())
            .collect();
        let mut documented: Vec<&str> = METADATA_KEYS.iter().map(|(k, _)| *k).collect();
        documented.sort();
        assert_eq!(
            keys, documented,
            "METADATA_KEYS must describe every header key"
        );
    }

    #[test]
    fn skipping_images_reads_the_rest() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("e.parquet");
        write_episode(&path, &sample()).unwrap();
        let table = read_episode_with(&path, Images::Skip).unwrap();
        assert!(table.frames.iter().all(|f| f.image_left.is_empty()));
        assert_eq!(table.frames[3].state, [3.0; 10]);
        assert_eq!(read_episode_meta(&path).unwrap(), table.meta);
    }

    #[test]
    fn empty_or_gappy_episodes_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("e.parquet");
        let mut e = sample();
        e.frames[2].frame_index = 7;
        let err = write_episode(&path, &e).unwrap_err().to_string();
        assert!(err.contains("frame 2 has frame_index 7"), "{err}");
        e.frames.clear();
        assert!(write_episode(&path, &e).is_err());
        assert!(!path.exists());
    }

    /// A file from another writer with a column of the wrong type is refused by name.
    #[test]
    fn wrong_column_type_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.parquet");
        let fields: Vec<Field> = frame_schema()
            .fields()
            .iter()
            .map(|f| {
                if f.name() == col::GAZE_SAMPLES {
                    Field::new(col::GAZE_SAMPLES, DataType::Float64, false)
                } else {
                    f.as_ref().clone()
                }
            })
            .collect();
        let schema = Arc::new(Schema::new(fields));
        let file = File::create(&path).unwrap();
        let mut w = ArrowWriter::try_new(file, schema.clone(), None).unwrap();
        w.write(&RecordBatch::new_empty(schema)).unwrap();
        w.close().unwrap();
        let err = read_episode(&path).unwrap_err().to_string();
        assert!(err.contains("bad.parquet"), "{err}");
        assert!(
            err.contains("column `gaze_samples`: type float64, expected int32"),
            "{err}"
        );
    }

    #[test]
    fn not_parquet_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("junk.parquet");
        std::fs::write(&path, b"not parquet at all").unwrap();
        let err = read_episode(&path).unwrap_err().to_string();
        assert!(
            err.contains("junk.parquet") && err.contains("not a readable Parquet"),
            "{err}"
        );
    }

    #[test]
    fn committed_schema_file_matches_generated() {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../schemas/frame_table.schema.json");
        let generated = serde_json::to_string_pretty(&frame_schema_json()).unwrap() + "\n";
        if std::env::var_os("GAZELINE_BLESS").is_some() {
            gazeline_base::fsutil::write_bytes_atomic(&path, generated.as_bytes()).unwrap();
            return;
        }
        let committed = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            committed == generated,
            "{} differs from frame_schema_json(); regenerate it with\n  \
             GAZELINE_BLESS=1 cargo test -p gazeline-formats --lib frame_table::tests::committed_schema_file_matches_generated",
            path.display()
        );
    }
}
