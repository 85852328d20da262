//! Neon native recordings: the fixture written to the documented layout (and read by Pupil
//! Labs' pl-neon-recording in `tests/oracles/check_neon.py`), and folders written here for the
//! 200 Hz files, a `.dtype` layout, partial records and broken folders.

use super::*;
use gazeline_readers::neon_recording;

const NEON_PX: [u32; 2] = [1600, 1200];
const T0_NS: i64 = 1_700_000_000_000_000_000;

fn point(k: usize) -> (f32, f32) {
    (
        800.0 + 100.0 * (k as f32 / 10.0).sin(),
        600.0 - 0.5 * k as f32,
    )
}

/// The fixture: two parts (100 + 50 records at 200 Hz), worn 0 for records 40-49, record 60
/// NaN, two data records past the last time.
#[test]
fn the_fixture_reads_with_parts_joined_and_every_record_accounted() {
    let dir = fixture("neon/recording");
    assert_eq!(detect(&dir).unwrap(), DetectedFormat::NeonRecording);
    let clock = ClockMap {
        offset_s: -1_700_000_000.0,
        drift_ppm: 0.0,
    };
    let s = neon_recording::read_gaze(&dir, &clock, NEON_PX).unwrap();
    assert_accounted(&s.report);
    assert_eq!(s.report.records, 152);
    assert_eq!(s.samples.len(), 150);
    assert_eq!(dropped(&s.report, DropReason::Truncated), 2);
    // Part 2 follows part 1: record 100 is 0.5 s in.
    assert!((s.samples[100].t_session_s - 0.5).abs() < 1e-6);
    assert_eq!(s.samples[100].line, 101);
    let lost: Vec<usize> = (0..150).filter(|&k| s.samples[k].point.is_none()).collect();
    let mut want: Vec<usize> = (40..50).collect();
    want.push(60);
    assert_eq!(lost, want);
    for k in [0usize, 39, 61, 149] {
        let (x, y) = point(k);
        let p = s.samples[k].point.unwrap().in_norm;
        assert!((p[0] - f64::from(x) / 1600.0).abs() < 1e-6, "{k}: {p:?}");
        assert!((p[1] - f64::from(y) / 1200.0).abs() < 1e-6, "{k}: {p:?}");
    }
    assert!(s
        .report
        .warnings
        .iter()
        .any(|w| w.contains("without a partner")));
}

fn write(dir: &Path, name: &str, bytes: &[u8]) {
    std::fs::write(dir.join(name), bytes).unwrap();
}

fn times(n: usize, step_ns: i64) -> Vec<u8> {
    (0..n)
        .flat_map(|k| (T0_NS + k as i64 * step_ns).to_le_bytes())
        .collect()
}

/// The 200 Hz files win over the real-time parts; a `.dtype` file with an extra field and
/// float64 coordinates is followed; a partial last record is counted; no worn file is said.
#[test]
fn the_200hz_files_and_a_dtype_layout() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    // Real-time parts that must be ignored.
    write(dir, "gaze ps1.raw", &[0u8; 80]);
    write(dir, "gaze ps1.time", &times(10, 8_000_000));
    // 200 Hz: (t_unused: u32, x: f64, y: f64), 30 records and 5 stray bytes.
    let mut raw = Vec::new();
    for k in 0..30 {
        raw.extend_from_slice(&7u32.to_le_bytes());
        raw.extend_from_slice(&(100.0 + k as f64).to_le_bytes());
        raw.extend_from_slice(&(50.5f64).to_le_bytes());
    }
    raw.extend_from_slice(&[1, 2, 3, 4, 5]);
    write(dir, "gaze_200hz.raw", &raw);
    write(dir, "gaze_200hz.time", &times(30, 5_000_000));
    write(
        dir,
        "gaze_200hz.dtype",
        b"[('t_unused', '<u4'), ('x', '<f8'), ('y', '<f8')]\n",
    );
    let s = neon_recording::read_gaze(dir, &ID, [200, 100]).unwrap();
    assert_accounted(&s.report);
    assert_eq!(s.samples.len(), 30);
    assert_eq!(dropped(&s.report, DropReason::Truncated), 1);
    assert!(s.samples.iter().all(|g| g.point.is_some()));
    let p = s.samples[29].point.unwrap().in_norm;
    assert!((p[0] - 129.0 / 200.0).abs() < 1e-12 && (p[1] - 0.505).abs() < 1e-12);
    assert!((s.samples[1].t_device_s - s.samples[0].t_device_s - 0.005).abs() < 1e-6);
    assert!(s
        .report
        .warnings
        .iter()
        .any(|w| w.contains("no worn files")));
}

/// Parts by number (ps10 after ps2), a time going back dropped, a missing worn part and an
/// unreadable `.dtype` named, a folder without gaze named with what it needs.
#[test]
fn broken_recordings_name_the_file_and_what_was_expected() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let rec = |k: usize| -> Vec<u8> {
        [k as f32, 1.0f32]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect()
    };
    // ps2 holds records 0-1, ps10 records 2-3 (read after ps2), with a time going back.
    write(dir, "gaze ps2.raw", &[rec(0), rec(1)].concat());
    write(dir, "gaze ps2.time", &times(2, 5_000_000));
    write(dir, "gaze ps10.raw", &[rec(2), rec(3)].concat());
    let back: Vec<u8> = [T0_NS + 15_000_000, T0_NS + 1_000_000]
        .iter()
        .flat_map(|t| t.to_le_bytes())
        .collect();
    write(dir, "gaze ps10.time", &back);
    let s = neon_recording::read_gaze(dir, &ID, [1, 1]).unwrap();
    assert_accounted(&s.report);
    let xs: Vec<f64> = s
        .samples
        .iter()
        .map(|g| g.point.unwrap().in_norm[0])
        .collect();
    assert_eq!(xs, vec![0.0, 1.0, 2.0]);
    assert_eq!(dropped(&s.report, DropReason::TimestampBackwards), 1);

    write(dir, "worn ps2.raw", &[1, 1]);
    let e = neon_recording::read_gaze(dir, &ID, [1, 1])
        .unwrap_err()
        .to_string();
    assert!(e.contains("worn ps10.raw") && e.contains("has none"), "{e}");
    std::fs::remove_file(dir.join("worn ps2.raw")).unwrap();

    write(dir, "gaze.dtype", b"float32");
    let e = neon_recording::read_gaze(dir, &ID, [1, 1])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("gaze.dtype") && e.contains("numpy dtype list"),
        "{e}"
    );

    let empty = tempfile::tempdir().unwrap();
    let e = neon_recording::read_gaze(empty.path(), &ID, [1, 1])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("gaze ps1.raw") && e.contains("gaze_200hz"),
        "{e}"
    );
}
