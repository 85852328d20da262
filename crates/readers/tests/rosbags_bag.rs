//! A ROS 2 bag that gazeline did not write: `tests/fixtures/ros2_bag_rosbags_writer/bag/`, made by
//! the `rosbags` package's rosbag2 writer (MCAP storage) and CDR serializer
//! (`make_bag.py` beside it, which states every value asserted here). Its `expected.json` holds
//! the UR5 forward kinematics of the first joint state, worked out by that script with numpy, and
//! the counts.

use std::f64::consts::FRAC_PI_2;

use gazeline_readers::ros2_bag;
use gazeline_session::config::BagStamp;
use gazeline_session::TcpFrom;

use super::*;

fn bag_dir() -> PathBuf {
    fixture("ros2_bag_rosbags_writer")
}

fn expected() -> serde_json::Value {
    let path = bag_dir().join("expected.json");
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

fn f64s(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
}

/// Rodrigues: the rotation matrix of a rotation vector (written out, not gazeline's).
fn matrix_of_rotvec(r: [f64; 3]) -> [[f64; 3]; 3] {
    let theta = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
    if theta < 1e-12 {
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    }
    let [x, y, z] = r.map(|v| v / theta);
    let (c, s) = (theta.cos(), theta.sin());
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ]
}

#[test]
fn rosbags_written_bag_reads_as_a_session() {
    let want = expected();
    let dir = bag_dir();
    assert_eq!(
        detect(&dir.join("bag")).unwrap(),
        DetectedFormat::Ros2Bag { files: 1 }
    );
    let topics = ros2_bag::bag_topics(&ros2_bag::bag_files(&dir.join("bag")).unwrap()).unwrap();
    assert_eq!(
        topics.get("/joint_states"),
        Some(&("sensor_msgs/msg/JointState".to_string(), 51))
    );
    assert_eq!(topics.get("/rosout").map(|t| t.1), Some(2));

    let s = load_session(&dir).unwrap();
    for r in [
        &s.camera.report,
        &s.gaze.report,
        &s.robot.report,
        &s.gripper.report,
    ] {
        assert_accounted(r);
    }

    // Camera: 11 left PNGs, 10 raw rgb8 right images (none for k = 7): 10 pairs.
    assert_eq!(s.camera.report.records, 11);
    assert_eq!(s.camera.report.kept, 10);
    assert_eq!(dropped(&s.camera.report, DropReason::MissingImage), 1);
    let indices: Vec<u64> = s.camera.frames.iter().map(|f| f.frame_index).collect();
    let want_indices: Vec<u64> = want["camera"]["frame_indices"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert_eq!(indices, want_indices);
    assert_eq!(indices, [0, 1, 2, 3, 4, 5, 6, 8, 9, 10]);
    // header.stamp is 4 ms before log_time; the right image 2 ms after the left.
    let f3 = &s.camera.frames[3];
    assert!((f3.t_session_s - 0.296).abs() < 1e-6, "{}", f3.t_session_s);
    assert!((f3.t_right_device_s - f3.t_left_device_s - 0.002).abs() < 1e-6);
    // Pixel (5, 2) of frame 3: the left PNG as the rig wrote it, the right rgb8 rows unpadded.
    let left = image::open(&f3.left_path).unwrap().to_rgb8();
    let right = image::open(&f3.right_path).unwrap().to_rgb8();
    assert_eq!((left.width(), left.height()), (8, 6));
    assert_eq!((right.width(), right.height()), (8, 6));
    assert_eq!(left.get_pixel(5, 2).0, [150, 80, 60]);
    assert_eq!(right.get_pixel(5, 2).0, [200, 50, 23]);
    assert_eq!(
        f64s(&want["left_pixel_k3_x5_y2"]),
        [150.0, 80.0, 60.0],
        "make_bag.py and this test disagree"
    );

    // Robot: 51 JointStates in the driver's order, matched by name; k = 20 has a NaN joint.
    assert_eq!(s.robot.report.records, 51);
    assert_eq!(s.robot.report.kept, 50);
    assert_eq!(dropped(&s.robot.report, DropReason::Malformed), 1);
    assert!(
        s.robot.report.warnings[0].contains(":21:"),
        "{:?}",
        s.robot.report.warnings
    );
    assert_eq!(s.robot.tcp, TcpFrom::ForwardKinematics);
    let r0 = &s.robot.samples[0];
    assert_eq!(
        r0.joints_rad.unwrap(),
        [0.0, -FRAC_PI_2, 0.5, -FRAC_PI_2, 0.25, 0.0]
    );
    // The TCP by gazeline's UR5 kinematics equals the script's numpy DH chain.
    assert!(
        close(
            &r0.tcp_in_base_m,
            &f64s(&want["fk_tcp_in_base_m_k0"]),
            1e-12
        ),
        "{:?} vs {}",
        r0.tcp_in_base_m,
        want["fk_tcp_in_base_m_k0"]
    );
    let m = matrix_of_rotvec(r0.tcp_rotvec_rad);
    for (i, row) in want["fk_rotation_k0"]
        .as_array()
        .unwrap()
        .iter()
        .enumerate()
    {
        assert!(close(&m[i], &f64s(row), 1e-12), "row {i}: {m:?} vs {row}");
    }
    let r25 = s.robot.samples.iter().find(|r| r.line == 26).unwrap();
    assert!((r25.t_session_s - 0.5).abs() < 1e-6);
    assert!((r25.joints_rad.unwrap()[0] - 0.25).abs() < 1e-15);

    // Gripper: finger_joint of the same messages (all 51: the NaN was in wrist_3).
    assert_eq!((s.gripper.report.records, s.gripper.report.kept), (51, 51));
    assert!((s.gripper.samples[25].raw - 0.4).abs() < 1e-15);

    // Gaze: 101 points in px of 8 x 6; k = 10 is NaN, a lost sample.
    assert_eq!((s.gaze.report.records, s.gaze.report.kept), (101, 101));
    assert_eq!(s.gaze.samples[10].point, None);
    assert_eq!(
        s.gaze.samples.iter().filter(|g| g.point.is_none()).count(),
        1
    );
    let p = s.gaze.samples[50].point.unwrap().in_norm;
    assert!(
        close(&p, &f64s(&want["gaze"]["norm_at_50"]), 1e-12),
        "{p:?}"
    );
    assert!(close(&p, &[0.5, 0.5], 1e-12), "{p:?}");
}

#[test]
fn rosbags_written_bag_tcp_topic_is_the_pose_stamped() {
    let bag = bag_dir().join("bag");
    let robot = ros2_bag::read_bag_robot(
        &bag,
        ros2_bag::DEFAULT_JOINT_TOPIC,
        Some("/tcp_pose_broadcaster/pose"),
        &ros2_bag::UR_JOINT_NAMES.map(String::from),
        BagStamp::HeaderStamp,
        &ID,
    )
    .unwrap();
    assert_eq!((robot.report.records, robot.report.kept), (51, 51));
    assert_eq!(robot.tcp, TcpFrom::PoseColumns);
    let r2 = robot.samples[2];
    assert!(close(&r2.tcp_in_base_m, &[0.1, -0.4, 0.302], 1e-15));
    // The quaternion (0, 0, sin 0.25, cos 0.25) is 0.5 rad about z.
    assert!(close(&r2.tcp_rotvec_rad, &[0.0, 0.0, 0.5], 1e-12), "{r2:?}");
    // header.stamp: 40 ms - 4 ms after the bag's start.
    assert!((r2.t_device_s - (1_700_000_000.0 + 0.036)).abs() < 1e-6);
}
