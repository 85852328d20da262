//! Real device recordings from public repositories (`tests/fixtures/real/`, provenance and
//! licenses in its README.md), read by gazeline's readers and checked against
//! `tests/fixtures/real/expected.json`: the same files read by pandas, json and the Python
//! mcap reader (`make_expected.py`), not by gazeline.

use gazeline_base::geometry::Pinhole;
use gazeline_readers::{gaze_csv, ros2_bag};
use gazeline_session::GazeStream;

use super::*;

fn real(name: &str) -> PathBuf {
    fixture("real").join(name)
}

fn expected() -> serde_json::Value {
    let text = std::fs::read_to_string(real("expected.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn f64s(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn u64s(v: &serde_json::Value) -> Vec<u64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap())
        .collect()
}

fn n(v: &serde_json::Value) -> u64 {
    v.as_u64().unwrap()
}

fn assert_close(got: &[f64], want: &[f64], tol: f64) {
    assert_eq!(got.len(), want.len(), "{got:?} vs {want:?}");
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() <= tol, "{got:?} vs {want:?}");
    }
}

fn lost_lines(g: &GazeStream) -> Vec<u64> {
    g.samples
        .iter()
        .filter(|s| s.point.is_none() && s.point_right.is_none())
        .map(|s| s.line)
        .collect()
}

/// UR `record.py` output of a UR5e (BSD-3-Clause, RTDE_Python_Client_Library fork): space
/// separated, `\r\n`, Python repr floats, 119 columns.
#[test]
fn real_rtde_record_py_file_of_a_ur5e() {
    let want = &expected()["rtde_record_py"];
    let path = real("rtde_record_py_ur5e_crlf.csv");
    assert_eq!(
        detect(&path).unwrap(),
        DetectedFormat::RtdeCsv { timestamp: true }
    );
    let robot = rtde::read_rtde(&path, &ID, None).unwrap();
    assert_accounted(&robot.report);
    assert_eq!(robot.report.records, n(&want["rows"]));
    assert_eq!(robot.report.kept, n(&want["rows"]));
    assert_eq!(robot.columns.len() as u64, n(&want["columns"]));
    assert_eq!(
        robot.columns.last().unwrap(),
        want["last_column"].as_str().unwrap()
    );
    // Python's repr floats read back to the same f64 (pandas reads them alike).
    let t: Vec<f64> = robot.samples.iter().map(|s| s.t_device_s).collect();
    assert_eq!(t, f64s(&want["timestamp"]));
    assert_eq!(
        robot.samples[0].joints_rad.unwrap().to_vec(),
        f64s(&want["actual_q_row0"])
    );
    let last = robot.samples.last().unwrap();
    let pose: Vec<f64> = last
        .tcp_in_base_m
        .iter()
        .chain(&last.tcp_rotvec_rad)
        .copied()
        .collect();
    assert_close(&pose, &f64s(&want["actual_tcp_pose_last"]), 1e-12);
    // The arm is a UR5e: its pose is ~1.6 mm from UR5e DH kinematics, ~90 mm from the UR5 DH
    // that gazeline's check uses, which is what that check is there to show.
    let fk = robot.fk_check.unwrap();
    assert_eq!(fk.rows, n(&want["rows"]));
    let ur5_mm = want["max_fk_error_mm_ur5"].as_f64().unwrap();
    assert!(
        (fk.max_position_error_m * 1e3 - ur5_mm).abs() < 1e-6,
        "{fk:?} vs {ur5_mm}"
    );
    assert!(want["max_fk_error_mm_ur5e"].as_f64().unwrap() < 2.0);
}

/// Tobii Pro Glasses 3 `gazedata` (MIT, EyeDentify3d): the first 120 lines of a calibration
/// recording, with 20 lost samples (`"data":{}`) and 3 lost eyes (`"eyeleft":{}`).
#[test]
fn real_tobii_g3_gazedata_with_lost_samples_and_eyes() {
    let want = &expected()["tobii_g3"];
    let path = real("g3_calibration_gazedata_excerpt.jsonl");
    assert_eq!(
        detect(&path).unwrap(),
        DetectedFormat::TobiiG3 { gzip: false }
    );
    let g = tobii_g3::read_gazedata(&path, &ID).unwrap();
    assert_accounted(&g.report);
    assert_eq!(g.report.records, n(&want["lines"]));
    assert_eq!(g.report.kept, n(&want["gaze_lines"]));
    assert_eq!(lost_lines(&g), u64s(&want["lost_sample_lines"]));
    let seen = |left: bool| {
        g.samples
            .iter()
            .filter_map(|s| s.point)
            .filter(|p| {
                if left {
                    p.left_eye_seen
                } else {
                    p.right_eye_seen
                }
            })
            .count() as u64
    };
    assert_eq!(seen(true), n(&want["left_eye_seen"]));
    assert_eq!(seen(false), n(&want["right_eye_seen"]));
    assert_eq!(
        g.samples[0].t_device_s,
        want["timestamp_first"].as_f64().unwrap()
    );
    assert_eq!(
        g.samples.last().unwrap().t_device_s,
        want["timestamp_last"].as_f64().unwrap()
    );
    // gaze2d is the point, (0, 0) top-left, as written.
    assert_eq!(
        g.samples[0].point.unwrap().in_norm.to_vec(),
        f64s(&want["gaze2d_line1"])
    );
    assert_eq!(
        g.samples[43].point.unwrap().in_norm.to_vec(),
        f64s(&want["gaze2d_line44"])
    );
}

/// The SRanipal CSV logger of an HTC Vive Pro Eye (MIT, EyeDentify3d): 60 rows with eyes
/// invalid (25, 24, 8) in a blink.
#[test]
fn real_sranipal_csv_validity_bits_and_ticks() {
    let want = &expected()["sranipal"];
    let path = real("sranipal_vive_pro_eye_semicolon_crlf.csv");
    assert_eq!(detect(&path).unwrap(), DetectedFormat::SranipalCsv);
    // The intrinsics make_expected.py projects with.
    let vive = Pinhole {
        width_px: 1280,
        height_px: 720,
        fx_px: 640.0,
        fy_px: 640.0,
        cx_px: 640.0,
        cy_px: 360.0,
    };
    let g = gaze_csv::read_sranipal_csv(&path, &ID, "time(100ns)", &vive, &vive).unwrap();
    assert_accounted(&g.report);
    assert_eq!(
        (g.report.records, g.report.kept),
        (n(&want["rows"]), n(&want["rows"]))
    );
    assert_eq!(lost_lines(&g).len() as u64, n(&want["lost_samples"]));
    // Lines count the header: row k is line k + 1.
    let rows: Vec<u64> = lost_lines(&g).iter().map(|l| l - 1).collect();
    assert_eq!(rows, u64s(&want["lost_rows"]));
    // Each eye in its own image: the left eye's points in `point`, the right's in
    // `point_right`.
    assert!(g.per_eye);
    let left = g.samples.iter().filter(|s| s.point.is_some()).count();
    let right = g.samples.iter().filter(|s| s.point_right.is_some()).count();
    assert_eq!(left as u64, n(&want["left_has_direction"]));
    assert_eq!(right as u64, n(&want["right_has_direction"]));
    // .NET ticks to Unix seconds (the logger's local clock).
    assert!((g.samples[0].t_device_s - want["unix_s_first"].as_f64().unwrap()).abs() < 1e-6);
    assert!(
        (g.samples.last().unwrap().t_device_s - want["unix_s_last"].as_f64().unwrap()).abs() < 1e-6
    );
    assert_close(
        &g.samples[0].point.unwrap().in_norm,
        &f64s(&want["norm_point_row1_left"]),
        1e-9,
    );
    assert_close(
        &g.samples[0].point_right.unwrap(),
        &f64s(&want["norm_point_row1_right"]),
        1e-9,
    );
    let r = n(&want["right_only_row"]) as usize;
    assert_eq!(g.samples[r - 1].point, None);
    assert_close(
        &g.samples[r - 1].point_right.unwrap(),
        &f64s(&want["norm_point_right_only_row"]),
        1e-9,
    );
    // The int32 millisecond counter is negative in this recording; it still increases.
    let ms = gaze_csv::read_sranipal_csv(&path, &ID, "time_stamp(ms)", &vive, &vive).unwrap();
    assert_eq!(
        ms.samples[0].t_device_s,
        want["time_stamp_ms_first"].as_i64().unwrap() as f64 * 1e-3
    );
    assert_eq!(
        ms.samples.last().unwrap().t_device_s,
        want["time_stamp_ms_last"].as_i64().unwrap() as f64 * 1e-3
    );
}

/// A bag recorded by `ros2 bag record` (rosbag2's own test resource, Apache-2.0): the talker
/// demo's `std_msgs/msg/String` and `/rosout`, a channel without messages, metadata.yaml v4.
/// No public bag with the types gazeline reads was found; this checks the bag layer.
#[test]
fn real_rosbag2_recording_topics_and_counts() {
    let want = &expected()["rosbag2_talker"];
    let bag = real("rosbag2_talker");
    assert_eq!(detect(&bag).unwrap(), DetectedFormat::Ros2Bag { files: 1 });
    let files = ros2_bag::bag_files(&bag).unwrap();
    assert_eq!(files, [bag.join("talker.mcap")]);
    let topics = ros2_bag::bag_topics(&files).unwrap();
    for (topic, count) in want["message_counts"].as_object().unwrap() {
        let ty = want["types"][topic].as_str().unwrap();
        assert_eq!(
            topics.get(topic),
            Some(&(ty.to_string(), n(count))),
            "{topics:?}"
        );
    }
    // The channel metadata.yaml lists with 0 messages is there too.
    assert!(want["metadata_lists_parameter_events"].as_bool().unwrap());
    assert_eq!(topics.get("/parameter_events").map(|t| t.1), Some(0));
    // Asked for a joint-state topic, the error lists what the bag has.
    let err = ros2_bag::read_bag_robot(
        &bag,
        ros2_bag::DEFAULT_JOINT_TOPIC,
        None,
        &ros2_bag::UR_JOINT_NAMES.map(String::from),
        gazeline_session::config::BagStamp::LogTime,
        &ID,
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("the bag has no topic /joint_states (robot.topic)")
            && err.contains("/topic (std_msgs/msg/String, 10 messages)"),
        "{err}"
    );
}
