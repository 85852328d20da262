//! The state and action columns of the frame table against values worked out by hand.
//!
//! One real-format session (the first seconds of `sample_logs/replace_s7_0000`) has its RTDE
//! log rewritten: the TCP position and the gripper follow straight lines in session time, and
//! the TCP rotation vector walks through a list of orientation cases, each held for a stretch
//! of rows (the Euler edge cases: gimbal lock at pitch = +-90 deg, yaw at +-180 deg, rotation
//! vectors whose sign flips from row to row the way a UR controller reports them near 180 deg).
//! The session is ingested and the Parquet read back; every expected value comes from the
//! lines and rotations written here, computed in this file (Rodrigues' formula, the
//! `R = Rz(yaw) Ry(pitch) Rx(roll)` product that `dataset.json` names), never from gazeline.

use std::f64::consts::{FRAC_PI_2, PI};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use gazeline_formats::frame_table::{self, Images};
use gazeline_pipeline::ingest::{self, IngestOptions};
use gazeline_session::episode::Frame;

type Mat = [[f64; 3]; 3];

fn matmul(a: &Mat, b: &Mat) -> Mat {
    let mut m = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

fn rx(c: f64, s: f64) -> Mat {
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}
fn ry(c: f64, s: f64) -> Mat {
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}
fn rz(c: f64, s: f64) -> Mat {
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

/// Rodrigues: `R = I + sin(t) K + (1 - cos(t)) K^2` for the rotation vector `r = t * n`.
fn rotation_of_rotvec(r: [f64; 3]) -> Mat {
    let t = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
    if t == 0.0 {
        return rx(1.0, 0.0);
    }
    let n = [r[0] / t, r[1] / t, r[2] / t];
    let k: Mat = [[0.0, -n[2], n[1]], [n[2], 0.0, -n[0]], [-n[1], n[0], 0.0]];
    let k2 = matmul(&k, &k);
    let mut m = rx(1.0, 0.0);
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] += t.sin() * k[i][j] + (1.0 - t.cos()) * k2[i][j];
        }
    }
    m
}

/// The rotation the state's six orientation numbers encode, `Rz(yaw) Ry(pitch) Rx(roll)` from
/// their (cos, sin) pairs.
fn rotation_of_state(s: &[f32; 10]) -> Mat {
    let p = |i: usize| (s[i] as f64, s[i + 1] as f64);
    let ((cr, sr), (cp, sp), (cy, sy)) = (p(3), p(5), p(7));
    matmul(&rz(cy, sy), &matmul(&ry(cp, sp), &rx(cr, sr)))
}

fn max_diff(a: &Mat, b: &Mat) -> f64 {
    (0..9)
        .map(|i| (a[i / 3][i % 3] - b[i / 3][i % 3]).abs())
        .fold(0.0, f64::max)
}

/// Quaternion `[x, y, z, w]` of `angle` about a unit `axis`, the Hamilton product, and back to
/// a rotation vector: to write down the rotation vector of a product of elementary rotations.
fn quat(axis: [f64; 3], angle: f64) -> [f64; 4] {
    let s = (angle / 2.0).sin();
    [axis[0] * s, axis[1] * s, axis[2] * s, (angle / 2.0).cos()]
}
fn qmul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [x1, y1, z1, w1] = a;
    let [x2, y2, z2, w2] = b;
    [
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
    ]
}
fn rotvec_of_quat(q: [f64; 4]) -> [f64; 3] {
    let v = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
    let angle = 2.0 * v.atan2(q[3]);
    [q[0] / v * angle, q[1] / v * angle, q[2] / v * angle]
}
const X: [f64; 3] = [1.0, 0.0, 0.0];
const Y: [f64; 3] = [0.0, 1.0, 0.0];
const Z: [f64; 3] = [0.0, 0.0, 1.0];

/// One orientation case: the rotation vectors its rows alternate between (one, or two that
/// the controller may report for nearly or exactly the same rotation), the rotation the frames
/// must encode, and that rotation's roll, pitch, yaw where they are unique (not at gimbal
/// lock). `tol`: how far the frames' rotation may be from it (the alternating cases move by
/// 0.01 rad from row to row).
struct Case {
    name: &'static str,
    rows: Vec<[f64; 3]>,
    rotation: Mat,
    rpy: Option<[f64; 3]>,
    tol: f64,
}

fn cases() -> Vec<Case> {
    let one = |name, r: [f64; 3], rpy| Case {
        name,
        rows: vec![r],
        rotation: rotation_of_rotvec(r),
        rpy,
        tol: 1e-5,
    };
    let d = 0.01;
    // Same rotation, two vectors: 2 rad about n, and (2 - 2 pi) rad about n.
    let n = [1.0 / 2f64.sqrt(), 1.0 / 2f64.sqrt(), 0.0];
    let long_way = 2.0 - 2.0 * PI;
    vec![
        one("identity", [0.0; 3], Some([0.0, 0.0, 0.0])),
        one("roll 0.7", [0.7, 0.0, 0.0], Some([0.7, 0.0, 0.0])),
        one("pitch -0.5", [0.0, -0.5, 0.0], Some([0.0, -0.5, 0.0])),
        one("yaw 2.5", [0.0, 0.0, 2.5], Some([0.0, 0.0, 2.5])),
        // Yaw at exactly 180 deg: cos = -1, sin = 0 (the sign of the zero is free).
        one("yaw 180", [0.0, 0.0, PI], Some([0.0, 0.0, PI])),
        // Yaw wrapping: rows alternate 179.4 deg and -179.4 deg (= 180.6 deg), 1.2 deg apart
        // the short way; between two rows the yaw stays within 0.01 rad of 180 deg. A wrap at
        // +-180 or an interpolation of the vectors themselves (their midpoint is the identity)
        // would swing through yaw = 0.
        Case {
            name: "yaw wraps at 180",
            rows: vec![[0.0, 0.0, PI - d], [0.0, 0.0, -(PI - d)]],
            rotation: rotation_of_rotvec([0.0, 0.0, PI]),
            rpy: Some([0.0, 0.0, PI]),
            tol: 1.01 * d,
        },
        // The tool pointing down (180 deg about x), reported with flipping signs as the pose
        // crosses 180 deg: the same as above about x.
        Case {
            name: "roll flips sign at 180",
            rows: vec![[PI - d, 0.0, 0.0], [-(PI - d), 0.0, 0.0]],
            rotation: rotation_of_rotvec([PI, 0.0, 0.0]),
            rpy: Some([PI, 0.0, 0.0]),
            tol: 1.01 * d,
        },
        // One rotation written two ways from row to row: the state must not move at all.
        Case {
            name: "one rotation, two rotation vectors",
            rows: vec![
                [2.0 * n[0], 2.0 * n[1], 0.0],
                [long_way * n[0], long_way * n[1], 0.0],
            ],
            rotation: rotation_of_rotvec([2.0 * n[0], 2.0 * n[1], 0.0]),
            rpy: None,
            tol: 1e-5,
        },
        // Gimbal lock: pitch = +90 deg alone, with a roll, and pitch = -90 deg with a yaw.
        // Roll and yaw are not unique there (only their difference or sum is), so the check
        // is that the six numbers still encode the rotation.
        one("pitch +90", [0.0, FRAC_PI_2, 0.0], None),
        one(
            "pitch +90, roll 0.4",
            rotvec_of_quat(qmul(quat(Y, FRAC_PI_2), quat(X, 0.4))),
            None,
        ),
        one(
            "yaw 0.6, pitch -90",
            rotvec_of_quat(qmul(quat(Z, 0.6), quat(Y, -FRAC_PI_2))),
            None,
        ),
    ]
}

/// Each case holds for this long (session time), from t = 0; before 0 the first case.
const CASE_S: f64 = 0.6;
/// Frames closer than this to a case change are not checked (their rows mix two cases).
const MARGIN_S: f64 = 0.05;

/// The straight lines the position and gripper follow, in session time.
fn tcp_in_base_m(t: f64) -> [f64; 3] {
    [0.40 + 0.05 * t, -0.10 - 0.02 * t, 0.25 + 0.01 * t]
}
fn closure(t: f64) -> f64 {
    0.1 + 0.1 * t
}

/// The case a session time falls in, unless it is within [`MARGIN_S`] of a change.
fn case_at(t: f64, n: usize) -> Option<usize> {
    let k = (t / CASE_S).floor().max(0.0) as usize;
    let into = t - k as f64 * CASE_S;
    if k >= n || (t > 0.0 && (into < MARGIN_S || CASE_S - into < MARGIN_S)) {
        return None;
    }
    Some(k)
}

/// The sample session's RTDE log rewritten: pose columns 1..=6 and the gripper register from
/// the row's session time (`t_session = offset_s + t_device * (1 + drift_ppm * 1e-6)`, with
/// the robot clock from `session.toml`).
fn rewrite_robot_log(dir: &Path) {
    let cfg = gazeline_session::SessionConfig::load(dir).unwrap();
    let clock = cfg.robot.clock;
    let path = dir.join(&cfg.robot.file);
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    let names: Vec<&str> = header.split(' ').collect();
    let col = |n: &str| names.iter().position(|c| *c == n).unwrap();
    let pose = col("actual_TCP_pose_0");
    let gripper = col(&cfg.robot.gripper.column);
    let cases = cases();
    let mut out = format!("{header}\n");
    for (row, line) in lines.enumerate() {
        let mut fields: Vec<String> = line.split(' ').map(str::to_string).collect();
        let t_device: f64 = fields[0].parse().unwrap();
        let t = clock.offset_s + t_device * (1.0 + clock.drift_ppm * 1e-6);
        let k = ((t / CASE_S).floor().max(0.0) as usize).min(cases.len() - 1);
        let r = cases[k].rows[row % cases[k].rows.len()];
        let p = tcp_in_base_m(t);
        for (i, v) in p.iter().chain(&r).enumerate() {
            fields[pose + i] = format!("{v:e}");
        }
        fields[gripper] = format!("{:e}", 255.0 * closure(t));
        out.push_str(&fields.join(" "));
        out.push('\n');
    }
    std::fs::write(&path, out).unwrap();
}

/// The rewritten session ingested once for the tests here: its frames.
fn frames() -> &'static [Frame] {
    static FRAMES: OnceLock<(tempfile::TempDir, Vec<Frame>)> = OnceLock::new();
    let (_, frames) = FRAMES.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let sessions = tmp.path().join("sessions");
        let seconds = CASE_S * cases().len() as f64 + 0.3;
        let dir = crate::common::small_session(&sessions, "state_oracles", seconds);
        rewrite_robot_log(&dir);
        let out: PathBuf = tmp.path().join("ds");
        let s = ingest::run(&[sessions], &out, &IngestOptions::default()).unwrap();
        assert!(s.failures.is_empty(), "{:?}", s.failures);
        let table = frame_table::read_episode_with(
            &out.join("episodes/state_oracles.parquet"),
            Images::Skip,
        )
        .unwrap();
        (tmp, table.frames)
    });
    frames
}

#[test]
fn orientation_encodes_the_tcp_rotation_through_euler_edge_cases() {
    let frames = frames();
    let cases = cases();
    let mut checked = vec![0usize; cases.len()];
    for f in frames {
        let Some(k) = case_at(f.t_session_s, cases.len()) else {
            continue;
        };
        let c = &cases[k];
        let s = &f.state;
        let at = format!(
            "{} (frame {}, t = {:.3} s)",
            c.name, f.frame_index, f.t_session_s
        );
        for (i, angle) in ["roll", "pitch", "yaw"].iter().enumerate() {
            let (cos, sin) = (s[3 + 2 * i] as f64, s[4 + 2 * i] as f64);
            assert!(
                (cos * cos + sin * sin - 1.0).abs() < 1e-5,
                "{at}: cos/sin of {angle} are not a unit pair: {cos}, {sin}"
            );
            if let Some(rpy) = c.rpy {
                assert!(
                    (cos - rpy[i].cos()).abs() <= c.tol && (sin - rpy[i].sin()).abs() <= c.tol,
                    "{at}: {angle} encoded as ({cos}, {sin}), expected {} rad = ({}, {})",
                    rpy[i],
                    rpy[i].cos(),
                    rpy[i].sin()
                );
            }
        }
        // Pitch is in [-90, 90] deg (asin of the matrix's -m20): its cosine is never negative.
        assert!(s[5] >= -1e-6, "{at}: cos_pitch = {}", s[5]);
        let d = max_diff(&rotation_of_state(s), &c.rotation);
        assert!(
            d <= c.tol,
            "{at}: the state encodes a rotation {d} away from the TCP's (state {:?})",
            &s[3..9]
        );
        checked[k] += 1;
    }
    for (c, n) in cases.iter().zip(&checked) {
        assert!(*n >= 1, "no frame checked for case {}", c.name);
    }
}

#[test]
fn position_gripper_and_actions_follow_the_written_lines_across_the_episode() {
    let frames = frames();
    let n = frames.len();
    assert!(n >= 30, "{n} frames");
    let dt = 1.0 / 5.0; // the default grid: 5 frames per second
    for (i, f) in frames.iter().enumerate() {
        let t = f.t_session_s;
        // Position and gripper: the lines at the tick's session time (f32 in the table).
        let p = tcp_in_base_m(t);
        for j in 0..3 {
            assert!(
                (f.state[j] as f64 - p[j]).abs() < 2e-6,
                "frame {i} tcp[{j}]"
            );
        }
        assert!(
            (f.state[9] as f64 - closure(t)).abs() < 2e-6,
            "frame {i} gripper"
        );

        if i + 1 == n {
            // The last frame has no next state: zero, and flagged as padding.
            assert_eq!(f.action, [0.0; 10], "last frame");
            assert!(f.action_is_pad, "last frame");
            continue;
        }
        let next = &frames[i + 1];
        assert!(!f.action_is_pad, "frame {i}");
        assert!(
            (next.t_session_s - t - dt).abs() < 1e-9,
            "ticks {i}, {} are one tick apart",
            i + 1
        );
        // a_t = s_{t+1} - s_t in every dimension, as stored (f32 minus f32).
        for j in 0..10 {
            assert_eq!(
                f.action[j],
                next.state[j] - f.state[j],
                "frame {i} action[{j}]"
            );
        }
        // And in metres per tick: the slopes above times 0.2 s (0.01, -0.004, 0.002 m and
        // 0.02 of the gripper's travel).
        for (j, want) in [
            (0, 0.05 * dt),
            (1, -0.02 * dt),
            (2, 0.01 * dt),
            (9, 0.1 * dt),
        ] {
            assert!(
                (f.action[j] as f64 - want).abs() < 2e-6,
                "frame {i} action[{j}] = {}, expected {want}",
                f.action[j]
            );
        }
    }
}
