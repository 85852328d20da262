//! The fixed-rate frame table: `DATASET/episodes/<id>.parquet`, one row per grid frame of an
//! [`Episode`], so DuckDB, Polars, pandas and Spark read a dataset without gazeline, and the
//! exporters and `dataset.json` statistics read it back here.
//!
//! Layout: the columns of [`frame_schema`] (vectors as `fixed_size_list<float32>[N]`, what
//! LeRobot and Hugging Face `datasets` expect), zstd, exactly one row group per file, and the
//! episode's header (fps, frame size, encoding, state and subtask names, Euler convention) as JSON
//! under the schema metadata key [`GAZELINE_METADATA_KEY`]. The same input always gives the same
//! bytes. `schemas/frame_table.schema.json` is generated from [`frame_schema_json`].

mod reader;
mod schema;
mod writer;

use serde::{Deserialize, Serialize};

use gazeline_base::geometry::EULER_CONVENTION;
use gazeline_session::episode::{Episode, SubtaskBoundary, STATE_NAMES};
use gazeline_session::ImageEncoding;

pub use reader::{read_episode, read_episode_meta, read_episode_with, EpisodeTable, Images};
pub use schema::{frame_schema, frame_schema_json};
pub use writer::write_episode;

/// Schema (and Parquet key-value) metadata key holding the episode header as JSON.
pub const GAZELINE_METADATA_KEY: &str = "gazeline";
/// The `format` value of that header; bumped when the table layout changes incompatibly.
pub const FRAME_TABLE_FORMAT: &str = "gazeline-frame-table/2";
/// Length of `state` and `action`.
pub const STATE_DIM: usize = STATE_NAMES.len();
/// Names of the two gaze dimensions (pixels of the stored image, origin top-left).
pub const GAZE_NAMES: [&str; 2] = ["x_px", "y_px"];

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

/// Small hand-built episodes for tests here and in `dataset`.
#[cfg(test)]
pub(crate) mod fixtures {
    use image::ImageEncoder;

    use super::*;
    use gazeline_session::episode::{BoundarySource, Frame};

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
    use std::fs::File;
    use std::path::Path;
    use std::sync::Arc;

    use arrow::datatypes::{DataType, Field, Schema};
    use arrow::record_batch::RecordBatch;
    use parquet::arrow::ArrowWriter;
    use parquet::basic::Compression;

    use super::reader::open_builder;
    use super::schema::METADATA_KEYS;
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
