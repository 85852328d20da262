//! A raw session: its description (`session.toml`), its annotations, and its three streams
//! read into typed samples that are already on session time.
//!
//! The device readers (crate `gazeline-readers`, `load_session`) produce these types; this crate
//! only names them, so every later stage can use a session without knowing any device format.

pub mod annotations;
pub mod config;
pub mod episode;
pub mod robot;
pub mod source;
pub mod split;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub use annotations::{Annotations, SceneFacts, ANNOTATIONS_FILE};
pub use config::{SessionConfig, SESSION_FILE};
pub use source::SourceFile;
pub use split::Split;

use gazeline_base::geometry::{self, Vec3};

/// Why a raw sample did not make it into the typed stream. Names are stable: they appear in
/// `inspect` and in the ingest reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DropReason {
    /// The line or record could not be parsed (wrong field count, not a number, bad JSON).
    Malformed,
    /// A value needed for the sample is NaN or infinite.
    NonFinite,
    /// The timestamp equals the previous kept sample's (ur_rtde's timer repeats rows).
    DuplicateTimestamp,
    /// The timestamp is before the previous kept sample's.
    TimestampBackwards,
    /// A camera row whose image file is missing.
    MissingImage,
    /// An image file that no timestamp row names.
    NoTimestamp,
    /// An image that does not decode (truncated or not an image).
    UndecodableImage,
    /// A record cut off by the end of the file (truncated gzip or a partial last line).
    Truncated,
    /// A well-formed record of another kind in the same file (a G3 line whose `type` is not
    /// `"gaze"`): not a sample of this stream, counted so every record is accounted for.
    NotGaze,
}

impl DropReason {
    pub fn as_str(self) -> &'static str {
        match self {
            DropReason::Malformed => "malformed",
            DropReason::NonFinite => "non_finite",
            DropReason::DuplicateTimestamp => "duplicate_timestamp",
            DropReason::TimestampBackwards => "timestamp_backwards",
            DropReason::MissingImage => "missing_image",
            DropReason::NoTimestamp => "no_timestamp",
            DropReason::UndecodableImage => "undecodable_image",
            DropReason::Truncated => "truncated",
            DropReason::NotGaze => "not_gaze",
        }
    }
}

/// How many warnings a stream report keeps word for word; the rest are only counted.
pub const MAX_WARNINGS_KEPT: usize = 20;

/// What a reader saw in one device file: every raw record is either kept or dropped with a
/// reason, so `records == kept + sum(dropped)`.
// Deserialize: the episode report (ingest) is read back by verify and segment.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StreamReport {
    pub file: PathBuf,
    /// Raw records (data lines, JSON objects, image files) seen.
    pub records: u64,
    pub kept: u64,
    pub dropped: BTreeMap<DropReason, u64>,
    /// The first [`MAX_WARNINGS_KEPT`] problems as `file:line: message`.
    pub warnings: Vec<String>,
    /// The file ended in the middle of a record (truncated gzip, cut last line).
    pub truncated: bool,
}

impl StreamReport {
    pub fn new(file: impl Into<PathBuf>) -> Self {
        StreamReport {
            file: file.into(),
            ..Default::default()
        }
    }

    /// Count a dropped record and keep its message if there is room.
    pub fn drop_record(&mut self, reason: DropReason, line: u64, message: impl AsRef<str>) {
        *self.dropped.entry(reason).or_insert(0) += 1;
        self.warn(line, message);
    }

    /// Keep a warning (recovered problem) that did not drop a record.
    pub fn warn(&mut self, line: u64, message: impl AsRef<str>) {
        if self.warnings.len() < MAX_WARNINGS_KEPT {
            self.warnings.push(format!(
                "{}:{}: {}",
                self.file.display(),
                line,
                message.as_ref()
            ));
        }
    }

    /// Keep a warning about the whole file (no one record: damage a format recovers from), as
    /// `path: message`.
    pub fn warn_file(&mut self, message: impl AsRef<str>) {
        if self.warnings.len() < MAX_WARNINGS_KEPT {
            self.warnings
                .push(format!("{}: {}", self.file.display(), message.as_ref()));
        }
    }

    /// Count a dropped record that is a file of its own (an image no timestamp row names); its
    /// message is kept as `path: message`.
    pub fn drop_file(&mut self, reason: DropReason, path: &Path, message: impl AsRef<str>) {
        *self.dropped.entry(reason).or_insert(0) += 1;
        if self.warnings.len() < MAX_WARNINGS_KEPT {
            self.warnings
                .push(format!("{}: {}", path.display(), message.as_ref()));
        }
    }

    pub fn dropped_total(&self) -> u64 {
        self.dropped.values().sum()
    }
}

/// One stereo frame pair as listed in `camera/timestamps.csv`. Images stay on disk until used,
/// so memory does not grow with the session's length.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFrame {
    /// The camera's frame counter (gaps mean frames the camera dropped).
    pub frame_index: u64,
    /// 1-based line in the timestamp CSV.
    pub line: u64,
    pub t_left_device_s: f64,
    pub t_right_device_s: f64,
    /// Session time of the left capture (the right one is `t_right_device_s` mapped alike).
    pub t_session_s: f64,
    pub left_path: PathBuf,
    pub right_path: PathBuf,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ImageEncoding {
    Jpeg,
    Png,
}

impl ImageEncoding {
    /// The `format` string of `sensor_msgs/CompressedImage` and the MIME subtype.
    pub fn as_str(self) -> &'static str {
        match self {
            ImageEncoding::Jpeg => "jpeg",
            ImageEncoding::Png => "png",
        }
    }

    /// Detect from the file's first bytes (never from the name).
    pub fn sniff(bytes: &[u8]) -> Option<ImageEncoding> {
        if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
            Some(ImageEncoding::Jpeg)
        } else if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
            Some(ImageEncoding::Png)
        } else {
            None
        }
    }
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct CameraStream {
    pub frames: Vec<CameraFrame>,
    pub report: StreamReport,
}

/// A valid 2-D gaze point; it exists only when the tracker reported one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GazePoint {
    /// Normalized to the displayed image: (0, 0) top-left, (1, 1) bottom-right.
    pub in_norm: [f64; 2],
    /// Which eyes the tracker still saw (a lost eye is an empty eye object in G3).
    pub left_eye_seen: bool,
    pub right_eye_seen: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GazeSample {
    /// 1-based line in the gaze file.
    pub line: u64,
    pub t_device_s: f64,
    pub t_session_s: f64,
    /// `None` for a lost sample (blink or track loss). For a per-eye tracker
    /// ([`GazeStream::per_eye`]) this is the left eye's point in the left image.
    pub point: Option<GazePoint>,
    /// Per-eye trackers only: the right eye's point in the right image (normalized, origin
    /// top-left); `None` when that eye was lost or for trackers with one 2-D point.
    pub point_right: Option<[f64; 2]>,
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct GazeStream {
    pub samples: Vec<GazeSample>,
    pub report: StreamReport,
    /// Each eye's gaze lands in its own image (Tobii Pro HMD, SRanipal: a direction per eye
    /// projected through that eye's camera): `point` is the left image's, `point_right` the
    /// right image's, whatever `gaze.displayed_image` says.
    pub per_eye: bool,
    /// Blink intervals the tracker reported beside its samples (Pupil Cloud `blinks.csv`);
    /// samples inside one are lost samples.
    pub blinks: Option<u64>,
}

/// One robot row: TCP pose in the base frame, and the gripper when it is in the same file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotSample {
    /// 1-based line in the robot file.
    pub line: u64,
    pub t_device_s: f64,
    pub t_session_s: f64,
    /// `actual_TCP_pose[0..3]` (m, base frame).
    pub tcp_in_base_m: Vec3,
    /// `actual_TCP_pose[3..6]`: rotation vector (axis * angle, rad), base frame.
    pub tcp_rotvec_rad: Vec3,
    /// `actual_q` (rad) when the recipe has it.
    pub joints_rad: Option<[f64; 6]>,
    /// Raw gripper position (0 open .. 255 closed) when the gripper column is in this file.
    pub gripper_raw: Option<f64>,
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct RobotStream {
    pub samples: Vec<RobotSample>,
    pub report: StreamReport,
    /// The header's column names, as written.
    pub columns: Vec<String>,
    pub time: RobotTime,
    pub tcp: TcpFrom,
    /// Present when the file has both the TCP pose and the joints.
    pub fk_check: Option<FkCheck>,
}

/// Where robot sample times come from.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
#[serde(tag = "source", rename_all = "snake_case")]
pub enum RobotTime {
    /// The file's `timestamp` column.
    #[default]
    TimestampColumn,
    /// No timestamp column: row k at `k / rate_hz` (`robot.rate_hz`).
    FixedRate { rate_hz: f64 },
    /// No timestamp column and no rate given: row k at k seconds (inspect only).
    RowIndex,
}

/// Where robot TCP poses come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TcpFrom {
    /// `actual_TCP_pose_0..5`.
    #[default]
    PoseColumns,
    /// UR5 forward kinematics of `actual_q_0..5` (standard DH, no TCP offset).
    ForwardKinematics,
}

/// How far a file's `actual_TCP_pose` is from UR5 forward kinematics of its `actual_q`, over
/// the kept rows. Near zero for a UR5 without a TCP offset; a tool offset or another arm model
/// shows up here.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct FkCheck {
    pub rows: u64,
    pub max_position_error_m: f64,
    pub max_rotation_error_rad: f64,
}

impl FkCheck {
    /// Compare one row's `actual_TCP_pose` with the forward kinematics of its `actual_q`.
    pub fn add(&mut self, pose: &[f64; 6], q: [f64; 6]) {
        let (p_fk, rot_fk) = gazeline_base::kinematics::ur5_forward_kinematics(q);
        let dp = geometry::norm(geometry::sub([pose[0], pose[1], pose[2]], p_fk));
        let rot = geometry::Quat::from_rotvec([pose[3], pose[4], pose[5]]);
        let d = rot.conj().compose(rot_fk).canonical();
        let angle = 2.0 * geometry::norm([d.0[0], d.0[1], d.0[2]]).atan2(d.0[3]);
        self.rows += 1;
        self.max_position_error_m = self.max_position_error_m.max(dp);
        self.max_rotation_error_rad = self.max_rotation_error_rad.max(angle);
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripperSample {
    pub line: u64,
    pub t_device_s: f64,
    pub t_session_s: f64,
    pub raw: f64,
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct GripperStream {
    pub samples: Vec<GripperSample>,
    pub report: StreamReport,
}

/// A session read from disk: typed streams on session time, plus the files they came from.
#[derive(Debug, Clone)]
pub struct Session {
    pub dir: PathBuf,
    pub config: SessionConfig,
    pub annotations: Option<Annotations>,
    pub camera: CameraStream,
    pub gaze: GazeStream,
    pub robot: RobotStream,
    /// The gripper: from the robot file's column, or from its own file.
    pub gripper: GripperStream,
    /// Where frames of a ROS 2 bag were written as files (removed when the last clone of the
    /// session goes).
    pub scratch: Option<std::sync::Arc<tempfile::TempDir>>,
}
