//! Gaze from trackers other than the sample sessions' G3, ingested as a session's gaze: Tobii
//! Pro SDK HMD directions (one per eye, each projected into its own eye's image) and a Pupil
//! Cloud export (`gaze.csv` with `blinks.csv`). The session is a sample session with its gaze
//! file replaced; expected pixels are worked out here from the directions and the intrinsics
//! as `docs/formats.md` states the projection (+x left, +y up, +z forward; u = cx - fx x/z,
//! v = cy - fy y/z), not read back from gazeline.

use std::path::{Path, PathBuf};

use gazeline_formats::frame_table::{self, Images};
use gazeline_formats::mcap::{TOPIC_GAZE_RAW, TOPIC_GAZE_RAW_RIGHT};
use gazeline_pipeline::ingest::{self, IngestOptions};

/// The sample session's intrinsics (256 x 256, f 220, centre 128) and a right eye of its own.
const LEFT: [f64; 4] = [220.0, 220.0, 128.0, 128.0];
const RIGHT: [f64; 4] = [230.0, 225.0, 120.0, 131.0];
/// The directions (HMD axes), not yet unit.
const DIR_LEFT: [f64; 3] = [-0.3, 0.1, 1.0];
const DIR_RIGHT: [f64; 3] = [0.2, -0.15, 1.0];
/// Session times when the left eye is lost (longer than the blink fill).
const LEFT_LOST: (f64, f64) = (1.0, 2.0);
const RATE_HZ: f64 = 120.0;

fn unit(d: [f64; 3]) -> [f64; 3] {
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    [d[0] / n, d[1] / n, d[2] / n]
}

fn px(d: [f64; 3], k: [f64; 4]) -> [f32; 2] {
    [
        (k[2] - k[0] * d[0] / d[2]) as f32,
        (k[3] - k[1] * d[1] / d[2]) as f32,
    ]
}

fn tuple3(d: [f64; 3]) -> String {
    format!("\"({}, {}, {})\"", d[0], d[1], d[2])
}

/// Edit `session.toml` in `dir` with `edit`.
fn edit_toml(dir: &Path, edit: impl FnOnce(&mut toml::Table)) {
    let path = dir.join("session.toml");
    let mut t: toml::Table = std::fs::read_to_string(&path).unwrap().parse().unwrap();
    edit(&mut t);
    std::fs::write(&path, toml::to_string(&t).unwrap()).unwrap();
}

/// The session time span of the session's own gaze, and its gaze clock offset.
fn gaze_span(dir: &Path) -> (f64, f64, f64) {
    let s = gazeline_readers::load_session(dir).unwrap();
    let g = &s.gaze.samples;
    (
        g.first().unwrap().t_session_s,
        g.last().unwrap().t_session_s,
        s.config.gaze.clock.offset_s,
    )
}

fn ingest_one(sessions: &Path, out: &Path) -> ingest::IngestSummary {
    let summary = ingest::run(&[sessions.to_path_buf()], out, &IngestOptions::default()).unwrap();
    assert!(summary.failures.is_empty(), "{:?}", summary.failures);
    summary
}

fn hmd_session(tmp: &Path) -> (PathBuf, usize) {
    let dir = crate::common::small_session(&tmp.join("sessions"), "hmd", 3.5);
    let (t0, t1, offset) = gaze_span(&dir);
    let mut csv = String::from("device_time_stamp,system_time_stamp");
    for side in ["left", "right"] {
        for c in gazeline_readers::gaze_csv::TOBII_HMD_EYE_COLUMNS {
            csv.push_str(&format!(",{side}_{c}"));
        }
    }
    csv.push('\n');
    let (l, r) = (unit(DIR_LEFT), unit(DIR_RIGHT));
    let mut rows = 0;
    let mut t = t0;
    while t <= t1 {
        let device_us = ((t - offset) * 1e6).round() as i64;
        let left_lost = (LEFT_LOST.0..LEFT_LOST.1).contains(&t);
        // As the SDK's pandas dump writes them: a lost eye's tuples are nan, its pupil
        // diameter an empty cell; a pupil position may be valid while the gaze is not.
        let left = if left_lost {
            "\"(nan, nan, nan)\",0,\"(nan, nan, nan)\",0,,0,\"(0.49, 0.63)\",1".to_string()
        } else {
            format!(
                "{},1,\"(33.5, -1.25, -38.0)\",1,3.25,1,\"(0.49, 0.63)\",1",
                tuple3(l)
            )
        };
        let right = format!(
            "{},1,\"(-29.0, -1.5, -38.25)\",1,3.5,1,\"(0.51, 0.62)\",1",
            tuple3(r)
        );
        csv.push_str(&format!(
            "{},{device_us},{left},{right}\n",
            device_us - 123_456
        ));
        rows += 1;
        t += 1.0 / RATE_HZ;
    }
    std::fs::write(dir.join("gaze/hmd.csv"), csv).unwrap();
    edit_toml(&dir, |t| {
        let gaze = t["gaze"].as_table_mut().unwrap();
        gaze.insert("format".into(), "tobii_pro_hmd_csv".into());
        gaze.insert("file".into(), "gaze/hmd.csv".into());
        gaze.remove("displayed_image");
        let camera = t["camera"].as_table_mut().unwrap();
        let mut k = camera["intrinsics"].as_table().unwrap().clone();
        for (key, v) in ["fx_px", "fy_px", "cx_px", "cy_px"].iter().zip(RIGHT) {
            k.insert(key.to_string(), v.into());
        }
        camera.insert("right_intrinsics".into(), k.into());
    });
    (dir, rows)
}

#[test]
fn tobii_hmd_directions_land_in_each_eyes_image_where_the_projection_puts_them() {
    let tmp = tempfile::tempdir().unwrap();
    let (dir, rows) = hmd_session(tmp.path());
    let session = gazeline_readers::load_session(&dir).unwrap();
    assert!(session.gaze.per_eye);
    assert_eq!(session.gaze.report.kept as usize, rows);

    let out = tmp.path().join("ds");
    ingest_one(&tmp.path().join("sessions"), &out);
    let table =
        frame_table::read_episode_with(&out.join("episodes/hmd.parquet"), Images::Skip).unwrap();
    let (want_l, want_r) = (px(unit(DIR_LEFT), LEFT), px(unit(DIR_RIGHT), RIGHT));
    let (mut lost, mut seen) = (0, 0);
    for f in &table.frames {
        let t = f.t_session_s;
        let r = f
            .gaze_right_px
            .unwrap_or_else(|| panic!("right gaze at {t}"));
        assert!((r[0] - want_r[0]).abs() < 1e-3 && (r[1] - want_r[1]).abs() < 1e-3);
        // Frames whose gaze window (0.1 s) lies inside the left eye's loss have no left gaze.
        if t > LEFT_LOST.0 + 0.05 && t < LEFT_LOST.1 - 0.05 {
            assert_eq!(f.gaze_left_px, None, "left eye lost at {t}");
            lost += 1;
        } else if t < LEFT_LOST.0 - 0.05 || t > LEFT_LOST.1 + 0.05 {
            let l = f.gaze_left_px.unwrap_or_else(|| panic!("left gaze at {t}"));
            assert!(
                (l[0] - want_l[0]).abs() < 1e-3 && (l[1] - want_l[1]).abs() < 1e-3,
                "{l:?} vs {want_l:?} at {t}"
            );
            seen += 1;
        }
    }
    assert!(lost >= 4 && seen >= 8, "{lost} lost, {seen} seen");

    // The MCAP keeps both eyes' raw samples: one message per row on each topic.
    let summary =
        gazeline_formats::mcap::records::summarize(&out.join("episodes/hmd.mcap")).unwrap();
    let count = |topic: &str| summary.channel(topic).map(|c| c.message_count).unwrap();
    assert_eq!(count(TOPIC_GAZE_RAW) as usize, rows);
    assert_eq!(count(TOPIC_GAZE_RAW_RIGHT) as usize, rows);

    // A per-eye tracker has no single displayed image to choose.
    edit_toml(&dir, |t| {
        t["gaze"]
            .as_table_mut()
            .unwrap()
            .insert("displayed_image".into(), "right".into());
    });
    let err = gazeline_readers::load_session(&dir)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("does not apply to a tracker with a direction per eye"),
        "{err}"
    );
}

/// The blinks of the export below, in ns offsets from its first sample.
const BLINKS_NS: [(i64, i64); 2] = [(400_000_000, 550_000_000), (550_000_000, 700_000_000)];
/// Rows not worn, in ns offsets: longer than the blink fill (0.5 s), so no frame is filled.
const NOT_WORN_NS: (i64, i64) = (2_000_000_000, 3_000_000_000);

#[test]
fn a_pupil_cloud_export_is_the_sessions_gaze_with_blinks_and_unworn_samples_lost() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = crate::common::small_session(&tmp.path().join("sessions"), "neon", 3.5);
    let (t0, t1, offset) = gaze_span(&dir);
    // UTC ns on the gaze clock: device time = session time - offset; 200 Hz with the jitter
    // of real exports (4-6 ms steps).
    let start_ns = ((t0 - offset) * 1e9).round() as i64;
    let end_ns = ((t1 - offset) * 1e9).round() as i64;
    let mut gaze = String::from(
        "section id,recording id,timestamp [ns],gaze x [px],gaze y [px],worn,fixation id,blink id,azimuth [deg],elevation [deg]\n",
    );
    let (mut ns, mut k) = (start_ns, 0u64);
    let (mut rows, mut lost) = (0u64, 0u64);
    while ns <= end_ns {
        let rel = ns - start_ns;
        let blink = BLINKS_NS.iter().position(|(a, b)| (*a..=*b).contains(&rel));
        let worn = !(NOT_WORN_NS.0..NOT_WORN_NS.1).contains(&rel);
        // Real exports keep finite coordinates inside blinks; only the id marks them.
        let blink_id = blink.map_or(String::new(), |b| (b + 1).to_string());
        gaze.push_str(&format!(
            "s1,r1,{ns},800.5,600.25,{},,{blink_id},1.5,-2.0\n",
            if worn { 1 } else { 0 }
        ));
        rows += 1;
        lost += u64::from(blink.is_some() || !worn);
        ns += 4_000_000 + (k % 3) as i64 * 1_000_000;
        k += 1;
    }
    std::fs::write(dir.join("gaze/gaze.csv"), gaze).unwrap();
    let mut blinks = String::from(
        "section id,recording id,blink id,start timestamp [ns],end timestamp [ns],duration [ms]\n",
    );
    for (i, (a, b)) in BLINKS_NS.iter().enumerate() {
        blinks.push_str(&format!(
            "s1,r1,{},{},{},{}\n",
            i + 1,
            start_ns + a,
            start_ns + b,
            (b - a) / 1_000_000
        ));
    }
    std::fs::write(dir.join("gaze/blinks.csv"), blinks).unwrap();
    edit_toml(&dir, |t| {
        let g = t["gaze"].as_table_mut().unwrap();
        g.insert("format".into(), "pupil_cloud".into());
        g.insert("file".into(), "gaze/gaze.csv".into());
        g.insert(
            "image_size_px".into(),
            toml::Value::try_from([1600, 1200]).unwrap(),
        );
    });

    // The reader keeps every row, the blinked and unworn ones without a point.
    let g = gazeline_readers::load_session(&dir).unwrap().gaze;
    assert_eq!((g.report.records, g.report.kept), (rows, rows));
    assert_eq!(g.blinks, Some(2));
    assert_eq!(
        g.samples.iter().filter(|s| s.point.is_none()).count() as u64,
        lost
    );

    let out = tmp.path().join("ds");
    ingest_one(&tmp.path().join("sessions"), &out);
    let table =
        frame_table::read_episode_with(&out.join("episodes/neon.parquet"), Images::Skip).unwrap();
    // 800.5 / 1600 and 600.25 / 1200 of the stored 256 x 256 frames.
    let want = [
        (800.5 / 1600.0 * 256.0) as f32,
        (600.25 / 1200.0 * 256.0) as f32,
    ];
    let mut unworn_frames = 0;
    for f in &table.frames {
        let rel_ns = ((f.t_session_s - offset) * 1e9).round() as i64 - start_ns;
        // The gaze window is 0.1 s: a frame 60 ms inside the unworn span sees no sample.
        if rel_ns > NOT_WORN_NS.0 + 60_000_000 && rel_ns < NOT_WORN_NS.1 - 60_000_000 {
            assert_eq!(f.gaze_left_px, None, "not worn at {rel_ns} ns");
            unworn_frames += 1;
        } else if rel_ns < NOT_WORN_NS.0 - 60_000_000 || rel_ns > NOT_WORN_NS.1 + 60_000_000 {
            // Blinks (0.3 s) are filled across; everywhere else the point is measured.
            let g = f
                .gaze_left_px
                .unwrap_or_else(|| panic!("gaze at {rel_ns} ns"));
            assert!((g[0] - want[0]).abs() < 1e-3 && (g[1] - want[1]).abs() < 1e-3);
        }
    }
    assert!(unworn_frames >= 3, "{unworn_frames}");
}

/// A whole Neon session: gaze and scene camera from the native recording fixture
/// (`tests/fixtures/neon/session`), the arm from a sample session's RTDE log. The scene
/// camera is one camera, so each episode frame's two images are its frame and the gaze is in
/// both; which frame each tick took is checked by its pixels (the fixture's frame k is the
/// colour (16 + 8k, 240 - 8k, 128)), the time by the fixture's 30 Hz times.
#[test]
fn a_neon_recording_is_a_sessions_gaze_and_scene_camera() {
    if !gazeline_base::video::available() {
        eprintln!("SKIPPED: ffmpeg is not installed (videos are decoded with it)");
        return;
    }
    let (frames, cam) = ingest_scene_session("tests/fixtures/neon/session", 24);
    // 0.767 s of scene video at the 5 Hz grid.
    assert_eq!(frames.len(), 4);
    let scene_t0 = 1_700_000_000.010;
    for f in &frames {
        let k = f.camera_frame_index;
        let want_t = scene_t0 + k as f64 * 0.033_333_333;
        assert!((f.t_camera_device_s - want_t).abs() < 1e-6, "frame {k}");
    }
    assert_eq!(
        (cam["records"].as_u64(), cam["kept"].as_u64()),
        (Some(25), Some(24))
    );
    assert_eq!(cam["dropped"]["missing_image"].as_u64(), Some(1));
}

#[test]
fn a_pupil_core_recording_is_a_sessions_gaze_and_world_camera() {
    if !gazeline_base::video::available() {
        eprintln!("SKIPPED: ffmpeg is not installed (videos are decoded with it)");
        return;
    }
    let root = crate::common::repo_root().join("tests/fixtures/pupil_core_recording");
    let (frames, cam) = ingest_scene_session("tests/fixtures/pupil_core_recording/session", 20);
    // 0.635 s of world video at the 5 Hz grid.
    assert_eq!(frames.len(), 4);
    // The frame times are the npy's, as numpy reads them (its CSV export holds frames 5-14).
    let export = std::fs::read_to_string(root.join("exports/000/world_timestamps.csv")).unwrap();
    let exported: Vec<f64> = export
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    let mut checked = 0;
    for f in frames
        .iter()
        .filter(|f| (5..15).contains(&f.camera_frame_index))
    {
        let t = exported[f.camera_frame_index as usize - 5];
        assert!((f.t_camera_device_s - t).abs() <= 0.5e-6);
        checked += 1;
    }
    assert!(checked >= 1);
    assert_eq!(
        (cam["records"].as_u64(), cam["kept"].as_u64()),
        (Some(20), Some(20))
    );
}

/// Ingest a session whose camera is one scene camera, check what every such episode shows
/// (each frame's two images one, its colour that of its video frame, the gaze in both, every
/// kept frame on both MCAP image topics), and return its frames and camera report.
fn ingest_scene_session(
    session: &str,
    kept: u64,
) -> (Vec<gazeline_session::episode::Frame>, serde_json::Value) {
    use gazeline_formats::mcap as m;
    let session = crate::common::repo_root().join(session);
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ds");
    let summary = ingest::run(&[session], &out, &IngestOptions::default()).unwrap();
    assert!(summary.failures.is_empty(), "{:?}", summary.failures);
    let id = &summary.episodes[0].id;
    let table = frame_table::read_episode_with(
        &out.join("episodes").join(format!("{id}.parquet")),
        Images::Load,
    )
    .unwrap();
    for f in &table.frames {
        assert_eq!(f.image_left, f.image_right);
        let k = f.camera_frame_index;
        // The tick takes the frame nearest it: within half a frame period.
        assert!((f.t_camera_session_s - f.t_session_s).abs() <= 0.0167 + 1e-6);
        let img = image::load_from_memory(&f.image_left).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (256, 256));
        let mut sum = [0.0f64; 3];
        for p in img.pixels() {
            for c in 0..3 {
                sum[c] += f64::from(p.0[c]);
            }
        }
        let got = sum.map(|s| s / (256.0 * 256.0));
        let want = [16.0 + 8.0 * k as f64, 240.0 - 8.0 * k as f64, 128.0];
        for c in 0..3 {
            assert!(
                (got[c] - want[c]).abs() < 5.0,
                "frame {k}: {got:?} vs {want:?}"
            );
        }
        let g = f.gaze_left_px.expect("the fixture's gaze is valid here");
        assert_eq!(f.gaze_right_px, Some(g));
        assert!((0.0..256.0).contains(&g[0]) && (0.0..256.0).contains(&g[1]));
    }
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("reports").join(format!("{id}.json"))).unwrap(),
    )
    .unwrap();
    let cam = report["streams"]["camera"].clone();
    let warnings = cam["warnings"].to_string();
    assert!(warnings.contains("one scene camera"), "{warnings}");
    let mcap = m::records::summarize(&out.join("episodes").join(format!("{id}.mcap"))).unwrap();
    let count = |topic: &str| mcap.channel(topic).map(|c| c.message_count).unwrap();
    assert_eq!(count(m::TOPIC_IMAGE_LEFT), kept);
    assert_eq!(count(m::TOPIC_IMAGE_RIGHT), kept);
    (table.frames, cam)
}
