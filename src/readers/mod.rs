//! Readers of device formats. Each turns one device file into typed samples on session time
//! and a [`StreamReport`](crate::session::StreamReport) that accounts for every raw record.
//!
//! Structural problems (missing file, missing header or column, unknown format) are errors that
//! name the file and line; problems of single records are dropped and counted by reason, so
//! `records == kept + dropped_total()` for every stream.

pub mod camera;
pub mod gripper_csv;
pub(crate) mod lines;
pub mod rtde;
pub mod tobii_g3;

use std::io::Read;
use std::path::{Path, PathBuf};

use flate2::read::MultiGzDecoder;
use serde::Serialize;

use crate::error::{Error, IoContext, Result};
use crate::session::{
    Annotations, ImageEncoding, Session, SessionConfig, ANNOTATIONS_FILE, SESSION_FILE,
};

pub use camera::{load_image, LoadedImage};

/// The file that marks a dataset folder (written by ingest).
pub const DATASET_FILE: &str = "dataset.json";
/// The first bytes of every MCAP file.
pub const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// Read a whole session folder (or its `session.toml`): the config, the annotations, and every
/// stream with its clock map applied.
pub fn load_session(dir: &Path) -> Result<Session> {
    let dir: PathBuf = if dir.is_file() {
        dir.parent().unwrap_or(Path::new(".")).to_path_buf()
    } else {
        dir.to_path_buf()
    };
    if !dir.join(SESSION_FILE).is_file() {
        return Err(Error::invalid(
            &dir,
            format!("not a session folder: expected a {SESSION_FILE} in it"),
        ));
    }
    let config = SessionConfig::load(&dir)?;
    let annotations = match &config.annotations {
        Some(file) => Some(Annotations::load(&dir.join(file))?),
        None => {
            let default = dir.join(ANNOTATIONS_FILE);
            if default.is_file() {
                Some(Annotations::load(&default)?)
            } else {
                None
            }
        }
    };

    let cam = &config.camera;
    let gaze_cfg = &config.gaze;
    let robot_cfg = &config.robot;
    let grip = &robot_cfg.gripper;
    let (camera, (gaze, robot)) = rayon::join(
        || {
            camera::read_camera(
                &dir.join(&cam.timestamps),
                &dir.join(&cam.left),
                &dir.join(&cam.right),
                &cam.clock,
            )
        },
        || {
            rayon::join(
                || tobii_g3::read_gazedata(&dir.join(&gaze_cfg.file), &gaze_cfg.clock),
                || {
                    let column_here = grip.file.is_none().then_some(grip.column.as_str());
                    rtde::read_rtde(&dir.join(&robot_cfg.file), &robot_cfg.clock, column_here)
                },
            )
        },
    );
    let (camera, gaze, robot) = (camera?, gaze?, robot?);
    let gripper = match &grip.file {
        // A separate logger; without a clock of its own it shares the robot's.
        Some(file) => gripper_csv::read_gripper_csv(
            &dir.join(file),
            &grip.column,
            grip.clock.as_ref().unwrap_or(&robot_cfg.clock),
        )?,
        None => rtde::gripper_from_robot(&robot, &grip.column),
    };
    Ok(Session {
        dir,
        config,
        annotations,
        camera,
        gaze,
        robot,
        gripper,
    })
}

/// What a path holds, found from its content (never from its name).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(tag = "format", rename_all = "snake_case")]
pub enum DetectedFormat {
    /// A folder with `session.toml`.
    SessionDir,
    /// A `session.toml` file itself (its folder is the session).
    SessionFile,
    /// A folder with `dataset.json` (written by ingest).
    DatasetDir,
    /// An export folder (training shards, LeRobot v2.x / v3.x), found from its metadata.
    ExportDir {
        export: crate::export::ExportFormat,
    },
    /// `frame_index,t_left_s,t_right_s`.
    CameraTimestamps,
    /// Tobii Pro Glasses 3 JSON lines; `gzip` when compressed.
    TobiiG3 {
        gzip: bool,
    },
    /// Universal Robots RTDE CSV (`record.py`).
    RtdeCsv,
    /// A gripper log: `timestamp` plus value columns; `columns` are the non-timestamp ones.
    GripperCsv {
        columns: Vec<String>,
    },
    Image {
        encoding: ImageEncoding,
    },
    /// An MCAP file (gazeline episodes, ROS 2 bags, ZED SVO2).
    Mcap,
}

impl DetectedFormat {
    /// A short human name.
    pub fn describe(&self) -> String {
        match self {
            DetectedFormat::SessionDir => "session folder".into(),
            DetectedFormat::SessionFile => "session.toml".into(),
            DetectedFormat::DatasetDir => "dataset folder".into(),
            DetectedFormat::ExportDir { export } => format!("{export} export folder"),
            DetectedFormat::CameraTimestamps => "camera timestamp CSV".into(),
            DetectedFormat::TobiiG3 { gzip: true } => "Tobii Glasses 3 gazedata (gzip)".into(),
            DetectedFormat::TobiiG3 { gzip: false } => "Tobii Glasses 3 gazedata (plain)".into(),
            DetectedFormat::RtdeCsv => "UR RTDE CSV".into(),
            DetectedFormat::GripperCsv { .. } => "gripper CSV".into(),
            DetectedFormat::Image { encoding } => format!("{} image", encoding.as_str()),
            DetectedFormat::Mcap => "MCAP".into(),
        }
    }
}

/// Find what `path` holds from its content.
pub fn detect(path: &Path) -> Result<DetectedFormat> {
    if path.is_dir() {
        if path.join(SESSION_FILE).is_file() {
            return Ok(DetectedFormat::SessionDir);
        }
        if path.join(DATASET_FILE).is_file() {
            return Ok(DetectedFormat::DatasetDir);
        }
        if let Some(export) = crate::export::detect(path) {
            return Ok(DetectedFormat::ExportDir { export });
        }
        return Err(Error::invalid(
            path,
            format!(
                "unknown folder: expected a session folder (with {SESSION_FILE}) or a dataset folder (with {DATASET_FILE})"
            ),
        ));
    }
    let head = lines::head_bytes(path, 64 * 1024)?;
    if head.starts_with(MCAP_MAGIC) {
        return Ok(DetectedFormat::Mcap);
    }
    if let Some(encoding) = ImageEncoding::sniff(&head) {
        return Ok(DetectedFormat::Image { encoding });
    }
    if head.starts_with(&tobii_g3::GZIP_MAGIC) {
        // Decode the first line only.
        let file = std::fs::File::open(path).at(path)?;
        let mut text = Vec::new();
        let _ = MultiGzDecoder::new(file)
            .take(64 * 1024)
            .read_to_end(&mut text);
        if looks_like_g3(first_line(&text)) {
            return Ok(DetectedFormat::TobiiG3 { gzip: true });
        }
        return Err(unknown(
            path,
            "gzip file whose first line is not a G3 JSON object",
        ));
    }
    let first = first_line(&head);
    if looks_like_g3(first) {
        return Ok(DetectedFormat::TobiiG3 { gzip: false });
    }
    let Ok(first_text) = std::str::from_utf8(first) else {
        return Err(unknown(path, "binary content"));
    };
    let delim = lines::Delimiter::sniff(first_text);
    let mut fields = Vec::new();
    delim.split(first_text, &mut fields);
    let has = |name: &str| fields.contains(&name);
    if camera::TIMESTAMP_COLUMNS.iter().all(|c| has(c)) {
        return Ok(DetectedFormat::CameraTimestamps);
    }
    if fields
        .iter()
        .any(|f| f.starts_with("actual_") || f.starts_with("target_"))
    {
        return Ok(DetectedFormat::RtdeCsv);
    }
    if has("timestamp") && fields.len() >= 2 {
        let columns = fields
            .iter()
            .filter(|f| **f != "timestamp")
            .map(|s| s.to_string())
            .collect();
        return Ok(DetectedFormat::GripperCsv { columns });
    }
    if let Ok(text) = std::str::from_utf8(&head) {
        if let Ok(value) = text.parse::<toml::Table>() {
            if value.contains_key("session_id") && value.contains_key("format_version") {
                return Ok(DetectedFormat::SessionFile);
            }
        }
    }
    Err(unknown(path, "text that matches none of them"))
}

fn unknown(path: &Path, found: &str) -> Error {
    Error::invalid(
        path,
        format!(
            "unknown format: expected a session folder, camera timestamps CSV, Tobii G3 gazedata, \
             RTDE CSV, gripper CSV, JPEG/PNG image, MCAP file or dataset folder; found {found}"
        ),
    )
}

fn first_line(bytes: &[u8]) -> &[u8] {
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    let end = bytes
        .iter()
        .position(|&b| b == b'\n')
        .unwrap_or(bytes.len());
    let mut line = &bytes[..end];
    while let Some(rest) = line.strip_suffix(b"\r") {
        line = rest;
    }
    line
}

fn looks_like_g3(line: &[u8]) -> bool {
    if !line.trim_ascii_start().starts_with(b"{") {
        return false;
    }
    serde_json::from_slice::<serde_json::Value>(line)
        .is_ok_and(|v| v.get("type").is_some_and(|t| t.is_string()) && v.get("timestamp").is_some())
}

/// Drop and count a sample whose device time does not increase over the previous kept one
/// (`prev` = its time and line); true when it was dropped. RTDE, gripper and G3 files share
/// this rule and its messages.
pub(crate) fn drop_unless_increasing(
    report: &mut crate::session::StreamReport,
    line: u64,
    t: f64,
    prev: Option<(f64, u64)>,
) -> bool {
    use crate::session::DropReason;
    let Some((t_prev, prev_line)) = prev else {
        return false;
    };
    if t == t_prev {
        report.drop_record(
            DropReason::DuplicateTimestamp,
            line,
            format!("timestamp {t} repeats line {prev_line}"),
        );
        return true;
    }
    if t < t_prev {
        report.drop_record(
            DropReason::TimestampBackwards,
            line,
            format!("timestamp {t} is before {t_prev} (line {prev_line})"),
        );
        return true;
    }
    false
}
