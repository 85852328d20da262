//! The frame table's schema: one [`ColumnSpec`] per column is the single source of the Arrow
//! schema ([`frame_schema`]) and of `schemas/frame_table.schema.json` ([`frame_schema_json`]);
//! the writer and the reader both check against it, so it stands apart from either.

use std::collections::HashMap;
use std::sync::Arc;

use arrow::datatypes::{DataType, Field, Schema, SchemaRef};

use super::{col, GAZELINE_METADATA_KEY, GAZE_NAMES, STATE_DIM};
use gazeline_session::episode::STATE_NAMES;

/// One column: its name, type, nullability and what it means. The single source of both the
/// Arrow schema and `schemas/frame_table.schema.json`.
pub(super) struct ColumnSpec {
    pub(super) name: &'static str,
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

pub(super) fn vector_item_field() -> Field {
    Field::new_list_field(DataType::Float32, false)
}

const STATE_UNIT: &str = "per dimension, see names: tcp_*_m in m (robot base frame); cos_*, sin_* \
                          unitless; gripper_closure in [0, 1], 0 = open";

pub(super) const COLUMNS: [ColumnSpec; 24] = [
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
pub(super) const METADATA_KEYS: [(&str, &str); 16] = [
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
/// [`write_episode`](super::write_episode) adds under [`GAZELINE_METADATA_KEY`]).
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

pub(super) fn type_name(data_type: &DataType) -> String {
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
