//! `session.toml`: which device file holds which stream, in which format, and how each device
//! clock maps to session time. Documented for users in `docs/session-format.md`; its JSON Schema
//! is `schemas/session.schema.json`. Paths are relative to the session folder.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use gazeline_base::kinematics::UrModel;

use gazeline_base::clock::ClockMap;
use gazeline_base::error::{Error, IoContext, Result, ResultContext};
use gazeline_base::geometry::{Pinhole, PoseConfig};

/// The file name of the session description inside a session folder.
pub const SESSION_FILE: &str = "session.toml";
/// The current `format_version` of `session.toml`.
pub const SESSION_FORMAT_VERSION: u32 = 1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionConfig {
    pub format_version: u32,
    /// Unique id of the session; the episode id derives from it.
    pub session_id: String,
    /// Task name; `replace` is built in. Selects the subtask list used by segmentation.
    #[serde(default = "default_task")]
    pub task: String,
    /// Free-form language instruction, written into exports.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub instruction: Option<String>,
    pub camera: CameraConfig,
    pub gaze: GazeConfig,
    pub robot: RobotConfig,
    /// Manual subtask boundaries and scene facts; defaults to `annotations.toml` when present.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub annotations: Option<PathBuf>,
}

fn default_task() -> String {
    "replace".to_string()
}

/// The camera: a stereo pair (two image folders plus one timestamp CSV, a bag's two topics,
/// an HDF5 episode) or a head-worn tracker's one scene camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub format: CameraFormat,
    /// `image_folder`: folder of left-eye frames named `<frame_index>.jpg|png` (any zero
    /// padding).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub left: Option<PathBuf>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub right: Option<PathBuf>,
    /// `image_folder`: CSV `frame_index,t_left_s,t_right_s` in the host clock, or an XDF
    /// recording holding the frame times (with `timestamps_stream`); `pupil_cloud`: the
    /// export's `world_timestamps.csv`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timestamps: Option<PathBuf>,
    /// `image_folder` with an XDF `timestamps`: the name or type of the LSL stream with one
    /// sample per frame pair (the frame index in its `frame_index` channel, else its first).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timestamps_stream: Option<String>,
    /// `ros2_bag`: the bag (one `.mcap` file, or a rosbag2 folder with `metadata.yaml`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bag: Option<PathBuf>,
    /// `ros2_bag`: the image topics (`sensor_msgs/msg/CompressedImage` or `Image`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub left_topic: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub right_topic: Option<String>,
    /// `ros2_bag`: which time of a message is its device time (default `log_time`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stamp: Option<BagStamp>,
    /// `hdf5_episode`: the episode file (`Pick_0.h5`); `neon_recording`: the recording folder.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub file: Option<PathBuf>,
    /// `hdf5_episode`: which images (default `global`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub images: Option<Hdf5Images>,
    /// `hdf5_episode`: the channel order of the stored image datasets (default `rgb`; frames
    /// decoded from a video are RGB whatever this says).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub channel_order: Option<ChannelOrder>,
    /// `hdf5_episode`: the video holding the frames, both eyes side by side (default
    /// `<stem>_<images>.mp4` beside the file, used when the file has no image datasets);
    /// `pupil_cloud`: the scene video (default: the one `.mp4` beside `timestamps`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub video: Option<PathBuf>,
    pub clock: ClockMap,
    /// Intrinsics of each eye in pixels of the stored frames.
    pub intrinsics: Pinhole,
    /// The right eye's intrinsics when they differ from the left's (default `intrinsics`):
    /// per-eye gaze directions (Tobii Pro HMD, SRanipal) are projected through them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub right_intrinsics: Option<Pinhole>,
    /// `base_from_camera` of the left eye (optical frame: x right, y down, z forward).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base_from_left_camera: Option<PoseConfig>,
    /// Right eye = left eye shifted by `baseline_m` along the left camera's +x.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub baseline_m: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraFormat {
    ImageFolder,
    /// Two image topics of a ROS 2 bag (MCAP storage).
    Ros2Bag,
    /// `left/right_global_img` or `_foveated_img` of an HDF5 episode (feature `hdf5`).
    Hdf5Episode,
    /// Pupil Cloud's scene video with `world_timestamps.csv` (Neon, Invisible): one camera,
    /// each frame both eyes' image.
    PupilCloud,
    /// The scene camera of a Neon native recording folder (`Neon Scene Camera v1 ps<N>.mp4`
    /// + `.time`): one camera, each frame both eyes' image.
    NeonRecording,
    /// Pupil Core's world camera: `world.mp4` with `world_timestamps.npy` (Pupil Capture's
    /// recording folder) or Pupil Player's `world_timestamps.csv` export: one camera, each
    /// frame both eyes' image.
    PupilCore,
}

/// Which images of an HDF5 episode are the frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Hdf5Images {
    /// `left/right_global_img` (T, 144, 256, 3): the 1280x720 view downsampled x5.
    #[default]
    Global,
    /// `left/right_foveated_img` (T, 320, 360, 3): a crop centred on each eye's gaze.
    Foveated,
}

impl Hdf5Images {
    /// The name in datasets (`left_global_img`) and videos (`Pick_0_global.mp4`).
    pub fn as_str(self) -> &'static str {
        match self {
            Hdf5Images::Global => "global",
            Hdf5Images::Foveated => "foveated",
        }
    }
}

/// The byte order of the three channels of stored pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ChannelOrder {
    #[default]
    Rgb,
    /// OpenCV's order (the lab's later datasets store BGR).
    Bgr,
}

/// One arm of a dual-arm recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Arm {
    Left,
    Right,
}

impl Arm {
    pub fn as_str(self) -> &'static str {
        match self {
            Arm::Left => "left",
            Arm::Right => "right",
        }
    }
}

/// The clock of a ROS 2 bag message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum BagStamp {
    /// MCAP `log_time`: when the recorder received the message (ns, recorder's clock).
    #[default]
    LogTime,
    /// The message's `header.stamp` (ns, the publisher's clock: capture time for cameras).
    HeaderStamp,
}

impl CameraFormat {
    /// The name `session.toml` gives it.
    pub fn name(self) -> &'static str {
        match self {
            CameraFormat::ImageFolder => "image_folder",
            CameraFormat::Ros2Bag => "ros2_bag",
            CameraFormat::Hdf5Episode => "hdf5_episode",
            CameraFormat::PupilCloud => "pupil_cloud",
            CameraFormat::NeonRecording => "neon_recording",
            CameraFormat::PupilCore => "pupil_core",
        }
    }
}

impl CameraConfig {
    /// A key this camera's format needs, or an error naming the key and the format.
    pub fn required<'a, T>(&self, value: &'a Option<T>, key: &str, file: &Path) -> Result<&'a T> {
        self.required_as(value, key, "", file)
    }

    /// [`Self::required`] with what the key names, said after it (`" (the recording folder)"`).
    pub fn required_as<'a, T>(
        &self,
        value: &'a Option<T>,
        key: &str,
        what: &str,
        file: &Path,
    ) -> Result<&'a T> {
        value.as_ref().ok_or_else(|| {
            Error::invalid(
                file,
                format!(
                    "camera.{key}{what} is required for camera.format = \"{}\"",
                    self.format.name()
                ),
            )
        })
    }
}

/// Which displayed image a normalized 2-D gaze point refers to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DisplayedImage {
    #[default]
    Left,
    Right,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GazeConfig {
    pub format: GazeFormat,
    /// The gaze file (see `docs/formats.md` for each format's layout).
    pub file: PathBuf,
    pub clock: ClockMap,
    /// The displayed image that the 2-D gaze point is normalized to (origin top-left).
    #[serde(default)]
    pub displayed_image: DisplayedImage,
    /// The clock column: `tobii_pro_csv` `device_time_stamp` or `system_time_stamp` (default,
    /// the host clock), `sranipal_csv` `time(100ns)` (default) or `time_stamp(ms)`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_column: Option<String>,
    /// `pupil_core`: samples below this confidence have no gaze point (default 0.6, Pupil
    /// Player's `min_data_confidence`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_confidence: Option<f64>,
    /// `plain_csv`: whether x, y are pixels or normalized to [0, 1] (default normalized).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub units: Option<GazeUnits>,
    /// `plain_csv` in pixels: the size of the image the pixels refer to (default the camera
    /// intrinsics' size).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_size_px: Option<[u32; 2]>,
    /// `plain_csv`: the names of the time (s), x, y and valid columns (default
    /// `["time", "x", "y", "valid"]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub columns: Option<[String; 4]>,
    /// `ros2_bag`: the gaze topic (`geometry_msgs/msg/PointStamped`, x and y in `units`,
    /// default px); `file` is the bag.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub topic: Option<String>,
    /// `ros2_bag`: which time of a message is its device time (default `log_time`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stamp: Option<BagStamp>,
    /// `pupil_cloud`: the blinks file (default `blinks.csv` beside `file`, used when it
    /// exists); samples inside a blink are lost samples.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub blinks: Option<PathBuf>,
    /// `xdf`: the name (or, when no name matches, the type) of the LSL gaze stream.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stream: Option<String>,
    /// `xdf`: the channel labels of the gaze point, `[x, y]` or `[left_x, left_y, right_x,
    /// right_y]` (default: channels labelled so, or the stream's two channels).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub channels: Option<Vec<String>>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GazeFormat {
    /// Tobii Pro Glasses 3 `gazedata(.gz)` JSON lines.
    TobiiG3,
    /// Tobii Pro SDK (screen-based) gaze data as CSV: split `_x`/`_y` columns or the
    /// `"(x, y)"` tuple cells of a pandas dump.
    TobiiProCsv,
    /// Tobii Pro SDK HMD gaze data (`EYETRACKER_HMD_GAZE_DATA`) as CSV: a direction per eye,
    /// projected into that eye's image.
    TobiiProHmdCsv,
    /// Pupil Labs Cloud export (Neon, Invisible): `gaze.csv` in scene-camera pixels, with
    /// `blinks.csv` beside it.
    PupilCloud,
    /// Pupil Labs Neon's native recording folder (Neon Companion): `gaze ps<N>.raw/.time`
    /// parts (or `gaze_200hz`) in scene-camera pixels, `worn` beside them; `file` names the
    /// folder.
    NeonRecording,
    /// Pupil Core `gaze_positions.csv` (Pupil Player raw data exporter).
    PupilCore,
    /// HTC Vive Pro Eye SRanipal CSV logger (`;` separated).
    SranipalCsv,
    /// Rig software's own 2-D point: time, x, y, valid.
    PlainCsv,
    /// A `geometry_msgs/msg/PointStamped` topic of a ROS 2 bag.
    Ros2Bag,
    /// `gaze` (T, 4) of an HDF5 episode: px of the 1280x720 image of each eye (feature `hdf5`).
    Hdf5Episode,
    /// A gaze stream of a Lab Streaming Layer recording (XDF), on the recorder's clock.
    Xdf,
}

/// Units of a plain CSV's gaze point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GazeUnits {
    /// [0, 1] over the displayed image, origin top-left.
    #[default]
    Normalized,
    /// Pixels of the displayed image (`image_size_px`), origin top-left.
    Px,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    pub format: RobotFormat,
    pub file: PathBuf,
    pub clock: ClockMap,
    pub gripper: GripperConfig,
    /// Rows per second of a file without a `timestamp` column: row k is at `k / rate_hz` s
    /// on the robot clock. Required for such files, ignored otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_hz: Option<f64>,
    /// Where the TCP pose comes from.
    #[serde(default, skip_serializing_if = "TcpSource::is_auto")]
    pub tcp: TcpSource,
    /// `ros2_bag`: the `sensor_msgs/msg/JointState` topic (default `/joint_states`); `file` is
    /// the bag. The gripper's `column` names its joint there.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub topic: Option<String>,
    /// `ros2_bag`: a `geometry_msgs/msg/PoseStamped` TCP topic (the UR driver's
    /// `/tcp_pose_broadcaster/pose`); without it the TCP is UR5 forward kinematics of the joints.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tcp_topic: Option<String>,
    /// `ros2_bag`: the six arm joints in kinematic order, matched by name (a name also matches
    /// a prefixed one, `ur5_shoulder_pan_joint`); default the UR driver's names.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint_names: Option<[String; 6]>,
    /// `ros2_bag`: which time of a message is its device time (default `log_time`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stamp: Option<BagStamp>,
    /// `xdf`: the name (or type) of the LSL robot stream, its channels labelled as RTDE fields.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stream: Option<String>,
    /// `hdf5_episode`: the arm whose state is the robot stream (required there).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arm: Option<Arm>,
    /// The Universal Robots model (default `ur5`), whose kinematics give the TCP wherever it
    /// comes from the joints (joint-only logs, bags without a TCP topic, HDF5 episodes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<UrModel>,
    /// The TCP offset set on the teach pendant, applied after the kinematics: `[x, y, z]` (m)
    /// and a rotation vector `[rx, ry, rz]` (rad), in the flange frame (default none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tcp_offset: Option<[f64; 6]>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotFormat {
    /// Universal Robots RTDE `record.py` CSV (space separated; comma in forks).
    RtdeCsv,
    /// SDU `ur_rtde` `startFileRecording` CSV (comma separated, 6 decimals, repeated and
    /// skipped rows from its own timer). Read by the same reader as `rtde_csv`.
    UrRtdeCsv,
    /// `JointState` (and optionally `PoseStamped`) topics of a ROS 2 bag.
    Ros2Bag,
    /// `<arm>_state` (T, 7) of an HDF5 episode: six UR5 joints + gripper (feature `hdf5`).
    Hdf5Episode,
    /// A robot stream of a Lab Streaming Layer recording (XDF): channels labelled as RTDE
    /// fields (`actual_TCP_pose_0..5`, `actual_q_0..5`, the gripper column).
    Xdf,
}

/// Where a robot row's TCP pose comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum TcpSource {
    /// `actual_TCP_pose_0..5` when the file has them, else forward kinematics of `actual_q`.
    #[default]
    Auto,
    /// `actual_TCP_pose_0..5` (required).
    PoseColumns,
    /// UR5 forward kinematics (standard DH parameters, no TCP offset) of `actual_q_0..5`.
    ForwardKinematics,
}

impl TcpSource {
    pub fn is_auto(&self) -> bool {
        *self == TcpSource::Auto
    }
}

/// Where the Robotiq-style gripper position (0 = open .. 255 = closed) comes from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperConfig {
    /// Column holding the raw position: in the robot file when `file` is absent, else in `file`.
    pub column: String,
    /// A separate CSV (`timestamp` column + `column`), on its own clock.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub file: Option<PathBuf>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clock: Option<ClockMap>,
    /// Raw value of the fully open gripper (default 0).
    #[serde(default)]
    pub open_raw: f64,
    /// Raw value of the fully closed gripper (default 255; real 2F-85 often stop near 230).
    #[serde(default = "default_closed_raw")]
    pub closed_raw: f64,
}

fn default_closed_raw() -> f64 {
    255.0
}

impl GripperConfig {
    /// Raw position to closure in [0, 1] (0 open).
    pub fn closure(&self, raw: f64) -> f64 {
        let span = self.closed_raw - self.open_raw;
        if span == 0.0 {
            return 0.0;
        }
        ((raw - self.open_raw) / span).clamp(0.0, 1.0)
    }
}

impl SessionConfig {
    /// The HDF5 episode files the session reads (each once), as paths under `dir`.
    pub fn hdf5_files(&self, dir: &Path) -> Vec<PathBuf> {
        let mut files = Vec::new();
        if self.camera.format == CameraFormat::Hdf5Episode {
            files.extend(self.camera.file.clone());
        }
        if self.gaze.format == GazeFormat::Hdf5Episode {
            files.push(self.gaze.file.clone());
        }
        if self.robot.format == RobotFormat::Hdf5Episode {
            files.push(self.robot.file.clone());
        }
        files.sort();
        files.dedup();
        files.into_iter().map(|f| dir.join(f)).collect()
    }

    /// Read and check `session.toml` in `dir` (or the file itself).
    pub fn load(path: &Path) -> Result<SessionConfig> {
        let file = if path.is_dir() {
            path.join(SESSION_FILE)
        } else {
            path.to_path_buf()
        };
        let bytes = std::fs::read(&file).at(&file)?;
        let text =
            String::from_utf8(bytes).map_err(|e| not_utf8(&file, e.as_bytes(), e.utf8_error()))?;
        Self::parse(&text, &file)
    }

    /// Parse `text` (the contents of `file`, named in errors).
    pub fn parse(text: &str, file: &Path) -> Result<SessionConfig> {
        let cfg: SessionConfig = toml::from_str(text).map_err(|e| toml_error(file, text, e))?;
        if cfg.format_version != SESSION_FORMAT_VERSION {
            return Err(Error::invalid(
                file,
                format!(
                    "format_version {} is not supported; this gazeline reads format_version {}",
                    cfg.format_version, SESSION_FORMAT_VERSION
                ),
            ));
        }
        if cfg.session_id.is_empty()
            || !cfg
                .session_id
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(Error::invalid(
                file,
                format!(
                    "session_id {:?} must be non-empty ASCII letters, digits, '_' or '-' (it names output files)",
                    cfg.session_id
                ),
            ));
        }
        let mut clocks = vec![
            ("camera.clock", &cfg.camera.clock),
            ("gaze.clock", &cfg.gaze.clock),
            ("robot.clock", &cfg.robot.clock),
        ];
        if let Some(c) = &cfg.robot.gripper.clock {
            clocks.push(("robot.gripper.clock", c));
        }
        for (name, c) in clocks {
            for (field, v) in [("offset_s", c.offset_s), ("drift_ppm", c.drift_ppm)] {
                if !v.is_finite() {
                    return Err(Error::invalid(
                        file,
                        format!("{name}.{field} is {v}; expected a finite number"),
                    ));
                }
            }
        }
        let g = &cfg.robot.gripper;
        if !g.open_raw.is_finite() || !g.closed_raw.is_finite() {
            return Err(Error::invalid(
                file,
                format!(
                    "robot.gripper.open_raw / closed_raw are {} / {}; expected finite numbers",
                    g.open_raw, g.closed_raw
                ),
            ));
        }
        Ok(cfg)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("session config serializes")
    }
}

/// Set `<table>.clock` for each `(table, clock)` in the `session.toml` at `path` (tables are
/// dot-separated paths like `gaze` or `robot.gripper`), keeping every other line and comment
/// as it is, then rename over it (`gazeline clocks --write`).
pub fn write_clocks(path: &Path, clocks: &[(&str, ClockMap)]) -> Result<()> {
    let text = std::fs::read_to_string(path).context(|| format!("reading {}", path.display()))?;
    let mut doc: toml_edit::DocumentMut = text
        .parse()
        .context(|| format!("parsing {}", path.display()))?;
    for (table, c) in clocks {
        let mut item = doc.as_item_mut();
        for key in table.split('.') {
            item = &mut item[key];
        }
        let t = item
            .as_table_like_mut()
            .ok_or_else(|| Error::invalid(path, format!("no [{table}] table")))?;
        match t.get_mut("clock") {
            Some(item) if item.is_table() => {
                let t = item.as_table_mut().expect("a table");
                t["offset_s"] = toml_edit::value(c.offset_s);
                t["drift_ppm"] = toml_edit::value(c.drift_ppm);
            }
            _ => {
                let mut clock = toml_edit::InlineTable::new();
                clock.insert("offset_s", c.offset_s.into());
                clock.insert("drift_ppm", c.drift_ppm.into());
                t.insert("clock", toml_edit::Item::Value(clock.into()));
            }
        }
    }
    gazeline_base::fsutil::write_bytes_atomic(path, doc.to_string().as_bytes())
}

/// A text file that is not UTF-8: say where and what to do (UTF-16 editors write a BOM).
pub(crate) fn not_utf8(file: &Path, bytes: &[u8], e: std::str::Utf8Error) -> Error {
    let valid = bytes.get(..e.valid_up_to()).unwrap_or_default();
    let line = valid.iter().filter(|&&b| b == b'\n').count() as u64 + 1;
    let utf16 = bytes.starts_with(&[0xFF, 0xFE]) || bytes.starts_with(&[0xFE, 0xFF]);
    Error::parse(
        file,
        line,
        format!(
            "not UTF-8 text (byte {} is invalid{}); save the file as UTF-8",
            e.valid_up_to(),
            if utf16 {
                ", the file starts with a UTF-16 byte-order mark"
            } else {
                ""
            }
        ),
    )
}

/// Turn a TOML error into `file:line: message`.
pub fn toml_error(file: &Path, text: &str, e: toml::de::Error) -> Error {
    let line = e
        .span()
        .map(|s| text[..s.start.min(text.len())].matches('\n').count() as u64 + 1)
        .unwrap_or(0);
    // One line: the toml crate's message may continue on a second.
    Error::parse(file, line, e.message().trim().replace('\n', "; "))
}
