//! `gazeline verify`: a clean dataset and its exports pass; a flipped byte in an MCAP, a
//! truncated Parquet, an edited manifest and a flipped byte in a shard are each caught and named.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common::small_session;
use gazeline_pipeline::verify::{verify, Check};

const BIN: &str = env!("CARGO_BIN_EXE_gazeline");

/// A dataset of two short sessions, and its shards and LeRobot v3 exports.
fn fixture(tmp: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let sessions = tmp.join("sessions");
    small_session(&sessions, "verify_a", 3.5);
    small_session(&sessions, "verify_b", 2.5);
    let ds = tmp.join("ds");
    let s = gazeline_pipeline::ingest::run(
        &[sessions],
        &ds,
        &gazeline_pipeline::ingest::IngestOptions::default(),
    )
    .unwrap();
    assert!(s.failures.is_empty(), "{:?}", s.failures);
    let mut outs = Vec::new();
    for format in [
        gazeline_formats::export::ExportFormat::Shards,
        gazeline_formats::export::ExportFormat::LerobotV3,
    ] {
        let out = tmp.join(format.as_str());
        gazeline_formats::export::run(
            &ds,
            &out,
            &gazeline_formats::export::ExportOptions::new(format),
        )
        .unwrap();
        outs.push(out);
    }
    let lerobot = outs.pop().unwrap();
    let shards = outs.pop().unwrap();
    (ds, shards, lerobot)
}

fn failures(path: &Path) -> Vec<(Check, String, String)> {
    verify(path)
        .unwrap()
        .failures
        .into_iter()
        .map(|f| (f.check, f.file.display().to_string(), f.message))
        .collect()
}

fn exit_code(path: &Path) -> Option<i32> {
    Command::new(BIN)
        .arg("verify")
        .arg(path)
        .output()
        .unwrap()
        .status
        .code()
}

fn copy_tree(from: &Path, to: &Path) {
    for (rel, bytes) in crate::common::files_under(from) {
        let p = to.join(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, bytes).unwrap();
    }
}

#[test]
fn verify_passes_clean_folders_and_names_each_damage() {
    let tmp = tempfile::tempdir().unwrap();
    let (ds, shards, lerobot) = fixture(tmp.path());

    // Clean: every check holds, exit code 0.
    for p in [&ds, &shards, &lerobot] {
        let r = verify(p).unwrap();
        assert!(r.ok(), "{r}");
        assert_eq!(exit_code(p), Some(0));
    }
    let r = verify(&ds).unwrap();
    assert_eq!(r.checked["mcap"], 2);
    assert_eq!(r.checked["parquet"], 2);
    assert_eq!(verify(&shards).unwrap().checked["sha256"], 1);
    // The raw session files (session.toml, timestamps, gaze, robot) of both episodes.
    assert_eq!(r.checked["sha256"], 8);

    // A source session file changed after ingest: its recorded hash no longer matches.
    let robot = tmp.path().join("sessions/verify_b/robot/robot_data.csv");
    let original = std::fs::read(&robot).unwrap();
    let mut edited = original.clone();
    edited.extend_from_slice(b"\n");
    std::fs::write(&robot, &edited).unwrap();
    let f = verify(&ds).unwrap().failures;
    assert_eq!(f.len(), 1, "{f:?}");
    assert_eq!(f[0].check, Check::Sha256);
    assert!(f[0]
        .message
        .starts_with("source file of episode `verify_b` changed since ingest"));
    std::fs::write(&robot, &original).unwrap();

    // A flipped byte in the middle of an MCAP (inside a compressed chunk).
    let bad = tmp.path().join("bad_mcap");
    copy_tree(&ds, &bad);
    let mcap = bad.join("episodes/verify_a.mcap");
    let mut bytes = std::fs::read(&mcap).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    std::fs::write(&mcap, bytes).unwrap();
    let f = failures(&bad);
    assert_eq!(f.len(), 1, "{f:?}");
    assert_eq!(f[0].0, Check::McapCrc);
    assert_eq!(f[0].1, "episodes/verify_a.mcap");
    assert!(
        f[0].2
            .starts_with("not a readable MCAP file: Chunk CRC failed"),
        "{}",
        f[0].2
    );
    assert_eq!(exit_code(&bad), Some(2));

    // A Parquet cut short (a copy that did not finish).
    let bad = tmp.path().join("bad_parquet");
    copy_tree(&ds, &bad);
    let parquet = bad.join("episodes/verify_b.parquet");
    let bytes = std::fs::read(&parquet).unwrap();
    std::fs::write(&parquet, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let f = failures(&bad);
    assert_eq!(f.len(), 1, "{f:?}");
    assert_eq!(f[0].0, Check::Parquet);
    assert_eq!(f[0].1, "episodes/verify_b.parquet");
    assert!(f[0].2.contains("not a readable Parquet file"), "{}", f[0].2);
    assert_eq!(exit_code(&bad), Some(2));

    // dataset.json edited by hand: an episode's split changed.
    let bad = tmp.path().join("bad_manifest");
    copy_tree(&ds, &bad);
    let path = bad.join("dataset.json");
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("\"split\": \"train\""));
    std::fs::write(
        &path,
        text.replacen("\"split\": \"train\"", "\"split\": \"val\"", 1),
    )
    .unwrap();
    let f = failures(&bad);
    let checks: Vec<Check> = f.iter().map(|x| x.0).collect();
    assert_eq!(checks, [Check::Entries, Check::Split], "{f:?}");
    assert_eq!(f[0].1, "episodes/verify_a.json");
    assert!(f[0]
        .2
        .starts_with("differs from episode `verify_a` in dataset.json"));
    assert_eq!(f[1].1, "episodes/verify_a.mcap");
    assert_eq!(
        f[1].2,
        "episode metadata split = \"train\", dataset.json says \"val\""
    );

    // The shards manifest edited (a row count), and a flipped byte in a shard.
    let bad = tmp.path().join("bad_shards_manifest");
    copy_tree(&shards, &bad);
    let path = bad.join("manifest.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let rows = serde_json::from_str::<serde_json::Value>(&text).unwrap()["shards"][0]["rows"]
        .as_u64()
        .unwrap();
    let edited = text.replacen(
        &format!("\"rows\": {rows}"),
        &format!("\"rows\": {}", rows + 1),
        1,
    );
    assert_ne!(edited, text);
    std::fs::write(&path, edited).unwrap();
    let f = failures(&bad);
    assert_eq!(f.len(), 2, "{f:?}");
    assert_eq!(
        (f[0].0, f[0].1.as_str(), f[0].2.clone()),
        (
            Check::Counts,
            "manifest.json",
            format!(
                "split `train`: 2 episodes / {rows} frames listed, its shards hold 2 / {}",
                rows + 1
            )
        )
    );
    assert_eq!(
        (f[1].0, f[1].1.as_str(), f[1].2.clone()),
        (
            Check::Counts,
            "train/shard-00000.parquet",
            format!("{rows} rows, manifest.json says {}", rows + 1)
        )
    );
    assert_eq!(exit_code(&bad), Some(2));

    let bad = tmp.path().join("bad_shard_byte");
    copy_tree(&shards, &bad);
    let shard = bad.join("train/shard-00000.parquet");
    let mut bytes = std::fs::read(&shard).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x01;
    std::fs::write(&shard, bytes).unwrap();
    let f = failures(&bad);
    assert!(
        f.iter()
            .any(|x| x.0 == Check::Sha256 && x.1 == "train/shard-00000.parquet"),
        "{f:?}"
    );

    // A LeRobot data file cut short.
    let bad = tmp.path().join("bad_lerobot");
    copy_tree(&lerobot, &bad);
    let data = bad.join("data/chunk-000/file-000.parquet");
    let bytes = std::fs::read(&data).unwrap();
    std::fs::write(&data, &bytes[..bytes.len() / 2]).unwrap();
    let f = failures(&bad);
    assert!(
        f.iter()
            .any(|x| x.0 == Check::Parquet && x.1 == "data/chunk-000/file-000.parquet"),
        "{f:?}"
    );
    assert_eq!(exit_code(&bad), Some(2));

    // A temp file left by a killed writer is named too.
    let bad = tmp.path().join("bad_temp");
    copy_tree(&ds, &bad);
    std::fs::write(bad.join("episodes/.gazeline-tmp-x1"), b"half").unwrap();
    let f = failures(&bad);
    assert_eq!(f.len(), 1, "{f:?}");
    assert_eq!(f[0].0, Check::PartialWrite);

    // Not a dataset or export: exit code 1 with the reason.
    let run = Command::new(BIN)
        .arg("verify")
        .arg(tmp.path().join("sessions"))
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&run.stderr).contains("expected a dataset or export folder"));
}
