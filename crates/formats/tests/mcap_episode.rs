//! The episode MCAP round trip: a hand-built session and episode (3 stereo frames as real tiny
//! JPEGs, 5 gaze samples with one lost, 4 robot rows, a gripper in its own file), written,
//! then read back through the MCAP reader and the CDR decoder.

use std::path::{Path, PathBuf};

use gazeline_base::geometry::Quat;
use gazeline_formats::mcap::records::{read_attachment, read_messages, summarize};
use gazeline_formats::mcap::{write_episode, EpisodeMeta, SourceFile, UR_JOINT_NAMES};
use gazeline_formats::ros2::msgs::{
    CompressedImage, Float64MultiArray, ImageAnnotations, JointState, PointStamped, PoseStamped,
    StringMsg,
};
use gazeline_session::episode::{BoundarySource, Episode, Frame, SubtaskBoundary, STATE_NAMES};
use gazeline_session::{
    CameraFrame, CameraStream, GazePoint, GazeSample, GazeStream, GripperSample, GripperStream,
    ImageEncoding, RobotSample, RobotStream, Session, SessionConfig,
};

const SESSION_TOML: &str = r#"format_version = 1
session_id = "s001"
task = "replace"

[camera]
format = "image_folder"
left = "camera/left"
right = "camera/right"
timestamps = "camera/timestamps.csv"
clock = { offset_s = -0.5, drift_ppm = 0.0 }
intrinsics = { width_px = 32, height_px = 24, fx_px = 30.0, fy_px = 30.0, cx_px = 16.0, cy_px = 12.0 }

[gaze]
format = "tobii_g3"
file = "gaze/gazedata.gz"
clock = { offset_s = 0.0 }

[robot]
format = "rtde_csv"
file = "robot/robot_data.csv"
clock = { offset_s = 0.0 }

[robot.gripper]
column = "position"
file = "robot/gripper.csv"
clock = { offset_s = 0.0 }
open_raw = 0.0
closed_raw = 200.0
"#;

fn jpeg(path: &Path, shade: u8) {
    let img =
        image::RgbImage::from_fn(32, 24, |x, y| image::Rgb([shade, x as u8 * 8, y as u8 * 8]));
    img.save_with_format(path, image::ImageFormat::Jpeg)
        .unwrap();
}

/// The camera clock has offset -0.5 s: frame 0 is at session time -0.5 (left) and -0.49
/// (right), so the file's time origin is -1 s.
fn session(dir: &Path) -> Session {
    let config = SessionConfig::parse(SESSION_TOML, &dir.join("session.toml")).unwrap();
    std::fs::create_dir_all(dir.join("camera/left")).unwrap();
    std::fs::create_dir_all(dir.join("camera/right")).unwrap();
    let frames = (0..3u64)
        .map(|i| {
            let left_path = dir.join(format!("camera/left/{i:06}.jpg"));
            let right_path = dir.join(format!("camera/right/{i:06}.jpg"));
            jpeg(&left_path, 40 * i as u8);
            jpeg(&right_path, 40 * i as u8 + 20);
            let t_left_device_s = i as f64 * 0.1;
            CameraFrame {
                frame_index: i,
                line: i + 2,
                t_left_device_s,
                t_right_device_s: t_left_device_s + 0.01,
                t_session_s: t_left_device_s - 0.5,
                left_path,
                right_path,
            }
        })
        .collect();
    let gaze = (0..5u64)
        .map(|i| {
            let t = -0.5 + i as f64 * 0.05;
            GazeSample {
                line: i + 1,
                t_device_s: t,
                t_session_s: t,
                point: (i != 2).then_some(GazePoint {
                    in_norm: [0.25 + 0.1 * i as f64, 0.5],
                    left_eye_seen: true,
                    right_eye_seen: true,
                }),
                point_right: None,
            }
        })
        .collect();
    let robot = (0..4u64)
        .map(|i| {
            let t = -0.45 + i as f64 * 0.1;
            RobotSample {
                line: i + 2,
                t_device_s: t,
                t_session_s: t,
                tcp_in_base_m: [0.4, -0.1 + 0.01 * i as f64, 0.3],
                tcp_rotvec_rad: [0.0, 0.0, std::f64::consts::FRAC_PI_2],
                joints_rad: Some([0.1 * i as f64, -1.5, 1.2, -1.0, -1.57, 0.0]),
                gripper_raw: None,
            }
        })
        .collect();
    let gripper = (0..2u64)
        .map(|i| GripperSample {
            line: i + 2,
            t_device_s: -0.5 + 0.2 * i as f64,
            t_session_s: -0.5 + 0.2 * i as f64,
            raw: 100.0 * i as f64,
        })
        .collect();
    Session {
        dir: dir.to_path_buf(),
        config,
        annotations: None,
        camera: CameraStream {
            frames,
            report: Default::default(),
        },
        gaze: GazeStream {
            samples: gaze,
            report: Default::default(),
            ..Default::default()
        },
        robot: RobotStream {
            samples: robot,
            report: Default::default(),
            columns: vec![],
            ..Default::default()
        },
        gripper: GripperStream {
            samples: gripper,
            report: Default::default(),
        },
        scratch: None,
    }
}

fn episode() -> Episode {
    let frames = (0..2u32)
        .map(|i| Frame {
            frame_index: i,
            image_left: vec![],
            image_right: vec![],
            state: [i as f32; 10],
            action: if i == 0 { [1.0; 10] } else { [0.0; 10] },
            action_is_pad: i == 1,
            gaze_left_px: (i == 0).then_some([8.0, 12.0]),
            gaze_right_px: None,
            gaze_samples: 2,
            gaze_filled: false,
            subtask_index: Some(i as u8),
            t_session_s: -0.4 + i as f64 * 0.1,
            camera_frame_index: i as u64,
            t_camera_device_s: 0.0,
            t_camera_session_s: 0.0,
            camera_frame_age_s: 0.0,
            camera_stale: false,
            state_age_s: 0.0,
            state_stale: false,
        })
        .collect();
    Episode {
        id: "s001".into(),
        session_id: "s001".into(),
        task: "replace".into(),
        instruction: None,
        fps: 10,
        width_px: 32,
        height_px: 24,
        image_encoding: ImageEncoding::Jpeg,
        has_right_gaze: false,
        subtask_names: vec!["green_pick".into(), "green_place".into()],
        subtasks: vec![
            SubtaskBoundary {
                subtask: "green_pick".into(),
                start_frame: 0,
                source: BoundarySource::Events,
            },
            SubtaskBoundary {
                subtask: "green_place".into(),
                start_frame: 1,
                source: BoundarySource::Manual,
            },
        ],
        t0_session_s: -0.4,
        frames,
    }
}

fn meta(dir: &Path) -> EpisodeMeta {
    std::fs::write(dir.join("session.toml"), SESSION_TOML).unwrap();
    let src = SourceFile::hash(dir, Path::new("session.toml")).unwrap();
    EpisodeMeta::new(
        Some(gazeline_formats::dataset::Split::Train),
        vec![src],
        SESSION_TOML,
    )
}

fn write(dir: &Path, name: &str) -> (PathBuf, gazeline_formats::mcap::McapWriteStats) {
    let s = session(dir);
    let path = dir.join("out").join(name);
    let stats = write_episode(&path, &s, &episode(), &meta(dir)).unwrap();
    (path, stats)
}

#[test]
fn counts_per_channel_equal_the_raw_samples() {
    let dir = tempfile::tempdir().unwrap();
    let (path, stats) = write(dir.path(), "s001.mcap");
    let s = summarize(&path).unwrap();
    assert_eq!(s.profile, "ros2");
    assert_eq!(s.library, format!("gazeline {}", env!("CARGO_PKG_VERSION")));
    assert!(s.has_summary_section);
    assert!(s.log_time_ordered);
    let expect = [
        (
            "/camera/left/image/compressed",
            "sensor_msgs/msg/CompressedImage",
            3,
        ),
        (
            "/camera/right/image/compressed",
            "sensor_msgs/msg/CompressedImage",
            3,
        ),
        (
            "/camera/left/gaze_overlay",
            "foxglove_msgs/msg/ImageAnnotations",
            3,
        ),
        ("/robot/joint_states", "sensor_msgs/msg/JointState", 4),
        ("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped", 4),
        ("/robot/gripper_raw", "std_msgs/msg/Float64MultiArray", 2),
        ("/gaze/raw", "geometry_msgs/msg/PointStamped", 5),
        ("/episode/state", "sensor_msgs/msg/JointState", 2),
        ("/episode/action", "sensor_msgs/msg/JointState", 2),
        ("/episode/gaze", "geometry_msgs/msg/PointStamped", 2),
        ("/episode/subtask", "std_msgs/msg/String", 2),
        // One per frame: ages and stale flags.
        ("/episode/staleness", "std_msgs/msg/Float64MultiArray", 2),
    ];
    assert_eq!(s.channels.len(), expect.len());
    for (topic, schema, n) in expect {
        let c = s
            .channel(topic)
            .unwrap_or_else(|| panic!("no channel {topic}"));
        assert_eq!(c.schema_name, schema, "{topic}");
        assert_eq!(c.schema_encoding, "ros2msg");
        assert_eq!(c.message_encoding, "cdr");
        assert!(c.metadata["offered_qos_profiles"].contains("reliability: 1"));
        assert_eq!(c.message_count, n, "{topic}");
        assert_eq!(stats.messages_per_topic[topic], n, "{topic}");
    }
    // 3 + 3 + 3 images and overlays, 4 + 4 robot, 2 gripper, 5 gaze, 5 x 2 episode topics.
    assert_eq!(s.message_count, 34);
    // Origin -1 s: the first samples (left frame 0, gaze 0 at -0.5 s) are at 0.5 s, the last
    // (robot row 3 at -0.15 s) at 0.85 s.
    assert_eq!(s.log_time_range_ns, Some((500_000_000, 850_000_000)));
    assert_eq!(stats.log_time_range_ns, s.log_time_range_ns);
}

#[test]
fn decoded_values_equal_the_inputs() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = write(dir.path(), "s001.mcap");
    let all = read_messages(&path, &[]).unwrap();
    // log_time order, publish_time = log_time, per-channel sequence 0, 1, 2...
    assert!(all.windows(2).all(|w| w[0].log_time_ns <= w[1].log_time_ns));
    assert!(all.iter().all(|m| m.publish_time_ns == m.log_time_ns));
    let on = |topic: &str| all.iter().filter(|m| m.topic == topic).collect::<Vec<_>>();
    for topic in ["/gaze/raw", "/robot/joint_states"] {
        let seqs: Vec<u32> = on(topic).iter().map(|m| m.sequence).collect();
        assert_eq!(seqs, (0..seqs.len() as u32).collect::<Vec<_>>());
    }

    // Robot row 1 at -0.35 s -> 0.65 s; the gripper holds row 0 (raw 0) until 0.7 s.
    let js: JointState = on("/robot/joint_states")[1].decode().unwrap();
    assert_eq!(js.header.stamp.sec, 0);
    assert_eq!(js.header.stamp.nanosec, 650_000_000);
    let mut names: Vec<&str> = UR_JOINT_NAMES.to_vec();
    names.push("gripper");
    assert_eq!(js.name, names);
    assert_eq!(js.position, vec![0.1, -1.5, 1.2, -1.0, -1.57, 0.0, 0.0]);
    // Row 3 at 0.85 s sees gripper row 1 (raw 100 of 200 -> 0.5).
    let js3: JointState = on("/robot/joint_states")[3].decode().unwrap();
    assert_eq!(js3.position[6], 0.5);
    assert_eq!(on("/robot/joint_states")[1].log_time_ns, 650_000_000);

    // 90 degrees about z.
    let pose: PoseStamped = on("/robot/tcp_pose")[0].decode().unwrap();
    let q = Quat::from_rotvec([0.0, 0.0, std::f64::consts::FRAC_PI_2]).0;
    let o = pose.pose.orientation;
    assert_eq!([o.x, o.y, o.z, o.w], q);
    assert!((o.z - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12);
    assert_eq!(pose.header.frame_id, "base");
    assert_eq!(pose.pose.position.y, -0.1);

    // Gaze: sample 0 at (0.25, 0.5) of 32x24 px; sample 2 is lost but present as NaN.
    let gaze = on("/gaze/raw");
    let g0: PointStamped = gaze[0].decode().unwrap();
    assert_eq!((g0.point.x, g0.point.y, g0.point.z), (8.0, 12.0, 0.0));
    let g2: PointStamped = gaze[2].decode().unwrap();
    assert!(g2.point.x.is_nan() && g2.point.y.is_nan());

    // Images: the JPEG bytes as they are on disk, stamped with the camera times.
    let left = on("/camera/left/image/compressed");
    let img: CompressedImage = left[1].decode().unwrap();
    assert_eq!(img.format, "jpeg");
    assert_eq!(img.header.frame_id, "camera_left");
    assert_eq!(
        img.data,
        std::fs::read(dir.path().join("camera/left/000001.jpg")).unwrap()
    );
    assert_eq!(left[1].log_time_ns, 600_000_000);
    let right: CompressedImage = on("/camera/right/image/compressed")[0].decode().unwrap();
    assert_eq!(right.header.stamp.nanosec, 510_000_000);

    // Overlay: stamped exactly as its image; image 1 (0.6 s) sits nearest gaze 2 (lost) -> no
    // circle; image 0 (0.5 s) gets gaze 0 at (8, 12) px.
    let overlays = on("/camera/left/gaze_overlay");
    for (o, im) in overlays.iter().zip(&left) {
        assert_eq!(o.log_time_ns, im.log_time_ns);
        let a: ImageAnnotations = o.decode().unwrap();
        let i: CompressedImage = im.decode().unwrap();
        assert_eq!(a.timestamp, i.header.stamp);
    }
    let a0: ImageAnnotations = overlays[0].decode().unwrap();
    assert_eq!(a0.circles.len(), 1);
    assert_eq!(
        (a0.circles[0].position.x, a0.circles[0].position.y),
        (8.0, 12.0)
    );
    let a1: ImageAnnotations = overlays[1].decode().unwrap();
    assert!(a1.circles.is_empty());

    // Episode streams.
    let st: JointState = on("/episode/state")[1].decode().unwrap();
    assert_eq!(st.name, STATE_NAMES.to_vec());
    assert_eq!(st.position, vec![1.0; 10]);
    let sub: Vec<String> = on("/episode/subtask")
        .iter()
        .map(|m| m.decode::<StringMsg>().unwrap().data)
        .collect();
    assert_eq!(sub, vec!["green_pick", "green_place"]);
    let eg: PointStamped = on("/episode/gaze")[1].decode().unwrap();
    assert!(eg.point.x.is_nan());
    let gr: Float64MultiArray = on("/robot/gripper_raw")[1].decode().unwrap();
    assert_eq!(gr.data, vec![100.0, 0.5]);
    // A wrong type is refused, not misread.
    assert!(on("/episode/subtask")[0].decode::<JointState>().is_err());
}

#[test]
fn metadata_and_attachment_are_present() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = write(dir.path(), "s001.mcap");
    let s = summarize(&path).unwrap();
    let ep = s.metadata("episode").unwrap();
    assert_eq!(ep["id"], "s001");
    assert_eq!(ep["session_id"], "s001");
    assert_eq!(ep["task"], "replace");
    assert_eq!(ep["fps"], "10");
    assert_eq!(ep["frames"], "2");
    assert_eq!(ep["split"], "train");
    assert_eq!(ep["t_origin_s"], "-1");
    assert_eq!(ep["gazeline_version"], env!("CARGO_PKG_VERSION"));
    let subtasks: serde_json::Value = serde_json::from_str(&ep["subtasks"]).unwrap();
    assert_eq!(subtasks[1]["subtask"], "green_place");
    assert_eq!(subtasks[1]["start_frame"], 1);
    assert_eq!(subtasks[1]["source"], "manual");
    let src = s.metadata("source_files").unwrap();
    assert_eq!(src["session.toml"].len(), 64);
    assert_eq!(
        s.metadata("source_file_sizes").unwrap()["session.toml"],
        SESSION_TOML.len().to_string()
    );
    assert_eq!(s.attachments.len(), 1);
    assert_eq!(s.attachments[0].name, "session.toml");
    assert_eq!(s.attachments[0].media_type, "application/toml");
    assert_eq!(
        read_attachment(&path, "session.toml").unwrap().unwrap(),
        SESSION_TOML.as_bytes()
    );
}

#[test]
fn a_second_write_gives_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let (a, _) = write(dir.path(), "a.mcap");
    let (b, _) = write(dir.path(), "b.mcap");
    let (a, b) = (std::fs::read(a).unwrap(), std::fs::read(b).unwrap());
    assert!(a.len() > 1000);
    assert!(a == b, "two writes of one episode differ");
}

#[test]
fn summarize_reads_a_file_without_summary_section() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = write(dir.path(), "s001.mcap");
    // The same messages rewritten without summary section (no statistics, no indexes).
    let full = std::fs::read(&path).unwrap();
    let mut out = Vec::new();
    {
        let mut w = mcap::WriteOptions::new()
            .profile("ros2")
            .emit_summary_records(false)
            .create(std::io::Cursor::new(&mut out))
            .unwrap();
        for m in mcap::MessageStream::new(&full).unwrap() {
            w.write(&m.unwrap()).unwrap();
        }
        w.finish().unwrap();
    }
    let bare = dir.path().join("bare.mcap");
    std::fs::write(&bare, &out).unwrap();
    let s = summarize(&bare).unwrap();
    assert!(!s.has_summary_section);
    // 3 + 3 + 3 images and overlays, 4 + 4 robot, 2 gripper, 5 gaze, 5 x 2 episode topics.
    assert_eq!(s.message_count, 34);
    assert_eq!(s.channel("/gaze/raw").unwrap().message_count, 5);
}
