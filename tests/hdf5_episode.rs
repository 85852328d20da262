//! The group's HDF5 episodes (`Pick_0.h5` layout), written here with the HDF5 library the
//! reader uses: 11 rows at 5 Hz, per-eye gaze in px of 1280x720, global and foveated images,
//! 7-value arm states, a fixed-length `desc`. Needs `--features hdf5` (and libhdf5).
#![cfg(feature = "hdf5")]

use std::path::{Path, PathBuf};

use gazeline_inspect::{inspect, InspectReport};
use gazeline_readers::{detect, hdf5_episode, load_session, DetectedFormat};
use gazeline_session::config::{Arm, ChannelOrder, Hdf5Images};
use gazeline_session::{DropReason, TcpFrom};

const T: usize = 11;
/// The right arm's state of the sample (README): six UR5 joints (rad) + gripper.
const RIGHT_STATE: [f32; 7] = [1.089, -2.534, -1.675, -0.939, 0.503, -1.291, -11.82];
const INSTRUCTION: &str = "pick 10 yen coin with right white gripper.";

/// Gaze row k: left (717 + k, 376 + k), right (630 + 2k, 380 + k) px; row 4 lost (NaN).
fn gaze_row(k: usize) -> [f32; 4] {
    if k == 4 {
        return [f32::NAN; 4];
    }
    let k = k as f32;
    [717.0 + k, 376.0 + k, 630.0 + 2.0 * k, 380.0 + k]
}

/// Pixel (x, y) of row k's image on `side` (0 left, 1 right): (k, x, y + side).
fn px(k: usize, side: u8, x: usize, y: usize) -> [u8; 3] {
    [k as u8, x as u8, (y as u8).wrapping_add(side)]
}

struct Edit {
    nan_state_row: Option<usize>,
    gaze_cols: usize,
    drop: Option<&'static str>,
}

const GOOD: Edit = Edit {
    nan_state_row: None,
    gaze_cols: 4,
    drop: None,
};

fn write_episode(path: &Path, edit: &Edit) {
    use hdf5::types::FixedAscii;
    // No file lock: a child process that another test spawns meanwhile inherits this
    // descriptor (libhdf5 opens without close-on-exec) and would keep an exclusive lock alive
    // after we close, so the reader's open would fail with EAGAIN.
    let f = hdf5::File::with_options()
        .with_fapl(|p| p.file_locking(false))
        .create(path)
        .unwrap();
    let put = |name: &str| edit.drop != Some(name);
    if put("desc") {
        let d = f
            .new_dataset::<FixedAscii<42>>()
            .shape((1,))
            .create("desc")
            .unwrap();
        d.write_raw(&[FixedAscii::<42>::from_ascii(INSTRUCTION.as_bytes()).unwrap()])
            .unwrap();
    }
    if put("gaze") {
        let c = edit.gaze_cols;
        let g: Vec<f32> = (0..T).flat_map(|k| gaze_row(k)[..c].to_vec()).collect();
        let d = f.new_dataset::<f32>().shape((T, c)).create("gaze").unwrap();
        d.write_raw(&g).unwrap();
    }
    for (arm, base) in [("left", [0.0f32; 7]), ("right", RIGHT_STATE)] {
        let mut s: Vec<f32> = (0..T)
            .flat_map(|k| {
                let mut r = base;
                r[6] += k as f32; // the gripper moves
                r
            })
            .collect();
        if let (Some(row), "right") = (edit.nan_state_row, arm) {
            s[row * 7 + 2] = f32::NAN;
        }
        let d = f
            .new_dataset::<f32>()
            .shape((T, 7))
            .create(format!("{arm}_state").as_str())
            .unwrap();
        d.write_raw(&s).unwrap();
        let d = f
            .new_dataset::<f32>()
            .shape((T, 7))
            .create(format!("{arm}_hstate").as_str())
            .unwrap();
        d.write_raw(&s).unwrap();
        let d = f
            .new_dataset::<i64>()
            .shape((T,))
            .create(format!("{arm}_dual").as_str())
            .unwrap();
        d.write_raw(&[0i64; T]).unwrap();
    }
    for (kind, h, w) in [("global", 144, 256), ("foveated", 320, 360)] {
        for (side, name) in [(0u8, "left"), (1u8, "right")] {
            let mut data = Vec::with_capacity(T * h * w * 3);
            for k in 0..T {
                for y in 0..h {
                    for x in 0..w {
                        data.extend_from_slice(&px(k, side, x, y));
                    }
                }
            }
            let d = f
                .new_dataset::<u8>()
                .shape((T, h, w, 3))
                .create(format!("{name}_{kind}_img").as_str())
                .unwrap();
            d.write_raw(&data).unwrap();
        }
    }
    let d = f
        .new_dataset::<f32>()
        .shape((T, 2))
        .create("head_state")
        .unwrap();
    d.write_raw(&[-0.0042f32, -0.909].repeat(T)).unwrap();
}

fn session(dir: &Path, edit: &Edit) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    write_episode(&dir.join("Pick_0.h5"), edit);
    write_session_toml(dir);
    dir.to_path_buf()
}

/// The session of `dir/Pick_0.h5`: all three streams from it, the right arm, the left eye.
fn write_session_toml(dir: &Path) {
    std::fs::write(
        dir.join("session.toml"),
        r#"format_version = 1
session_id = "pick_0"

[camera]
format = "hdf5_episode"
file = "Pick_0.h5"
clock = { offset_s = 0.0 }
intrinsics = { width_px = 256, height_px = 144, fx_px = 135.7, fy_px = 135.7, cx_px = 126.4, cy_px = 72.8 }

[gaze]
format = "hdf5_episode"
file = "Pick_0.h5"
clock = { offset_s = 0.0 }

[robot]
format = "hdf5_episode"
file = "Pick_0.h5"
arm = "right"
clock = { offset_s = 0.0 }

[robot.gripper]
column = "gripper"
open_raw = -11.82
closed_raw = 8.18
"#,
    )
    .unwrap();
}

#[test]
fn pick_episode_reads_into_a_session_and_an_episode() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = session(&tmp.path().join("s"), &GOOD);
    let h5 = dir.join("Pick_0.h5");
    assert_eq!(detect(&h5).unwrap(), DetectedFormat::Hdf5);

    let s = load_session(&dir).unwrap();
    assert_eq!(s.config.instruction.as_deref(), Some(INSTRUCTION));
    // 11 rows at 5 Hz.
    assert_eq!(s.camera.frames.len(), T);
    assert_eq!(s.camera.frames[10].t_session_s, 2.0);
    let img = image::open(&s.camera.frames[3].right_path)
        .unwrap()
        .to_rgb8();
    assert_eq!((img.width(), img.height()), (256, 144));
    assert_eq!(img.get_pixel(200, 100).0, px(3, 1, 200, 100));
    // Gaze of the left eye, normalized by 1280 x 720; row 4 is lost.
    assert_eq!(s.gaze.samples.len(), T);
    let p = s.gaze.samples[1].point.unwrap().in_norm;
    assert!(
        (p[0] - 718.0 / 1280.0).abs() < 1e-9 && (p[1] - 377.0 / 720.0).abs() < 1e-9,
        "{p:?}"
    );
    assert_eq!(s.gaze.samples[4].point, None);
    // The right arm: joints as stored, TCP by UR5 forward kinematics, gripper the 7th value.
    assert_eq!(s.robot.tcp, TcpFrom::ForwardKinematics);
    let q = s.robot.samples[0].joints_rad.unwrap();
    assert_eq!(q[0], 1.089f32 as f64);
    let (tcp, _) = gazeline_base::kinematics::ur5_forward_kinematics(q);
    assert_eq!(s.robot.samples[0].tcp_in_base_m, tcp);
    let grip: Vec<f64> = s.gripper.samples.iter().map(|g| g.raw).collect();
    assert_eq!(grip[0], -11.82f32 as f64);
    assert_eq!(grip[10], (-11.82f32 + 10.0) as f64);

    let opts = gazeline_pipeline::sync::SyncOptions {
        fps: 5,
        ..Default::default()
    };
    let (episode, _) = gazeline_pipeline::sync::synchronize(&s, &opts).unwrap();
    assert_eq!(episode.frames.len(), T);
    assert_eq!(episode.instruction.as_deref(), Some(INSTRUCTION));
    let xyz: Vec<f64> = episode.frames[0].state[..3]
        .iter()
        .map(|&v| v as f64)
        .collect();
    assert!(
        xyz.iter().zip(tcp).all(|(a, b)| (a - b).abs() < 1e-6),
        "{xyz:?} vs {tcp:?}"
    );
    // Gripper -11.82 + k over open -11.82 .. closed 8.18: closure k / 20.
    assert!((episode.frames[5].state[9] - 0.25).abs() < 1e-5);
    assert!((episode.frames[10].state[9] - 0.5).abs() < 1e-5);
    // Gaze at 256 x 256 stored: (717 / 1280 * 256, 376 / 720 * 256).
    let g = episode.frames[0].gaze_left_px.unwrap();
    assert!(
        (g[0] - 143.4).abs() < 1e-3 && (g[1] - 133.68889).abs() < 1e-3,
        "{g:?}"
    );
    // The right eye's (630, 380) of its own 1280 x 720 image.
    let g = episode.frames[0].gaze_right_px.unwrap();
    assert!(
        (g[0] - 126.0).abs() < 1e-3 && (g[1] - 135.11111).abs() < 1e-3,
        "{g:?}"
    );

    // inspect on the lone file: datasets, 11 rows, 5 Hz, 10 of 11 gaze points.
    let text = inspect(&h5).unwrap().to_string();
    assert!(
        text.starts_with(&format!("HDF5 episode: {} (11 rows at 5 Hz", h5.display())),
        "{text}"
    );
    assert!(text.contains(INSTRUCTION), "{text}");
    let InspectReport::Hdf5(r) = inspect(&h5).unwrap() else {
        panic!()
    };
    assert_eq!(r.streams.len(), 3);
    assert!((r.streams[0].rate.unwrap().rate_hz - 5.0).abs() < 1e-9);
    assert!((r.streams[0].gaze.unwrap().valid_fraction - 10.0 / 11.0).abs() < 1e-12);
    assert_eq!(r.streams[2].samples, 11);
}

#[test]
fn foveated_images_bgr_and_the_left_arm() {
    let tmp = tempfile::tempdir().unwrap();
    let h5 = tmp.path().join("Pick_0.h5");
    write_episode(&h5, &GOOD);
    let scratch = tmp.path().join("frames");
    let cam = hdf5_episode::read_camera(
        &h5,
        Hdf5Images::Foveated,
        ChannelOrder::Bgr,
        None,
        5.0,
        &gazeline_base::clock::ClockMap::IDENTITY,
        &scratch,
    )
    .unwrap();
    let img = image::open(&cam.frames[2].left_path).unwrap().to_rgb8();
    assert_eq!((img.width(), img.height()), (360, 320));
    let [b, g, r] = px(2, 0, 300, 310);
    assert_eq!(img.get_pixel(300, 310).0, [r, g, b]);
    let (left, _) = hdf5_episode::read_robot(
        &h5,
        Arm::Left,
        5.0,
        &gazeline_base::clock::ClockMap::IDENTITY,
    )
    .unwrap();
    // All joints 0: the UR5 zero pose.
    let p = left.samples[0].tcp_in_base_m;
    assert!(
        (p[0] + 0.81725).abs() < 1e-12 && (p[1] + 0.19145).abs() < 1e-12,
        "{p:?}"
    );
    let both = hdf5_episode::read_gaze(
        &h5,
        [1280, 720],
        5.0,
        &gazeline_base::clock::ClockMap::IDENTITY,
    )
    .unwrap();
    // Each eye in its own image: the left eye's point and the right eye's.
    assert!(both.per_eye);
    assert_eq!(
        both.samples[0].point.unwrap().in_norm,
        [717.0 / 1280.0, 376.0 / 720.0]
    );
    assert_eq!(
        both.samples[0].point_right.unwrap(),
        [630.0 / 1280.0, 380.0 / 720.0]
    );
}

#[test]
fn malformed_episodes_name_the_file_the_dataset_and_the_row() {
    let tmp = tempfile::tempdir().unwrap();
    // A state row with NaN: dropped and counted by row.
    let dir = session(
        &tmp.path().join("nan"),
        &Edit {
            nan_state_row: Some(6),
            ..GOOD
        },
    );
    let s = load_session(&dir).unwrap();
    assert_eq!((s.robot.report.records, s.robot.report.kept), (11, 10));
    assert_eq!(s.robot.report.dropped.get(&DropReason::NonFinite), Some(&1));
    assert!(
        s.robot.report.warnings[0].starts_with(&format!(
            "{}:7: right_state row 7: joints",
            dir.join("Pick_0.h5").display()
        )),
        "{:?}",
        s.robot.report.warnings
    );
    // Gaze of the wrong width.
    let dir = session(
        &tmp.path().join("cols"),
        &Edit {
            gaze_cols: 3,
            ..GOOD
        },
    );
    let err = load_session(&dir).unwrap_err().to_string();
    assert_eq!(
        err,
        format!(
            "{}: dataset gaze has shape [11, 3], expected (T, 4)",
            dir.join("Pick_0.h5").display()
        )
    );
    // A missing dataset: the error lists what the file has.
    let dir = session(
        &tmp.path().join("missing"),
        &Edit {
            drop: Some("gaze"),
            ..GOOD
        },
    );
    let err = load_session(&dir).unwrap_err().to_string();
    assert!(
        err.contains("missing dataset gaze; the file has desc, head_state, left_dual"),
        "{err}"
    );
    // Not an HDF5 file at all (cut to its first bytes).
    let h5 = tmp.path().join("cut.h5");
    write_episode(&h5, &GOOD);
    let bytes = std::fs::read(&h5).unwrap();
    std::fs::write(&h5, &bytes[..64]).unwrap();
    let err = hdf5_episode::summary(&h5).unwrap_err().to_string();
    assert!(
        err.starts_with(&format!("{}: not a readable HDF5 file", h5.display())),
        "{err}"
    );
}

/// The HDF5 fuzz target (`gazeline_pipeline::fuzzing::hdf5`): its description round-trips, its seed
/// of the real layout reads without error, and every kept input gives `Ok` or a typed error.
#[test]
fn the_hdf5_fuzz_target_reads_its_seeds_and_kept_inputs() {
    use gazeline_pipeline::fuzzing::hdf5 as target;
    let seeds = target::seeds();
    for (name, bytes) in &seeds {
        let specs = target::describe(bytes);
        assert_eq!(target::encode(&specs), *bytes, "{name} does not round-trip");
    }
    let layout = &seeds.iter().find(|(n, _)| n == "layout.bin").unwrap().1;
    assert_eq!(target::describe(layout).len(), 8);
    target::run(layout).expect("the layout seed is a readable episode");
    // The same layout with gaze stored as f64 and the states as u8: converted, not refused.
    let other = &seeds
        .iter()
        .find(|(n, _)| n == "other_types.bin")
        .unwrap()
        .1;
    target::run(other).expect("other stored types read as f32");
    // Described as absent, every dataset is missing: an error, not a panic.
    let err = target::run(&[]).unwrap_err().to_string();
    assert!(err.contains("missing dataset"), "{err}");

    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
    if std::env::var_os("GAZELINE_WRITE_FUZZ_SEEDS").is_some() {
        let dir = root.join("corpus/hdf5_episode");
        std::fs::create_dir_all(&dir).unwrap();
        for (name, bytes) in &seeds {
            std::fs::write(dir.join(name), bytes).unwrap();
        }
        let files = root.join("corpus/hdf5_file");
        std::fs::create_dir_all(&files).unwrap();
        target::write_described(&files.join("layout.h5"), layout).unwrap();
    }
    let mut fed = 0;
    for (dir, run) in [
        (
            "hdf5_episode",
            target::run as fn(&[u8]) -> gazeline_base::Result<()>,
        ),
        ("hdf5_file", target::run_file),
    ] {
        for kind in ["corpus", "regressions"] {
            let Ok(items) = std::fs::read_dir(root.join(kind).join(dir)) else {
                continue;
            };
            for item in items {
                let p = item.unwrap().path();
                let bytes = std::fs::read(&p).unwrap();
                let r = std::panic::catch_unwind(|| run(&bytes));
                assert!(r.is_ok(), "{} panicked", p.display());
                fed += 1;
            }
        }
    }
    assert!(
        fed >= seeds.len(),
        "only {fed} kept inputs under fuzz/*/hdf5_episode"
    );
    // The same target: `left_state` stored with a damaged 4294967291-byte element type made
    // the library convert through buffers of that size (10 s and gigabytes for 21 values).
    let wide = std::fs::read(root.join("regressions/hdf5_file/element_type_4gb.h5")).unwrap();
    let err = target::run_file(&wide).unwrap_err().to_string();
    assert!(err.contains("of 4294967291-byte elements"), "{err}");
}

/// A file that crashes libhdf5 1.10 itself (kept in `fuzz/known-libhdf5-1.10/`) fails its own
/// session, read first in a child process by `ingest`, and the other session is written. Which of
/// the two ways it failed is asserted from the library's version: 1.10 crashes in the child
/// (signal), 1.14 and later refuse the file with an error (a crash there would be news, and so
/// would a refusal on 1.10: the child would then test nothing); the test prints which it saw.
#[test]
fn an_h5_that_crashes_libhdf5_fails_alone_in_ingest() {
    let tmp = tempfile::tempdir().unwrap();
    let sessions = tmp.path().join("sessions");
    session(&sessions.join("good"), &GOOD);
    let bad = session(&sessions.join("bad"), &GOOD);
    let crash = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/known-libhdf5-1.10/segfault_in_H5D__contig_read.h5");
    std::fs::copy(crash, bad.join("Pick_0.h5")).unwrap();
    std::fs::write(
        bad.join("session.toml"),
        std::fs::read_to_string(bad.join("session.toml"))
            .unwrap()
            .replace("session_id = \"pick_0\"", "session_id = \"pick_1\""),
    )
    .unwrap();
    let out = tmp.path().join("ds");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_gazeline"))
        .args([
            "ingest",
            sessions.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "-q",
        ])
        .output()
        .unwrap();
    let err = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("bad/Pick_0.h5") && err.contains("1 written, 1 failed"),
        "{err}"
    );
    assert!(out.join("episodes/pick_0.mcap").is_file(), "{err}");
    assert!(!out.join("episodes/pick_1.mcap").exists());

    let crashed = err.contains("the HDF5 library crashed reading this file (signal");
    let version = hdf5::library_version();
    if crashed {
        eprintln!(
            "libhdf5 {version:?} crashed on the file in the child process; ingest isolated it"
        );
    } else {
        eprintln!("libhdf5 {version:?} refused the file instead of crashing: {err}");
    }
    match version {
        (1, 10, _) => assert!(
            crashed,
            "libhdf5 1.10 is expected to crash on this file (the child's reason to exist): {err}"
        ),
        (1, minor, _) if minor >= 14 => assert!(
            !crashed,
            "libhdf5 {version:?} is expected to refuse this file, not crash: {err}"
        ),
        // 1.12: not seen yet; either outcome is isolated, and the message above says which.
        _ => {}
    }
}

// ------------------------------------------------ files written by h5py, not by gazeline

/// `tests/fixtures/h5py_episodes/NAME`, written by its `make_h5.py` (which states the values).
fn h5py_fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/h5py_episodes")
        .join(name)
}

/// Pixel (x, y) of row k on `side` in `pick_gzip_chunked.h5`: (40k, 25 (x / 40), 25 (y / 40) + side).
fn h5py_px(k: usize, side: u8, x: usize, y: usize) -> [u8; 3] {
    [
        40 * k as u8,
        25 * (x / 40) as u8,
        25 * (y / 40) as u8 + side,
    ]
}

#[test]
fn h5py_gzip_chunked_episode_reads_into_a_session() {
    let src = h5py_fixture("pick_gzip_chunked.h5");
    assert_eq!(detect(&src).unwrap(), DetectedFormat::Hdf5);
    let summary = hdf5_episode::summary(&src).unwrap();
    assert_eq!(summary.rows, 6);
    assert_eq!(summary.instruction.as_deref(), Some(INSTRUCTION));
    assert_eq!(summary.datasets.len(), 11);

    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("s");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(&src, dir.join("Pick_0.h5")).unwrap();
    write_session_toml(&dir);
    let s = load_session(&dir).unwrap();
    assert_eq!(s.config.instruction.as_deref(), Some(INSTRUCTION));
    // Images: gzip + shuffle, one chunk per row.
    assert_eq!(s.camera.frames.len(), 6);
    assert_eq!(s.camera.frames[5].t_session_s, 1.0);
    let img = image::open(&s.camera.frames[3].right_path)
        .unwrap()
        .to_rgb8();
    assert_eq!((img.width(), img.height()), (256, 144));
    assert_eq!(img.get_pixel(200, 100).0, h5py_px(3, 1, 200, 100));
    assert_eq!(img.get_pixel(200, 100).0, [120, 125, 51]);
    // Gaze (left eye): row k = (700 + 10k, 300 + 5k) px of 1280 x 720; row 2 is NaN.
    assert_eq!(s.gaze.samples.len(), 6);
    assert_eq!(s.gaze.samples[2].point, None);
    let p = s.gaze.samples[1].point.unwrap().in_norm;
    assert_eq!(p, [710.0 / 1280.0, 305.0 / 720.0]);
    // Right arm: row 5 (1-based) has a NaN joint, dropped; its gripper is kept.
    assert_eq!((s.robot.report.records, s.robot.report.kept), (6, 5));
    assert_eq!(s.robot.report.dropped.get(&DropReason::NonFinite), Some(&1));
    assert!(
        s.robot.report.warnings[0].contains(":5: right_state row 5"),
        "{:?}",
        s.robot.report.warnings
    );
    assert_eq!(s.robot.samples[0].joints_rad.unwrap()[0], 1.089f32 as f64);
    let grip: Vec<f64> = s.gripper.samples.iter().map(|g| g.raw).collect();
    assert_eq!(grip.len(), 6);
    assert_eq!(grip[5], (-11.82f32 + 5.0) as f64);

    // The foveated images and the left arm of the same file.
    let scratch = tmp.path().join("fov");
    let cam = hdf5_episode::read_camera(
        &src,
        Hdf5Images::Foveated,
        ChannelOrder::Rgb,
        None,
        5.0,
        &gazeline_base::clock::ClockMap::IDENTITY,
        &scratch,
    )
    .unwrap();
    let img = image::open(&cam.frames[1].left_path).unwrap().to_rgb8();
    assert_eq!((img.width(), img.height()), (360, 320));
    assert_eq!(img.get_pixel(300, 310).0, [40, 175, 175]);
    let (left, grip) = hdf5_episode::read_robot(
        &src,
        Arm::Left,
        5.0,
        &gazeline_base::clock::ClockMap::IDENTITY,
    )
    .unwrap();
    assert_eq!(left.samples.len(), 6);
    assert_eq!(
        left.samples[3].joints_rad.unwrap()[0],
        (0.1f32 * 3.0) as f64
    );
    assert_eq!(grip.samples[3].raw, 6.0);
}

/// What plain h5py calls write: float64 arrays (read as f32, as the reader documents), contiguous
/// storage, a 12 x 16 image, and `desc` as a variable-length string.
#[test]
fn h5py_defaults_float64_and_a_variable_length_desc() {
    let src = h5py_fixture("pick_h5py_defaults.h5");
    let summary = hdf5_episode::summary(&src).unwrap();
    assert_eq!(summary.rows, 4);
    // A variable-length `desc` is not read (the sample's is fixed-length): no instruction.
    assert_eq!(summary.instruction, None);
    let clock = gazeline_base::clock::ClockMap::IDENTITY;
    let gaze = hdf5_episode::read_gaze(&src, [1280, 720], 5.0, &clock).unwrap();
    assert_eq!(gaze.samples.len(), 4);
    assert_eq!(
        gaze.samples[2].point_right.unwrap(),
        [602.0 / 1280.0, 350.0 / 720.0]
    );
    let (right, grip) = hdf5_episode::read_robot(&src, Arm::Right, 5.0, &clock).unwrap();
    assert_eq!(right.samples.len(), 4);
    // float64 -pi/2 arrives through f32: the reader's documented type.
    assert_eq!(
        right.samples[0].joints_rad.unwrap(),
        [
            0.5,
            -std::f64::consts::FRAC_PI_2 as f32 as f64,
            0.0,
            0.0,
            0.0,
            0.0
        ]
    );
    assert_eq!(grip.samples[3].raw, 150.0);
    let tmp = tempfile::tempdir().unwrap();
    let cam = hdf5_episode::read_camera(
        &src,
        Hdf5Images::Global,
        ChannelOrder::Rgb,
        None,
        5.0,
        &clock,
        tmp.path(),
    )
    .unwrap();
    assert_eq!(cam.frames.len(), 4);
    let img = image::open(&cam.frames[2].right_path).unwrap().to_rgb8();
    assert_eq!((img.width(), img.height()), (16, 12));
    assert_eq!(img.get_pixel(5, 7).0, [2, 50, 71]);
}

// ------------------------------------- the sample's real layout: LZF, frames in MP4 files

/// `pick_lzf/` copied into a session folder: `Pick_0.h5` (LZF, no image datasets) with its two
/// videos beside it, and the session file of the other tests.
fn lzf_session(dir: &Path) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    for f in ["Pick_0.h5", "Pick_0_global.mp4", "Pick_0_foveated.mp4"] {
        std::fs::copy(h5py_fixture("pick_lzf").join(f), dir.join(f)).unwrap();
    }
    write_session_toml(dir);
    dir.to_path_buf()
}

/// Mean colour of an image (the fixture's halves are flat).
fn mean_rgb(img: &image::RgbImage) -> [f64; 3] {
    let mut m = [0f64; 3];
    for p in img.pixels() {
        for c in 0..3 {
            m[c] += p.0[c] as f64;
        }
    }
    m.map(|v| v / (img.width() * img.height()) as f64)
}

fn assert_near(got: [f64; 3], want: [f64; 3], what: &str) {
    // MPEG-4 Part 2 at -q:v 2 on flat colour, through yuv420p: within a few levels.
    assert!(
        got.iter().zip(want).all(|(g, w)| (g - w).abs() < 4.0),
        "{what}: {got:?}, want {want:?}"
    );
}

#[test]
fn h5py_lzf_episode_with_mp4_frames_reads_into_a_session() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = lzf_session(&tmp.path().join("s"));
    let h5 = dir.join("Pick_0.h5");

    // inspect: the nine LZF datasets, 11 rows, the two videos with their frame counts.
    let report = inspect(&h5).unwrap();
    let text = report.to_string();
    let InspectReport::Hdf5(r) = report else {
        panic!()
    };
    assert_eq!(r.summary.rows, 11);
    assert_eq!(r.summary.datasets.len(), 9);
    assert_eq!(r.summary.instruction.as_deref(), Some(INSTRUCTION));
    let videos: Vec<(String, u64, u32, u32, String)> = r
        .summary
        .videos
        .iter()
        .map(|v| {
            let i = v.info.as_ref().unwrap();
            (
                v.images.as_str().to_string(),
                i.frames,
                i.width,
                i.height,
                i.codec_tag.clone().unwrap_or_default(),
            )
        })
        .collect();
    assert_eq!(
        videos,
        [
            ("global".into(), 11, 512, 144, "mp4v".into()),
            ("foveated".into(), 11, 720, 320, "mp4v".into())
        ]
    );
    assert!(
        text.contains("Pick_0_global.mp4        11 frames, 512 x 144 px"),
        "{text}"
    );
    assert!(text.contains("robot dataset right_state"), "{text}");

    // The session: frames from the global MP4, split into the two eyes.
    let s = load_session(&dir).unwrap();
    assert_eq!(s.camera.frames.len(), 11);
    assert_eq!(s.camera.report.records, 11);
    assert_eq!(s.camera.frames[10].t_session_s, 2.0);
    for k in [0usize, 5, 10] {
        let left = image::open(&s.camera.frames[k].left_path)
            .unwrap()
            .to_rgb8();
        let right = image::open(&s.camera.frames[k].right_path)
            .unwrap()
            .to_rgb8();
        assert_eq!((left.width(), left.height()), (256, 144));
        let v = 20.0 * k as f64 + 10.0;
        assert_near(
            mean_rgb(&left),
            [v, 200.0, 60.0],
            &format!("left frame {k}"),
        );
        assert_near(
            mean_rgb(&right),
            [60.0, v, 200.0],
            &format!("right frame {k}"),
        );
    }
    // LZF-compressed gaze, state and gripper, exact.
    let p = s.gaze.samples[3].point.unwrap().in_norm;
    assert_eq!(p, [723.0 / 1280.0, 386.0 / 720.0]);
    assert_eq!(s.robot.samples.len(), 11);
    assert_eq!(s.robot.samples[0].joints_rad.unwrap()[0], 1.089f32 as f64);
    assert_eq!(
        s.gripper.samples[10].raw,
        (-11.82f32 + 0.7f32 * 10.0) as f64
    );

    // The foveated video: 360 x 320 per eye.
    let cam = hdf5_episode::read_camera(
        &h5,
        Hdf5Images::Foveated,
        ChannelOrder::Rgb,
        None,
        5.0,
        &gazeline_base::clock::ClockMap::IDENTITY,
        &tmp.path().join("fov"),
    )
    .unwrap();
    let right = image::open(&cam.frames[2].right_path).unwrap().to_rgb8();
    assert_eq!((right.width(), right.height()), (360, 320));
    assert_near(
        mean_rgb(&right),
        [60.0, 50.0, 200.0],
        "foveated right frame 2",
    );

    // An episode of 11 frames.
    let opts = gazeline_pipeline::sync::SyncOptions {
        fps: 5,
        ..Default::default()
    };
    let (episode, _) = gazeline_pipeline::sync::synchronize(&s, &opts).unwrap();
    assert_eq!(episode.frames.len(), 11);
    assert_eq!(episode.instruction.as_deref(), Some(INSTRUCTION));
}

#[test]
fn h5_videos_that_do_not_fit_are_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = lzf_session(&tmp.path().join("s"));
    let h5 = dir.join("Pick_0.h5");
    let id = gazeline_base::clock::ClockMap::IDENTITY;
    let read = |video: Option<&Path>| {
        hdf5_episode::read_camera(
            &h5,
            Hdf5Images::Global,
            ChannelOrder::Rgb,
            video,
            5.0,
            &id,
            &tmp.path().join("frames"),
        )
    };
    // One frame short of the rows (named with camera.video).
    let short = h5py_fixture("pick_lzf").join("short_global.mp4");
    let err = read(Some(&short)).unwrap_err().to_string();
    assert!(
        err.contains("short_global.mp4")
            && err.contains("10 frames, but")
            && err.contains("has 11 rows"),
        "{err}"
    );
    // No image datasets and no video beside the file.
    std::fs::remove_file(dir.join("Pick_0_global.mp4")).unwrap();
    let err = read(None).unwrap_err().to_string();
    assert!(
        err.contains("missing datasets left_global_img and right_global_img")
            && err.contains("Pick_0_global.mp4")
            && err.contains("camera.video"),
        "{err}"
    );
    // Not a video at all.
    let fake = dir.join("fake.mp4");
    std::fs::write(&fake, b"not a video").unwrap();
    let err = read(Some(&fake)).unwrap_err().to_string();
    assert!(
        err.contains("fake.mp4") && err.contains("not a readable video"),
        "{err}"
    );
}

#[test]
fn a_filter_the_library_lacks_is_named_with_the_way_to_get_it() {
    let src = h5py_fixture("pick_zstd.h5");
    let err = hdf5_episode::read_gaze(
        &src,
        hdf5_episode::GAZE_IMAGE_SIZE_PX,
        5.0,
        &gazeline_base::clock::ClockMap::IDENTITY,
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("pick_zstd.h5")
            && err.contains("dataset gaze is compressed with Zstandard (HDF5 filter id 32015)")
            && err.contains("HDF5_PLUGIN_PATH")
            && err.contains("pip install hdf5plugin"),
        "{err}"
    );
}
