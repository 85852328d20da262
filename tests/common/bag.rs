//! A ROS 2 bag written here (rosbag2 MCAP + `metadata.yaml`): camera, gaze and UR driver
//! topics with header stamps a little before their log times; shared by the bag reader's
//! tests and `clocks --receive`.
#![allow(dead_code)] // each test binary uses a part of it

use gazeline_formats::cdr::CdrWriter;
use gazeline_formats::ros2::msgs::{
    CompressedImage, Header, JointState, Point, PointStamped, Pose, PoseStamped, Quaternion, Time,
};
use gazeline_formats::ros2::RosMessage;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Log times start here (a Unix time in ns); header stamps are 5 ms earlier (capture).
pub const T0_NS: u64 = 1_700_000_000_000_000_000;
pub const STAMP_LAG_NS: u64 = 5_000_000;
/// The UR driver's order is not the kinematic one.
pub const DRIVER_ORDER: [&str; 7] = [
    "elbow_joint",
    "shoulder_lift_joint",
    "shoulder_pan_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
    "finger_joint",
];
/// Upright: (shoulder_lift, wrist_1) = -pi/2, in the driver's order above.
pub const UPRIGHT_IN_DRIVER_ORDER: [f64; 7] = [
    0.0,
    -std::f64::consts::FRAC_PI_2,
    0.0,
    -std::f64::consts::FRAC_PI_2,
    0.0,
    0.0,
    0.0,
];

fn header(log_ns: u64) -> Header {
    Header::new(Time::from_ns(log_ns - STAMP_LAG_NS), "cam")
}

/// `sensor_msgs/msg/Image` bgr8, 8x8, rows padded to 28 bytes; pixel (x, y) = (b, g, r) =
/// (10, 20 + x, 30 + y).
fn raw_bgr8(log_ns: u64) -> Vec<u8> {
    let mut w = CdrWriter::new();
    header(log_ns).write_fields(&mut w);
    w.write_u32(8); // height
    w.write_u32(8); // width
    w.write_string("bgr8");
    w.write_u8(0);
    w.write_u32(28); // step: 24 bytes of pixels + 4 of padding
    let mut data = Vec::new();
    for y in 0..8u8 {
        for x in 0..8u8 {
            data.extend_from_slice(&[10, 20 + x, 30 + y]);
        }
        data.extend_from_slice(&[0; 4]);
    }
    w.write_bytes(&data);
    w.finish()
}

fn jpeg() -> Vec<u8> {
    let img = image::RgbImage::from_fn(8, 8, |x, y| image::Rgb([(x * 8) as u8, (y * 8) as u8, 90]));
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
    out.into_inner()
}

pub struct Options {
    pub summary: bool,
    /// Split after this many ms into a second file (a bag folder).
    pub split_at_ms: Option<u64>,
    pub with_gaze: bool,
}

/// A 0.3 s bag: stereo at 20 Hz (left CompressedImage JPEG, right raw bgr8 `Image` 1 ms
/// later), JointState at 100 Hz with the gripper's finger_joint closing from 0 to 0.8 rad,
/// the TCP as PoseStamped at 100 Hz, and gaze PointStamped (px of 8x8) at 100 Hz.
/// Schemas: CompressedImage with empty data, two JointState schema records, PoseStamped
/// under its old name `geometry_msgs/PoseStamped`.
pub fn write(path: &Path, opt: &Options) -> Vec<PathBuf> {
    std::fs::create_dir_all(path).unwrap();
    let mut files = vec![];
    let mut items: Vec<(u64, &'static str, Vec<u8>)> = vec![];
    let jpg = jpeg();
    for k in 0..7u64 {
        let t = T0_NS + k * 50_000_000;
        let left = CompressedImage {
            header: header(t),
            format: "jpeg".into(),
            data: jpg.clone(),
        };
        items.push((t, "/zed/left/compressed", left.encode()));
        items.push((
            t + 1_000_000,
            "/zed/right/image_raw",
            raw_bgr8(t + 1_000_000),
        ));
    }
    for k in 0..31u64 {
        let t = T0_NS + k * 10_000_000;
        let mut position = UPRIGHT_IN_DRIVER_ORDER.to_vec();
        position[6] = 0.8 * k as f64 / 30.0;
        let js = JointState {
            header: header(t),
            name: DRIVER_ORDER.map(String::from).to_vec(),
            position,
            velocity: vec![],
            effort: vec![],
        };
        items.push((t, "/joint_states", js.encode()));
        let pose = PoseStamped {
            header: header(t),
            pose: Pose {
                position: Point {
                    x: 0.1,
                    y: -0.4,
                    z: 0.3 + 0.001 * k as f64,
                },
                orientation: Quaternion {
                    x: 1.0,
                    y: 0.0,
                    z: 0.0,
                    w: 0.0,
                },
            },
        };
        items.push((t, "/tcp_pose_broadcaster/pose", pose.encode()));
        if opt.with_gaze {
            let g = PointStamped {
                header: header(t),
                point: Point {
                    x: if k == 3 { f64::NAN } else { 4.0 },
                    y: 2.0,
                    z: 0.0,
                },
            };
            items.push((t, "/gaze", g.encode()));
        }
    }
    items.sort_by_key(|(t, topic, _)| (*t, *topic));
    let parts: Vec<Vec<&(u64, &str, Vec<u8>)>> = match opt.split_at_ms {
        None => vec![items.iter().collect()],
        Some(ms) => {
            let cut = T0_NS + ms * 1_000_000;
            vec![
                items.iter().filter(|i| i.0 < cut).collect(),
                items.iter().filter(|i| i.0 >= cut).collect(),
            ]
        }
    };
    for (n, part) in parts.iter().enumerate() {
        let file = path.join(format!("run_{n}.mcap"));
        let mut opts = mcap::WriteOptions::new()
            .profile("ros2")
            .library("libmcap 1.1.0");
        if !opt.summary {
            opts = opts.emit_summary_records(false).emit_summary_offsets(false);
        }
        let mut w = opts
            .create(std::io::BufWriter::new(
                std::fs::File::create(&file).unwrap(),
            ))
            .unwrap();
        let text = |t: &str| gazeline_formats::ros2::schema_text(t).unwrap();
        let s_img = w
            .add_schema("sensor_msgs/msg/CompressedImage", "ros2msg", b"")
            .unwrap();
        let s_raw = w
            .add_schema("sensor_msgs/msg/Image", "ros2msg", b"")
            .unwrap();
        let s_js_a = w
            .add_schema_with_id(
                10,
                "sensor_msgs/msg/JointState",
                "ros2msg",
                text("sensor_msgs/msg/JointState").as_bytes(),
            )
            .unwrap();
        let _s_js_b = w
            .add_schema_with_id(11, "sensor_msgs/msg/JointState", "ros2msg", b"")
            .unwrap();
        let s_pose = w
            .add_schema(
                "geometry_msgs/PoseStamped",
                "ros2msg",
                text("geometry_msgs/msg/PoseStamped").as_bytes(),
            )
            .unwrap();
        let s_pt = w
            .add_schema(
                "geometry_msgs/msg/PointStamped",
                "ros2msg",
                text("geometry_msgs/msg/PointStamped").as_bytes(),
            )
            .unwrap();
        let meta = BTreeMap::new();
        let mut ch = BTreeMap::new();
        for (topic, schema) in [
            ("/zed/left/compressed", s_img),
            ("/zed/right/image_raw", s_raw),
            ("/joint_states", s_js_a),
            ("/tcp_pose_broadcaster/pose", s_pose),
            ("/gaze", s_pt),
            ("/rosout", 0),
        ] {
            if topic == "/gaze" && !opt.with_gaze {
                continue;
            }
            ch.insert(topic, w.add_channel(schema, topic, "cdr", &meta).unwrap());
        }
        for (seq, (t, topic, data)) in part.iter().enumerate() {
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: ch[topic],
                    sequence: seq as u32,
                    log_time: *t,
                    publish_time: *t,
                },
                data,
            )
            .unwrap();
        }
        w.finish().unwrap();
        files.push(file);
    }
    if opt.split_at_ms.is_some() {
        std::fs::write(
            path.join("metadata.yaml"),
            "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n  relative_file_paths:\n    - run_0.mcap\n    - run_1.mcap\n  files:\n    - path: run_0.mcap\n    - path: run_1.mcap\n",
        )
        .unwrap();
    }
    files
}

/// A session whose camera, gaze and robot all come from the bag at `bag_rel`.
pub fn session_toml(bag_rel: &str, stamp: &str, tcp_topic: bool) -> String {
    format!(
        r#"format_version = 1
session_id = "bag_001"

[camera]
format = "ros2_bag"
bag = "{bag_rel}"
left_topic = "/zed/left/compressed"
right_topic = "/zed/right/image_raw"
stamp = "{stamp}"
clock = {{ offset_s = -1700000000.0 }}
intrinsics = {{ width_px = 8, height_px = 8, fx_px = 8.0, fy_px = 8.0, cx_px = 4.0, cy_px = 4.0 }}

[gaze]
format = "ros2_bag"
file = "{bag_rel}"
topic = "/gaze"
stamp = "{stamp}"
clock = {{ offset_s = -1700000000.0 }}

[robot]
format = "ros2_bag"
file = "{bag_rel}"
stamp = "{stamp}"
{tcp}clock = {{ offset_s = -1700000000.0 }}

[robot.gripper]
column = "finger_joint"
closed_raw = 0.8
"#,
        tcp = if tcp_topic {
            "tcp_topic = \"/tcp_pose_broadcaster/pose\"\n"
        } else {
            ""
        }
    )
}
