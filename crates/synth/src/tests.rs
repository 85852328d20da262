//! Tests of the whole generator on real bytes: one run of two sessions (seed 7) is generated once
//! and shared; index 0 has `\r\n` robot lines, index 1 the Windows `\r\r\n`.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use super::*;
use gazeline_session::{Annotations, SessionConfig};

const SEED: u64 = 7;

struct Fixture {
    _tmp: tempfile::TempDir,
    dirs: Vec<PathBuf>,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let t = std::time::Instant::now();
        let dirs = generate(tmp.path(), 2, SEED).unwrap();
        eprintln!("generated 2 sessions in {:.2} s", t.elapsed().as_secs_f64());
        Fixture { _tmp: tmp, dirs }
    })
}

/// Every file under `dir`, relative path -> bytes.
fn read_tree(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

fn gaze_text(dir: &Path) -> String {
    let gz = std::fs::read(dir.join(plan::GAZE_FILE)).unwrap();
    let mut s = String::new();
    flate2::read::GzDecoder::new(&gz[..])
        .read_to_string(&mut s)
        .unwrap();
    s
}

#[test]
fn layout_and_names() {
    let f = fixture();
    assert_eq!(f.dirs.len(), 2);
    assert!(f.dirs[0].ends_with("replace_s7_0000"));
    assert!(f.dirs[1].ends_with("replace_s7_0001"));
    for d in &f.dirs {
        for p in [
            "session.toml",
            "annotations.toml",
            "camera/left/000000.jpg",
            "camera/right/000000.jpg",
            "camera/timestamps.csv",
            "gaze/gazedata.gz",
            "robot/robot_data.csv",
        ] {
            assert!(d.join(p).is_file(), "{}", d.join(p).display());
        }
    }
}

#[test]
fn same_seed_same_bytes_and_other_seed_differs() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let again = tmp.path().join("again");
    // Planned alone, session 1 equals session 1 of the two-session run: adding sessions to a
    // run never changes the others.
    write_session(&plan_session(SEED, 1), &again).unwrap();
    let a = read_tree(&f.dirs[1]);
    let b = read_tree(&again);
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, v) in &a {
        assert!(v == &b[k], "{} differs", k.display());
    }
    // Another seed: other plan, other pixels.
    let other = plan_session(SEED + 1, 1);
    assert_ne!(
        other.config().to_toml(),
        plan_session(SEED, 1).config().to_toml()
    );
    let r = render::EyeRenderer::new(&other.scene, other.scene.rig.base_from_camera(0));
    let rgb = r.render(&other.dynamic_state_at(0.0), 1);
    let jpeg = render::encode_jpeg(&rgb, 256, 256, JPEG_QUALITY);
    assert_ne!(jpeg, a[Path::new("camera/left/000000.jpg")]);
}

#[test]
fn session_toml_round_trips_and_clocks_agree_to_the_microsecond() {
    let f = fixture();
    let dir = &f.dirs[1];
    let plan = plan_session(SEED, 1);
    let cfg = SessionConfig::load(dir).unwrap();
    assert_eq!(cfg, plan.config());
    assert_eq!(cfg.format_version, 1);
    assert_eq!(cfg.task, "replace");
    assert_eq!(cfg.robot.gripper.column, "output_int_register_24");
    assert!(cfg.robot.clock.drift_ppm.abs() >= 20.0 && cfg.robot.clock.drift_ppm.abs() <= 60.0);

    // Camera: session time 0 is the first left frame; each row maps to the rendered time.
    let csv = std::fs::read_to_string(dir.join(plan::TIMESTAMPS_CSV)).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("frame_index,t_left_s,t_right_s"));
    assert!(!csv.contains('\r'));
    let rows: Vec<(u64, f64, f64)> = lines
        .map(|l| {
            let v: Vec<&str> = l.split(',').collect();
            assert_eq!(v[1].split('.').nth(1).unwrap().len(), 6, "{l}");
            (
                v[0].parse().unwrap(),
                v[1].parse().unwrap(),
                v[2].parse().unwrap(),
            )
        })
        .collect();
    assert_eq!(rows.len(), plan.frames().len());
    assert!(cfg.camera.clock.session_from_device(rows[0].1).abs() < 1e-6);
    for (row, f) in rows.iter().zip(plan.frames()) {
        assert_eq!(row.0, f.frame_index);
        let t = cfg.camera.clock.session_from_device(row.1);
        assert!((t - f.t_left_session_s).abs() < 1e-6);
        let dt_right = row.2 - row.1;
        assert!((0.00009..0.00101).contains(&dt_right), "{dt_right}");
    }
    // ~15 fps over ~14 s, with the odd dropped frame leaving a gap in the index.
    let last = rows.last().unwrap();
    let fps = last.0 as f64 / cfg.camera.clock.session_from_device(last.1);
    assert!((14.5..15.5).contains(&fps), "{fps}");

    // Gaze: the file's timestamp, mapped by session.toml, is the time the truth was taken at.
    let text = gaze_text(dir);
    for (line, rec) in text.lines().zip(plan.gaze_records()) {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let t_dev = v["timestamp"].as_f64().unwrap();
        let t = cfg.gaze.clock.session_from_device(t_dev);
        assert!((t - rec.t_session_s).abs() < 1e-6);
    }
    assert!(
        plan.gaze_records()[0].t_session_s < -0.4,
        "gaze starts before the session"
    );

    // Robot: same for the controller clock with its drift.
    let robot = std::fs::read_to_string(dir.join(plan::ROBOT_FILE)).unwrap();
    let row = robot.split("\r\r\n").nth(500).unwrap();
    let vals: Vec<f64> = row.split(' ').map(|x| x.parse().unwrap()).collect();
    let t = cfg.robot.clock.session_from_device(vals[0]);
    let (tcp, _) = plan.tcp_at(t);
    for j in 0..3 {
        assert!((vals[1 + j] - tcp[j]).abs() < 1e-4, "{vals:?} vs {tcp:?}");
    }
    assert_eq!(vals[13] as i32, plan.gripper_raw_at(t));
}

#[test]
fn rtde_csv_is_record_py() {
    let f = fixture();
    let crlf = std::fs::read_to_string(f.dirs[0].join(plan::ROBOT_FILE)).unwrap();
    let crcrlf = std::fs::read_to_string(f.dirs[1].join(plan::ROBOT_FILE)).unwrap();
    assert!(crlf.ends_with("\r\n") && !crlf.contains("\r\r\n"));
    assert!(crcrlf.ends_with("\r\r\n"));
    assert_eq!(
        crcrlf.matches('\r').count(),
        2 * crcrlf.matches('\n').count()
    );

    let lines: Vec<&str> = crlf.split("\r\n").filter(|l| !l.is_empty()).collect();
    assert_eq!(
        lines[0],
        "timestamp actual_TCP_pose_0 actual_TCP_pose_1 actual_TCP_pose_2 actual_TCP_pose_3 \
         actual_TCP_pose_4 actual_TCP_pose_5 actual_TCP_speed_0 actual_TCP_speed_1 \
         actual_TCP_speed_2 actual_TCP_speed_3 actual_TCP_speed_4 actual_TCP_speed_5 \
         output_int_register_24 speed_scaling runtime_state"
    );
    let plan = plan_session(SEED, 0);
    let rows: Vec<Vec<&str>> = lines[1..].iter().map(|l| l.split(' ').collect()).collect();
    assert!(rows.iter().all(|r| r.len() == 16));
    let expected_rows = (plan.duration_s() + 0.6) * 125.0;
    assert!(
        (rows.len() as f64 - expected_rows).abs() < 0.35 * 125.0,
        "{}",
        rows.len()
    );
    // Controller uptime in steps of 8 ms computed in f64, printed as repr (float noise shows).
    let ts: Vec<f64> = rows.iter().map(|r| r[0].parse().unwrap()).collect();
    assert!(ts.windows(2).all(|w| (w[1] - w[0] - 0.008).abs() < 1e-9));
    assert!(
        rows.iter().any(|r| r[0].len() > 12),
        "some timestamps show float noise"
    );
    // Tiny speeds are printed in Python's exponent form.
    assert!(crlf.contains("e-05 ") || crlf.contains("e-06 "));
    // Integers plain; the gripper closes on the apple at ~150-160, never 255.
    let raw: Vec<i64> = rows.iter().map(|r| r[13].parse().unwrap()).collect();
    let max = *raw.iter().max().unwrap();
    assert!((140..175).contains(&max), "{max}");
    assert_eq!(raw[0], 0);
    assert!(rows.iter().all(|r| r[14] == "1.0" && r[15] == "2"));
    // Tool down: rotation vector near pi, and it flips sign as the wrist wobbles through pi.
    let rv: Vec<[f64; 3]> = rows
        .iter()
        .map(|r| {
            [
                r[4].parse().unwrap(),
                r[5].parse().unwrap(),
                r[6].parse().unwrap(),
            ]
        })
        .collect();
    assert!(rv
        .iter()
        .all(|v| (gazeline_base::geometry::norm(*v) - std::f64::consts::PI).abs() < 0.1));
    let flips = rv
        .windows(2)
        .filter(|w| (w[1][0] - w[0][0]).abs() > 3.0)
        .count();
    assert!(flips >= 1, "no rotation-vector sign flip");
}

#[test]
fn g3_gazedata() {
    let f = fixture();
    let text = gaze_text(&f.dirs[0]);
    assert!(text.ends_with("}\n") && !text.contains('\r'));
    let plan = plan_session(SEED, 0);
    let (mut lost, mut lost_eye, mut valid) = (0, 0, 0);
    let mut prev_t = f64::NEG_INFINITY;
    for line in text.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(v["type"], "gaze");
        let ts = line
            .split("\"timestamp\":")
            .nth(1)
            .unwrap()
            .split(',')
            .next()
            .unwrap();
        assert_eq!(ts.split('.').nth(1).unwrap().len(), 6, "{ts}");
        let t = v["timestamp"].as_f64().unwrap();
        assert!(t > prev_t);
        prev_t = t;
        let data = v["data"].as_object().unwrap();
        if data.is_empty() {
            lost += 1;
            continue;
        }
        valid += 1;
        for key in ["gaze2d", "gaze3d", "eyeleft", "eyeright"] {
            assert!(data.contains_key(key), "{line}");
        }
        let g = data["gaze2d"].as_array().unwrap();
        assert!(g.iter().all(|x| (-0.2..1.2).contains(&x.as_f64().unwrap())));
        for eye in ["eyeleft", "eyeright"] {
            let e = data[eye].as_object().unwrap();
            if e.is_empty() {
                lost_eye += 1;
            } else {
                assert_eq!(e["gazeorigin"].as_array().unwrap().len(), 3);
                let d: Vec<f64> = e["gazedirection"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect();
                assert!((gazeline_base::geometry::norm([d[0], d[1], d[2]]) - 1.0).abs() < 0.01);
                let pupil = e["pupildiameter"].as_f64().unwrap();
                assert!((2.0..6.0).contains(&pupil));
            }
        }
    }
    let n = lost + valid;
    let duration = (plan.gaze_records().last().unwrap().t_session_s
        - plan.gaze_records()[0].t_session_s)
        .max(1.0);
    assert!(((n as f64 / duration) - 100.0).abs() < 2.0, "{n} samples");
    assert!(lost >= 10, "blinks are lost samples: {lost}");
    assert!(lost_eye >= 10, "lost eye windows: {lost_eye}");
    // gaze2d is printed like C's %.17g: 17 significant digits where the double needs them.
    assert!(text.contains("\"gaze2d\":[0.") && text.matches("0000000").count() > 100);
}

/// The saccade to each destination starts 0.05-0.2 s before the grasp event (the gripper's
/// closing command): at the grasp the eyes are on the destination while the TCP is still at
/// the apple, and 0.25 s before it they are on the apple. Checked on 40 sessions, with the
/// draws spread over the documented range.
#[test]
fn gaze_shifts_to_the_destination_at_the_grasp() {
    use crate::gaze::{GazeTarget, BLINK_FREE_S, DESTINATION_SHIFT_S};
    let (lo, hi) = DESTINATION_SHIFT_S;
    assert_eq!((lo, hi), (-0.2, -0.05));
    let dist = |a: [f64; 2], b: [f64; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    let mut shifts = Vec::new();
    for index in 0..40 {
        let plan = plan_session(SEED, index);
        let traj = &plan.trajectory;
        let goals = [
            plan.scene.green_goal_in_base,
            plan.scene.green_start_in_base,
        ];
        for (k, goal) in goals.into_iter().enumerate() {
            let t_close = traj.grasps[k].t_close_s;
            // The fixation on the destination, found by its target.
            let f = plan
                .gaze
                .fixations
                .iter()
                .rfind(|f| matches!(f.target, GazeTarget::Point(p) if p == goal))
                .unwrap();
            let shift = f.t_start_s - t_close;
            assert!(
                (lo..hi).contains(&shift),
                "session {index} carry {k}: {shift}"
            );
            shifts.push(shift);
            // Landed by the grasp: the noise-free gaze is on the destination at t_close (no
            // blink there), the TCP still at the apple, far from the destination in the image.
            let g = plan.gaze_target_left_px(t_close).unwrap();
            let spot = plan.left_px_of(goal).unwrap();
            assert!(
                dist(g, spot) < 1.0,
                "session {index} carry {k}: {g:?} vs {spot:?}"
            );
            let apple = traj.grasps[k].start_in_base;
            let tcp = plan.tcp_at(t_close).0;
            assert!(gazeline_base::geometry::norm(gazeline_base::geometry::sub(tcp, apple)) < 0.01);
            assert!(dist(plan.left_px_of(tcp).unwrap(), spot) > 20.0);
            // Before the shift the eyes are on the apple to pick.
            let t = t_close - 0.25;
            if let Some(g) = plan.gaze_target_left_px(t) {
                let a = plan.left_px_of(plan.apple_in_base(k == 0, t)).unwrap();
                assert!(
                    dist(g, a) < 1.0,
                    "session {index} carry {k}: {g:?} vs apple {a:?}"
                );
            }
            // No blink near the grasp or the release.
            for e in [t_close, traj.grasps[k].t_open_s] {
                for &(b0, b1) in &plan.gaze.blinks {
                    assert!(
                        b1 <= e - BLINK_FREE_S || b0 >= e + BLINK_FREE_S,
                        "{b0}..{b1} at {e}"
                    );
                }
            }
        }
    }
    // The draws cover the range: both ends are reached within 0.03 s.
    let min = shifts.iter().copied().fold(f64::INFINITY, f64::min);
    let max = shifts.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    assert!(min < lo + 0.03 && max > hi - 0.03, "shifts {min}..{max}");
}

#[test]
fn gaze_leads_the_hand() {
    let plan = plan_session(SEED, 0);
    let traj = &plan.trajectory;
    // 0.2 s before the hand is above the green apple, the eyes are already on it.
    let t = traj.t_above_s[0] - 0.25;
    let g = plan
        .gaze_target_left_px(t)
        .or(plan.gaze_target_left_px(t - 0.3))
        .unwrap();
    let apple = plan.left_px_of(plan.apple_in_base(true, t)).unwrap();
    assert!(((g[0] - apple[0]).powi(2) + (g[1] - apple[1]).powi(2)).sqrt() < 1.0);
    // During the red carry, the eyes are on the plate where the green apple was.
    let t = traj.t_carry_start_s[1] + 0.5;
    let g = plan
        .gaze_target_left_px(t)
        .or(plan.gaze_target_left_px(t + 0.3))
        .unwrap();
    let spot = plan.left_px_of(plan.scene.green_start_in_base).unwrap();
    assert!(((g[0] - spot[0]).powi(2) + (g[1] - spot[1]).powi(2)).sqrt() < 1.0);
    let hand = plan.left_px_of(plan.tcp_at(t).0).unwrap();
    assert!(((g[0] - hand[0]).powi(2) + (g[1] - hand[1]).powi(2)).sqrt() > 20.0);
    // The measured samples stay within a few px of the truth outside saccades.
    let mut errs = Vec::new();
    for rec in plan.gaze_records() {
        let (Some(d), Some(truth)) = (rec.data, plan.gaze_target_left_px(rec.t_session_s)) else {
            continue;
        };
        errs.push(
            ((d.gaze2d[0] * 256.0 - truth[0]).powi(2) + (d.gaze2d[1] * 256.0 - truth[1]).powi(2))
                .sqrt(),
        );
    }
    errs.sort_by(f64::total_cmp);
    let median = errs[errs.len() / 2];
    assert!(
        (0.3..4.0).contains(&median),
        "median gaze noise {median} px"
    );
}

fn pixel(img: &image::RgbImage, px: [f64; 2]) -> [f64; 3] {
    // Mean of the 3x3 block around the pixel that contains `px`.
    let (u, v) = (px[0].floor() as i64, px[1].floor() as i64);
    let mut s = [0.0; 3];
    for dv in -1..=1 {
        for du in -1..=1 {
            let p = img.get_pixel((u + du) as u32, (v + dv) as u32);
            for c in 0..3 {
                s[c] += p[c] as f64 / 9.0;
            }
        }
    }
    s
}

fn left_frame(dir: &Path, frame_index: u64) -> image::RgbImage {
    let path = dir.join(plan::LEFT_DIR).join(frame_file_name(frame_index));
    image::load_from_memory(&std::fs::read(path).unwrap())
        .unwrap()
        .to_rgb8()
}

#[test]
fn the_picture_agrees_with_the_data() {
    let f = fixture();
    let plan = plan_session(SEED, 1);
    let frames = plan.frames();
    let is_green = |c: [f64; 3]| c[1] > c[0] + 25.0 && c[1] > c[2] + 25.0;
    let is_red = |c: [f64; 3]| c[0] > c[1] + 40.0 && c[0] > c[2] + 40.0;
    let is_gripper =
        |c: [f64; 3]| c.iter().all(|&x| x < 110.0) && c[0].max(c[2]) - c[0].min(c[2]) < 15.0;

    // First frame: both apples at rest where the plan puts them.
    let f0 = &frames[0];
    let img = left_frame(&f.dirs[1], f0.frame_index);
    let g = plan
        .left_px_of(plan.apple_in_base(true, f0.t_left_session_s))
        .unwrap();
    let r = plan
        .left_px_of(plan.apple_in_base(false, f0.t_left_session_s))
        .unwrap();
    assert!(is_green(pixel(&img, g)), "{:?} at {g:?}", pixel(&img, g));
    assert!(is_red(pixel(&img, r)), "{:?} at {r:?}", pixel(&img, r));

    // Mid green carry: the green apple moves with the TCP, the gripper is drawn at the TCP.
    let traj = &plan.trajectory;
    let t_mid = traj.t_carry_start_s[0] + 0.5 * (traj.t_above_s[1] - traj.t_carry_start_s[0]);
    let fm = frames
        .iter()
        .min_by(|a, b| {
            (a.t_left_session_s - t_mid)
                .abs()
                .total_cmp(&(b.t_left_session_s - t_mid).abs())
        })
        .unwrap();
    let img = left_frame(&f.dirs[1], fm.frame_index);
    let t = fm.t_left_session_s;
    let tcp_px = plan.left_px_of(plan.tcp_at(t).0).unwrap();
    let apple_px = plan.left_px_of(plan.apple_in_base(true, t)).unwrap();
    assert!((tcp_px[0] - apple_px[0]).abs() < 1e-9);
    assert!(
        is_green(pixel(&img, tcp_px)),
        "{:?} at {tcp_px:?}",
        pixel(&img, tcp_px)
    );
    let palm_px = plan.left_px_of(plan.palm_in_base(t)).unwrap();
    assert!(
        is_gripper(pixel(&img, palm_px)),
        "{:?} at {palm_px:?}",
        pixel(&img, palm_px)
    );

    // Last frame: the apples swapped plates.
    let fl = frames.last().unwrap();
    let img = left_frame(&f.dirs[1], fl.frame_index);
    let red_end = plan
        .left_px_of(plan.apple_in_base(false, fl.t_left_session_s))
        .unwrap();
    assert!(is_red(pixel(&img, red_end)));
    let green_plate_px =
        plan.annotations().scene.unwrap().plate_centers_left_px[plan.green_plate()];
    assert!((red_end[0] - green_plate_px[0]).abs() < 15.0);
}

#[test]
fn annotations_hold_the_truth_and_no_manual_boundaries() {
    let f = fixture();
    let a = Annotations::load(&f.dirs[0].join(gazeline_session::ANNOTATIONS_FILE)).unwrap();
    let plan = plan_session(SEED, 0);
    assert_eq!(a, plan.annotations());
    assert!(a.subtask_start_s.is_empty());
    let scene = a.scene.unwrap();
    assert_eq!(scene.target_plate, "plate_right");
    assert_eq!(scene.source_plates, ["plate_left", "plate_middle"]);
    assert!(scene.source_plates.contains(&scene.green_plate));
    let px = &scene.plate_centers_left_px;
    assert!(
        px["plate_left"][0] < px["plate_middle"][0] && px["plate_middle"][0] < px["plate_right"][0]
    );
    let gt = a.ground_truth.unwrap();
    let kinds: Vec<&str> = gt.events.iter().map(|e| e.kind.as_str()).collect();
    assert_eq!(kinds, ["grasp", "release", "grasp", "release"]);
    assert_eq!(gt.subtask_start_s["green_pick"], 0.0);
    assert_eq!(gt.subtask_start_s["green_place"], gt.events[0].t_session_s);
    assert_eq!(gt.subtask_start_s["red_pick"], gt.events[1].t_session_s);
    assert_eq!(gt.subtask_start_s["red_place"], gt.events[2].t_session_s);
    assert_eq!(
        (gt.camera_fps, gt.gaze_hz, gt.robot_hz),
        (15.0, 100.0, 125.0)
    );
    // The gripper is closing right after a grasp event and open after the last release.
    assert!(plan.gripper_closure_at(gt.events[0].t_session_s + 0.2) > 0.1);
    assert_eq!(plan.gripper_closure_at(plan.duration_s()), 0.0);
}

#[test]
fn one_session_is_a_few_megabytes() {
    let f = fixture();
    for d in &f.dirs {
        let tree = read_tree(d);
        let total: usize = tree.values().map(|v| v.len()).sum();
        let jpeg: usize = tree
            .iter()
            .filter(|(k, _)| k.extension().is_some_and(|e| e == "jpg"))
            .map(|(_, v)| v.len())
            .sum();
        eprintln!(
            "{}: {} files, {:.2} MB ({:.2} MB JPEG)",
            d.display(),
            tree.len(),
            total as f64 / 1e6,
            jpeg as f64 / 1e6
        );
        // The budget: ~2.5 MB for a 14 s session (they last 11.5-16.5 s), 3 MB at most; both
        // fixture sessions (~13.5 s) are under 2.5 MB.
        let plan = plan_session(SEED, if d.ends_with("replace_s7_0000") { 0 } else { 1 });
        let per_14_s = total as f64 * 14.0 / plan.duration_s();
        assert!(
            per_14_s < 2.6e6 && total < 2_500_000,
            "{total} bytes in {} s",
            plan.duration_s()
        );
    }
}
