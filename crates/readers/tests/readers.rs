//! Device-format readers on small real-format fixtures (`tests/fixtures/`, the quirk in the
//! name) and on files written here (gzip, truncated gzip, camera folders with images).

// The fixtures hold real-looking values: UR5 joints at -pi/2, a tool rotated by ~pi, and G3
// numbers with the 17 significant digits the glasses write (`0.57220000000000015`).
#![allow(clippy::approx_constant, clippy::excessive_precision)]

use std::io::Write;
use std::path::{Path, PathBuf};

use gazeline_base::clock::ClockMap;
use gazeline_base::Error;
use gazeline_readers::{
    camera, detect, gripper_csv, load_image, load_session, rtde, tobii_g3, DetectedFormat,
};
use gazeline_session::{DropReason, ImageEncoding, StreamReport};

mod neon;
mod real_recordings;
mod rosbags_bag;
mod scene_camera;
mod xdf;

const ID: ClockMap = ClockMap::IDENTITY;

fn fixture(name: &str) -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
        .join("tests/fixtures")
        .join(name)
}

fn dropped(report: &StreamReport, reason: DropReason) -> u64 {
    report.dropped.get(&reason).copied().unwrap_or(0)
}

/// Every raw record is either kept or dropped.
fn assert_accounted(report: &StreamReport) {
    assert_eq!(
        report.records,
        report.kept + report.dropped_total(),
        "{report:?}"
    );
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    enc.write_all(bytes).unwrap();
    enc.finish().unwrap()
}

// ---------------------------------------------------------------- RTDE

/// The four rows every good RTDE fixture holds.
fn assert_four_good_rows(path: &Path) {
    let robot = rtde::read_rtde(path, &ID, Some("output_int_register_24")).unwrap();
    assert_eq!(robot.report.records, 4);
    assert_eq!(robot.report.kept, 4);
    assert_eq!(robot.columns.len(), 15);
    assert_eq!(robot.columns[0], "timestamp");
    assert_eq!(robot.columns[14], "runtime_state");
    let t: Vec<f64> = robot.samples.iter().map(|s| s.t_device_s).collect();
    assert_eq!(t, [15327.448, 15327.456000000002, 15327.464, 15327.472]);
    let lines: Vec<u64> = robot.samples.iter().map(|s| s.line).collect();
    assert_eq!(lines, [2, 3, 4, 5]);
    let s0 = &robot.samples[0];
    assert_eq!(s0.tcp_in_base_m, [0.10912, -0.48691, 0.43197]);
    assert_eq!(s0.tcp_rotvec_rad, [0.0012, 3.1415, 1e-05]);
    assert_eq!(
        s0.joints_rad,
        Some([
            0.1,
            -1.5707963267948966,
            1.2,
            -1.2,
            -1.5707963267948966,
            0.0
        ])
    );
    assert_eq!(
        robot.samples[1].joints_rad.unwrap()[5],
        3.567566321163677e-17
    );
    let grip: Vec<Option<f64>> = robot.samples.iter().map(|s| s.gripper_raw).collect();
    assert_eq!(grip, [Some(0.0), Some(0.0), Some(12.0), Some(40.0)]);
    assert!(
        robot.report.warnings.is_empty(),
        "{:?}",
        robot.report.warnings
    );
}

#[test]
fn rtde_crcrlf_windows_record_py() {
    let bytes = std::fs::read(fixture("rtde_crcrlf.csv")).unwrap();
    let crcrlf = bytes.windows(3).filter(|w| w == b"\r\r\n").count();
    assert_eq!(
        crcrlf, 5,
        "the quirk is in the file: every line ends with \\r\\r\\n"
    );
    assert_four_good_rows(&fixture("rtde_crcrlf.csv"));
}

#[test]
fn rtde_crlf_with_runs_of_spaces() {
    assert_four_good_rows(&fixture("rtde_crlf.csv"));
}

#[test]
fn rtde_comma_separated_fork() {
    assert_four_good_rows(&fixture("rtde_comma.csv"));
}

#[test]
fn rtde_missing_pose_column_is_an_error_at_line_1() {
    let path = fixture("rtde_missing_pose_column.csv");
    let err = rtde::read_rtde(&path, &ID, None).unwrap_err();
    match &err {
        Error::Parse {
            path: p,
            line,
            message,
        } => {
            assert_eq!(p, &path);
            assert_eq!(*line, 1);
            assert!(
                message.starts_with("missing required column actual_TCP_pose_5; columns found: \"timestamp\", \"actual_q_0\""),
                "{message}"
            );
            assert!(message.contains("\"actual_TCP_pose_4\""), "{message}");
        }
        other => panic!("expected a parse error, got {other:?}"),
    }
    assert!(err
        .to_string()
        .starts_with(&format!("{}:1: missing required column", path.display())));
}

#[test]
fn rtde_missing_gripper_column_is_an_error() {
    let path = fixture("rtde_crlf.csv");
    let err = rtde::read_rtde(&path, &ID, Some("tool_output")).unwrap_err();
    assert!(
        err.to_string().starts_with(&format!(
            "{}:1: missing gripper column \"tool_output\"",
            path.display()
        )),
        "{err}"
    );
}

#[test]
fn rtde_nan_row_is_dropped_as_non_finite() {
    let path = fixture("rtde_nan_row.csv");
    let robot = rtde::read_rtde(&path, &ID, None).unwrap();
    assert_eq!(robot.report.records, 4);
    assert_eq!(robot.report.kept, 3);
    assert_eq!(dropped(&robot.report, DropReason::NonFinite), 1);
    assert_accounted(&robot.report);
    assert_eq!(
        robot.report.warnings,
        [format!(
            "{}:3: column actual_TCP_pose_2 is nan",
            path.display()
        )]
    );
    let lines: Vec<u64> = robot.samples.iter().map(|s| s.line).collect();
    assert_eq!(lines, [2, 4, 5]);
    assert_eq!(
        robot.samples[0].gripper_raw, None,
        "no gripper column asked for"
    );
}

#[test]
fn rtde_duplicate_timestamp_is_dropped() {
    let path = fixture("rtde_duplicate_ts.csv");
    let robot = rtde::read_rtde(&path, &ID, None).unwrap();
    assert_eq!((robot.report.records, robot.report.kept), (4, 3));
    assert_eq!(dropped(&robot.report, DropReason::DuplicateTimestamp), 1);
    assert_accounted(&robot.report);
    assert_eq!(
        robot.report.warnings,
        [format!(
            "{}:3: timestamp 15327.448 repeats line 2",
            path.display()
        )]
    );
}

#[test]
fn rtde_backwards_timestamp_is_dropped() {
    let path = fixture("rtde_backwards_ts.csv");
    let robot = rtde::read_rtde(&path, &ID, None).unwrap();
    assert_eq!(robot.report.kept, 3);
    assert_eq!(dropped(&robot.report, DropReason::TimestampBackwards), 1);
    assert_accounted(&robot.report);
    assert_eq!(
        robot.report.warnings,
        [format!(
            "{}:4: timestamp 15327.452 is before 15327.456000000002 (line 3)",
            path.display()
        )]
    );
    let t: Vec<f64> = robot.samples.iter().map(|s| s.t_device_s).collect();
    assert_eq!(t, [15327.448, 15327.456000000002, 15327.472]);
}

#[test]
fn rtde_short_row_is_malformed() {
    let path = fixture("rtde_short_row.csv");
    let robot = rtde::read_rtde(&path, &ID, None).unwrap();
    assert_eq!(robot.report.kept, 3);
    assert_eq!(dropped(&robot.report, DropReason::Malformed), 1);
    assert_eq!(
        robot.report.warnings,
        [format!(
            "{}:4: expected 15 fields like the header, got 10",
            path.display()
        )]
    );
}

#[test]
fn rtde_cut_last_row_is_truncated() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("robot_data.csv");
    let text = std::fs::read_to_string(fixture("rtde_crlf.csv")).unwrap();
    // Keep line 5 up to its 3rd field, with no line end.
    let start = text.rfind("\r\n15327.472").unwrap();
    let cut = start + "\r\n15327.472  0.1  -1.57".len();
    std::fs::write(&path, &text[..cut]).unwrap();
    let robot = rtde::read_rtde(&path, &ID, None).unwrap();
    assert_eq!((robot.report.records, robot.report.kept), (4, 3));
    assert!(robot.report.truncated);
    assert_eq!(dropped(&robot.report, DropReason::Truncated), 1);
    assert_eq!(
        robot.report.warnings,
        [format!(
            "{}:5: the last line is cut off: 3 of 15 fields and no line end",
            path.display()
        )]
    );
}

#[test]
fn rtde_clock_map_is_applied() {
    let clock = ClockMap {
        offset_s: -15327.448,
        drift_ppm: 0.0,
    };
    let robot = rtde::read_rtde(&fixture("rtde_crlf.csv"), &clock, None).unwrap();
    assert_eq!(robot.samples[0].t_session_s, 0.0);
    assert!((robot.samples[3].t_session_s - 0.024).abs() < 1e-9);
}

#[test]
fn rtde_gripper_stream_from_robot_rows() {
    let robot = rtde::read_rtde(
        &fixture("rtde_crlf.csv"),
        &ID,
        Some("output_int_register_24"),
    )
    .unwrap();
    let gripper = rtde::gripper_from_robot(&robot, "output_int_register_24");
    let raw: Vec<f64> = gripper.samples.iter().map(|s| s.raw).collect();
    assert_eq!(raw, [0.0, 0.0, 12.0, 40.0]);
    assert_eq!(gripper.samples[2].line, 4);
    assert_eq!(gripper.report.records, 4);
    assert_accounted(&gripper.report);
}

// ---------------------------------------------------------------- gripper CSV

#[test]
fn gripper_csv_on_its_own_clock() {
    let path = fixture("gripper_comma.csv");
    let clock = ClockMap {
        offset_s: 2.0,
        drift_ppm: 0.0,
    };
    let g = gripper_csv::read_gripper_csv(&path, "position", &clock).unwrap();
    assert_eq!(g.report.records, 5);
    let raw: Vec<f64> = g.samples.iter().map(|s| s.raw).collect();
    assert_eq!(raw, [0.0, 3.0, 230.0]);
    assert_eq!(g.samples[2].t_session_s, 2.08);
    assert_eq!(dropped(&g.report, DropReason::NonFinite), 1);
    assert_eq!(dropped(&g.report, DropReason::Malformed), 1);
    assert_accounted(&g.report);
    assert_eq!(
        g.report.warnings[1],
        format!(
            "{}:5: expected numbers in timestamp and position, got \"0.06,abc\"",
            path.display()
        )
    );
    let err = gripper_csv::read_gripper_csv(&path, "gPO", &clock).unwrap_err();
    assert!(err
        .to_string()
        .starts_with(&format!("{}:1: missing column gPO", path.display())));
}

// ---------------------------------------------------------------- Tobii Glasses 3

#[test]
fn g3_plain_and_gzip_read_the_same() {
    let plain = fixture("g3_plain.jsonl");
    let g = tobii_g3::read_gazedata(&plain, &ID).unwrap();
    assert_eq!((g.report.records, g.report.kept), (5, 5));
    assert!(!g.report.truncated);
    let p0 = g.samples[0].point.unwrap();
    assert_eq!(g.samples[0].t_device_s, 0.006684);
    assert_eq!(p0.in_norm, [0.57220000000000015, 0.51820000000000022]);
    assert!(p0.left_eye_seen && p0.right_eye_seen);
    assert_eq!(g.samples[4].t_device_s, 0.046684);
    assert_eq!(g.samples[4].line, 5);

    // Same bytes gzip'ed under a name that says nothing: detected by the magic bytes.
    let dir = tempfile::tempdir().unwrap();
    let gz = dir.path().join("gazedata");
    std::fs::write(&gz, gzip(&std::fs::read(&plain).unwrap())).unwrap();
    let z = tobii_g3::read_gazedata(&gz, &ID).unwrap();
    assert_eq!(z.samples, g.samples);
    assert_eq!(z.report.records, 5);
    assert!(!z.report.truncated);
    assert_eq!(detect(&gz).unwrap(), DetectedFormat::TobiiG3 { gzip: true });
    assert_eq!(
        detect(&plain).unwrap(),
        DetectedFormat::TobiiG3 { gzip: false }
    );

    // Two gzip members back to back (a recorder that appends): both are read.
    let mut two = gzip(&std::fs::read(&plain).unwrap());
    two.extend(gzip(
        b"{\"type\":\"gaze\",\"timestamp\":0.056684,\"data\":{}}\n",
    ));
    std::fs::write(&gz, two).unwrap();
    let z = tobii_g3::read_gazedata(&gz, &ID).unwrap();
    assert_eq!(z.samples.len(), 6);
    assert_eq!(z.samples[5].point, None);
}

#[test]
fn g3_lost_sample_is_kept_without_a_point() {
    let g = tobii_g3::read_gazedata(&fixture("g3_lost_sample.jsonl"), &ID).unwrap();
    assert_eq!(g.report.kept, 4);
    assert_eq!(g.report.dropped_total(), 0);
    let has_point: Vec<bool> = g.samples.iter().map(|s| s.point.is_some()).collect();
    assert_eq!(has_point, [true, false, true, true]);
    assert_eq!(g.samples[1].t_device_s, 0.01);
    assert_eq!(g.samples[1].line, 2);
}

#[test]
fn g3_lost_eye_keeps_the_point() {
    let g = tobii_g3::read_gazedata(&fixture("g3_lost_eye.jsonl"), &ID).unwrap();
    assert_eq!(g.report.kept, 3);
    let p1 = g.samples[1].point.unwrap();
    assert_eq!(p1.in_norm, [0.25, 0.75]);
    assert!(p1.left_eye_seen && !p1.right_eye_seen);
    let p2 = g.samples[2].point.unwrap();
    assert!(!p2.left_eye_seen && p2.right_eye_seen);
}

#[test]
fn g3_bad_json_line_is_malformed() {
    let path = fixture("g3_bad_json_line.jsonl");
    let g = tobii_g3::read_gazedata(&path, &ID).unwrap();
    assert_eq!((g.report.records, g.report.kept), (4, 3));
    assert_eq!(dropped(&g.report, DropReason::Malformed), 1);
    assert!(!g.report.truncated);
    assert_eq!(g.report.warnings.len(), 1);
    assert!(
        g.report.warnings[0].starts_with(&format!("{}:3: expected a JSON object", path.display())),
        "{:?}",
        g.report.warnings
    );
    let lines: Vec<u64> = g.samples.iter().map(|s| s.line).collect();
    assert_eq!(lines, [1, 2, 4]);
}

#[test]
fn g3_lines_of_other_types_are_counted_not_kept() {
    let g = tobii_g3::read_gazedata(&fixture("g3_mixed_types.jsonl"), &ID).unwrap();
    assert_eq!((g.report.records, g.report.kept), (3, 2));
    assert_eq!(dropped(&g.report, DropReason::NotGaze), 1);
    assert!(g.report.warnings[0].ends_with(":2: line of type \"syncport\", not \"gaze\""));
}

#[test]
fn g3_backwards_and_duplicate_timestamps() {
    let g = tobii_g3::read_gazedata(&fixture("g3_backwards_ts.jsonl"), &ID).unwrap();
    // 0.0, 0.02, 0.01 (backwards), 0.02 (equal to the last kept), 0.03
    let t: Vec<f64> = g.samples.iter().map(|s| s.t_device_s).collect();
    assert_eq!(t, [0.0, 0.02, 0.03]);
    assert_eq!(dropped(&g.report, DropReason::TimestampBackwards), 1);
    assert_eq!(dropped(&g.report, DropReason::DuplicateTimestamp), 1);
    assert_accounted(&g.report);
}

/// 200 samples at 100 Hz, gzip'ed.
fn g3_lines(n: usize) -> String {
    (0..n)
        .map(|i| {
            format!(
                "{{\"type\":\"gaze\",\"timestamp\":{:.6},\"data\":{{\"gaze2d\":[0.5,{:.4}],\"eyeleft\":{{\"pupildiameter\":3.1}},\"eyeright\":{{\"pupildiameter\":3.2}}}}}}\n",
                i as f64 * 0.01,
                i as f64 / n as f64
            )
        })
        .collect()
}

#[test]
fn g3_gzip_cut_in_the_trailer_keeps_every_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("gazedata.gz");
    let full = gzip(g3_lines(200).as_bytes());
    // Cut the 8-byte trailer (CRC32 + size) in half: all the text decodes, the member is short.
    std::fs::write(&path, &full[..full.len() - 4]).unwrap();
    let g = tobii_g3::read_gazedata(&path, &ID).unwrap();
    assert!(g.report.truncated);
    assert_eq!(g.report.kept, 200);
    assert_eq!(g.report.records, 200);
    assert_eq!(dropped(&g.report, DropReason::Truncated), 0);
    assert_eq!(g.report.warnings.len(), 1);
    assert_eq!(
        g.report.warnings,
        [format!(
            "{}:201: gzip stream ends early (truncated file): stopped here",
            path.display()
        )]
    );
}

#[test]
fn g3_gzip_cut_in_the_middle_keeps_what_was_read() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("gazedata.gz");
    let text = g3_lines(200);
    let full = gzip(text.as_bytes());
    std::fs::write(&path, &full[..full.len() / 2]).unwrap();
    let g = tobii_g3::read_gazedata(&path, &ID).unwrap();
    assert!(g.report.truncated);
    assert!(
        g.report.kept > 0 && g.report.kept < 200,
        "{}",
        g.report.kept
    );
    assert_accounted(&g.report);
    // A partial last line is counted as Truncated (at most one).
    assert!(dropped(&g.report, DropReason::Truncated) <= 1);
    assert_eq!(
        g.report.dropped_total(),
        dropped(&g.report, DropReason::Truncated)
    );
    // What was kept is exactly the start of the file.
    for (i, s) in g.samples.iter().enumerate() {
        assert_eq!(s.line, i as u64 + 1);
        assert_eq!(s.t_device_s, (i as f64 * 0.01 * 1e6).round() / 1e6);
    }
}

#[test]
fn g3_plain_file_with_a_cut_last_line_is_truncated() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("gazedata");
    let text = g3_lines(3);
    std::fs::write(&path, &text[..text.len() - 20]).unwrap();
    let g = tobii_g3::read_gazedata(&path, &ID).unwrap();
    assert_eq!((g.report.records, g.report.kept), (3, 2));
    assert!(g.report.truncated);
    assert_eq!(dropped(&g.report, DropReason::Truncated), 1);
    assert!(g.report.warnings[0]
        .starts_with(&format!("{}:3: the last line is cut off", path.display())));
}

#[test]
fn g3_missing_file_names_what_was_expected() {
    let err = tobii_g3::read_gazedata(Path::new("/nonexistent/gazedata.gz"), &ID).unwrap_err();
    assert_eq!(
        err.to_string(),
        "/nonexistent/gazedata.gz: missing file: expected the Tobii Glasses 3 gazedata (JSON lines, gzip or plain) here"
    );
}

// ---------------------------------------------------------------- camera

fn write_jpeg(path: &Path, w: u32, h: u32) {
    let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 8) as u8, (y * 8) as u8, 90]));
    img.save_with_format(path, image::ImageFormat::Jpeg)
        .unwrap();
}

/// Frames 0..=5 listed except 3 (the camera dropped it); frame 5 has no right image; frame 6
/// has images but no row; the left image of frame 2 is a truncated JPEG.
fn camera_folder(root: &Path) -> PathBuf {
    let cam = root.join("camera");
    for side in ["left", "right"] {
        std::fs::create_dir_all(cam.join(side)).unwrap();
        for i in [0u32, 1, 2, 4, 5, 6] {
            if side == "right" && i == 5 {
                continue;
            }
            write_jpeg(&cam.join(side).join(format!("{i:06}.jpg")), 16, 12);
        }
    }
    std::fs::write(cam.join("left").join("notes.txt"), "not a frame").unwrap();
    let cut = cam.join("left/000002.jpg");
    let bytes = std::fs::read(&cut).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    std::fs::write(
        cam.join("timestamps.csv"),
        "frame_index,t_left_s,t_right_s\r\n0,10.0,10.001\r\n1,10.0625,10.0635\r\n2,10.125,10.126\r\n4,10.25,10.251\r\n5,10.3125,10.3135\r\n",
    )
    .unwrap();
    cam
}

#[test]
fn camera_folder_with_dropped_frame_missing_image_and_orphan() {
    let dir = tempfile::tempdir().unwrap();
    let cam = camera_folder(dir.path());
    let clock = ClockMap {
        offset_s: -10.0,
        drift_ppm: 0.0,
    };
    let s = camera::read_camera(
        &cam.join("timestamps.csv"),
        &cam.join("left"),
        &cam.join("right"),
        &clock,
    )
    .unwrap();
    let idx: Vec<u64> = s.frames.iter().map(|f| f.frame_index).collect();
    assert_eq!(idx, [0, 1, 2, 4]);
    assert_eq!(s.report.records, 6, "5 rows + 1 image pair without a row");
    assert_eq!(dropped(&s.report, DropReason::MissingImage), 1);
    assert_eq!(dropped(&s.report, DropReason::NoTimestamp), 1);
    assert_accounted(&s.report);
    let ts = cam.join("timestamps.csv");
    assert_eq!(
        s.report.warnings,
        [
            format!("{}:6: frame 5: no right image file", ts.display()),
            format!(
                "{}: frame 6 has image files but no row in {}",
                cam.join("left/000006.jpg").display(),
                ts.display()
            ),
        ]
    );
    let f3 = &s.frames[3];
    assert_eq!(
        (f3.line, f3.t_left_device_s, f3.t_right_device_s),
        (5, 10.25, 10.251)
    );
    assert_eq!(f3.t_session_s, 0.25);
    assert_eq!(f3.left_path, cam.join("left/000004.jpg"));

    // Images are only decoded on demand: the good one loads, the cut one is an error naming it.
    let img = load_image(&s.frames[0].left_path).unwrap();
    assert_eq!(
        (img.encoding, img.width_px, img.height_px),
        (ImageEncoding::Jpeg, 16, 12)
    );
    let err = load_image(&s.frames[2].left_path).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.starts_with(&format!(
            "{}: JPEG is truncated",
            cam.join("left/000002.jpg").display()
        )),
        "{msg}"
    );
}

#[test]
fn camera_timestamps_quirks() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("timestamps.csv");
    std::fs::write(
        &csv,
        "frame_index,t_left_s,t_right_s\n0,1.0,1.0\n1,1.0,1.0\n2,0.5,0.5\n3,nan,1.2\nx,1.3,1.3\n4,1.4\n5,1.5,1.5\n",
    )
    .unwrap();
    let s = camera::read_camera_timestamps(&csv, &ID).unwrap();
    let idx: Vec<u64> = s.frames.iter().map(|f| f.frame_index).collect();
    assert_eq!(idx, [0, 5]);
    assert_eq!(dropped(&s.report, DropReason::DuplicateTimestamp), 1);
    assert_eq!(dropped(&s.report, DropReason::TimestampBackwards), 1);
    assert_eq!(dropped(&s.report, DropReason::NonFinite), 1);
    assert_eq!(dropped(&s.report, DropReason::Malformed), 2);
    assert_accounted(&s.report);

    std::fs::write(&csv, "0,1.0,1.0\n").unwrap();
    let err = camera::read_camera_timestamps(&csv, &ID).unwrap_err();
    assert!(err.to_string().starts_with(&format!(
        "{}:1: expected a header with columns frame_index,t_left_s,t_right_s; missing frame_index, t_left_s, t_right_s",
        csv.display()
    )));
}

#[test]
fn load_image_png_and_not_an_image() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("frame.jpg"); // a PNG under a .jpg name: content decides
    image::GrayImage::new(5, 3)
        .save_with_format(&png, image::ImageFormat::Png)
        .unwrap();
    let img = load_image(&png).unwrap();
    assert_eq!(
        (img.encoding, img.width_px, img.height_px),
        (ImageEncoding::Png, 5, 3)
    );
    assert_eq!(
        detect(&png).unwrap(),
        DetectedFormat::Image {
            encoding: ImageEncoding::Png
        }
    );
    let bytes = std::fs::read(&png).unwrap();
    std::fs::write(&png, &bytes[..bytes.len() - 20]).unwrap();
    assert!(load_image(&png).is_err(), "a truncated PNG must not load");

    let txt = dir.path().join("x.png");
    std::fs::write(&txt, "hello").unwrap();
    let err = load_image(&txt).unwrap_err();
    assert_eq!(
        err.to_string(),
        format!(
            "{}: expected a JPEG (ff d8 ff) or PNG (89 50 4e 47) image, file starts with 68 65 6c 6c 6f",
            txt.display()
        )
    );
}

// ---------------------------------------------------------------- session and detect

#[test]
fn minimal_session_loads_on_session_time() {
    let dir = fixture("session_minimal");
    let s = load_session(&dir).unwrap();
    assert_eq!(s.config.session_id, "minimal_001");
    assert_eq!(
        s.annotations.as_ref().unwrap().subtask_start_s["green_place"],
        0.1
    );

    let cam_t: Vec<f64> = s.camera.frames.iter().map(|f| f.t_session_s).collect();
    assert_eq!(cam_t, [0.0, 0.0625, 0.125]);
    assert!(s.camera.frames[2]
        .left_path
        .ends_with("camera/left/000002.png"));

    // gaze clock: offset 0.25 s, drift 100 ppm -> t = 0.25 + t_device * 1.0001
    assert_eq!(s.gaze.samples.len(), 3);
    assert_eq!(s.gaze.samples[0].t_session_s, 0.25);
    assert!((s.gaze.samples[2].t_session_s - 1.2501).abs() < 1e-12);
    assert_eq!(s.gaze.samples[1].point, None);

    // robot clock: offset -15327.448 s
    assert_eq!(s.robot.samples.len(), 3);
    assert_eq!(s.robot.samples[0].t_session_s, 0.0);
    assert!((s.robot.samples[2].t_session_s - 0.016).abs() < 1e-9);

    // gripper from the robot file's column
    let raw: Vec<f64> = s.gripper.samples.iter().map(|g| g.raw).collect();
    assert_eq!(raw, [0.0, 0.0, 12.0]);
    assert_eq!(
        s.gripper.samples[2].t_session_s,
        s.robot.samples[2].t_session_s
    );
    for r in [
        &s.camera.report,
        &s.gaze.report,
        &s.robot.report,
        &s.gripper.report,
    ] {
        assert_accounted(r);
        assert!(r.warnings.is_empty(), "{:?}", r.warnings);
    }

    // session.toml itself works too
    let again = load_session(&dir.join("session.toml")).unwrap();
    assert_eq!(again.robot.samples, s.robot.samples);
}

/// Copy the minimal session into a temp folder so a test can change it.
fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), target).unwrap();
        }
    }
}

#[test]
fn session_with_a_separate_gripper_file_and_missing_stream() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("s");
    copy_dir(&fixture("session_minimal"), &dir);
    std::fs::copy(fixture("gripper_comma.csv"), dir.join("robot/gripper.csv")).unwrap();
    let toml = std::fs::read_to_string(dir.join("session.toml"))
        .unwrap()
        .replace(
            "column = \"output_int_register_24\"",
            "column = \"position\"\nfile = \"robot/gripper.csv\"\nclock = { offset_s = 0.5 }",
        );
    std::fs::write(dir.join("session.toml"), toml).unwrap();
    let s = load_session(&dir).unwrap();
    let t: Vec<f64> = s.gripper.samples.iter().map(|g| g.t_session_s).collect();
    assert_eq!(t, [0.5, 0.52, 0.58]);
    assert_eq!(s.robot.samples[0].gripper_raw, None);

    std::fs::remove_file(dir.join("gaze/gazedata")).unwrap();
    let err = load_session(&dir).unwrap_err();
    assert_eq!(
        err.to_string(),
        format!(
            "{}: missing file: expected the Tobii Glasses 3 gazedata (JSON lines, gzip or plain) here",
            dir.join("gaze/gazedata").display()
        )
    );
}

#[test]
fn detect_by_content() {
    let f = fixture;
    assert_eq!(
        detect(&f("session_minimal")).unwrap(),
        DetectedFormat::SessionDir
    );
    assert_eq!(
        detect(&f("session_minimal/session.toml")).unwrap(),
        DetectedFormat::SessionFile
    );
    assert_eq!(
        detect(&f("session_minimal/camera/timestamps.csv")).unwrap(),
        DetectedFormat::CameraTimestamps
    );
    assert_eq!(
        detect(&f("rtde_crcrlf.csv")).unwrap(),
        DetectedFormat::RtdeCsv { timestamp: true }
    );
    assert_eq!(
        detect(&f("rtde_comma.csv")).unwrap(),
        DetectedFormat::RtdeCsv { timestamp: true }
    );
    assert_eq!(
        detect(&f("rtde_no_timestamp.csv")).unwrap(),
        DetectedFormat::RtdeCsv { timestamp: false }
    );
    assert_eq!(
        detect(&f("ur_rtde_dup_skip.csv")).unwrap(),
        DetectedFormat::UrRtdeCsv { timestamp: true }
    );
    assert_eq!(
        detect(&f("tobii_pro_pandas_tuples.csv")).unwrap(),
        DetectedFormat::TobiiProCsv { tuples: true }
    );
    assert_eq!(
        detect(&f("tobii_pro_split_nan.csv")).unwrap(),
        DetectedFormat::TobiiProCsv { tuples: false }
    );
    assert_eq!(
        detect(&f("pupil_core_bottom_left.csv")).unwrap(),
        DetectedFormat::PupilCore
    );
    assert_eq!(
        detect(&f("sranipal_semicolon_crlf.csv")).unwrap(),
        DetectedFormat::SranipalCsv
    );
    assert_eq!(
        detect(&f("plain_gaze_px.csv")).unwrap(),
        DetectedFormat::PlainGazeCsv
    );
    assert_eq!(
        detect(&f("gripper_comma.csv")).unwrap(),
        DetectedFormat::GripperCsv {
            columns: vec!["position".into()]
        }
    );
    assert_eq!(
        detect(&f("session_minimal/camera/left/000000.png")).unwrap(),
        DetectedFormat::Image {
            encoding: ImageEncoding::Png
        }
    );

    let tmp = tempfile::tempdir().unwrap();
    let mcap = tmp.path().join("episode.bin");
    std::fs::write(&mcap, b"\x89MCAP0\r\n\x01rest").unwrap();
    assert_eq!(detect(&mcap).unwrap(), DetectedFormat::Mcap);
    let ds = tmp.path().join("ds");
    std::fs::create_dir(&ds).unwrap();
    std::fs::write(ds.join("dataset.json"), "{}").unwrap();
    assert_eq!(detect(&ds).unwrap(), DetectedFormat::DatasetDir);

    let other = tmp.path().join("notes.txt");
    std::fs::write(&other, "hello world\n").unwrap();
    let err = detect(&other).unwrap_err().to_string();
    assert!(
        err.starts_with(&format!("{}: unknown format: expected", other.display())),
        "{err}"
    );
    let err = detect(tmp.path()).unwrap_err().to_string();
    assert!(err.contains("unknown folder"), "{err}");
}

// ---------------------------------------------------------------- CSV headers

/// The message of reading `text` as a CSV with `read`, which must fail.
fn header_error<T: std::fmt::Debug>(
    text: &[u8],
    read: impl Fn(&Path) -> Result<T, Error>,
) -> (tempfile::TempDir, PathBuf, String) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.csv");
    std::fs::write(&path, text).unwrap();
    let err = read(&path).unwrap_err().to_string();
    (dir, path, err)
}

#[test]
fn every_csv_reader_names_its_header_problem() {
    let gripper = |p: &Path| gripper_csv::read_gripper_csv(p, "gPO", &ID);
    let (_d, p, err) = header_error(b"\n\n", gripper);
    assert_eq!(
        err,
        format!(
            "{}:1: empty file: expected a header with timestamp and gPO",
            p.display()
        )
    );
    let (_d, p, err) = header_error(b"time,pos\n1,2\n", gripper);
    assert_eq!(
        err,
        format!(
            "{}:1: missing column timestamp, gPO (expected timestamp and the gripper column \"gPO\" from session.toml); columns found: \"time\", \"pos\"",
            p.display()
        )
    );

    let camera = |p: &Path| camera::read_camera_timestamps(p, &ID);
    let (_d, p, err) = header_error(b"\r\n\nframe_index;t_left_s\n", camera);
    assert_eq!(
        err,
        format!(
            "{}:3: expected a header with columns frame_index,t_left_s,t_right_s; missing t_right_s; found \"frame_index\", \"t_left_s\"",
            p.display()
        )
    );
    let (_d, p, err) = header_error(b"\n\xff,t_left_s\n", camera);
    assert_eq!(err, format!("{}:2: header is not UTF-8 text", p.display()));

    let robot = |p: &Path| rtde::read_rtde(p, &ID, None);
    let (_d, p, err) = header_error(b"15327.448 0.1 0.2\n", robot);
    assert_eq!(
        err,
        format!(
            "{}:1: missing header: expected RTDE field names (timestamp actual_TCP_pose_0 ...), found numbers \"15327.448\", \"0.1\", \"0.2\"",
            p.display()
        )
    );
    let pose_only = b"actual_TCP_pose_0 actual_TCP_pose_1 actual_TCP_pose_2 actual_TCP_pose_3 actual_TCP_pose_4 actual_TCP_pose_5\n";
    let (_d, p, err) = header_error(pose_only, robot);
    assert_eq!(
        err,
        format!(
            "{}:1: no timestamp column: give the recording rate as robot.rate_hz in session.toml (rows per second, e.g. 125 or 500); columns found: \"actual_TCP_pose_0\", \"actual_TCP_pose_1\", \"actual_TCP_pose_2\", \"actual_TCP_pose_3\", \"actual_TCP_pose_4\", \"actual_TCP_pose_5\"",
            p.display()
        )
    );
    let zero_rate = |p: &Path| {
        let opts = rtde::RtdeOptions {
            rate_hz: Some(0.0),
            ..Default::default()
        };
        rtde::read_rtde_with(p, &ID, None, &opts)
    };
    let (_d, p, err) = header_error(pose_only, zero_rate);
    assert_eq!(
        err,
        format!(
            "{}: robot.rate_hz = 0 in session.toml: expected a rate above 0 rows per second",
            p.display()
        )
    );
    let by_fk = |p: &Path| {
        let opts = rtde::RtdeOptions {
            tcp: gazeline_session::config::TcpSource::ForwardKinematics,
            ..Default::default()
        };
        rtde::read_rtde_with(p, &ID, None, &opts)
    };
    let (_d, p, err) = header_error(b"timestamp,actual_q_0,actual_q_2\n", by_fk);
    assert_eq!(
        err,
        format!(
            "{}:1: missing required columns actual_q_1, actual_q_3, actual_q_4, actual_q_5 (robot.tcp = \"forward_kinematics\" needs the joint angles); columns found: \"timestamp\", \"actual_q_0\", \"actual_q_2\"",
            p.display()
        )
    );
}
