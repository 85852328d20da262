//! `session.toml`: which device file holds which stream, in which format, and how each device
//! clock maps to session time. Documented for users in `docs/session-format.md`; its JSON Schema
//! is `schemas/session.schema.json`. Paths are relative to the session folder.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::clock::ClockMap;
use crate::error::{Error, IoContext, Result};
use crate::geometry::{Pinhole, PoseConfig};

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

/// Stereo frames as two image folders plus one timestamp CSV.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub format: CameraFormat,
    /// Folder of left-eye frames named `<frame_index>.jpg|png` (any zero padding).
    pub left: PathBuf,
    pub right: PathBuf,
    /// CSV `frame_index,t_left_s,t_right_s` in the host clock.
    pub timestamps: PathBuf,
    pub clock: ClockMap,
    /// Intrinsics of each eye in pixels of the stored frames.
    pub intrinsics: Pinhole,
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
    /// `gazedata.gz` or plain `gazedata` JSON lines.
    pub file: PathBuf,
    pub clock: ClockMap,
    /// The displayed image that `gaze2d` is normalized to (origin top-left).
    #[serde(default)]
    pub displayed_image: DisplayedImage,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GazeFormat {
    /// Tobii Pro Glasses 3 `gazedata(.gz)` JSON lines.
    TobiiG3,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    pub format: RobotFormat,
    pub file: PathBuf,
    pub clock: ClockMap,
    pub gripper: GripperConfig,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotFormat {
    /// Universal Robots RTDE `record.py` CSV (space separated).
    RtdeCsv,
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
pub(crate) fn toml_error(file: &Path, text: &str, e: toml::de::Error) -> Error {
    let line = e
        .span()
        .map(|s| text[..s.start.min(text.len())].matches('\n').count() as u64 + 1)
        .unwrap_or(0);
    // One line: the toml crate's message may continue on a second.
    Error::parse(file, line, e.message().trim().replace('\n', "; "))
}
