//! `inspect` on sessions and single device files, through the library API only.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use gazeline_inspect::{inspect, InspectReport, SessionInspect, StreamInspect, StreamKind};
use gazeline_readers::DetectedFormat;
use gazeline_session::DropReason;

fn fixture(name: &str) -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
        .join("tests/fixtures")
        .join(name)
}

fn session_report(path: &Path) -> SessionInspect {
    match inspect(path).unwrap() {
        InspectReport::Session(s) => s,
        other => panic!("expected a session report, got {other:?}"),
    }
}

fn stream_report(path: &Path) -> StreamInspect {
    match inspect(path).unwrap() {
        InspectReport::Stream(s) => s,
        other => panic!("expected a stream report, got {other:?}"),
    }
}

fn stream(s: &SessionInspect, kind: StreamKind) -> &StreamInspect {
    s.streams.iter().find(|x| x.stream == kind).unwrap()
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

/// A 2 s session written here:
/// - camera: 15 fps, frames 0..=30 on a host clock starting at 500 s, frame 10 dropped by the
///   camera (no row, no image);
/// - gaze: 100 Hz, 200 samples at t = i / 100 minus samples 100..=119 (a 0.21 s gap between
///   lines 100 and 101), `data:{}` when i % 10 == 5, left eye lost when i % 10 == 7;
/// - robot: 125 Hz for only 1.0 s (126 rows), gripper in column `output_int_register_24`.
fn synthetic_session(root: &Path) -> PathBuf {
    let dir = root.join("s2");
    for d in ["camera/left", "camera/right", "gaze", "robot"] {
        std::fs::create_dir_all(dir.join(d)).unwrap();
    }
    let mut ts = String::from("frame_index,t_left_s,t_right_s\n");
    for k in 0..=30u32 {
        if k == 10 {
            continue;
        }
        let t = 500.0 + k as f64 / 15.0;
        writeln!(ts, "{k},{t},{t}").unwrap();
        for side in ["left", "right"] {
            image::GrayImage::new(4, 4)
                .save_with_format(
                    dir.join(format!("camera/{side}/{k:04}.png")),
                    image::ImageFormat::Png,
                )
                .unwrap();
        }
    }
    std::fs::write(dir.join("camera/timestamps.csv"), ts).unwrap();

    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    for i in (0..200u32).filter(|i| !(100..120).contains(i)) {
        let t = i as f64 / 100.0;
        let line = if i % 10 == 5 {
            format!("{{\"type\":\"gaze\",\"timestamp\":{t},\"data\":{{}}}}")
        } else {
            let left = if i % 10 == 7 {
                "{}"
            } else {
                "{\"pupildiameter\":3.0}"
            };
            format!(
                "{{\"type\":\"gaze\",\"timestamp\":{t},\"data\":{{\"gaze2d\":[0.5,0.5],\"eyeleft\":{left},\"eyeright\":{{\"pupildiameter\":3.1}}}}}}"
            )
        };
        writeln!(gz, "{line}").unwrap();
    }
    std::fs::write(dir.join("gaze/gazedata.gz"), gz.finish().unwrap()).unwrap();

    let mut rows = String::from(
        "timestamp actual_TCP_pose_0 actual_TCP_pose_1 actual_TCP_pose_2 actual_TCP_pose_3 actual_TCP_pose_4 actual_TCP_pose_5 output_int_register_24\r\n",
    );
    for k in 0..=125u32 {
        let t = 15000.0 + k as f64 * 0.008;
        writeln!(rows, "{t} 0.1 -0.4 0.3 0.0 3.14 0.0 {}\r", k % 255).unwrap();
    }
    std::fs::write(dir.join("robot/robot_data.csv"), rows).unwrap();

    std::fs::write(
        dir.join("session.toml"),
        r#"format_version = 1
session_id = "synthetic_002"

[camera]
format = "image_folder"
left = "camera/left"
right = "camera/right"
timestamps = "camera/timestamps.csv"
clock = { offset_s = -500.0 }
intrinsics = { width_px = 4, height_px = 4, fx_px = 4.0, fy_px = 4.0, cx_px = 2.0, cy_px = 2.0 }

[gaze]
format = "tobii_g3"
file = "gaze/gazedata.gz"
clock = { offset_s = 0.0 }

[robot]
format = "rtde_csv"
file = "robot/robot_data.csv"
clock = { offset_s = -15000.0 }

[robot.gripper]
column = "output_int_register_24"
"#,
    )
    .unwrap();
    dir
}

#[test]
fn session_rates_gaps_validity_and_coverage() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = synthetic_session(tmp.path());
    let report = inspect(&dir).unwrap();
    let text = report.to_string();
    println!("{text}");
    let InspectReport::Session(s) = &report else {
        panic!("expected a session report");
    };
    assert_eq!(s.session_id, "synthetic_002");
    assert_eq!(s.task, "replace");
    assert_eq!(s.annotations, None);

    let cam = stream(s, StreamKind::Camera);
    assert_eq!(cam.samples, 30);
    assert!(close(cam.rate.unwrap().rate_hz, 15.0, 1e-6));
    assert!(
        cam.rate.unwrap().jitter_std_ms < 0.01,
        "a clean clock has no jitter; the gap is not jitter"
    );
    let c = cam.camera.unwrap();
    assert_eq!(
        (
            c.first_index,
            c.last_index,
            c.dropped_by_camera,
            c.index_gaps
        ),
        (0, 30, 1, 1)
    );
    assert!(c.images_checked);
    let span = cam.span_session_s.unwrap();
    assert!(close(span.start_s, 0.0, 1e-9) && close(span.end_s, 2.0, 1e-9));
    assert!(close(cam.span_device_s.unwrap().start_s, 500.0, 1e-9));
    // The dropped frame is also a 2-interval gap in time.
    assert_eq!(cam.gaps.count, 1);
    assert_eq!(cam.gaps.largest.unwrap().from_line, 11);

    let gaze = stream(s, StreamKind::Gaze);
    assert_eq!(gaze.format, DetectedFormat::TobiiG3 { gzip: true });
    assert_eq!(gaze.samples, 180);
    assert!(close(gaze.rate.unwrap().rate_hz, 100.0, 1e-6));
    let v = gaze.gaze.unwrap();
    assert!(close(v.valid_fraction, 0.9, 1e-12));
    assert!(close(v.left_eye_fraction, 0.8, 1e-12));
    assert!(close(v.right_eye_fraction, 0.9, 1e-12));
    assert_eq!(v.lost_samples, 18);
    assert_eq!(gaze.gaps.count, 1);
    let g = gaze.gaps.largest.unwrap();
    assert!(close(g.duration_s, 0.21, 1e-9));
    assert_eq!((g.from_line, g.to_line), (100, 101));
    assert!(close(g.start_device_s, 0.99, 1e-12));

    let robot = stream(s, StreamKind::Robot);
    assert_eq!(robot.samples, 126);
    assert!(close(robot.rate.unwrap().rate_hz, 125.0, 1e-6));
    assert_eq!(robot.gaps.count, 0);
    assert!(robot.robot.as_ref().unwrap().has_gripper);
    let gripper = stream(s, StreamKind::Gripper);
    assert_eq!(gripper.samples, 126);

    for p in [
        "robot log ends 1.0 s before the video",
        "gripper log ends 1.0 s before the video",
        "camera: 1 frame missing from frame_index 0..30 (1 place)",
    ] {
        assert!(
            s.problems.iter().any(|x| x == p),
            "{p:?} not in {:#?}",
            s.problems
        );
    }
    assert!(
        !s.problems.iter().any(|x| x.starts_with("gaze ends")),
        "gaze covers the video to 0.01 s: {:#?}",
        s.problems
    );

    // The one-screen summary reads like a person would write it.
    for needle in [
        "15.0 fps",
        "100.0 Hz",
        "125.0 Hz",
        "gaze validity: 90.0% (left eye 80.0%, right eye 90.0%)",
        "robot log ends 1.0 s before the video",
    ] {
        assert!(text.contains(needle), "{needle:?} not in\n{text}");
    }
    assert!(text.lines().count() < 40, "more than a screen:\n{text}");

    // And the JSON says the same.
    let json = serde_json::to_value(&report).unwrap();
    assert_eq!(json["kind"], "session");
    assert_eq!(json["streams"][1]["stream"], "gaze");
    assert_eq!(json["streams"][1]["gaps"]["count"], 1);
    assert_eq!(json["streams"][0]["camera"]["dropped_by_camera"], 1);
}

#[test]
fn minimal_session_fixture() {
    let s = session_report(&fixture("session_minimal"));
    assert_eq!(s.session_id, "minimal_001");
    assert!(s
        .annotations
        .as_ref()
        .unwrap()
        .ends_with("annotations.toml"));
    let cam = stream(&s, StreamKind::Camera);
    assert_eq!(cam.samples, 3);
    assert_eq!(cam.rate.unwrap().rate_hz, 16.0);
    let gaze = stream(&s, StreamKind::Gaze);
    let v = gaze.gaze.unwrap();
    assert!(close(v.valid_fraction, 2.0 / 3.0, 1e-12));
    assert!(close(v.right_eye_fraction, 1.0 / 3.0, 1e-12));
    // session time: 0.25 + t * 1.0001
    assert!(close(gaze.span_session_s.unwrap().end_s, 1.2501, 1e-12));
    assert_eq!(gaze.span_device_s.unwrap().end_s, 1.0);
    assert!(s
        .problems
        .iter()
        .any(|p| p == "gaze: only 66.7% of gaze samples have a gaze point"));
    assert_eq!(
        inspect(&fixture("session_minimal/session.toml"))
            .unwrap()
            .to_string(),
        inspect(&fixture("session_minimal")).unwrap().to_string()
    );
}

#[test]
fn rtde_file_alone() {
    let s = stream_report(&fixture("rtde_crcrlf.csv"));
    assert_eq!(s.stream, StreamKind::Robot);
    assert_eq!(s.format, DetectedFormat::RtdeCsv { timestamp: true });
    assert_eq!((s.samples, s.records), (4, 4));
    let r = s.rate.unwrap();
    assert!(close(r.rate_hz, 125.0, 1e-6));
    assert!(close(r.median_interval_s, 0.008, 1e-9));
    let span = s.span_device_s.unwrap();
    assert_eq!((span.start_s, span.end_s), (15327.448, 15327.472));
    assert_eq!(s.span_session_s, None, "a lone file has no session time");
    assert!(s.problems.is_empty(), "{:?}", s.problems);
    let text = inspect(&fixture("rtde_crcrlf.csv")).unwrap().to_string();
    println!("{text}");
    assert!(text.starts_with("UR RTDE CSV: "), "{text}");
    assert!(text.contains("125.0 Hz"), "{text}");
    assert!(text.contains("no problems found"), "{text}");
}

#[test]
fn rtde_drops_are_listed_by_reason() {
    let path = fixture("rtde_nan_row.csv");
    let s = stream_report(&path);
    assert_eq!(s.dropped.get(&DropReason::NonFinite), Some(&1));
    assert_eq!(s.problems[0], "1 of 4 records dropped (1 non_finite)");
    assert_eq!(
        s.warnings,
        [format!(
            "{}:3: column actual_TCP_pose_2 is nan",
            path.display()
        )]
    );
    let json = serde_json::to_value(InspectReport::Stream(s)).unwrap();
    assert_eq!(json["kind"], "stream");
    assert_eq!(json["dropped"]["non_finite"], 1);
    assert_eq!(json["format"]["format"], "rtde_csv");
}

#[test]
fn g3_file_alone_validity_per_eye() {
    let s = stream_report(&fixture("g3_lost_eye.jsonl"));
    assert_eq!(s.stream, StreamKind::Gaze);
    let v = s.gaze.unwrap();
    assert_eq!(v.valid_fraction, 1.0);
    assert!(close(v.left_eye_fraction, 2.0 / 3.0, 1e-12));
    assert!(close(v.right_eye_fraction, 2.0 / 3.0, 1e-12));
    assert!(close(s.rate.unwrap().rate_hz, 100.0, 1e-6));
}

#[test]
fn truncated_gzip_is_a_problem() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("gazedata.gz");
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    gz.write_all(&std::fs::read(fixture("g3_plain.jsonl")).unwrap())
        .unwrap();
    let bytes = gz.finish().unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 3]).unwrap();
    let s = stream_report(&path);
    assert!(s.truncated);
    assert_eq!(s.samples, 5);
    assert!(s
        .problems
        .iter()
        .any(|p| p == "the file is truncated (its end is missing)"));
}

#[test]
fn camera_csv_alone_and_an_image() {
    let s = stream_report(&fixture("session_minimal/camera/timestamps.csv"));
    assert_eq!(s.stream, StreamKind::Camera);
    assert_eq!(s.samples, 3);
    assert!(
        s.camera.unwrap().images_checked,
        "left/ and right/ sit next to the CSV"
    );
    assert!(s.to_owned().rate.is_some());

    match inspect(&fixture("session_minimal/camera/left/000001.png")).unwrap() {
        InspectReport::Image(i) => assert_eq!((i.width_px, i.height_px), (8, 8)),
        other => panic!("expected an image report, got {other:?}"),
    }
}

/// Pupil Cloud's `world_timestamps.csv`: its rows against the scene video beside it (frames
/// counted, not decoded), then alone; and a Neon session whose camera is the scene camera.
#[test]
fn scene_camera_timestamps_and_a_neon_session() {
    if !gazeline_base::video::available() {
        eprintln!("SKIPPED: ffmpeg is not installed");
        return;
    }
    let s = stream_report(&fixture("pupil_cloud_neon/world_timestamps.csv"));
    assert_eq!(s.stream, StreamKind::Camera);
    assert_eq!(s.format, DetectedFormat::PupilCloudWorldTimestamps);
    assert_eq!((s.records, s.samples), (5, 5));
    assert!(s.camera.unwrap().images_checked);
    // 30 Hz: 33.33 ms steps.
    assert!(
        close(s.rate.as_ref().unwrap().rate_hz, 30.0, 0.01),
        "{:?}",
        s.rate
    );

    let tmp = tempfile::tempdir().unwrap();
    let lone = tmp.path().join("world_timestamps.csv");
    std::fs::copy(fixture("pupil_cloud_neon/world_timestamps.csv"), &lone).unwrap();
    let s = stream_report(&lone);
    assert_eq!(s.samples, 5);
    assert!(!s.camera.unwrap().images_checked);
    assert!(
        s.problems
            .iter()
            .any(|p| p.contains("scene video not checked: ") && p.contains("no scene video")),
        "{:?}",
        s.problems
    );

    let neon = session_report(&fixture("neon/session"));
    let cam = stream(&neon, StreamKind::Camera);
    assert_eq!(cam.format, DetectedFormat::NeonRecording);
    assert_eq!((cam.records, cam.samples), (25, 24));
    assert_eq!(cam.dropped.get(&DropReason::MissingImage), Some(&1));
    let gaze = stream(&neon, StreamKind::Gaze);
    assert_eq!(gaze.samples, 150);

    // Pupil Core: the recording's npy, Player's CSV export, and a session of both on Pupil time.
    for p in [
        "pupil_core_recording/world_timestamps.npy",
        "pupil_core_recording",
    ] {
        let s = stream_report(&fixture(p));
        assert_eq!(s.format, DetectedFormat::PupilCoreWorldTimestamps);
        assert_eq!((s.records, s.samples), (20, 20));
        assert!(s.camera.unwrap().images_checked);
    }
    let s = stream_report(&fixture(
        "pupil_core_recording/exports/000/world_timestamps.csv",
    ));
    assert_eq!((s.records, s.samples), (10, 10));
    assert!(s
        .warnings
        .iter()
        .any(|p| p.contains("Pupil Player's world video export")));
    let core = session_report(&fixture("pupil_core_recording/session"));
    let cam = stream(&core, StreamKind::Camera);
    assert_eq!(cam.format, DetectedFormat::PupilCoreWorldTimestamps);
    assert_eq!((cam.records, cam.samples), (20, 20));
    // 77 samples at 120 Hz, 5 under Pupil's confidence 0.6.
    let gaze = stream(&core, StreamKind::Gaze);
    assert_eq!((gaze.records, gaze.samples), (77, 77));
}

#[test]
fn a_truncated_mcap_is_an_error_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let mcap = tmp.path().join("x.mcap");
    std::fs::write(&mcap, b"\x89MCAP0\r\n").unwrap();
    let err = inspect(&mcap).unwrap_err().to_string();
    assert!(err.starts_with(&mcap.display().to_string()), "{err}");
}

/// Each export format of a small synthetic dataset is recognised by `inspect` as that format,
/// with every episode and no problem (moved here from the pipeline's export tests, since
/// `inspect` sits on top of every crate).
#[test]
fn exports_inspect_as_their_format_with_no_problems() {
    use gazeline_export::{self as export, ExportFormat, ExportOptions};
    use gazeline_pipeline::ingest::{self, IngestOptions};
    let root = tempfile::tempdir().unwrap();
    let sessions = root.path().join("sessions");
    gazeline_synth::generate(&sessions, 3, 21).unwrap();
    let ds = root.path().join("ds");
    let opts = IngestOptions {
        val_fraction: 0.34,
        ..IngestOptions::default()
    };
    let s = ingest::run(&[sessions], &ds, &opts).unwrap();
    assert!(s.failures.is_empty());
    for format in [
        ExportFormat::Shards,
        ExportFormat::LerobotV21,
        ExportFormat::LerobotV3,
    ] {
        let out = root.path().join(format.to_string());
        export::run(&ds, &out, &ExportOptions::new(format)).unwrap();
        let InspectReport::Export(e) = inspect(&out).unwrap() else {
            panic!("{format}: not detected as an export")
        };
        assert_eq!(e.format, format);
        assert_eq!((e.episodes, e.problems.clone()), (3, Vec::<String>::new()));
    }
}
