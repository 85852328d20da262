//! End to end: synthetic sessions in real device formats -> ingest -> MCAP + Parquet + manifest.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use gazeline::ingest::{self, IngestOptions};

fn files_under(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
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

#[test]
fn ingest_twice_is_byte_identical_and_leaves_no_temp_files() {
    let tmp = tempfile::tempdir().unwrap();
    let sessions = tmp.path().join("sessions");
    gazeline::synth::generate(&sessions, 2, 11).unwrap();
    let a = tmp.path().join("a");
    let b = tmp.path().join("b");
    let opts = IngestOptions::default();
    let sa = ingest::run(std::slice::from_ref(&sessions), &a, &opts).unwrap();
    assert!(sa.failures.is_empty(), "{:?}", sa.failures);
    let opts2 = IngestOptions {
        jobs: Some(1),
        ..IngestOptions::default()
    };
    ingest::run(std::slice::from_ref(&sessions), &b, &opts2).unwrap();
    let fa = files_under(&a);
    let fb = files_under(&b);
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (k, v) in &fa {
        assert!(
            !k.to_string_lossy().contains(".gazeline-tmp-"),
            "temp file left: {}",
            k.display()
        );
        assert!(fb[k] == *v, "{} differs between runs", k.display());
    }
    // Each session gives its four files, plus dataset.json.
    let n_mcap = fa
        .keys()
        .filter(|k| k.extension().is_some_and(|e| e == "mcap"))
        .count();
    assert_eq!(n_mcap, 2);
    assert!(fa.contains_key(Path::new("dataset.json")));
}

#[test]
fn a_bad_session_fails_alone() {
    let tmp = tempfile::tempdir().unwrap();
    let sessions = tmp.path().join("sessions");
    let dirs = gazeline::synth::generate(&sessions, 2, 12).unwrap();
    // Break the second session's robot file: its required pose column disappears.
    let cfg = gazeline::session::SessionConfig::load(&dirs[1]).unwrap();
    let robot = dirs[1].join(&cfg.robot.file);
    let text = std::fs::read_to_string(&robot).unwrap();
    let broken = text.replacen("actual_TCP_pose_2", "actual_TCP_posX_2", 1);
    std::fs::write(&robot, broken).unwrap();
    let out = tmp.path().join("ds");
    let s = ingest::run(&[sessions], &out, &IngestOptions::default()).unwrap();
    assert_eq!(s.episodes.len(), 1);
    assert_eq!(s.failures.len(), 1);
    let msg = s.failures[0].1.to_string();
    assert!(
        msg.contains("robot_data.csv:1:") && msg.contains("actual_TCP_pose_2"),
        "{msg}"
    );
    let text = ingest::render_summary(&s);
    assert!(text.contains("1 written, 1 failed"), "{text}");
}

#[test]
fn shards_merged_by_copying_equal_one_run() {
    let tmp = tempfile::tempdir().unwrap();
    let sessions = tmp.path().join("sessions");
    gazeline::synth::generate(&sessions, 3, 13).unwrap();
    let whole = tmp.path().join("whole");
    ingest::run(
        std::slice::from_ref(&sessions),
        &whole,
        &IngestOptions::default(),
    )
    .unwrap();

    let merged = tmp.path().join("merged");
    let mut taken = 0;
    for k in 1..=2 {
        let part = tmp.path().join(format!("part{k}"));
        let opts = IngestOptions {
            shard: Some(ingest::Shard { k, n: 2 }),
            ..IngestOptions::default()
        };
        let s = ingest::run(std::slice::from_ref(&sessions), &part, &opts).unwrap();
        assert!(!s.split_assigned);
        taken += s.episodes.len();
        // "Merge by copying the folders together".
        for (rel, bytes) in files_under(&part) {
            let dst = merged.join(rel);
            std::fs::create_dir_all(dst.parent().unwrap()).unwrap();
            std::fs::write(dst, bytes).unwrap();
        }
    }
    assert_eq!(taken, 3, "each session in exactly one share");
    gazeline::split::run(&merged, 0.1, 0, Some("green_plate")).unwrap();
    let (a, b) = (files_under(&whole), files_under(&merged));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, v) in &a {
        assert!(
            b[k] == *v,
            "{} differs between one run and merged shards",
            k.display()
        );
    }
}
