//! The device formats of real rigs beyond the first three: `ur_rtde` CSV, RTDE without
//! timestamps, joint-only recordings (TCP by UR5 forward kinematics), Tobii Pro SDK CSV,
//! Pupil Core, SRanipal and plain gaze CSV. Fixtures in `tests/fixtures/` carry the quirk in
//! their name; malformed variants are written here from them.

use std::path::{Path, PathBuf};

use gazeline_base::clock::ClockMap;
use gazeline_base::geometry::{Pinhole, Quat};
use gazeline_base::Error;
use gazeline_inspect::{inspect, InspectReport, StreamInspect};
use gazeline_readers::{detect, gaze_csv, load_session, rtde, DetectedFormat};
use gazeline_session::config::{GazeUnits, TcpSource};
use gazeline_session::{DropReason, GazeStream, RobotTime, StreamReport, TcpFrom};

use crate::common::bag;

const ID: ClockMap = ClockMap::IDENTITY;

fn fixture(name: &str) -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
        .join("tests/fixtures")
        .join(name)
}

fn dropped(report: &StreamReport, reason: DropReason) -> u64 {
    report.dropped.get(&reason).copied().unwrap_or(0)
}

fn assert_accounted(report: &StreamReport) {
    assert_eq!(
        report.records,
        report.kept + report.dropped_total(),
        "{report:?}"
    );
}

fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
}

fn stream_report(path: &Path) -> StreamInspect {
    match inspect(path).unwrap() {
        InspectReport::Stream(s) => s,
        other => panic!("expected a stream report, got {other:?}"),
    }
}

/// The `file:line: message` of a parse error, checked against the file and line.
fn parse_error(err: Error, path: &Path, line: u64) -> String {
    match &err {
        Error::Parse {
            path: p, line: l, ..
        } => {
            assert_eq!((p.as_path(), *l), (path, line), "{err}");
        }
        other => panic!("expected a parse error, got {other:?}"),
    }
    err.to_string()
}

/// A copy of a fixture with `edit` applied, in `dir`.
fn variant(dir: &Path, name: &str, edit: impl Fn(String) -> String) -> PathBuf {
    let text = std::fs::read_to_string(fixture(name)).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, edit(text)).unwrap();
    path
}

/// Drop the end of the last line (and its line end): a logger killed mid-write.
fn cut_last_line(text: String) -> String {
    let body = text.trim_end_matches(['\r', '\n']);
    body[..body.len() - 3].to_string()
}

fn points(g: &GazeStream) -> Vec<Option<[f64; 2]>> {
    g.samples
        .iter()
        .map(|s| s.point.map(|p| p.in_norm))
        .collect()
}

fn right_points(g: &GazeStream) -> Vec<Option<[f64; 2]>> {
    g.samples.iter().map(|s| s.point_right).collect()
}

fn eyes(g: &GazeStream) -> Vec<(bool, bool)> {
    g.samples
        .iter()
        .map(|s| {
            s.point
                .map_or((false, false), |p| (p.left_eye_seen, p.right_eye_seen))
        })
        .collect()
}

fn assert_points(got: &[Option<[f64; 2]>], want: &[Option<[f64; 2]>]) {
    assert_eq!(got.len(), want.len(), "{got:?}");
    for (g, w) in got.iter().zip(want) {
        match (g, w) {
            (Some(g), Some(w)) => assert!(close(g, w, 1e-12), "{got:?} vs {want:?}"),
            (None, None) => {}
            _ => panic!("{got:?} vs {want:?}"),
        }
    }
}

// ---------------------------------------------------------------- robot

#[test]
fn ur_rtde_repeated_row_dropped_skipped_row_is_a_gap() {
    let path = fixture("ur_rtde_dup_skip.csv");
    let robot = rtde::read_rtde(&path, &ID, Some("output_int_register_24")).unwrap();
    assert_accounted(&robot.report);
    assert_eq!((robot.report.records, robot.report.kept), (8, 7));
    assert_eq!(dropped(&robot.report, DropReason::DuplicateTimestamp), 1);
    assert_eq!(
        robot.report.warnings,
        [format!(
            "{}:5: timestamp 15327.449 repeats line 4",
            path.display()
        )]
    );
    let t: Vec<f64> = robot.samples.iter().map(|s| s.t_device_s).collect();
    assert_eq!(
        t,
        [15327.445, 15327.447, 15327.449, 15327.453, 15327.455, 15327.457, 15327.459]
    );
    let s0 = &robot.samples[0];
    assert_eq!(s0.tcp_in_base_m, [-0.447046, -0.154552, 0.573994]);
    assert_eq!(s0.tcp_rotvec_rad, [2.107639, 2.329691, 0.0]);
    assert_eq!(robot.tcp, TcpFrom::PoseColumns);
    let grip: Vec<f64> = robot.samples.iter().filter_map(|s| s.gripper_raw).collect();
    assert_eq!(grip, [0.0, 0.0, 0.0, 0.0, 120.0, 120.0, 120.0]);
    // The pose columns were written from an independent FK (and rounded to 6 decimals).
    let fk = robot.fk_check.unwrap();
    assert_eq!(fk.rows, 7);
    assert!(fk.max_position_error_m < 3e-6, "{fk:?}");
    assert!(fk.max_rotation_error_rad < 3e-6, "{fk:?}");

    let s = stream_report(&path);
    assert_eq!(s.format, DetectedFormat::UrRtdeCsv { timestamp: true });
    assert_eq!((s.samples, s.records), (7, 8));
    let rate = s.rate.unwrap();
    assert!((rate.rate_hz - 500.0).abs() < 1e-3, "{rate:?}");
    assert_eq!(s.gaps.count, 1);
    let gap = s.gaps.largest.unwrap();
    assert_eq!((gap.from_line, gap.to_line), (4, 6));
    assert!((gap.duration_s - 0.004).abs() < 1e-9);
    let text = inspect(&path).unwrap().to_string();
    assert!(
        text.contains("TCP pose vs UR5 forward kinematics over 7 rows: max 0.00"),
        "{text}"
    );
}

#[test]
fn ur_rtde_malformed_rows_name_file_and_line() {
    let tmp = tempfile::tempdir().unwrap();
    let path = variant(tmp.path(), "ur_rtde_dup_skip.csv", |t| {
        let mut lines: Vec<String> = t.lines().map(String::from).collect();
        lines[2] = lines[2].replace(',', ";"); // line 3: wrong delimiter
        lines[3] = lines[3].replacen("1.196000", "1.196x", 1); // line 4: bad number
        cut_last_line(lines.join("\n") + "\n")
    });
    let robot = rtde::read_rtde(&path, &ID, None).unwrap();
    assert_accounted(&robot.report);
    let p = path.display();
    assert_eq!(
        robot.report.warnings,
        [
            format!("{p}:3: expected 14 fields like the header, got 1"),
            format!("{p}:4: column actual_q_2: expected a number, got \"1.196x\""),
            format!("{p}:9: the last line is cut off: no line end after its 14 fields, the last may be incomplete"),
        ]
    );
    assert!(robot.report.truncated);
}

#[test]
fn rtde_without_timestamp_needs_a_rate() {
    let path = fixture("rtde_no_timestamp.csv");
    let msg = parse_error(rtde::read_rtde(&path, &ID, None).unwrap_err(), &path, 1);
    assert!(
        msg.contains(
            "no timestamp column: give the recording rate as robot.rate_hz in session.toml"
        ),
        "{msg}"
    );

    let opts = rtde::RtdeOptions {
        rate_hz: Some(125.0),
        ..Default::default()
    };
    let robot = rtde::read_rtde_with(&path, &ID, None, &opts).unwrap();
    assert_eq!(robot.time, RobotTime::FixedRate { rate_hz: 125.0 });
    let t: Vec<f64> = robot.samples.iter().map(|s| s.t_device_s).collect();
    assert_eq!(t, [0.0, 0.008, 0.016, 0.024, 0.032]);
    assert_eq!(robot.samples[4].joints_rad.unwrap()[5], 0.04);
    assert_eq!(robot.samples[0].tcp_in_base_m[2], 0.5739938291934752);
    assert!(robot.fk_check.unwrap().max_position_error_m < 1e-12);

    // inspect on the lone file: the rate is unknown, and it says so.
    let s = stream_report(&path);
    assert_eq!(s.format, DetectedFormat::RtdeCsv { timestamp: false });
    assert_eq!(s.samples, 5);
    assert!(s.rate.is_none());
    assert!(
        s.problems
            .iter()
            .any(|p| p.starts_with("no timestamp column: the rate is unknown")),
        "{:?}",
        s.problems
    );
    let bad = rtde::RtdeOptions {
        rate_hz: Some(0.0),
        ..Default::default()
    };
    let err = rtde::read_rtde_with(&path, &ID, None, &bad).unwrap_err();
    assert!(err.to_string().contains("robot.rate_hz = 0"), "{err}");
}

#[test]
fn joint_only_recording_gets_its_tcp_from_ur5_forward_kinematics() {
    let path = fixture("rtde_joints_only.csv");
    let robot = rtde::read_rtde(&path, &ID, None).unwrap();
    assert_eq!(robot.tcp, TcpFrom::ForwardKinematics);
    assert!(robot.fk_check.is_none());
    let p: Vec<[f64; 3]> = robot.samples.iter().map(|s| s.tcp_in_base_m).collect();
    // Zero pose: x = a2 + a3, y = -(d4 + d6), z = d1 - d5.
    assert!(
        close(&p[0], &[-0.81725, -0.19145, -0.005491], 1e-12),
        "{p:?}"
    );
    // Upright (shoulder and wrist 1 at -pi/2): z = d1 - a2 - a3 + d5.
    assert!(close(&p[1], &[0.0, -0.19145, 1.001059], 1e-12), "{p:?}");
    // A working pose, against an independent implementation of the same DH chain.
    assert!(
        close(
            &p[2],
            &[
                -0.44704621942355993,
                -0.15455226907631295,
                0.5739938291934752
            ],
            1e-12
        ),
        "{p:?}"
    );
    let r0 = robot.samples[0].tcp_rotvec_rad;
    assert!(
        close(&r0, &[std::f64::consts::FRAC_PI_2, 0.0, 0.0], 1e-12),
        "{r0:?}"
    );
    // The upright pose's rotation vector is one of the two equivalent ones near pi.
    let q1 = Quat::from_rotvec(robot.samples[1].tcp_rotvec_rad).0;
    let want = Quat::from_rotvec([0.0, 2.221441469079183, -2.221441469079183]).0;
    assert!(close(&q1, &want, 1e-9), "{q1:?}");

    let s = stream_report(&path);
    let text = inspect(&path).unwrap().to_string();
    assert_eq!(s.robot.unwrap().tcp, TcpFrom::ForwardKinematics);
    assert!(text.contains("TCP from UR5 forward kinematics"), "{text}");
}

#[test]
fn tcp_source_is_chosen_or_required() {
    let joints_only = fixture("rtde_joints_only.csv");
    let opts = rtde::RtdeOptions {
        tcp: TcpSource::PoseColumns,
        ..Default::default()
    };
    let msg = parse_error(
        rtde::read_rtde_with(&joints_only, &ID, None, &opts).unwrap_err(),
        &joints_only,
        1,
    );
    assert!(
        msg.contains("missing required columns actual_TCP_pose_0, actual_TCP_pose_1"),
        "{msg}"
    );

    // Forward kinematics on a file that also has the pose: the two agree to the rounding.
    let both = fixture("ur_rtde_dup_skip.csv");
    let fk = rtde::RtdeOptions {
        tcp: TcpSource::ForwardKinematics,
        ..Default::default()
    };
    let robot = rtde::read_rtde_with(&both, &ID, None, &fk).unwrap();
    assert_eq!(robot.tcp, TcpFrom::ForwardKinematics);
    assert!(close(
        &robot.samples[0].tcp_in_base_m,
        &[-0.447046, -0.154552, 0.573994],
        2e-6
    ));

    // Neither pose nor all six joints.
    let tmp = tempfile::tempdir().unwrap();
    let path = variant(tmp.path(), "rtde_joints_only.csv", |t| {
        t.replace(" actual_q_3", " q3")
    });
    let msg = parse_error(rtde::read_rtde(&path, &ID, None).unwrap_err(), &path, 1);
    assert!(
        msg.contains("(or actual_q_0..5 for the TCP by UR5 forward kinematics)"),
        "{msg}"
    );
}

// ---------------------------------------------------------------- Tobii Pro SDK

#[test]
fn tobii_pro_pandas_tuples_with_nan_and_validity() {
    let path = fixture("tobii_pro_pandas_tuples.csv");
    let g = gaze_csv::read_tobii_pro_csv(&path, &ID, "system_time_stamp").unwrap();
    assert_accounted(&g.report);
    assert_eq!((g.report.records, g.report.kept), (5, 5));
    // system_time_stamp in µs.
    assert_eq!(g.samples[0].t_device_s, 761970.036272);
    assert!((g.samples[4].t_device_s - 761970.069604).abs() < 1e-9);
    assert_points(
        &points(&g),
        &[
            Some([0.51, 0.26]), // mean of both eyes
            Some([0.52, 0.27]), // left eye lost: "(nan, nan)", validity 0
            None,               // both lost
            Some([0.5, 0.5]),
            Some([0.25, 0.75]), // right eye lost
        ],
    );
    assert_eq!(
        eyes(&g),
        [
            (true, true),
            (false, true),
            (false, false),
            (true, true),
            (true, false)
        ]
    );
    let dev = gaze_csv::read_tobii_pro_csv(&path, &ID, "device_time_stamp").unwrap();
    assert_eq!(dev.samples[0].t_device_s, 876.193307);

    let s = stream_report(&path);
    assert_eq!(s.format, DetectedFormat::TobiiProCsv { tuples: true });
    assert!((s.rate.unwrap().rate_hz - 120.0).abs() < 0.01);
    let v = s.gaze.unwrap();
    assert_eq!(v.lost_samples, 1);
    assert!((v.valid_fraction - 0.8).abs() < 1e-12);
    assert!((v.left_eye_fraction - 0.6).abs() < 1e-12);
}

#[test]
fn tobii_pro_split_columns_with_nan_and_empty_cells() {
    let path = fixture("tobii_pro_split_nan.csv");
    let g = gaze_csv::read_tobii_pro_csv(&path, &ID, "device_time_stamp").unwrap();
    assert_eq!(g.report.kept, 4);
    assert_points(
        &points(&g),
        &[
            Some([0.5, 0.5]),
            Some([0.5, 0.5]),
            None,
            Some([0.2, 0.30000000000000004]),
        ],
    );
    assert_eq!(g.samples[1].t_device_s, 1.016667);
}

#[test]
fn tobii_pro_malformed_variants() {
    let tmp = tempfile::tempdir().unwrap();
    // Wrong delimiter (`|` is none of comma, `;`, space): the whole header is one column.
    let path = variant(tmp.path(), "tobii_pro_split_nan.csv", |t| {
        t.replace(',', "|")
    });
    let msg = parse_error(
        gaze_csv::read_tobii_pro_csv(&path, &ID, "device_time_stamp").unwrap_err(),
        &path,
        1,
    );
    assert!(msg.contains("missing column device_time_stamp"), "{msg}");
    // Missing column.
    let path = variant(tmp.path(), "tobii_pro_split_nan.csv", |t| {
        t.replacen("right_gaze_point_validity", "right_validity", 1)
    });
    let msg = parse_error(
        gaze_csv::read_tobii_pro_csv(&path, &ID, "device_time_stamp").unwrap_err(),
        &path,
        1,
    );
    assert!(
        msg.contains("missing column right_gaze_point_validity (expected a Tobii Pro SDK"),
        "{msg}"
    );
    // A bad tuple, a bad validity and a cut last line.
    let path = variant(tmp.path(), "tobii_pro_pandas_tuples.csv", |t| {
        let mut lines: Vec<String> = t.lines().map(String::from).collect();
        lines[1] = lines[1].replacen("\"(0.5, 0.25)\"", "\"(0.5, abc)\"", 1);
        // line 3: the right eye's validity (the left one is 0 there).
        lines[2] = lines[2].replacen(",1,3.25,1,", ",yes,3.25,1,", 1);
        cut_last_line(lines.join("\n"))
    });
    let g = gaze_csv::read_tobii_pro_csv(&path, &ID, "system_time_stamp").unwrap();
    assert_accounted(&g.report);
    let p = path.display();
    assert_eq!(
        g.report.warnings,
        [
            format!("{p}:2: column left_gaze_point_on_display_area: expected a tuple of 2 numbers like \"(0.5, 0.5)\", got \"(0.5, abc)\""),
            format!("{p}:3: column right_gaze_point_validity: expected a validity 0/1 (or true/false), got \"yes\""),
            format!("{p}:6: the last line is cut off: 18 of 19 fields and no line end"),
        ]
    );
    // HMD data given to the screen-based reader: the error says which format to set.
    let hmd = fixture("tobii_pro_hmd_pandas_tuples.csv");
    let msg = parse_error(
        gaze_csv::read_tobii_pro_csv(&hmd, &ID, "system_time_stamp").unwrap_err(),
        &hmd,
        1,
    );
    assert!(
        msg.contains("set gaze.format = \"tobii_pro_hmd_csv\""),
        "{msg}"
    );
}

// ---------------------------------------------------------------- Tobii Pro HMD

/// Left and right eye views of different centres, as a headset's two renders can be.
const HMD_LEFT: Pinhole = Pinhole {
    width_px: 1280,
    height_px: 720,
    fx_px: 640.0,
    fy_px: 600.0,
    cx_px: 640.0,
    cy_px: 360.0,
};
const HMD_RIGHT: Pinhole = Pinhole {
    width_px: 1280,
    height_px: 720,
    fx_px: 640.0,
    fy_px: 600.0,
    cx_px: 600.0,
    cy_px: 350.0,
};

#[test]
fn tobii_hmd_directions_into_each_eyes_image() {
    let path = fixture("tobii_pro_hmd_pandas_tuples.csv");
    assert_eq!(detect(&path).unwrap(), DetectedFormat::TobiiProHmdCsv);
    let g =
        gaze_csv::read_tobii_pro_hmd_csv(&path, &ID, "system_time_stamp", &HMD_LEFT, &HMD_RIGHT)
            .unwrap();
    assert_accounted(&g.report);
    assert_eq!((g.report.records, g.report.kept), (4, 4));
    assert!(g.per_eye);
    assert_eq!(g.samples[0].t_device_s, 761970.036272);
    // u = cx - fx x / z, v = cy - fy y / z (HMD +x is the user's left, +y up).
    assert_points(
        &points(&g),
        &[
            Some([0.5, 0.5]),
            Some([(640.0 + 640.0 * 0.75) / 1280.0, 0.5]), // (-0.6, 0, 0.8): to the right
            None,                                         // left eye lost
            None,
        ],
    );
    assert_points(
        &right_points(&g),
        &[
            Some([600.0 / 1280.0, 350.0 / 720.0]),
            Some([600.0 / 1280.0, (350.0 + 600.0 * 0.28 / 0.96) / 720.0]), // down
            Some([600.0 / 1280.0, 350.0 / 720.0]),
            None,
        ],
    );
    assert_eq!(eyes(&g)[1], (true, true));
    let dev =
        gaze_csv::read_tobii_pro_hmd_csv(&path, &ID, "device_time_stamp", &HMD_LEFT, &HMD_LEFT)
            .unwrap();
    assert_eq!(dev.samples[1].t_device_s, 876.201637);

    let s = stream_report(&path);
    assert_eq!(s.format, DetectedFormat::TobiiProHmdCsv);
    assert!((s.rate.unwrap().rate_hz - 1e6 / 8330.0).abs() < 0.01);
    let v = s.gaze.unwrap();
    // One row with neither eye; the left eye in 2 of 4 rows, the right in 3.
    assert_eq!((v.lost_samples, v.per_eye), (1, true));
    assert_eq!((v.left_eye_fraction, v.right_eye_fraction), (0.5, 0.75));
}

#[test]
fn tobii_hmd_cells_marked_valid_are_checked() {
    let tmp = tempfile::tempdir().unwrap();
    let path = variant(tmp.path(), "tobii_pro_hmd_pandas_tuples.csv", |t| {
        let mut lines: Vec<String> = t.lines().map(String::from).collect();
        // line 2: a valid "direction" of length 0.5.
        lines[1] = lines[1].replacen("\"(0.0, 0.0, 1.0)\",1", "\"(0.0, 0.0, 0.5)\",1", 1);
        // line 3: the right pupil diameter marked valid but empty (NaN).
        lines[2] = lines[2].replacen(",3.81,1,", ",,1,", 1);
        // line 4: the right origin marked valid but NaN; line 5: one field short.
        lines[3] = lines[3].replacen("\"(-29.48, -1.5, -38.25)\",1", "\"(nan, nan, nan)\",1", 1);
        lines[4] = lines[4].replacen(",0,\"(nan, nan)\",0", ",0", 1);
        lines.join("\n") + "\n"
    });
    let g =
        gaze_csv::read_tobii_pro_hmd_csv(&path, &ID, "system_time_stamp", &HMD_LEFT, &HMD_RIGHT)
            .unwrap();
    assert_accounted(&g.report);
    assert_eq!((g.report.records, g.report.kept), (4, 0));
    assert_eq!(dropped(&g.report, DropReason::Malformed), 4);
    let p = path.display();
    assert_eq!(
        g.report.warnings,
        [
            format!("{p}:2: column left_gaze_direction_unit_vector: marked valid but its length is 0.5; expected a unit vector"),
            format!("{p}:3: column right_pupil_diameter: marked valid but is empty; expected a diameter in mm"),
            format!("{p}:4: column right_gaze_origin_position_in_hmd_coordinates: marked valid but holds [NaN, NaN, NaN]; expected a position in mm"),
            format!("{p}:5: expected 18 comma-separated fields like the header, got 16"),
        ]
    );
}

// ---------------------------------------------------------------- Pupil Cloud

/// The fixture's `gaze.csv` read with plain string handling: (rows, lost rows, first ns),
/// a row lost when not worn, when its blink id is set or when it falls in a blinks.csv blink.
fn pupil_cloud_oracle(dir: &Path) -> (u64, u64, i64) {
    let blinks: Vec<(i64, i64)> = std::fs::read_to_string(dir.join("blinks.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[3].parse().unwrap(), f[4].parse().unwrap())
        })
        .collect();
    let text = std::fs::read_to_string(dir.join("gaze.csv")).unwrap();
    let (mut rows, mut lost, mut first) = (0, 0, None);
    for l in text.lines().skip(1) {
        let f: Vec<&str> = l.split(',').collect();
        let ns: i64 = f[2].parse().unwrap();
        first.get_or_insert(ns);
        rows += 1;
        let in_blink = blinks.iter().any(|(a, b)| *a <= ns && ns <= *b);
        lost += u64::from(f[5] == "0" || !f[7].is_empty() || in_blink);
    }
    (rows, lost, first.unwrap())
}

#[test]
fn pupil_cloud_and_sync_line_bad_records_name_file_and_line() {
    use gazeline_readers::{pupil_cloud, sync_lines};
    let tmp = tempfile::tempdir().unwrap();
    // gaze.csv: a timestamp that is not integer ns, a coordinate that is not a number.
    let path = tmp.path().join("gaze.csv");
    let text = std::fs::read_to_string(fixture("pupil_cloud_neon/gaze.csv")).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    lines[2] = lines[2].replacen(",1700000000127456789,", ",1.7e18,", 1);
    lines[3] = lines[3].replacen(",802.0,", ",x,", 1);
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    let g = pupil_cloud::read_gaze(&path, &ID, pupil_cloud::NEON_SCENE_PX, None).unwrap();
    assert_accounted(&g.report);
    assert_eq!(dropped(&g.report, DropReason::Malformed), 2);
    let p = path.display();
    assert_eq!(
        g.report.warnings,
        [
            format!("{p}:3: column timestamp [ns]: expected integer nanoseconds, got \"1.7e18\""),
            format!("{p}:4: column gaze x [px]: expected a number, got \"x\""),
        ]
    );

    // Glasses 3 events and an RTDE output column with one unreadable record each.
    let events = tmp.path().join("eventdata");
    std::fs::write(
        &events,
        "{\"type\":\"syncport\",\"timestamp\":1.0,\"data\":{\"direction\":\"in\",\"value\":1}}\n\
         {\"type\":\"syncport\",\"timestamp\":1.1,\"data\":{\"direction\":\"in\"}}\n\
         {\"type\":\"syncport\",\"timestamp\":1.2,\"data\":{\"direction\":\"in\",\"value\":0}}\n",
    )
    .unwrap();
    let e = sync_lines::read_g3_syncport(&events, "in").unwrap();
    assert_eq!((e.rising.len(), e.falling, e.unreadable_count), (1, 1, 1));
    assert_eq!(
        e.unreadable,
        [format!(
            "{}:2: a syncport event without an integer data.value (0 or 1)",
            events.display()
        )]
    );
    let rtde = tmp.path().join("robot.csv");
    std::fs::write(
        &rtde,
        "timestamp actual_digital_output_bits\n1.0 0\n1.008 5\n1.016 maybe\n1.024 4\n",
    )
    .unwrap();
    let r = sync_lines::read_rtde_bit(&rtde, "actual_digital_output_bits", 0).unwrap();
    assert_eq!(r.rising, [(1.008, 3)]);
    assert_eq!(r.falling, 1);
    assert_eq!(
        r.unreadable,
        [format!(
            "{}:4: expected a finite timestamp and an integer bit mask or True/False in actual_digital_output_bits, got \"maybe\"",
            rtde.display()
        )]
    );
}

#[test]
fn pupil_cloud_gaze_with_blinks_and_worn() {
    use gazeline_readers::pupil_cloud;
    let dir = fixture("pupil_cloud_neon");
    let gaze = dir.join("gaze.csv");
    assert_eq!(detect(&gaze).unwrap(), DetectedFormat::PupilCloudGaze);
    assert_eq!(
        detect(&dir.join("blinks.csv")).unwrap(),
        DetectedFormat::PupilCloudBlinks
    );
    let (rows, lost, first_ns) = pupil_cloud_oracle(&dir);
    let g = pupil_cloud::read_export(&gaze, &ID, pupil_cloud::NEON_SCENE_PX, None).unwrap();
    assert_accounted(&g.report);
    assert_eq!((g.report.records, g.report.kept), (rows, rows));
    assert_eq!(g.blinks, Some(2));
    let got_lost = g.samples.iter().filter(|s| s.point.is_none()).count() as u64;
    assert_eq!(got_lost, lost);
    // UTC ns to seconds without losing the nanoseconds to an f64 of 1.7e18.
    let t0 = (first_ns / 1_000_000_000) as f64 + (first_ns % 1_000_000_000) as f64 * 1e-9;
    assert_eq!(g.samples[0].t_device_s, t0);
    assert_points(
        &points(&g)[..2],
        &[Some([0.5, 0.5]), Some([801.0 / 1600.0, 599.5 / 1200.0])],
    );

    // inspect: samples, blinks, lost samples; on blinks.csv it inspects the gaze beside it.
    for path in [gaze.clone(), dir.join("blinks.csv")] {
        let s = stream_report(&path);
        assert_eq!(s.format, DetectedFormat::PupilCloudGaze);
        assert_eq!(s.samples, rows);
        let v = s.gaze.unwrap();
        assert_eq!((v.lost_samples, v.blinks), (lost, Some(2)));
    }

    // Without blinks.csv the blink id cells still mark the blinks (the same rows here).
    let tmp = tempfile::tempdir().unwrap();
    let alone = tmp.path().join("gaze.csv");
    std::fs::copy(&gaze, &alone).unwrap();
    let g = pupil_cloud::read_export(&alone, &ID, pupil_cloud::NEON_SCENE_PX, None).unwrap();
    assert_eq!(g.blinks, None);
    assert_eq!(
        g.samples.iter().filter(|s| s.point.is_none()).count() as u64,
        lost
    );

    // Neon Player's export (timestamp [ns], gaze x [px], gaze y [px] only): every sample worn.
    let player = tmp.path().join("player").join("gaze.csv");
    std::fs::create_dir_all(player.parent().unwrap()).unwrap();
    let three: String = std::fs::read_to_string(&gaze)
        .unwrap()
        .lines()
        .map(|l| l.split(',').skip(2).take(3).collect::<Vec<_>>().join(",") + "\n")
        .collect();
    std::fs::write(&player, three).unwrap();
    assert_eq!(detect(&player).unwrap(), DetectedFormat::PupilCloudGaze);
    let g = pupil_cloud::read_export(&player, &ID, pupil_cloud::NEON_SCENE_PX, None).unwrap();
    assert_eq!((g.report.kept, g.blinks), (rows, None));
    assert!(g.samples.iter().all(|s| s.point.is_some()));

    // A blinks.csv row that cannot be read fails the file, naming the line.
    let bad = tmp.path().join("blinks.csv");
    std::fs::write(
        &bad,
        std::fs::read_to_string(dir.join("blinks.csv"))
            .unwrap()
            .replacen(",20\n", ",20\n9e1c,f2a1,3,99,98,0\n", 1),
    )
    .unwrap();
    let msg = parse_error(
        pupil_cloud::read_export(&alone, &ID, pupil_cloud::NEON_SCENE_PX, None).unwrap_err(),
        &bad,
        3,
    );
    assert!(
        msg.contains("blink ends (98) before it starts (99)"),
        "{msg}"
    );
}

// ---------------------------------------------------------------- Pupil Core

#[test]
fn pupil_core_origin_bottom_left_confidence_and_eyes() {
    let path = fixture("pupil_core_bottom_left.csv");
    let g = gaze_csv::read_pupil_core(&path, &ID, 0.6).unwrap();
    assert_accounted(&g.report);
    assert_eq!((g.report.records, g.report.kept), (6, 6));
    assert_eq!(g.samples[0].t_device_s, 3791.256);
    assert_points(
        &points(&g),
        &[
            Some([0.5, 0.75]), // y flipped: 1 - 0.25
            Some([0.5, 0.25]),
            None, // confidence 0.3 < 0.6
            Some([0.25, 0.875]),
            Some([0.125, 0.0]),
            None, // confidence 0: pupil not detected
        ],
    );
    // base_data "<ts>-<eye>": eye 1 is the left eye, eye 0 the right.
    assert_eq!(
        eyes(&g),
        [
            (true, true),
            (true, true),
            (false, false),
            (true, false),
            (false, true),
            (false, false)
        ]
    );
    let low = gaze_csv::read_pupil_core(&path, &ID, 0.2).unwrap();
    assert_eq!(low.samples[2].point.unwrap().in_norm, [0.45, 0.5]);

    let s = stream_report(&path);
    assert_eq!(s.format, DetectedFormat::PupilCore);
    assert!((s.rate.unwrap().rate_hz - 250.0).abs() < 0.01);
    assert!((s.gaze.unwrap().valid_fraction - 4.0 / 6.0).abs() < 1e-12);
    assert!(
        s.problems
            .iter()
            .any(|p| p == "only 66.7% of gaze samples have a gaze point"),
        "{:?}",
        s.problems
    );
}

#[test]
fn pupil_core_malformed_variants() {
    let tmp = tempfile::tempdir().unwrap();
    let path = variant(tmp.path(), "pupil_core_bottom_left.csv", |t| {
        t.replacen(",norm_pos_y,", ",y,", 1)
    });
    let msg = parse_error(
        gaze_csv::read_pupil_core(&path, &ID, 0.6).unwrap_err(),
        &path,
        1,
    );
    assert!(msg.contains("missing column norm_pos_y"), "{msg}");
    let path = variant(tmp.path(), "pupil_core_bottom_left.csv", |t| {
        let mut lines: Vec<String> = t.lines().map(String::from).collect();
        lines[1] = lines[1].replacen(",0.99,", ",0.99x,", 1);
        lines[2] = lines[2].replace(',', "\t");
        cut_last_line(lines.join("\n"))
    });
    let g = gaze_csv::read_pupil_core(&path, &ID, 0.6).unwrap();
    assert_accounted(&g.report);
    let p = path.display();
    assert_eq!(
        g.report.warnings,
        [
            format!("{p}:2: column confidence: expected a number, got \"0.99x\""),
            format!("{p}:3: expected 21 comma-separated fields like the header, got 1"),
            format!("{p}:7: the last line is cut off: 18 of 21 fields and no line end"),
        ]
    );
}

// ---------------------------------------------------------------- SRanipal

/// 1280 x 720 per eye, 90 degrees across.
const VIVE: Pinhole = Pinhole {
    width_px: 1280,
    height_px: 720,
    fx_px: 640.0,
    fy_px: 640.0,
    cx_px: 640.0,
    cy_px: 360.0,
};

#[test]
fn sranipal_ticks_bit_masks_and_projection() {
    let path = fixture("sranipal_semicolon_crlf.csv");
    let g = gaze_csv::read_sranipal_csv(&path, &ID, "time(100ns)", &VIVE, &VIVE).unwrap();
    assert_accounted(&g.report);
    assert_eq!((g.report.records, g.report.kept), (5, 5));
    // .NET ticks 638342794000115346 = 2023-10-30 16:16:40.0115346 (local clock).
    assert!((g.samples[0].t_device_s - 1698682600.0115346).abs() < 1e-6);
    assert!((g.samples[1].t_device_s - g.samples[0].t_device_s - 0.0083333).abs() < 1e-6);
    // Each eye in its own image: the left eye in the left image, the right in the right.
    assert!(g.per_eye);
    assert_points(
        &points(&g),
        &[
            Some([0.5, 0.5]),            // straight ahead, both eyes (31, 31)
            Some([0.55, 328.0 / 720.0]), // +x is left: x -0.1 looks right
            None,                        // left 24: no gaze bit
            None,                        // 8 and 25: no gaze-direction bit
            Some([0.4, 0.5]),            // left only
        ],
    );
    assert_points(
        &right_points(&g),
        &[
            Some([0.5, 0.5]),
            Some([0.55, 328.0 / 720.0]),
            Some([0.45, 424.0 / 720.0]), // right (0.1, -0.1, 1): right and down
            None,
            None, // right 24
        ],
    );
    assert_eq!(eyes(&g)[4], (true, false));
    let ms = gaze_csv::read_sranipal_csv(&path, &ID, "time_stamp(ms)", &VIVE, &VIVE).unwrap();
    assert_eq!(ms.samples[0].t_device_s, 1512415.845);

    let s = stream_report(&path);
    assert_eq!(s.format, DetectedFormat::SranipalCsv);
    assert!((s.rate.unwrap().rate_hz - 120.0).abs() < 0.01);
    assert_eq!(s.gaze.unwrap().lost_samples, 1);

    // A header-only file (a logger started and stopped) is a stream without samples.
    let empty = fixture("sranipal_header_only.csv");
    let g = gaze_csv::read_sranipal_csv(&empty, &ID, "time(100ns)", &VIVE, &VIVE).unwrap();
    assert_eq!((g.report.records, g.report.kept), (0, 0));
    assert!(stream_report(&empty)
        .problems
        .contains(&"no samples".to_string()));
}

#[test]
fn sranipal_int32_milliseconds_unwrap() {
    let tmp = tempfile::tempdir().unwrap();
    let path = variant(tmp.path(), "sranipal_semicolon_crlf.csv", |t| {
        t.replacen(";1512415861;", ";2147483640;", 1)
            .replacen(";1512415870;", ";-2147483648;", 1)
            .replacen(";1512415878;", ";-2147483640;", 1)
            .replacen(";1512415845;", ";2147483620;", 1)
            .replacen(";1512415853;", ";2147483630;", 1)
    });
    let g = gaze_csv::read_sranipal_csv(&path, &ID, "time_stamp(ms)", &VIVE, &VIVE).unwrap();
    let t: Vec<f64> = g.samples.iter().map(|s| s.t_device_s).collect();
    assert_eq!(
        t,
        [2147483.62, 2147483.63, 2147483.64, 2147483.648, 2147483.656]
    );
}

#[test]
fn sranipal_malformed_variants() {
    let tmp = tempfile::tempdir().unwrap();
    let path = variant(tmp.path(), "sranipal_semicolon_crlf.csv", |t| {
        t.replace(';', ",")
    });
    let msg = parse_error(
        gaze_csv::read_sranipal_csv(&path, &ID, "time(100ns)", &VIVE, &VIVE).unwrap_err(),
        &path,
        1,
    );
    assert!(
        msg.contains("missing columns time(100ns), eye_valid_L")
            && msg.contains("1 columns found (semicolon separated)"),
        "{msg}"
    );
    let path = variant(tmp.path(), "sranipal_semicolon_crlf.csv", |t| {
        let t = t.replacen(";100;31;31;", ";100;3x;31;", 1);
        let t = t.replacen("638342794000198679", "6383427940001986.5", 1);
        cut_last_line(t)
    });
    let g = gaze_csv::read_sranipal_csv(&path, &ID, "time(100ns)", &VIVE, &VIVE).unwrap();
    assert_accounted(&g.report);
    let p = path.display();
    assert_eq!(
        g.report.warnings,
        [
            format!("{p}:2: column eye_valid_L: expected a validity bit mask (0..31), got \"3x\""),
            format!("{p}:3: column time(100ns): expected an integer, got \"6383427940001986.5\""),
            format!("{p}:6: the last line is cut off: no line end after its 42 fields, the last may be incomplete"),
        ]
    );
}

// ---------------------------------------------------------------- plain CSV

#[test]
fn plain_gaze_in_pixels_and_normalized() {
    let path = fixture("plain_gaze_px.csv");
    let g = gaze_csv::read_plain_csv(
        &path,
        &ID,
        gaze_csv::PLAIN_DEFAULT_COLUMNS,
        GazeUnits::Px,
        [1280, 720],
    )
    .unwrap();
    assert_eq!(g.report.kept, 5);
    assert_points(
        &points(&g),
        &[
            Some([0.5, 0.5]),
            Some([1.0, 0.0]),
            None,
            Some([0.25, 0.25]),
            None, // nan, even with valid = 1
        ],
    );
    let s = stream_report(&path);
    assert_eq!(s.format, DetectedFormat::PlainGazeCsv);
    assert!((s.rate.unwrap().rate_hz - 100.0).abs() < 1e-6);

    // Normalized, `;` separated, columns of other names.
    let tmp = tempfile::tempdir().unwrap();
    let other = tmp.path().join("rig.csv");
    std::fs::write(
        &other,
        "t_host;gx;gy;ok\n10.5;0.25;0.5;1\n10.6;0.5;0.5;maybe\n",
    )
    .unwrap();
    let g = gaze_csv::read_plain_csv(
        &other,
        &ID,
        ["t_host", "gx", "gy", "ok"],
        GazeUnits::Normalized,
        [1, 1],
    )
    .unwrap();
    assert_eq!(points(&g), [Some([0.25, 0.5])]);
    assert_eq!(
        g.report.warnings,
        [format!(
            "{}:3: column ok: expected a validity 0/1 (or true/false), got \"maybe\"",
            other.display()
        )]
    );
    let msg = parse_error(
        gaze_csv::read_plain_csv(
            &other,
            &ID,
            gaze_csv::PLAIN_DEFAULT_COLUMNS,
            GazeUnits::Normalized,
            [1, 1],
        )
        .unwrap_err(),
        &other,
        1,
    );
    assert!(msg.contains("missing columns time, x, y, valid"), "{msg}");
}

// ---------------------------------------------------------------- sessions

/// The minimal session with its robot replaced by a joint-only file without timestamps
/// (gripper in the same file, `rate_hz` 125) and its gaze by a plain pixel CSV.
fn session_with_new_formats(dir: &Path) {
    let src = fixture("session_minimal");
    for sub in ["camera/left", "camera/right"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
        for e in std::fs::read_dir(src.join(sub)).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), dir.join(sub).join(e.file_name())).unwrap();
        }
    }
    std::fs::copy(
        src.join("camera/timestamps.csv"),
        dir.join("camera/timestamps.csv"),
    )
    .unwrap();
    let mut robot = String::from("actual_q_0 actual_q_1 actual_q_2 actual_q_3 actual_q_4 actual_q_5 output_int_register_24\r\n");
    for k in 0..20 {
        robot.push_str(&format!(
            "0.0 0.0 0.0 0.0 0.0 0.0 {}\r\n",
            if k < 10 { 0 } else { 255 }
        ));
    }
    std::fs::write(dir.join("robot.csv"), robot).unwrap();
    std::fs::copy(fixture("plain_gaze_px.csv"), dir.join("gaze.csv")).unwrap();
    let toml = std::fs::read_to_string(src.join("session.toml"))
        .unwrap()
        .replace(
            "format = \"tobii_g3\"\nfile = \"gaze/gazedata\"\nclock = { offset_s = 0.25, drift_ppm = 100.0 }",
            "format = \"plain_csv\"\nfile = \"gaze.csv\"\nclock = { offset_s = 0.0 }\nunits = \"px\"\nimage_size_px = [1280, 720]",
        )
        .replace(
            "format = \"rtde_csv\"\nfile = \"robot/robot_data.csv\"\nclock = { offset_s = -15327.448 }",
            "format = \"rtde_csv\"\nfile = \"robot.csv\"\nclock = { offset_s = 0.0 }\nrate_hz = 125.0",
        );
    assert!(
        toml.contains("plain_csv") && toml.contains("rate_hz"),
        "{toml}"
    );
    std::fs::write(dir.join("session.toml"), toml).unwrap();
}

#[test]
fn session_of_new_formats_inspects_and_syncs_to_the_fixture_values() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("s");
    session_with_new_formats(&dir);
    let s = load_session(&dir).unwrap();
    assert_eq!(s.robot.samples.len(), 20);
    assert_eq!(s.robot.samples[19].t_session_s, 19.0 / 125.0);
    assert_eq!(s.robot.tcp, TcpFrom::ForwardKinematics);
    assert_eq!(s.gaze.samples.len(), 5);

    let text = inspect(&dir).unwrap().to_string();
    assert!(
        text.contains("no timestamp: 125 Hz from robot.rate_hz"),
        "{text}"
    );
    assert!(text.contains("TCP from UR5 forward kinematics"), "{text}");
    let report = match inspect(&dir).unwrap() {
        InspectReport::Session(r) => r,
        other => panic!("{other:?}"),
    };
    assert_eq!(report.streams[1].format, DetectedFormat::PlainGazeCsv);
    assert_eq!(
        report.streams[2].format,
        DetectedFormat::RtdeCsv { timestamp: false }
    );
    assert!((report.streams[2].rate.unwrap().rate_hz - 125.0).abs() < 1e-6);

    let opts = gazeline_pipeline::sync::SyncOptions {
        fps: 16,
        ..Default::default()
    };
    let (episode, _) = gazeline_pipeline::sync::synchronize(&s, &opts).unwrap();
    assert_eq!(episode.frames.len(), 3);
    let f0 = &episode.frames[0];
    // The UR5 zero pose, by forward kinematics.
    let xyz: Vec<f64> = f0.state[..3].iter().map(|&v| v as f64).collect();
    assert!(
        close(&xyz, &[-0.81725, -0.19145, -0.005491], 1e-6),
        "{xyz:?}"
    );
    // Gaze at t = 0: median of the valid samples at 0, 0.01, 0.03 s (px 640/1280/320 of 1280,
    // 360/0/180 of 720) -> (0.5, 0.25) of the 256 x 256 stored frame.
    assert_eq!(f0.gaze_left_px, Some([128.0, 64.0]));
    // Gripper closes at row 10 (t = 0.08 s): frame 2 (t = 0.125) is closed.
    assert_eq!(episode.frames[2].state[9], 1.0);
    assert_eq!(f0.state[9], 0.0);
}

// ---------------------------------------------------------------- ROS 2 bags (MCAP)

#[test]
fn ros2_bag_one_file_without_summary_reads_every_stream() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("s");
    let files = bag::write(
        &dir.join("bag"),
        &bag::Options {
            summary: false,
            split_at_ms: None,
            with_gaze: true,
        },
    );
    // A single .mcap file is a bag too.
    std::fs::write(
        dir.join("session.toml"),
        bag::session_toml("bag/run_0.mcap", "log_time", false),
    )
    .unwrap();
    let summary = gazeline_formats::mcap::records::summarize(&files[0]).unwrap();
    assert!(!summary.has_summary_section);

    let s = load_session(&dir).unwrap();
    for r in [
        &s.camera.report,
        &s.gaze.report,
        &s.robot.report,
        &s.gripper.report,
    ] {
        assert_accounted(r);
        assert!(r.warnings.is_empty(), "{:?}", r.warnings);
    }
    // Stereo pairs: left at 0, 50 .. 300 ms, each with the raw right image 1 ms later.
    assert_eq!(s.camera.frames.len(), 7);
    let f1 = &s.camera.frames[1];
    assert_eq!(f1.frame_index, 1);
    assert!((f1.t_session_s - 0.05).abs() < 1e-6, "{}", f1.t_session_s);
    assert!((f1.t_right_device_s - f1.t_left_device_s - 0.001).abs() < 1e-6);
    // The raw bgr8 frame became an RGB PNG, its row padding gone.
    let right = image::open(&f1.right_path).unwrap().to_rgb8();
    assert_eq!((right.width(), right.height()), (8, 8));
    assert_eq!(right.get_pixel(3, 5).0, [35, 23, 10]);
    assert_eq!(
        gazeline_readers::load_image(&f1.left_path)
            .unwrap()
            .encoding,
        gazeline_session::ImageEncoding::Jpeg
    );

    // Joints matched by name (driver order), TCP by FK: the upright UR5.
    assert_eq!(s.robot.samples.len(), 31);
    assert_eq!(s.robot.tcp, TcpFrom::ForwardKinematics);
    assert!(close(
        &s.robot.samples[0].tcp_in_base_m,
        &[0.0, -0.19145, 1.001059],
        1e-12
    ));
    assert_eq!(
        s.robot.samples[0].joints_rad.unwrap(),
        [
            0.0,
            -std::f64::consts::FRAC_PI_2,
            0.0,
            -std::f64::consts::FRAC_PI_2,
            0.0,
            0.0
        ]
    );
    let grip: Vec<f64> = s.gripper.samples.iter().map(|g| g.raw).collect();
    assert!((grip[15] - 0.4).abs() < 1e-12);

    // Gaze (4, 2) px of 8 x 8 -> (0.5, 0.25); a NaN point is a lost sample.
    assert_eq!(s.gaze.samples.len(), 31);
    assert_eq!(s.gaze.samples[0].point.unwrap().in_norm, [0.5, 0.25]);
    assert_eq!(s.gaze.samples[3].point, None);

    let report = match inspect(&dir).unwrap() {
        InspectReport::Session(r) => r,
        other => panic!("{other:?}"),
    };
    assert_eq!(report.streams[0].format, DetectedFormat::Mcap);
    assert!((report.streams[0].rate.unwrap().rate_hz - 20.0).abs() < 1e-3);
    assert!((report.streams[2].rate.unwrap().rate_hz - 100.0).abs() < 1e-3);
    assert!((report.streams[1].gaze.unwrap().valid_fraction - 30.0 / 31.0).abs() < 1e-12);

    // The whole chain: 20 fps grid, upright pose, gripper closure = finger / 0.8.
    let opts = gazeline_pipeline::sync::SyncOptions {
        fps: 20,
        ..Default::default()
    };
    let (episode, _) = gazeline_pipeline::sync::synchronize(&s, &opts).unwrap();
    assert_eq!(episode.frames.len(), 7);
    let xyz: Vec<f64> = episode.frames[0].state[..3]
        .iter()
        .map(|&v| v as f64)
        .collect();
    assert!(close(&xyz, &[0.0, -0.19145, 1.001059], 1e-6), "{xyz:?}");
    // (Unix-epoch seconds in f64 carry ~0.2 µs of rounding.)
    assert!(
        (episode.frames[3].state[9] - 0.5).abs() < 1e-4,
        "{}",
        episode.frames[3].state[9]
    );
    assert_eq!(episode.frames[0].gaze_left_px, Some([128.0, 64.0]));
}

#[test]
fn ros2_bag_folder_header_stamps_and_tcp_topic() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("s");
    let files = bag::write(
        &dir.join("bag"),
        &bag::Options {
            summary: true,
            split_at_ms: Some(150),
            with_gaze: true,
        },
    );
    assert_eq!(files.len(), 2);
    std::fs::write(
        dir.join("session.toml"),
        bag::session_toml("bag", "header_stamp", true),
    )
    .unwrap();
    assert_eq!(
        detect(&dir.join("bag")).unwrap(),
        DetectedFormat::Ros2Bag { files: 2 }
    );
    let text = inspect(&dir.join("bag")).unwrap().to_string();
    assert!(text.starts_with("ROS 2 bag: "), "{text}");
    assert!(
        text.contains("/joint_states                            sensor_msgs/msg/JointState                 31 messages"),
        "{text}"
    );
    let s = load_session(&dir).unwrap();
    // Both files, in metadata.yaml's order; header stamps are 5 ms before log time.
    assert_eq!(s.camera.frames.len(), 7);
    assert!((s.camera.frames[0].t_session_s + 0.005).abs() < 1e-6);
    assert_eq!(s.robot.samples.len(), 31);
    assert_eq!(s.robot.samples[30].line, 31);
    assert!((s.robot.samples[30].t_session_s - 0.295).abs() < 1e-6);
    // TCP from PoseStamped: quaternion (1, 0, 0, 0) is pi about x.
    assert_eq!(s.robot.tcp, TcpFrom::PoseColumns);
    let r = s.robot.samples[2];
    assert!(close(&r.tcp_in_base_m, &[0.1, -0.4, 0.302], 1e-12));
    assert!(close(
        &r.tcp_rotvec_rad,
        &[std::f64::consts::PI, 0.0, 0.0],
        1e-12
    ));
}

#[test]
fn ros2_bag_without_a_needed_topic_lists_what_it_has() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("s");
    bag::write(
        &dir.join("bag"),
        &bag::Options {
            summary: true,
            split_at_ms: None,
            with_gaze: false,
        },
    );
    std::fs::write(
        dir.join("session.toml"),
        bag::session_toml("bag", "log_time", false),
    )
    .unwrap();
    let err = load_session(&dir).unwrap_err().to_string();
    assert!(
        err.starts_with(&format!("{}: the bag has no topic /gaze (gaze.topic); it has /joint_states (sensor_msgs/msg/JointState, 31 messages), /rosout", dir.join("bag").display())),
        "{err}"
    );
    assert!(
        err.contains("/joint_states (sensor_msgs/msg/JointState, 31 messages)"),
        "{err}"
    );
    assert!(err.contains("/rosout (no schema, 0 messages)"), "{err}");
}

#[test]
fn ros2_bag_malformed_variants_name_file_and_record() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("s");
    let files = bag::write(
        &dir.join("bag"),
        &bag::Options {
            summary: true,
            split_at_ms: None,
            with_gaze: true,
        },
    );
    // Joint names the arm does not have: every JointState is dropped, by record number.
    std::fs::write(
        dir.join("session.toml"),
        bag::session_toml("bag/run_0.mcap", "log_time", false).replace(
            "[robot.gripper]",
            "joint_names = [\"a\", \"b\", \"c\", \"d\", \"e\", \"f\"]\n\n[robot.gripper]",
        ),
    )
    .unwrap();
    let s = load_session(&dir).unwrap();
    assert_eq!((s.robot.report.records, s.robot.report.kept), (31, 0));
    assert_eq!(dropped(&s.robot.report, DropReason::Malformed), 31);
    assert!(
        s.robot.report.warnings[1].starts_with(&format!(
            "{}:2: JointState has no joint \"a\" (robot.joint_names); it has [\"elbow_joint\"",
            files[0].display()
        )),
        "{:?}",
        s.robot.report.warnings
    );
    // A bag cut off while recording: an error naming the file.
    let bytes = std::fs::read(&files[0]).unwrap();
    std::fs::write(&files[0], &bytes[..bytes.len() / 2]).unwrap();
    let err = load_session(&dir).unwrap_err().to_string();
    assert!(
        err.starts_with(&format!("{}: not a readable MCAP file", files[0].display())),
        "{err}"
    );
}

/// Without the `hdf5` feature an HDF5 episode is still recognised, and refused with the way to
/// get support (the reader itself is tested in the repository's `tests/hdf5_episode.rs`, `--features hdf5`).
#[cfg(not(feature = "hdf5"))]
#[test]
fn hdf5_episode_without_the_feature_says_how_to_get_it() {
    let tmp = tempfile::tempdir().unwrap();
    let h5 = tmp.path().join("Pick_0.h5");
    std::fs::write(&h5, b"\x89HDF\r\n\x1a\n\x00\x00\x00\x00").unwrap();
    assert_eq!(detect(&h5).unwrap(), DetectedFormat::Hdf5);
    let err = inspect(&h5).unwrap_err().to_string();
    assert!(
        err.contains("built without HDF5 support: rebuild it with `cargo build --features hdf5`"),
        "{err}"
    );
}

/// An RTDE log of a moving arm: `rows` of joint angles and the TCP a `model` with `offset`
/// gives for them (`record.py`'s space-separated layout, with or without the pose columns).
fn write_arm_log(
    path: &Path,
    model: gazeline_base::kinematics::UrModel,
    offset: &gazeline_base::kinematics::TcpOffset,
    with_pose: bool,
) -> Vec<[f64; 6]> {
    let mut header = vec!["timestamp".to_string()];
    header.extend((0..6).map(|i| format!("actual_q_{i}")));
    if with_pose {
        header.extend((0..6).map(|i| format!("actual_TCP_pose_{i}")));
    }
    let mut text = header.join(" ") + "\n";
    let mut qs = Vec::new();
    for k in 0..40 {
        let t = k as f64 * 0.1;
        let q = [
            0.3 + 0.5 * t.sin(),
            -1.4 + 0.3 * t,
            1.2 - 0.2 * t,
            -1.3 + 0.4 * (0.7 * t).cos(),
            -1.57 + 0.1 * t,
            0.2 * t,
        ];
        let (p, r) = gazeline_base::kinematics::forward_kinematics(model, offset, q);
        let v = r.to_rotvec();
        let mut row: Vec<String> = vec![format!("{}", 1000.0 + t)];
        row.extend(q.iter().map(|x| format!("{x:?}")));
        if with_pose {
            row.extend(p.iter().chain(&v).map(|x| format!("{x:?}")));
        }
        text += &(row.join(" ") + "\n");
        qs.push(q);
    }
    std::fs::write(path, text).unwrap();
    qs
}

/// `inspect` names the arm and the tool offset that explain a log's joints and TCP poses, ready
/// for session.toml; a session naming them gets a joint-only log's TCP from that arm and tool.
#[test]
fn inspect_names_the_arm_and_tcp_offset_and_a_session_uses_them() {
    use gazeline_base::kinematics::{forward_kinematics, TcpOffset, UrModel};
    let tmp = tempfile::tempdir().unwrap();
    let offset = TcpOffset([0.0, 0.0, 0.162, 0.0, 0.0, std::f64::consts::FRAC_PI_4]);
    for model in [UrModel::Ur10, UrModel::Ur16e] {
        let log = tmp.path().join(format!("{}.csv", model.as_str()));
        write_arm_log(&log, model, &offset, true);
        let text = inspect(&log).unwrap().to_string();
        let want = format!(
            "arm fit over 40 rows: {} with TCP offset (0.0, 0.0, 162.0) mm, rotation vector \
             (0.0000, 0.0000, 0.7854) rad; residual rms 0.000 mm, max 0.000 mm, 0.000 deg",
            model.as_str()
        );
        assert!(text.contains(&want), "{text}");
        assert!(
            text.contains(&format!(
                "for session.toml [robot]: model = \"{}\", tcp_offset = [0.00000, 0.00000, \
                 0.16200, 0.00000, 0.00000, 0.78540]",
                model.as_str()
            )),
            "{text}"
        );
    }
    // At rest: no fit is claimed.
    let rest = tmp.path().join("rest.csv");
    std::fs::write(
        &rest,
        "timestamp actual_q_0 actual_q_1 actual_q_2 actual_q_3 actual_q_4 actual_q_5 \
         actual_TCP_pose_0 actual_TCP_pose_1 actual_TCP_pose_2 actual_TCP_pose_3 \
         actual_TCP_pose_4 actual_TCP_pose_5\n\
         1.0 0 -1.5 1.2 -1.3 -1.57 0 0.1 0.2 0.3 0 3.1 0\n\
         1.1 0 -1.5 1.2 -1.3 -1.57 0 0.1 0.2 0.3 0 3.1 0\n",
    )
    .unwrap();
    let text = inspect(&rest).unwrap().to_string();
    assert!(
        text.contains("arm fit: not possible from these 2 rows"),
        "{text}"
    );

    // A joint-only log read through a session's robot config with the model and offset.
    let joints = tmp.path().join("joints.csv");
    let qs = write_arm_log(&joints, UrModel::Ur16e, &offset, false);
    let mut cfg = gazeline_synth::plan::robot_config("joints.csv", ID);
    cfg.gripper.file = Some(PathBuf::from("gripper.csv"));
    cfg.rate_hz = None;
    let ur5 = gazeline_readers::read_robot(tmp.path(), &cfg).unwrap();
    cfg.model = Some(UrModel::Ur16e);
    cfg.tcp_offset = Some(offset.0);
    let ur16e = gazeline_readers::read_robot(tmp.path(), &cfg).unwrap();
    assert_eq!(ur16e.tcp, TcpFrom::ForwardKinematics);
    for (k, q) in qs.iter().enumerate() {
        let (p, r) = forward_kinematics(UrModel::Ur16e, &offset, *q);
        assert_eq!(ur16e.samples[k].tcp_in_base_m, p);
        assert_eq!(ur16e.samples[k].tcp_rotvec_rad, r.to_rotvec());
        let (p5, _) = gazeline_base::kinematics::ur5_forward_kinematics(*q);
        assert_eq!(ur5.samples[k].tcp_in_base_m, p5);
    }
}
