//! The full-rate episode log: `DATASET/episodes/<id>.mcap`, ROS 2 profile, `ros2msg` schemas,
//! CDR messages of standard types, so Foxglove, Rerun (`rerun file.mcap`) and ROS 2 tools open
//! it as it is.
//!
//! It holds every raw sample at its native rate next to the resampled episode streams:
//!
//! | topic | type | one message per |
//! |---|---|---|
//! | `/camera/left/image/compressed`, `/camera/right/image/compressed` | `sensor_msgs/msg/CompressedImage` | camera frame |
//! | `/camera/<eye>/gaze_overlay` | `foxglove_msgs/msg/ImageAnnotations` | frame of the eye the gaze is on |
//! | `/robot/joint_states` | `sensor_msgs/msg/JointState` | robot row |
//! | `/robot/tcp_pose` | `geometry_msgs/msg/PoseStamped` | robot row |
//! | `/robot/gripper_raw` | `std_msgs/msg/Float64MultiArray` | gripper row (own file only) |
//! | `/gaze/raw` | `geometry_msgs/msg/PointStamped` | eye-tracker sample (lost = NaN) |
//! | `/gaze/raw_right` | `geometry_msgs/msg/PointStamped` | sample of a per-eye tracker: the right eye in the right image |
//! | `/episode/state`, `/episode/action` | `sensor_msgs/msg/JointState` | episode frame |
//! | `/episode/gaze` | `geometry_msgs/msg/PointStamped` | episode frame |
//! | `/episode/subtask` | `std_msgs/msg/String` | episode frame |
//! | `/episode/staleness` | `std_msgs/msg/Float64MultiArray` | episode frame: camera_frame_age_s, camera_stale, state_age_s, state_stale (flags 0/1) |
//!
//! Clocks: every message has `log_time = publish_time = header.stamp` =
//! `t_session - t_origin_s`, where `t_origin_s` (written into the `episode` metadata) is 0
//! unless some sample is before session time 0, then the floor of the earliest one. Messages
//! are written in log-time order; ties go by topic (image before its overlay), then by sample.
//!
//! The file is byte-for-byte reproducible: single-threaded zstd, no wall-clock times, sorted maps.

pub mod check;
mod plan;
pub mod records;
mod relabel;
mod writer;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mcap::{Compression, WriteOptions};
use serde::Serialize;

use crate::mcap::records::{for_each_record, Visit};
use gazeline_base::error::{Error, Result};
use gazeline_session::episode::Episode;

pub use relabel::relabel;
pub use writer::write_episode;

pub const TOPIC_IMAGE_LEFT: &str = "/camera/left/image/compressed";
pub const TOPIC_IMAGE_RIGHT: &str = "/camera/right/image/compressed";
pub const TOPIC_OVERLAY_LEFT: &str = "/camera/left/gaze_overlay";
pub const TOPIC_OVERLAY_RIGHT: &str = "/camera/right/gaze_overlay";
pub const TOPIC_JOINT_STATES: &str = "/robot/joint_states";
pub const TOPIC_TCP_POSE: &str = "/robot/tcp_pose";
pub const TOPIC_GRIPPER_RAW: &str = "/robot/gripper_raw";
pub const TOPIC_GAZE_RAW: &str = "/gaze/raw";
/// A per-eye tracker's right eye in the right image (Tobii Pro HMD, SRanipal).
pub const TOPIC_GAZE_RAW_RIGHT: &str = "/gaze/raw_right";
pub const TOPIC_STATE: &str = "/episode/state";
pub const TOPIC_ACTION: &str = "/episode/action";
pub const TOPIC_EPISODE_GAZE: &str = "/episode/gaze";
pub const TOPIC_SUBTASK: &str = "/episode/subtask";
pub const TOPIC_STALENESS: &str = "/episode/staleness";
/// The labels (`layout.dim[0].label`) of a [`TOPIC_STALENESS`] message.
pub const STALENESS_LABELS: &str = "camera_frame_age_s,camera_stale,state_age_s,state_stale";

pub use gazeline_session::robot::{GRIPPER_JOINT_NAME, UR_JOINT_NAMES};

/// Frame ids in `header.frame_id`.
pub const FRAME_BASE: &str = "base";
pub const FRAME_CAMERA_LEFT: &str = "camera_left";
pub const FRAME_CAMERA_RIGHT: &str = "camera_right";

/// The overlay draws the raw gaze sample nearest to an image only if it is at most this far
/// from the image's stamp (a blink leaves the image without a circle).
pub const OVERLAY_MAX_GAP_S: f64 = 0.1;

/// `offered_qos_profiles` of every channel, in the form rosbag2 (Humble) records from a
/// discovered publisher: reliable, volatile, history unknown, infinite durations.
pub const OFFERED_QOS_PROFILES: &str = "- history: 3
  depth: 0
  reliability: 1
  durability: 2
  deadline:
    sec: 2147483647
    nsec: 4294967295
  lifespan:
    sec: 2147483647
    nsec: 4294967295
  liveliness: 1
  liveliness_lease_duration:
    sec: 2147483647
    nsec: 4294967295
  avoid_ros_namespace_conventions: false";

pub use gazeline_session::SourceFile;

/// What the MCAP records about an episode beyond its samples.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMeta {
    /// The side at ingest time (`None` in a sharded run, until `gazeline split`).
    pub split: Option<gazeline_session::Split>,
    pub source_files: Vec<SourceFile>,
    /// The session's `session.toml`, verbatim (becomes an attachment).
    pub session_toml: String,
    /// The session's `annotations.toml`, verbatim, when it has one (a second attachment).
    pub annotations_toml: Option<String>,
    pub gazeline_version: String,
}

impl EpisodeMeta {
    pub fn new(
        split: Option<gazeline_session::Split>,
        source_files: Vec<SourceFile>,
        session_toml: impl Into<String>,
    ) -> EpisodeMeta {
        EpisodeMeta {
            split,
            source_files,
            session_toml: session_toml.into(),
            annotations_toml: None,
            gazeline_version: env!("CARGO_PKG_VERSION").to_string(),
        }
    }

    /// The same, with the session's `annotations.toml` text attached for provenance.
    pub fn with_annotations(mut self, annotations_toml: Option<String>) -> EpisodeMeta {
        self.annotations_toml = annotations_toml;
        self
    }
}

/// Attachment names and media type of the session's text files.
pub const ATTACHMENT_SESSION_TOML: &str = "session.toml";
pub const ATTACHMENT_ANNOTATIONS_TOML: &str = "annotations.toml";
pub const MEDIA_TYPE_TOML: &str = "application/toml";
/// The metadata record with the episode's ids, labels and clocks.
pub const METADATA_EPISODE: &str = "episode";

/// What [`write_episode`] wrote, so ingest can report that every raw sample made it.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct McapWriteStats {
    /// Messages per topic (every topic of the file, zero counts included).
    pub messages_per_topic: BTreeMap<String, u64>,
    pub messages: u64,
    /// Session time of log time 0.
    pub t_origin_s: f64,
    /// First and last log time (ns), `None` for an empty file.
    pub log_time_range_ns: Option<(u64, u64)>,
    pub file_bytes: u64,
}

/// The writer settings of every episode MCAP (shared by [`write_episode`] and
/// [`relabel`](fn@relabel), so the two give the same bytes).
fn write_options(profile: &str, library: &str) -> WriteOptions {
    WriteOptions::new()
        .profile(profile)
        .library(library)
        .compression(Some(Compression::Zstd))
        // Multithreaded zstd output depends on the worker count, which defaults to the
        // machine's cores; 0 workers makes the bytes the same on every machine.
        .compression_threads(0)
        .chunk_size(Some(WriteOptions::DEFAULT_CHUNK_SIZE))
}

fn subtask_name(e: &Episode, index: Option<u8>) -> String {
    match index {
        Some(k) => e
            .subtask_names
            .get(k as usize)
            .cloned()
            .unwrap_or_else(|| format!("subtask_{k}")),
        None => String::new(),
    }
}

/// The keys of the `episode` record that segmentation and the split decide (the only ones
/// [`relabel`](fn@relabel) changes).
fn put_labels(
    ep: &mut BTreeMap<String, String>,
    episode: &Episode,
    split: Option<gazeline_session::Split>,
) {
    ep.insert(
        "split".into(),
        split.map(|s| s.as_str()).unwrap_or("").to_string(),
    );
    ep.insert("subtask_names".into(), json(&episode.subtask_names));
    ep.insert("subtasks".into(), json(&episode.subtasks));
}

/// A metadata value that is JSON (lists of names and boundaries serialize infallibly).
fn json<T: Serialize + ?Sized>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_else(|e| format!("\"<unserializable: {e}>\""))
}

/// Where the episode MCAP of `episode_id` goes inside a dataset folder.
pub fn episode_path(dataset_dir: &Path, episode_id: &str) -> PathBuf {
    dataset_dir
        .join(crate::dataset::EPISODES_DIR)
        .join(format!("{episode_id}.mcap"))
}

/// The `episode` metadata record of an episode MCAP, reading only the records before the first
/// chunk's content (metadata and attachments come first in files [`write_episode`] writes; a
/// file from elsewhere is read on until the record turns up).
pub fn read_episode_metadata(path: &Path) -> Result<BTreeMap<String, String>> {
    use mcap::records::Record;
    let mut found = None;
    for_each_record(path, |record| {
        if found.is_none() {
            if let Record::Metadata(m) = record {
                if m.name == METADATA_EPISODE {
                    found = Some(m.metadata);
                }
            }
        }
        Ok(if found.is_some() {
            Visit::Stop
        } else {
            Visit::Continue
        })
    })?;
    found.ok_or_else(|| {
        Error::invalid(
            path,
            format!(
                "no `{METADATA_EPISODE}` metadata record (not an episode MCAP written by gazeline)"
            ),
        )
    })
}
