//! One entry point per input parser, taking raw bytes, for the fuzz targets in `fuzz/` and the
//! regression test `tests/fuzz_regressions.rs`: both call the same code, so a crash the fuzzer
//! found stays fixed. Every target returns `Ok` or a typed [`Error`]; a panic is a bug.
//!
//! The readers take paths (they stream files of gigabytes), so the bytes go to a temp file
//! first; the parsers that take text or bytes are called directly.

use std::io::Write;
use std::path::Path;

use crate::clock::ClockMap;
use crate::error::{Error, IoContext, Result};

/// Every parser gazeline runs on user bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// UR RTDE `record.py` CSV (and comma-separated forks).
    Rtde,
    /// Gripper CSV (`timestamp` + position column).
    GripperCsv,
    /// Tobii Glasses 3 gazedata, plain or gzip.
    TobiiG3,
    /// `camera/timestamps.csv`.
    CameraTimestamps,
    /// MCAP files: linear read with CRCs, messages, and the index checks of `verify`.
    Mcap,
    /// ROS 2 CDR payloads of every message type gazeline writes.
    Cdr,
    /// `session.toml`.
    SessionToml,
    /// `annotations.toml`.
    Annotations,
    /// Task TOML files.
    Task,
    /// JPEG/PNG frames (session load and export decoding).
    Image,
    /// Format detection (`inspect` on any file).
    Detect,
}

impl Target {
    pub const ALL: [Target; 11] = [
        Target::Rtde,
        Target::GripperCsv,
        Target::TobiiG3,
        Target::CameraTimestamps,
        Target::Mcap,
        Target::Cdr,
        Target::SessionToml,
        Target::Annotations,
        Target::Task,
        Target::Image,
        Target::Detect,
    ];

    /// The fuzz target's name (`fuzz/fuzz_targets/<name>.rs`, `fuzz/corpus/<name>/`).
    pub fn name(self) -> &'static str {
        match self {
            Target::Rtde => "rtde",
            Target::GripperCsv => "gripper_csv",
            Target::TobiiG3 => "tobii_g3",
            Target::CameraTimestamps => "camera_timestamps",
            Target::Mcap => "mcap",
            Target::Cdr => "cdr",
            Target::SessionToml => "session_toml",
            Target::Annotations => "annotations",
            Target::Task => "task",
            Target::Image => "image",
            Target::Detect => "detect",
        }
    }

    pub fn from_name(name: &str) -> Option<Target> {
        Target::ALL.into_iter().find(|t| t.name() == name)
    }
}

/// Feed `bytes` to `target`'s parser. `Ok` or a typed error; never a panic.
pub fn run(target: Target, bytes: &[u8]) -> Result<()> {
    let clock = ClockMap {
        offset_s: -1.0,
        drift_ppm: 3.0,
    };
    match target {
        Target::Rtde => with_file(bytes, "robot_data.csv", |p| {
            crate::readers::rtde::read_rtde(p, &clock, Some("actual_digital_output_bits"))
                .map(drop)?;
            crate::readers::rtde::read_rtde(p, &clock, None).map(drop)
        }),
        Target::GripperCsv => with_file(bytes, "gripper.csv", |p| {
            crate::readers::gripper_csv::read_gripper_csv(p, "position", &clock).map(drop)
        }),
        Target::TobiiG3 => with_file(bytes, "gazedata", |p| {
            crate::readers::tobii_g3::read_gazedata(p, &clock).map(drop)
        }),
        Target::CameraTimestamps => with_file(bytes, "timestamps.csv", |p| {
            crate::readers::camera::read_camera_timestamps(p, &clock).map(drop)
        }),
        Target::Mcap => with_file(bytes, "episode.mcap", |p| {
            // Each reader on its own: a failure of one must not hide a panic in the next.
            let a = crate::mcap_read::summarize(p).map(drop);
            let b = crate::mcap_read::read_messages(p, &[]).map(drop);
            let c = crate::verify::check_mcap_bytes(p, bytes).map(drop);
            a.and(b).and(c)
        }),
        Target::Cdr => {
            use crate::ros2::msgs::*;
            use crate::ros2::RosMessage;
            let bad = |e: crate::cdr::CdrError| Error::invalid("<cdr>", e.to_string());
            let results = [
                Time::decode(bytes).map(drop),
                Header::decode(bytes).map(drop),
                CompressedImage::decode(bytes).map(drop),
                JointState::decode(bytes).map(drop),
                Point::decode(bytes).map(drop),
                Quaternion::decode(bytes).map(drop),
                Pose::decode(bytes).map(drop),
                PoseStamped::decode(bytes).map(drop),
                PointStamped::decode(bytes).map(drop),
                Float64MultiArray::decode(bytes).map(drop),
                StringMsg::decode(bytes).map(drop),
                ImageAnnotations::decode(bytes).map(drop),
            ];
            results.into_iter().collect::<Result<(), _>>().map_err(bad)
        }
        Target::SessionToml => {
            let text = std::str::from_utf8(bytes)
                .map_err(|e| Error::invalid("session.toml", format!("not UTF-8: {e}")))?;
            crate::session::SessionConfig::parse(text, Path::new("session.toml")).map(drop)
        }
        Target::Annotations => with_file(bytes, "annotations.toml", |p| {
            crate::session::Annotations::load(p).map(drop)
        }),
        Target::Task => {
            let text = std::str::from_utf8(bytes)
                .map_err(|e| Error::invalid("task.toml", format!("not UTF-8: {e}")))?;
            crate::segment::TaskDef::parse(text, Path::new("task.toml")).map(drop)
        }
        Target::Image => {
            let a = with_file(bytes, "frame.jpg", |p| {
                crate::readers::load_image(p).map(drop)
            });
            let b = crate::export::images::analyze(bytes, 32, 32, true)
                .map(drop)
                .map_err(|e| Error::invalid("<image>", e));
            a.and(b)
        }
        Target::Detect => with_file(bytes, "input", |p| crate::readers::detect(p).map(drop)),
    }
}

/// Write `bytes` to a fresh temp file named `name` and call `f` on its path.
fn with_file(bytes: &[u8], name: &str, f: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let dir = tempfile::tempdir().at(std::env::temp_dir())?;
    let path = dir.path().join(name);
    let mut file = std::fs::File::create(&path).at(&path)?;
    file.write_all(bytes).at(&path)?;
    drop(file);
    f(&path)
}
