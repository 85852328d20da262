//! One entry point per input parser, taking raw bytes, for the fuzz targets in `fuzz/` and the
//! regression test `tests/fuzz_regressions.rs`: both call the same code, so a crash the fuzzer
//! found stays fixed. Every target returns `Ok` or a typed [`Error`]; a panic is a bug.
//!
//! The readers take paths (they stream files of gigabytes), so the bytes go to a temp file
//! first; the parsers that take text or bytes are called directly.

#[cfg(feature = "hdf5")]
pub mod hdf5;

use std::io::Write;
use std::path::Path;

use gazeline_base::clock::ClockMap;
use gazeline_base::error::{Error, IoContext, Result};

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
    /// Tobii Pro SDK gaze CSV (pandas dumps with tuple cells).
    TobiiProCsv,
    /// Tobii Pro SDK HMD gaze CSV (a direction per eye).
    TobiiProHmdCsv,
    /// Pupil Cloud `gaze.csv`, alone and with the same bytes as its `blinks.csv`, and the
    /// same bytes as `world_timestamps.csv` (the scene camera's times, without the video).
    PupilCloud,
    /// TTL sync-line edges: the bytes as Glasses 3 events and as an RTDE CSV, then matched.
    SyncLines,
    /// Pupil Core `gaze_positions.csv`.
    PupilCore,
    /// HTC Vive Pro Eye SRanipal CSV (`;`).
    Sranipal,
    /// Plain time, x, y, valid CSV.
    PlainGazeCsv,
    /// A rosbag2 MCAP file: topics, then camera, gaze and robot streams.
    Ros2Bag,
    /// An XDF recording: chunks, clock sync, and every stream as gaze, robot and frame times.
    Xdf,
    /// A Neon native recording folder, its files cut from the bytes (see [`run_neon`]).
    NeonRecording,
}

impl Target {
    pub const ALL: [Target; 21] = [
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
        Target::TobiiProCsv,
        Target::TobiiProHmdCsv,
        Target::PupilCloud,
        Target::SyncLines,
        Target::PupilCore,
        Target::Sranipal,
        Target::PlainGazeCsv,
        Target::Ros2Bag,
        Target::Xdf,
        Target::NeonRecording,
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
            Target::TobiiProCsv => "tobii_pro_csv",
            Target::TobiiProHmdCsv => "tobii_pro_hmd_csv",
            Target::PupilCloud => "pupil_cloud",
            Target::SyncLines => "sync_lines",
            Target::PupilCore => "pupil_core",
            Target::Sranipal => "sranipal",
            Target::PlainGazeCsv => "plain_gaze_csv",
            Target::Ros2Bag => "ros2_bag",
            Target::Xdf => "xdf",
            Target::NeonRecording => "neon_recording",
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
            gazeline_readers::rtde::read_rtde(p, &clock, Some("actual_digital_output_bits"))
                .map(drop)?;
            gazeline_readers::rtde::read_rtde(p, &clock, None).map(drop)
        }),
        Target::GripperCsv => with_file(bytes, "gripper.csv", |p| {
            gazeline_readers::gripper_csv::read_gripper_csv(p, "position", &clock).map(drop)
        }),
        Target::TobiiG3 => with_file(bytes, "gazedata", |p| {
            gazeline_readers::tobii_g3::read_gazedata(p, &clock).map(drop)
        }),
        Target::CameraTimestamps => with_file(bytes, "timestamps.csv", |p| {
            gazeline_readers::camera::read_camera_timestamps(p, &clock).map(drop)
        }),
        Target::Mcap => with_file(bytes, "episode.mcap", |p| {
            // Each reader on its own: a failure of one must not hide a panic in the next.
            let a = gazeline_formats::mcap::records::summarize(p).map(drop);
            let b = gazeline_formats::mcap::records::read_messages(p, &[]).map(drop);
            let c = gazeline_formats::mcap::check::check_mcap_bytes(p, bytes).map(drop);
            a.and(b).and(c)
        }),
        Target::Cdr => {
            use gazeline_formats::ros2::msgs::*;
            use gazeline_formats::ros2::RosMessage;
            let bad = |e: gazeline_formats::cdr::CdrError| Error::invalid("<cdr>", e.to_string());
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
            // Every decoder runs on the bytes; they are a valid payload if one type fits.
            if results.iter().any(|r| r.is_ok()) {
                return Ok(());
            }
            results.into_iter().collect::<Result<(), _>>().map_err(bad)
        }
        Target::SessionToml => {
            let text = std::str::from_utf8(bytes)
                .map_err(|e| Error::invalid("session.toml", format!("not UTF-8: {e}")))?;
            gazeline_session::SessionConfig::parse(text, Path::new("session.toml")).map(drop)
        }
        Target::Annotations => with_file(bytes, "annotations.toml", |p| {
            gazeline_session::Annotations::load(p).map(drop)
        }),
        Target::Task => {
            let text = std::str::from_utf8(bytes)
                .map_err(|e| Error::invalid("task.toml", format!("not UTF-8: {e}")))?;
            crate::segment::TaskDef::parse(text, Path::new("task.toml")).map(drop)
        }
        Target::Image => {
            let a = with_file(bytes, "frame.jpg", |p| {
                gazeline_readers::load_image(p).map(drop)
            });
            let b = gazeline_export::images::analyze(bytes, 32, 32, true)
                .map(drop)
                .map_err(|e| Error::invalid("<image>", e));
            a.and(b)
        }
        Target::Detect => with_file(bytes, "input", |p| gazeline_readers::detect(p).map(drop)),
        Target::TobiiProCsv => with_file(bytes, "gaze.csv", |p| {
            use gazeline_readers::gaze_csv::read_tobii_pro_csv;
            read_tobii_pro_csv(p, &clock, "device_time_stamp").map(drop)?;
            read_tobii_pro_csv(p, &clock, "system_time_stamp").map(drop)
        }),
        Target::TobiiProHmdCsv => with_file(bytes, "gaze.csv", |p| {
            use gazeline_readers::gaze_csv::read_tobii_pro_hmd_csv;
            let cam = fuzz_intrinsics();
            read_tobii_pro_hmd_csv(p, &clock, "device_time_stamp", &cam, &cam).map(drop)?;
            read_tobii_pro_hmd_csv(p, &clock, "system_time_stamp", &cam, &cam).map(drop)
        }),
        Target::PupilCloud => with_file(bytes, "gaze.csv", |p| {
            use gazeline_readers::pupil_cloud;
            let size = pupil_cloud::NEON_SCENE_PX;
            pupil_cloud::read_gaze(p, &clock, size, None).map(drop)?;
            // Its own result, so an error here does not cut the blink reads short.
            let world = gazeline_readers::scene_video::read_world_timestamps_only(p, &clock);
            let blinks = pupil_cloud::read_blinks(p)?;
            pupil_cloud::read_gaze(p, &clock, size, Some(&blinks)).map(drop)?;
            world.map(drop)
        }),
        Target::SyncLines => with_file(bytes, "sync.txt", |p| {
            use gazeline_readers::sync_lines;
            let glasses = sync_lines::read_g3_syncport(p, "in");
            let robot = sync_lines::read_rtde_bit(p, "actual_digital_output_bits", 0);
            if let (Ok(g), Ok(r)) = (&glasses, &robot) {
                // Any edges, matched against themselves shifted: a fit or a typed refusal.
                let _ = crate::clocks::fit_ttl(&r.rising, &g.rising, 0.012);
            }
            glasses.map(drop)?;
            robot.map(drop)
        }),
        Target::PupilCore => with_file(bytes, "gaze_positions.csv", |p| {
            // The world camera's times too (`.npy` by its magic bytes, else Player's CSV),
            // each reader its own result.
            let world = gazeline_readers::scene_video::read_world_timestamps_only(p, &clock);
            gazeline_readers::gaze_csv::read_pupil_core(p, &clock, 0.6).map(drop)?;
            world.map(drop)
        }),
        Target::Sranipal => with_file(bytes, "sranipal.csv", |p| {
            let cam = fuzz_intrinsics();
            gazeline_readers::gaze_csv::read_sranipal_csv(p, &clock, "time(100ns)", &cam, &cam)
                .map(drop)
        }),
        Target::PlainGazeCsv => with_file(bytes, "gaze.csv", |p| {
            use gazeline_readers::gaze_csv::read_plain_csv;
            use gazeline_session::config::GazeUnits;
            let cols = ["time", "x", "y", "valid"];
            read_plain_csv(p, &clock, cols, GazeUnits::Normalized, [256, 256]).map(drop)?;
            read_plain_csv(p, &clock, cols, GazeUnits::Px, [256, 256]).map(drop)
        }),
        Target::Xdf => run_xdf(bytes, &clock),
        Target::NeonRecording => run_neon(bytes, &clock),
        Target::Ros2Bag => with_file(bytes, "bag.mcap", |p| {
            use gazeline_session::config::BagStamp;
            let files = gazeline_readers::ros2_bag::bag_files(p)?;
            let topics = gazeline_readers::ros2_bag::bag_topics(&files)?;
            // Each stream reader on every topic the bag names: none may panic.
            for t in topics.keys() {
                for stamp in [BagStamp::LogTime, BagStamp::HeaderStamp] {
                    let _ =
                        gazeline_readers::ros2_bag::read_bag_gaze(p, t, stamp, &clock, [1.0, 1.0]);
                }
            }
            Ok(())
        }),
    }
}

/// The bytes as a Neon recording folder: a first line starting with `[` is `gaze.dtype`; the
/// rest is cut in three, `gaze ps1.raw`, `gaze ps1.time` and `worn ps1.raw`, and read; then the
/// same files as the 200 Hz ones.
fn run_neon(bytes: &[u8], clock: &ClockMap) -> Result<()> {
    use gazeline_readers::neon_recording;
    let (dtype, rest) = match bytes.iter().position(|&b| b == b'\n') {
        Some(i) if bytes.first() == Some(&b'[') => (Some(&bytes[..i]), &bytes[i + 1..]),
        _ => (None, bytes),
    };
    let third = rest.len() / 3;
    let parts = [&rest[..third], &rest[third..2 * third], &rest[2 * third..]];
    let dir = tempfile::tempdir().at(std::env::temp_dir())?;
    let d = dir.path();
    let put = |name: &str, b: &[u8]| std::fs::write(d.join(name), b).at(d.join(name));
    for (names, dtype_name) in [
        (
            ["gaze ps1.raw", "gaze ps1.time", "worn ps1.raw"],
            "gaze.dtype",
        ),
        (
            ["gaze_200hz.raw", "gaze_200hz.time", "worn_200hz.raw"],
            "gaze_200hz.dtype",
        ),
    ] {
        for (name, b) in names.iter().zip(parts) {
            put(name, b)?;
        }
        if let Some(t) = dtype {
            put(dtype_name, t)?;
        }
        let _ = neon_recording::read_gaze(d, clock, [1600, 1200]);
    }
    neon_recording::read_gaze(d, clock, [1600, 1200]).map(drop)
}

/// The XDF bytes parsed, every stream synchronized and read in each role it could have.
fn run_xdf(bytes: &[u8], clock: &ClockMap) -> Result<()> {
    use gazeline_readers::xdf;
    let file = xdf::parse(bytes, Path::new("recording.xdf"))?;
    let _ = file.summaries();
    with_file(bytes, "recording.xdf", |p| {
        for s in &file.streams {
            let name = &s.info.name;
            let _ = xdf::read_gaze(p, name, None, None, [256, 256], clock);
            let _ = xdf::read_robot(
                p,
                name,
                clock,
                Some("gripper"),
                gazeline_session::config::TcpSource::Auto,
            );
            let _ = xdf::read_camera_times(p, name);
        }
        Ok(())
    })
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

/// Seeds that are easier to make than to commit by hand: a small, valid, chunked and indexed
/// MCAP (two channels, an attachment, an `episode` metadata record) and one CDR payload per
/// message type. `(target, file name, bytes)`; the regression test feeds them too.
pub fn generated_seeds() -> Vec<(Target, String, Vec<u8>)> {
    use gazeline_formats::ros2::msgs::*;
    use gazeline_formats::ros2::RosMessage;
    let mut out = Vec::new();
    let stamp = Time::from_ns(1_500_000_000);
    let joints = JointState {
        header: Header::new(stamp, "base"),
        name: vec!["shoulder_pan_joint".into(), "gripper".into()],
        position: vec![0.5, 0.25],
        velocity: vec![],
        effort: vec![],
    };
    let pose = PoseStamped {
        header: Header::new(stamp, "base"),
        pose: Pose {
            position: Point {
                x: 0.4,
                y: -0.1,
                z: 0.3,
            },
            orientation: Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            },
        },
    };
    let text = StringMsg {
        data: "green_pick".into(),
    };
    out.push((Target::Cdr, "joint_state.cdr".into(), joints.encode()));
    out.push((Target::Cdr, "pose_stamped.cdr".into(), pose.encode()));
    out.push((Target::Cdr, "string.cdr".into(), text.encode()));
    out.push((Target::Cdr, "time.cdr".into(), stamp.encode()));

    if let Ok(bytes) = small_mcap(&joints, &pose) {
        out.push((Target::Mcap, "small_episode.mcap".into(), bytes.clone()));
        out.push((Target::Ros2Bag, "small_episode.mcap".into(), bytes.clone()));
        out.push((Target::Detect, "small_episode.mcap".into(), bytes));
    }
    out
}

fn small_mcap(
    joints: &gazeline_formats::ros2::msgs::JointState,
    pose: &gazeline_formats::ros2::msgs::PoseStamped,
) -> std::result::Result<Vec<u8>, mcap::McapError> {
    use gazeline_formats::ros2::msgs::{JointState, PoseStamped};
    use gazeline_formats::ros2::RosMessage;
    use std::collections::BTreeMap;
    let mut cursor = std::io::Cursor::new(Vec::new());
    {
        let mut w = mcap::WriteOptions::new()
            .profile("ros2")
            .chunk_size(Some(256))
            .create(&mut cursor)?;
        let s1 = w.add_schema(
            JointState::TYPE_NAME,
            gazeline_formats::ros2::SCHEMA_ENCODING,
            JointState::schema_text().as_bytes(),
        )?;
        let s2 = w.add_schema(
            PoseStamped::TYPE_NAME,
            gazeline_formats::ros2::SCHEMA_ENCODING,
            PoseStamped::schema_text().as_bytes(),
        )?;
        let c1 = w.add_channel(s1, "/robot/joint_states", "cdr", &BTreeMap::new())?;
        let c2 = w.add_channel(s2, "/robot/tcp_pose", "cdr", &BTreeMap::new())?;
        for i in 0..6u32 {
            let t = 1_000_000 * u64::from(i);
            let (channel, data) = if i % 2 == 0 {
                (c1, joints.encode())
            } else {
                (c2, pose.encode())
            };
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: channel,
                    sequence: i,
                    log_time: t,
                    publish_time: t,
                },
                &data,
            )?;
        }
        w.attach(&mcap::Attachment {
            log_time: 0,
            create_time: 0,
            name: "session.toml".into(),
            media_type: "application/toml".into(),
            data: std::borrow::Cow::Borrowed(b"format_version = 1\n"),
        })?;
        let mut meta = BTreeMap::new();
        meta.insert("split".to_string(), "train".to_string());
        meta.insert("subtasks".to_string(), "[]".to_string());
        w.write_metadata(&mcap::records::Metadata {
            name: gazeline_formats::mcap::METADATA_EPISODE.into(),
            metadata: meta,
        })?;
        w.finish()?;
    }
    Ok(cursor.into_inner())
}

/// A 256x256 view for the readers that project gaze directions.
fn fuzz_intrinsics() -> gazeline_base::geometry::Pinhole {
    gazeline_base::geometry::Pinhole {
        width_px: 256,
        height_px: 256,
        fx_px: 200.0,
        fy_px: 200.0,
        cx_px: 128.0,
        cy_px: 128.0,
    }
}
