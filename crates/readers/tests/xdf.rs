//! XDF (Lab Streaming Layer) recordings: the public example files of the XDF format
//! (`tests/fixtures/xdf/`, from xdf-modules/example-files, MIT licence beside them), whose
//! contents their README documents, and recordings written here with the writer of
//! `synth --lsl`, with known clocks, damage and channel layouts.

use std::path::Path;

use gazeline_base::clock::ClockMap;
use gazeline_readers::xdf::{self, Values};
use gazeline_readers::{detect, DetectedFormat};
use gazeline_session::config::{GazeUnits, TcpSource};
use gazeline_session::DropReason;
use gazeline_synth::lsl::{LslStream, XdfWriter};

use super::{dropped, fixture};

fn example(name: &str) -> xdf::XdfFile {
    xdf::read(&fixture(&format!("xdf/{name}"))).unwrap()
}

#[test]
fn minimal_example_file_reads_as_its_readme_says() {
    let f = example("minimal.xdf");
    assert!(f.problems.is_empty(), "{:?}", f.problems);
    assert_eq!(f.streams.len(), 2);
    let eeg = &f.streams[0];
    assert_eq!((eeg.id, eeg.info.name.as_str()), (0, "SendDataC"));
    assert_eq!(eeg.info.channel_format, xdf::ChannelFormat::Int16);
    assert_eq!(eeg.len(), 9);
    assert_eq!(eeg.row(0), &[192.0, 255.0, 238.0]);
    assert_eq!(eeg.row(1), &[12.0, 22.0, 32.0]);
    assert_eq!(eeg.row(8), &[15.0, 25.0, 35.0]);
    for (k, t) in eeg.time_s.iter().enumerate() {
        assert!((t - (5.1 + 0.1 * k as f64)).abs() < 1e-9, "stamp {k}: {t}");
    }
    // Offsets (6.1, -0.1) and (7.1, -0.1): every stamp moves by -0.1 s.
    let sync = eeg.synchronized();
    assert_eq!(sync.segments.len(), 1);
    for (raw, t) in eeg.time_s.iter().zip(&sync.time_s) {
        assert!((t - (raw - 0.1)).abs() < 1e-9, "{raw} -> {t}");
    }
    let strings = &f.streams[1];
    assert_eq!(strings.id, 46202862);
    let Values::Strings(rows) = &strings.values else {
        panic!("a string stream")
    };
    let words: Vec<&str> = rows[1..5].iter().map(|r| r[0].as_str()).collect();
    assert_eq!(words, ["Hello", "World", "from", "LSL"]);
    // No offsets: the times stay.
    assert_eq!(strings.synchronized().time_s, strings.time_s);
    assert_eq!(
        detect(&fixture("xdf/minimal.xdf")).unwrap(),
        DetectedFormat::Xdf
    );
}

#[test]
fn clock_resets_example_file_splits_each_stream_at_the_reset() {
    let f = example("clock_resets.xdf");
    let counts: Vec<(u32, usize)> = f.streams.iter().map(|s| (s.id, s.len())).collect();
    assert_eq!(counts, [(1, 175), (2, 27815)]);
    for s in &f.streams {
        // The sender restarted: stamps near 653150 s, then near 255 s.
        assert!(s.time_s[0] > 653_000.0 && *s.time_s.last().unwrap() < 1_000.0);
        let sync = s.synchronized();
        assert_eq!(sync.segments.len(), 2, "stream {}", s.id);
        let (a, b) = (sync.segments[0], sync.segments[1]);
        assert_eq!(a.samples.0, 0);
        assert_eq!(b.samples.0, a.samples.1 + 1);
        assert_eq!(b.samples.1, s.len() - 1);
        // Both segments land on the recorder's clock, one after the other, in order.
        assert!(
            sync.time_s.windows(2).all(|w| w[1] >= w[0]),
            "stream {}",
            s.id
        );
        assert!(sync.time_s[0] > 800.0 && *sync.time_s.last().unwrap() < 1_400.0);
    }
}

#[test]
fn empty_streams_example_file_has_empty_streams() {
    let f = example("empty_streams.xdf");
    let counts: Vec<(u32, usize)> = f.streams.iter().map(|s| (s.id, s.len())).collect();
    assert_eq!(counts, [(3, 0), (4, 10), (1, 1), (2, 0)]);
    let Values::Strings(ctrl) = &f.streams[2].values else {
        panic!("ctrl is a string stream")
    };
    assert_eq!(ctrl[0][0], "{\"state\": 2}");
    assert!(f.streams[0].synchronized().time_s.is_empty());
}

#[test]
fn not_an_xdf_file_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("rec.xdf");
    std::fs::write(&p, b"timestamp,x\n").unwrap();
    let e = xdf::read(&p).unwrap_err().to_string();
    assert!(
        e.contains("rec.xdf") && e.contains("not an XDF file"),
        "{e}"
    );
}

/// A stream of `n` samples at `rate` Hz from `t0`, values by `values(k)`, its clock
/// `offset_of(t)` behind the recorder's (measured every 5 s, no jitter).
#[allow(clippy::too_many_arguments)]
fn stream(
    name: &str,
    kind: &str,
    labels: &[(&str, &str)],
    t0: f64,
    rate: f64,
    n: usize,
    values: impl Fn(usize) -> Vec<f64>,
    offset_of: impl Fn(f64) -> f64,
) -> LslStream {
    let samples: Vec<(f64, f64, Vec<f64>)> = (0..n)
        .map(|k| {
            let t = t0 + k as f64 / rate;
            (t, t + offset_of(t), values(k))
        })
        .collect();
    let t1 = samples.last().map_or(t0, |s| s.0);
    let mut clock_offsets = Vec::new();
    let mut t = t0 - 1.0;
    while t < t1 + 5.0 {
        clock_offsets.push((t, offset_of(t)));
        t += 5.0;
    }
    LslStream {
        name: name.into(),
        kind: kind.into(),
        nominal_srate: rate,
        source_id: format!("{name}_1"),
        hostname: "test".into(),
        channels: labels
            .iter()
            .map(|(l, u)| (l.to_string(), u.to_string()))
            .collect(),
        samples,
        clock_offsets,
        footer_sample_count: None,
    }
}

fn write(dir: &Path, streams: &[LslStream]) -> std::path::PathBuf {
    let p = dir.join("recording.xdf");
    std::fs::write(&p, XdfWriter::write(streams, "test")).unwrap();
    p
}

#[test]
fn pupil_relay_gaze_in_pixels_lands_on_the_recorder_clock() {
    let dir = tempfile::tempdir().unwrap();
    // Pupil Labs' LSL relay: x, y in scene-camera pixels; the phone's clock 2.5 s behind the
    // recorder's and running 40 ppm slow.
    let offset_of = |t: f64| 2.5 + 40e-6 * t;
    let gaze = stream(
        "pupil_labs_Gaze",
        "Gaze",
        &[("x", "pixels"), ("y", "pixels")],
        1000.0,
        200.0,
        600,
        |k| {
            if k % 50 == 7 {
                vec![f64::NAN, f64::NAN]
            } else {
                vec![800.0 + k as f64, 600.0 - k as f64 * 0.5]
            }
        },
        offset_of,
    );
    let p = write(dir.path(), &[gaze]);
    let clock = ClockMap {
        offset_s: -1000.0,
        drift_ppm: 0.0,
    };
    let g = xdf::read_gaze(&p, "pupil_labs_Gaze", None, None, [1600, 1200], &clock).unwrap();
    assert_eq!(g.samples.len(), 600);
    assert_eq!(g.report.records, 600);
    for (k, s) in g.samples.iter().enumerate() {
        let t = 1000.0 + k as f64 / 200.0;
        // Offsets without jitter: the robust line is the true one.
        let expect = t + offset_of(t);
        assert!(
            (s.t_device_s - expect).abs() < 1e-7,
            "sample {k}: {} vs {expect}",
            s.t_device_s
        );
        assert!((s.t_session_s - (expect - 1000.0)).abs() < 1e-7);
        match &s.point {
            None => assert_eq!(k % 50, 7, "sample {k} lost"),
            Some(pt) => {
                let [x, y] = pt.in_norm;
                assert!((x - (800.0 + k as f64) / 1600.0).abs() < 1e-12);
                assert!((y - (600.0 - k as f64 * 0.5) / 1200.0).abs() < 1e-12);
            }
        }
    }
    // Found by type too; a name that is not there lists what is.
    assert!(xdf::read_gaze(&p, "Gaze", None, None, [1600, 1200], &clock).is_ok());
    let e = xdf::read_gaze(&p, "Tobii", None, None, [1600, 1200], &clock)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("no stream named or typed \"Tobii\"") && e.contains("pupil_labs_Gaze"),
        "{e}"
    );
}

#[test]
fn tobii_app_gaze_is_the_mean_of_the_valid_eyes() {
    let dir = tempfile::tempdir().unwrap();
    let labels = [
        ("left_x", ""),
        ("left_y", ""),
        ("left_pupil", "mm"),
        ("right_x", ""),
        ("right_y", ""),
        ("right_pupil", "mm"),
    ];
    let gaze = stream(
        "Tobii",
        "Gaze",
        &labels,
        10.0,
        100.0,
        3,
        |k| match k {
            0 => vec![0.4, 0.5, 3.0, 0.6, 0.7, 3.1],
            1 => vec![f64::NAN, f64::NAN, f64::NAN, 0.6, 0.7, 3.1],
            _ => vec![f64::NAN; 6],
        },
        |_| 0.0,
    );
    let p = write(dir.path(), &[gaze]);
    let g = xdf::read_gaze(&p, "Tobii", None, None, [1, 1], &ClockMap::IDENTITY).unwrap();
    let pts: Vec<Option<[f64; 2]>> = g
        .samples
        .iter()
        .map(|s| s.point.map(|p| p.in_norm))
        .collect();
    assert!((pts[0].unwrap()[0] - 0.5).abs() < 1e-12 && (pts[0].unwrap()[1] - 0.6).abs() < 1e-12);
    assert_eq!(pts[1], Some([0.6, 0.7]));
    assert!(!g.samples[1].point.unwrap().left_eye_seen);
    assert_eq!(pts[2], None);
    // Channels named by hand; names that are not labels are refused with the labels.
    let named = ["right_x".to_string(), "right_y".to_string()];
    let g = xdf::read_gaze(
        &p,
        "Tobii",
        Some(&named),
        Some(GazeUnits::Normalized),
        [1, 1],
        &ClockMap::IDENTITY,
    )
    .unwrap();
    assert_eq!(g.samples[0].point.unwrap().in_norm, [0.6, 0.7]);
    let bad = ["gx".to_string(), "gy".to_string()];
    let e = xdf::read_gaze(&p, "Tobii", Some(&bad), None, [1, 1], &ClockMap::IDENTITY)
        .unwrap_err()
        .to_string();
    assert!(e.contains("left_pupil"), "{e}");
}

#[test]
fn robot_stream_with_joints_only_gets_its_tcp_by_kinematics() {
    let dir = tempfile::tempdir().unwrap();
    let names: Vec<String> = (0..6).map(|j| format!("actual_q_{j}")).collect();
    let mut labels: Vec<(&str, &str)> = names.iter().map(|n| (n.as_str(), "rad")).collect();
    labels.push(("gripper", ""));
    let q = |k: usize| [0.1 * k as f64, -1.2, 1.0, -1.4, -1.57, 0.3];
    let robot = stream(
        "ur_joints",
        "Robot",
        &labels,
        500.0,
        125.0,
        20,
        |k| {
            let mut v = q(k).to_vec();
            v.push(if k < 10 { 0.0 } else { 255.0 });
            v
        },
        |t| -400.0 + 25e-6 * t,
    );
    let p = write(dir.path(), &[robot]);
    let r = xdf::read_robot(
        &p,
        "ur_joints",
        &ClockMap::IDENTITY,
        Some("gripper"),
        TcpSource::Auto,
    )
    .unwrap();
    assert_eq!(r.samples.len(), 20);
    assert_eq!(r.tcp, gazeline_session::TcpFrom::ForwardKinematics);
    let (p5, _) = gazeline_base::kinematics::ur5_forward_kinematics(q(5));
    assert!((r.samples[5].tcp_in_base_m[0] - p5[0]).abs() < 1e-12);
    let t5 = 500.0 + 5.0 / 125.0;
    assert!((r.samples[5].t_device_s - (t5 - 400.0 + 25e-6 * t5)).abs() < 1e-7);
    assert_eq!(r.samples[12].gripper_raw, Some(255.0));
    // The pose columns asked for but not there: the error names the stream and the labels.
    let e = xdf::read_robot(
        &p,
        "ur_joints",
        &ClockMap::IDENTITY,
        None,
        TcpSource::PoseColumns,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("stream \"ur_joints\"") && e.contains("actual_TCP_pose_0"),
        "{e}"
    );
}

#[test]
fn damage_is_skipped_to_the_next_boundary_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let gaze = stream(
        "g",
        "Gaze",
        &[("x", ""), ("y", "")],
        0.0,
        100.0,
        2000,
        |_| vec![0.5, 0.5],
        |_| 0.0,
    );
    let bytes = XdfWriter::write(&[gaze], "test");
    let clean = xdf::parse(&bytes, Path::new("clean.xdf")).unwrap();
    assert!(clean.problems.is_empty(), "{:?}", clean.problems);
    assert_eq!(clean.streams[0].len(), 2000);

    // Cut off inside a Samples chunk: what came before is kept, the chunk's samples counted.
    let cut = &bytes[..bytes.len() * 2 / 3];
    let f = xdf::parse(cut, Path::new("cut.xdf")).unwrap();
    let s = &f.streams[0];
    assert!(s.len() > 1000 && s.len() < 2000, "{}", s.len());
    assert!(
        f.problems.iter().any(|p| p.contains("cut off")),
        "{:?}",
        f.problems
    );
    let p = dir.path().join("cut.xdf");
    std::fs::write(&p, cut).unwrap();
    let g = xdf::read_gaze(&p, "g", None, None, [1, 1], &ClockMap::IDENTITY).unwrap();
    let truncated = dropped(&g.report, DropReason::Truncated);
    assert!(truncated > 0, "{:?}", g.report);
    assert_eq!(g.report.records, g.report.kept + truncated);

    // A broken chunk length before the first boundary chunk: the reader skips to it and
    // goes on; the samples after it are read.
    let chunks = chunk_starts(&bytes);
    let first_boundary = chunks.iter().position(|c| c.1 == 5).unwrap();
    let (at, _) = *chunks[..first_boundary]
        .iter()
        .rev()
        .find(|c| c.1 == 3)
        .unwrap();
    let mut broken = bytes.clone();
    broken[at] = 3; // a length of 3 bytes does not exist
    let f = xdf::parse(&broken, Path::new("broken.xdf")).unwrap();
    assert!(
        f.problems
            .iter()
            .any(|p| p.contains(&format!("byte {at}")) && p.contains("next boundary chunk")),
        "{:?}",
        f.problems
    );
    let n = f.streams[0].len();
    assert!(n > 1000 && n < 2000, "{n}");
}

/// Where each chunk starts, and its tag.
fn chunk_starts(b: &[u8]) -> Vec<(usize, u16)> {
    let mut out = Vec::new();
    let mut pos = 4;
    while pos < b.len() {
        let n = b[pos] as usize;
        let len = match n {
            1 => b[pos + 1] as usize,
            4 => u32::from_le_bytes(b[pos + 1..pos + 5].try_into().unwrap()) as usize,
            _ => u64::from_le_bytes(b[pos + 1..pos + 9].try_into().unwrap()) as usize,
        };
        let body = pos + 1 + n;
        out.push((pos, u16::from_le_bytes([b[body], b[body + 1]])));
        pos = body + len;
    }
    out
}

#[test]
fn the_extra_sample_of_liblsl_is_dropped_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = stream(
        "g",
        "Gaze",
        &[("x", ""), ("y", "")],
        0.0,
        10.0,
        300,
        |_| vec![0.5, 0.5],
        |_| 1.0,
    );
    // The outlet went away with an inlet connected: one sample more than the footer counts
    // and a garbage last offset.
    s.footer_sample_count = Some(299);
    let last = s.clock_offsets.last_mut().unwrap();
    *last = (last.0 + 1000.0, 12345.0);
    let p = write(dir.path(), &[s]);
    let g = xdf::read_gaze(&p, "g", None, None, [1, 1], &ClockMap::IDENTITY).unwrap();
    assert_eq!(g.samples.len(), 299);
    assert_eq!(g.report.records, 300);
    assert_eq!(dropped(&g.report, DropReason::Malformed), 1);
    // The garbage offset is not in the fit.
    assert!((g.samples[0].t_device_s - 1.0).abs() < 1e-9);
}
