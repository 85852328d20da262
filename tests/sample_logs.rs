//! `sample_logs/` is exactly what its README's command makes, and `inspect` reports on each
//! session the rates and clocks the generator used.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use gazeline_inspect::{inspect, InspectReport};

/// The command in sample_logs/README.md: `gazeline synth --out sample_logs --sessions 3 --seed 7`.
const SESSIONS: usize = 3;
const SEED: u64 = 7;

fn sample_logs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("sample_logs")
}

fn files_under(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                // The shipped models are trained, not generated (see sample_logs/models/README.md).
                if p.file_name().is_some_and(|n| n != "models") || d != dir {
                    stack.push(p);
                }
            } else if p.file_name().is_some_and(|n| n != "README.md") {
                out.insert(
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

#[test]
fn sample_logs_regenerate_byte_identical() {
    let tmp = tempfile::tempdir().unwrap();
    gazeline_synth::generate(tmp.path(), SESSIONS, SEED).unwrap();
    let want = files_under(&sample_logs());
    let got = files_under(tmp.path());
    assert_eq!(
        want.keys().collect::<Vec<_>>(),
        got.keys().collect::<Vec<_>>(),
        "file lists differ"
    );
    for (k, v) in &want {
        assert!(
            got[k] == *v,
            "{} differs from a fresh synth run",
            k.display()
        );
    }
    let total: usize = want.values().map(Vec::len).sum();
    assert!(total < 8_000_000, "sample_logs is {total} bytes");
}

#[test]
fn inspect_reports_the_generator_rates_and_clocks() {
    for index in 0..SESSIONS {
        let plan = gazeline_synth::plan_session(SEED, index);
        let dir = sample_logs().join(plan.session_id());
        let InspectReport::Session(s) = inspect(&dir).unwrap() else {
            panic!("expected a session report")
        };
        let truth = plan.annotations().ground_truth.unwrap();
        let rate = |name: &str| {
            let st = s
                .streams
                .iter()
                .find(|st| st.stream.as_str() == name)
                .unwrap_or_else(|| panic!("no {name} stream"));
            st.rate.as_ref().map(|r| r.rate_hz).unwrap()
        };
        assert!(
            (rate("camera") - truth.camera_fps).abs() < 0.2,
            "camera {}",
            rate("camera")
        );
        assert!(
            (rate("gaze") - truth.gaze_hz).abs() < 0.5,
            "gaze {}",
            rate("gaze")
        );
        assert!(
            (rate("robot") - truth.robot_hz).abs() < 0.5,
            "robot {}",
            rate("robot")
        );
        // Session time 0 is the first left frame: the camera span starts at 0 in session time.
        let cam = s
            .streams
            .iter()
            .find(|st| st.stream.as_str() == "camera")
            .unwrap();
        let span = cam.span_session_s.as_ref().unwrap();
        assert!(
            span.start_s.abs() < 1e-6,
            "camera starts at {}",
            span.start_s
        );
    }
}
