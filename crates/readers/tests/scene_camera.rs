//! A head-worn tracker's scene camera as the session camera: the Neon recording fixture's
//! `Neon Scene Camera v1 ps<N>.mp4` + `.time` (also read by pl-neon-recording in
//! `tests/oracles/check_neon.py`), Pupil Cloud's scene video beside `world_timestamps.csv`,
//! Neon Player's and Pupil Player's exports, a Pupil Core recording's `world.mp4` with its
//! `world_timestamps.npy`, and folders broken here. The fixtures' frame k is one colour, (16 + 8k, 240 - 8k, 128)
//! (`tests/fixtures/neon/make_recording.py`), so the frames' pairing with their times is
//! checked by their pixels, not by what gazeline says about them.

use super::*;
use gazeline_readers::scene_video;
use gazeline_session::CameraStream;

const T0_NS: i64 = 1_700_000_000_000_000_000;
const SCENE_T0_NS: i64 = T0_NS + 10_000_000;
const SCENE_STEP_NS: i64 = 33_333_333;

fn ffmpeg() -> bool {
    let ok = gazeline_base::video::available();
    if !ok {
        eprintln!("SKIPPED: ffmpeg is not installed (videos are decoded with it)");
    }
    ok
}

/// The frame's mean colour.
fn mean_rgb(path: &Path) -> [f64; 3] {
    let img = image::open(path).unwrap().to_rgb8();
    let mut sum = [0.0; 3];
    for p in img.pixels() {
        for c in 0..3 {
            sum[c] += f64::from(p.0[c]);
        }
    }
    let n = f64::from(img.width() * img.height());
    sum.map(|s| s / n)
}

/// Frame `k` of the fixtures shows this colour (H.264 at crf 10 keeps it within a few levels).
fn assert_frame_colour(path: &Path, k: u64) {
    let want = [16.0 + 8.0 * k as f64, 240.0 - 8.0 * k as f64, 128.0];
    let got = mean_rgb(path);
    for c in 0..3 {
        assert!(
            (got[c] - want[c]).abs() < 4.0,
            "{}: mean {got:?}, frame {k} is {want:?}",
            path.display()
        );
    }
}

#[test]
fn the_neon_scene_camera_reads_with_parts_joined_and_each_frame_on_its_time() {
    if !ffmpeg() {
        return;
    }
    let dir = fixture("neon/recording");
    let scratch = tempfile::tempdir().unwrap();
    let s = scene_video::read_neon_recording(&dir, &ID, Some(scratch.path())).unwrap();
    assert_accounted(&s.report);
    // 15 + 10 times for 15 + 9 frames: the last time of part 2 has no frame.
    assert_eq!((s.report.records, s.report.kept), (25, 24));
    assert_eq!(dropped(&s.report, DropReason::MissingImage), 1);
    assert!(s.report.warnings.iter().any(|w| w.contains(":25: ")
        && w.contains("frame 10 of Neon Scene Camera v1 ps2.mp4, which has 9 frames")));
    for (k, f) in s.frames.iter().enumerate() {
        let k = k as u64;
        assert_eq!(f.frame_index, k);
        assert_eq!(f.line, k + 1);
        let want = (SCENE_T0_NS + k as i64 * SCENE_STEP_NS) as f64 * 1e-9;
        assert!((f.t_left_device_s - want).abs() < 1e-6, "frame {k}");
        assert_eq!(f.t_left_device_s, f.t_right_device_s);
        // One camera: both eyes' image is the frame.
        assert_eq!(f.left_path, f.right_path);
        assert_frame_colour(&f.left_path, k);
    }
    let img = load_image(&s.frames[0].left_path).unwrap();
    assert_eq!(
        (img.encoding, img.width_px, img.height_px),
        (ImageEncoding::Jpeg, 160, 120)
    );
}

/// Broken Neon folders: a time file cut inside a record, a part without its time file, a
/// folder with no scene video, and times that go back.
#[test]
fn broken_neon_scene_folders_are_counted_or_refused_by_name() {
    if !ffmpeg() {
        return;
    }
    let src = fixture("neon/recording");
    let copy = || {
        let dir = tempfile::tempdir().unwrap();
        for e in std::fs::read_dir(&src).unwrap() {
            let p = e.unwrap().path();
            std::fs::copy(&p, dir.path().join(p.file_name().unwrap())).unwrap();
        }
        dir
    };
    let scene =
        |dir: &Path, part: u32, ext: &str| dir.join(format!("Neon Scene Camera v1 ps{part}.{ext}"));
    let scratch = tempfile::tempdir().unwrap();

    // Part 1's time file cut 3 bytes into its last record: 14 times for 15 frames.
    let d = copy();
    let t = scene(d.path(), 1, "time");
    let bytes = std::fs::read(&t).unwrap();
    std::fs::write(&t, &bytes[..bytes.len() - 5]).unwrap();
    let s = scene_video::read_neon_recording(d.path(), &ID, Some(scratch.path())).unwrap();
    assert_accounted(&s.report);
    assert!(s.report.truncated);
    assert_eq!(dropped(&s.report, DropReason::Truncated), 1);
    assert_eq!(dropped(&s.report, DropReason::NoTimestamp), 1);
    assert!(
        s.report.warnings.iter().any(|w| w.contains(
            "frame 15 of Neon Scene Camera v1 ps1.mp4 has no time in Neon Scene Camera v1 ps1.time"
        )),
        "{:?}",
        s.report.warnings
    );
    // Part 2's frames still start at index 15 and keep their own times and colours.
    let f = s.frames.iter().find(|f| f.frame_index == 15).unwrap();
    assert!((f.t_left_device_s - (SCENE_T0_NS + 15 * SCENE_STEP_NS) as f64 * 1e-9).abs() < 1e-6);
    assert_frame_colour(&f.left_path, 15);

    // A video part without its time file.
    let d = copy();
    std::fs::remove_file(scene(d.path(), 2, "time")).unwrap();
    let e = scene_video::read_neon_recording(d.path(), &ID, Some(scratch.path())).unwrap_err();
    assert!(
        e.to_string().contains("ps2.time") && e.to_string().contains("no time file"),
        "{e}"
    );

    // No scene video at all.
    let d = copy();
    for part in [1, 2] {
        std::fs::remove_file(scene(d.path(), part, "mp4")).unwrap();
    }
    let e = scene_video::read_neon_recording(d.path(), &ID, Some(scratch.path())).unwrap_err();
    assert!(e.to_string().contains("no Neon scene video"), "{e}");

    // Part 2's first time before part 1's last: that frame is dropped, the rest kept.
    let d = copy();
    let t = scene(d.path(), 2, "time");
    let mut bytes = std::fs::read(&t).unwrap();
    bytes[..8].copy_from_slice(&SCENE_T0_NS.to_le_bytes());
    std::fs::write(&t, &bytes).unwrap();
    let s = scene_video::read_neon_recording(d.path(), &ID, Some(scratch.path())).unwrap();
    assert_accounted(&s.report);
    assert_eq!(dropped(&s.report, DropReason::TimestampBackwards), 1);
    assert!(s.frames.iter().all(|f| f.frame_index != 15));
    assert_eq!(s.frames.len(), 23);
}

/// `world_timestamps.csv` found as such by `detect` and read with its video into a fresh
/// scratch folder (kept alive with the stream), every record accounted for.
fn read_detected_world_timestamps(ts: &Path) -> (CameraStream, tempfile::TempDir) {
    assert_eq!(
        detect(ts).unwrap(),
        DetectedFormat::PupilCloudWorldTimestamps
    );
    let scratch = tempfile::tempdir().unwrap();
    let s = scene_video::read_pupil_cloud(ts, None, &ID, Some(scratch.path())).unwrap();
    assert_accounted(&s.report);
    (s, scratch)
}

#[test]
fn a_pupil_cloud_scene_video_is_timed_by_world_timestamps_rows() {
    if !ffmpeg() {
        return;
    }
    let ts = fixture("pupil_cloud_neon/world_timestamps.csv");
    let (s, scratch) = read_detected_world_timestamps(&ts);
    assert_eq!((s.report.records, s.report.kept), (5, 5));
    let rows: Vec<i64> = std::fs::read_to_string(&ts)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.rsplit(',').next().unwrap().parse().unwrap())
        .collect();
    for (k, f) in s.frames.iter().enumerate() {
        assert_eq!((f.frame_index, f.line), (k as u64, k as u64 + 2));
        assert!((f.t_left_device_s - rows[k] as f64 * 1e-9).abs() < 1e-6);
        assert_eq!(f.left_path, f.right_path);
        assert_frame_colour(&f.left_path, k as u64);
    }

    // Rows and frames that do not pair: a row past the video's end, a bad row (its frame
    // dropped, the frames after it still on their own rows), and a video longer than the rows.
    let d = tempfile::tempdir().unwrap();
    let video = fixture("pupil_cloud_neon/2023-11-14_22-13-20-f2a1.mp4");
    std::fs::copy(&video, d.path().join("scene.mp4")).unwrap();
    let text = std::fs::read_to_string(&ts).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    lines[2] = "9e1c,f2a1,soon".into();
    lines.push("9e1c,f2a1,1700000000290123454".into());
    let bad = d.path().join("world_timestamps.csv");
    std::fs::write(&bad, lines.join("\n") + "\n").unwrap();
    let s = scene_video::read_pupil_cloud(&bad, None, &ID, Some(scratch.path())).unwrap();
    assert_accounted(&s.report);
    assert_eq!(s.report.records, 6);
    assert_eq!(dropped(&s.report, DropReason::Malformed), 1);
    assert_eq!(dropped(&s.report, DropReason::MissingImage), 1);
    assert!(s
        .report
        .warnings
        .iter()
        .any(|w| w.contains(":3: ") && w.contains("expected integer nanoseconds, got \"soon\"")));
    assert!(s
        .report
        .warnings
        .iter()
        .any(|w| w.contains(":7: ")
            && w.contains("a time for frame 6 of scene.mp4, which has 5 frames")));
    let kept: Vec<u64> = s.frames.iter().map(|f| f.frame_index).collect();
    assert_eq!(kept, [0, 2, 3, 4]);
    for f in &s.frames {
        assert_frame_colour(&f.left_path, f.frame_index);
    }
    std::fs::write(&bad, lines[..4].join("\n") + "\n").unwrap();
    let s = scene_video::read_pupil_cloud(&bad, None, &ID, Some(scratch.path())).unwrap();
    assert_accounted(&s.report);
    assert_eq!(dropped(&s.report, DropReason::NoTimestamp), 2);

    // Two videos: which one is the scene's must be said.
    std::fs::copy(&video, d.path().join("other.mp4")).unwrap();
    let e = scene_video::read_pupil_cloud(&bad, None, &ID, Some(scratch.path())).unwrap_err();
    assert!(
        e.to_string()
            .contains("name the scene video with camera.video"),
        "{e}"
    );
    let s = scene_video::read_pupil_cloud(
        &bad,
        Some(&d.path().join("other.mp4")),
        &ID,
        Some(scratch.path()),
    )
    .unwrap();
    assert_eq!(s.report.kept, 2);
}

/// The current Neon Player's export (`tests/fixtures/neon_player_export/`, written with its
/// export code's libraries by `make_export.py`): `gaze.csv` without `section id`, `worn` as
/// a float (empty where no worn record matched), blink and fixation ids empty outside one;
/// `world_timestamps.csv` as `recording id,timestamp` in floating-point ns with the gray
/// frames the video exporter adds before and after the scene camera's.
#[test]
fn a_neon_player_export_reads_as_gaze_and_scene_camera() {
    let dir = fixture("neon_player_export");
    let gaze = dir.join("gaze.csv");
    assert_eq!(detect(&gaze).unwrap(), DetectedFormat::PupilCloudGaze);
    let g = gazeline_readers::pupil_cloud::read_export(
        &gaze,
        &ID,
        gazeline_readers::pupil_cloud::NEON_SCENE_PX,
        None,
    )
    .unwrap();
    assert_accounted(&g.report);
    assert_eq!((g.report.records, g.report.kept), (200, 200));
    assert_eq!(g.blinks, Some(2));
    // Not worn: records 40-49; blinks 300-320 ms and 600-640 ms, both ends inside (5 + 9);
    // records 80-84 have no worn record (an empty cell): counted as worn.
    let lost: Vec<usize> = (0..200).filter(|&k| g.samples[k].point.is_none()).collect();
    let want: Vec<usize> = (40..50).chain(60..65).chain(120..129).collect();
    assert_eq!(lost, want);

    if !ffmpeg() {
        return;
    }
    let ts = dir.join("world_timestamps.csv");
    let (s, _scratch) = read_detected_world_timestamps(&ts);
    // One gray frame before the scene camera's 30, three after.
    assert_eq!((s.report.records, s.report.kept), (34, 34));
    assert!(s.report.warnings[0].contains("Neon Player's video export"));
    for (i, f) in s.frames.iter().enumerate() {
        // float64 ns: within 256 ns of the scene camera's times.
        if (1..31).contains(&i) {
            let k = i as i64 - 1;
            let want = (SCENE_T0_NS + k * SCENE_STEP_NS) as f64 * 1e-9;
            assert!((f.t_left_device_s - want).abs() < 1e-6, "frame {i}");
            assert_frame_colour(&f.left_path, k as u64);
        } else {
            let m = mean_rgb(&f.left_path);
            assert!(
                (m[0] - 160.0).abs() < 4.0 && (m[2] - 164.0).abs() < 4.0,
                "{m:?}"
            );
        }
    }
}

/// Pupil Core (`tests/fixtures/pupil_core_recording/`, its numpy files written by numpy):
/// Pupil Capture's `world.mp4` + `world_timestamps.npy`, and Pupil Player's export of frames
/// 5-14, whose `world_timestamps.csv` numpy's `savetxt` wrote from the same times and whose
/// video carries the gaze dot Player draws.
#[test]
fn a_pupil_core_world_camera_reads_from_its_npy_and_pupil_players_export_from_its_csv() {
    let dir = fixture("pupil_core_recording");
    let npy = dir.join("world_timestamps.npy");
    let csv = dir.join("exports/000/world_timestamps.csv");
    for p in [&npy, &csv] {
        assert_eq!(detect(p).unwrap(), DetectedFormat::PupilCoreWorldTimestamps);
    }
    // The times alone (no video needed): the CSV's `%f` values are the npy's to 1 µs.
    let all = scene_video::read_world_timestamps_only(&npy, &ID).unwrap();
    let export = scene_video::read_world_timestamps_only(&csv, &ID).unwrap();
    assert_eq!((all.frames.len(), export.frames.len()), (20, 10));
    for (k, f) in export.frames.iter().enumerate() {
        let t = all.frames[k + 5].t_left_device_s;
        assert!((f.t_left_device_s - t).abs() <= 0.5e-6, "frame {k}");
    }
    for w in all.frames.windows(2) {
        let dt = w[1].t_left_device_s - w[0].t_left_device_s;
        assert!((dt - 1.0 / 30.0).abs() < 0.005, "{dt}");
    }
    assert!((all.frames[0].t_left_device_s - 3791.2).abs() < 0.003);

    if !ffmpeg() {
        return;
    }
    let scratch = tempfile::tempdir().unwrap();
    let s = scene_video::read_pupil_core(&npy, None, &ID, Some(scratch.path())).unwrap();
    assert_accounted(&s.report);
    assert_eq!((s.report.records, s.report.kept), (20, 20));
    for (k, f) in s.frames.iter().enumerate() {
        assert_eq!(f.t_left_device_s, all.frames[k].t_left_device_s);
        assert_eq!(f.left_path, f.right_path);
        assert_frame_colour(&f.left_path, k as u64);
    }
    // The export: Player's rendering, said first; frame k is the recording's frame k + 5
    // with a red dot at its centre.
    let s = scene_video::read_pupil_core(&csv, None, &ID, Some(scratch.path())).unwrap();
    assert_accounted(&s.report);
    assert_eq!(s.report.kept, 10);
    assert!(s.report.warnings[0].contains("Pupil Player's world video export"));
    for (k, f) in s.frames.iter().enumerate() {
        let img = image::open(&f.left_path).unwrap().to_rgb8();
        let centre = img.get_pixel(64, 36).0;
        assert!(centre[0] > 200 && centre[1] < 60, "frame {k}: {centre:?}");
        let corner = img.get_pixel(4, 4).0;
        let want = [16 + 8 * (k as i32 + 5), 240 - 8 * (k as i32 + 5), 128];
        for c in 0..3 {
            assert!(
                (i32::from(corner[c]) - want[c]).abs() < 8,
                "frame {k}: {corner:?}"
            );
        }
    }

    // The wrong format named: the error says which one reads the file.
    let e = scene_video::read_pupil_cloud(&npy, None, &ID, Some(scratch.path())).unwrap_err();
    assert!(
        e.to_string().contains("camera.format = \"pupil_core\""),
        "{e}"
    );
    let cloud = fixture("pupil_cloud_neon/world_timestamps.csv");
    let e = scene_video::read_pupil_core(&cloud, None, &ID, Some(scratch.path())).unwrap_err();
    assert!(
        e.to_string().contains("camera.format = \"pupil_cloud\""),
        "{e}"
    );
}

/// A `world_timestamps.npy` cut off inside its data: the frames past the last whole value are
/// counted as without time, the file as truncated; an array of another shape is refused with
/// what it holds.
#[test]
fn a_cut_or_misshapen_pupil_core_npy_is_counted_or_refused_by_name() {
    if !ffmpeg() {
        return;
    }
    let src = fixture("pupil_core_recording");
    let d = tempfile::tempdir().unwrap();
    std::fs::copy(src.join("world.mp4"), d.path().join("world.mp4")).unwrap();
    let bytes = std::fs::read(src.join("world_timestamps.npy")).unwrap();
    let npy = d.path().join("world_timestamps.npy");
    // 17 whole values and 4 bytes of the 18th.
    std::fs::write(&npy, &bytes[..bytes.len() - 20]).unwrap();
    let scratch = tempfile::tempdir().unwrap();
    let s = scene_video::read_pupil_core(&npy, None, &ID, Some(scratch.path())).unwrap();
    assert_accounted(&s.report);
    assert!(s.report.truncated);
    assert_eq!(s.report.kept, 17);
    assert_eq!(dropped(&s.report, DropReason::NoTimestamp), 3);
    assert!(s
        .report
        .warnings
        .iter()
        .any(|w| w.contains("ends after 17 of the 20 values") && w.contains("4 byte(s)")));
    for (k, f) in s.frames.iter().enumerate() {
        assert_frame_colour(&f.left_path, k as u64);
    }

    // A (20, 1) array: numpy's header says so, and the error repeats it.
    let mut b = bytes.clone();
    let at = b.windows(10).position(|w| w == b"(20,), }  ").unwrap();
    b[at..at + 10].copy_from_slice(b"(20, 1), }");
    std::fs::write(&npy, &b).unwrap();
    let e = scene_video::read_pupil_core(&npy, None, &ID, Some(scratch.path())).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("world_timestamps.npy") && msg.contains("shape (20, 1)"),
        "{msg}"
    );
}
