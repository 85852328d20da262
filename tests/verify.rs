//! `gazeline verify`: a clean dataset and its exports pass; a flipped byte in an MCAP, a
//! truncated Parquet, an edited manifest and a flipped byte in a shard are each caught and named;
//! so are an MCAP statistics record that miscounts, subtask labels the files do not carry,
//! missing or unlisted files and a manifest that does not read or describe the files.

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
        gazeline_export::ExportFormat::Shards,
        gazeline_export::ExportFormat::LerobotV3,
    ] {
        let out = tmp.join(format.as_str());
        gazeline_export::run(&ds, &out, &gazeline_export::ExportOptions::new(format)).unwrap();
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
    // Inside compressed data the flip is caught by the decompressor or by the chunk's CRC,
    // depending on where it lands.
    assert!(
        f[0].2.starts_with("not a readable MCAP file: "),
        "{}",
        f[0].2
    );
    assert_eq!(exit_code(&bad), Some(2));
    // A flip in the first chunk's stored CRC (the data decompresses, its CRC differs): found by
    // walking the records from the 8-byte magic; a chunk (opcode 0x06) starts with
    // message_start_time, message_end_time, uncompressed_size (u64 each), then the CRC (u32).
    let mut bytes = std::fs::read(ds.join("episodes/verify_a.mcap")).unwrap();
    let mut at = 8;
    while bytes[at] != 0x06 {
        at += 9 + u64_at(&bytes, at + 1) as usize;
    }
    bytes[at + 9 + 24] ^= 0x01;
    std::fs::write(&mcap, bytes).unwrap();
    let f = failures(&bad);
    assert_eq!(f.len(), 1, "{f:?}");
    assert_eq!(f[0].0, Check::McapCrc);
    assert!(
        f[0].2
            .starts_with("not a readable MCAP file: Chunk CRC failed"),
        "{}",
        f[0].2
    );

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

/// Offset of the MCAP footer record: opcode (1) + length (8) + summary_start (8) +
/// summary_offset_start (8) + summary_crc (4), then the 8-byte magic (the MCAP spec).
fn footer_at(bytes: &[u8]) -> usize {
    bytes.len() - 8 - 29
}

fn u64_at(bytes: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap())
}

/// One clean dataset and shards export for the damage tests below (each damages a copy).
fn clean() -> &'static (tempfile::TempDir, PathBuf, PathBuf) {
    static CLEAN: std::sync::OnceLock<(tempfile::TempDir, PathBuf, PathBuf)> =
        std::sync::OnceLock::new();
    CLEAN.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let (ds, shards, _) = fixture(tmp.path());
        (tmp, ds, shards)
    })
}

/// A damaged copy of the clean dataset (or of its shards export when `shards`).
fn damaged_copy(tmp: &Path, shards: bool) -> PathBuf {
    let (_, ds, sh) = clean();
    let bad = tmp.join("bad");
    copy_tree(if shards { sh } else { ds }, &bad);
    bad
}

/// [mcap-index]: the statistics record's message_count, one more than the file holds. The
/// record is found by walking the summary section from the footer's summary_start; the footer's
/// summary CRC is set to 0, which the MCAP spec reads as "not computed", so no CRC fails and
/// only the index check can see it.
#[test]
fn verify_names_an_mcap_whose_statistics_miscount() {
    let tmp = tempfile::tempdir().unwrap();
    let bad = damaged_copy(tmp.path(), false);
    let mcap = bad.join("episodes/verify_a.mcap");
    let mut bytes = std::fs::read(&mcap).unwrap();
    let footer = footer_at(&bytes);
    assert_eq!(bytes[footer], 0x02, "footer opcode");
    let mut at = u64_at(&bytes, footer + 9) as usize;
    let mut messages = None;
    while at < footer {
        let (opcode, len) = (bytes[at], u64_at(&bytes, at + 1) as usize);
        if opcode == 0x0B {
            // Statistics: message_count (u64) is the first field of the body.
            let n = u64_at(&bytes, at + 9);
            bytes[at + 9..at + 17].copy_from_slice(&(n + 1).to_le_bytes());
            messages = Some(n);
            break;
        }
        at += 9 + len;
    }
    let n = messages.expect("the summary section has a statistics record");
    bytes[footer + 25..footer + 29].copy_from_slice(&0u32.to_le_bytes());
    std::fs::write(&mcap, bytes).unwrap();
    assert_eq!(
        failures(&bad),
        [(
            Check::McapIndex,
            "episodes/verify_a.mcap".to_string(),
            format!("statistics say {} messages, the file holds {n}", n + 1)
        )]
    );
    assert_eq!(exit_code(&bad), Some(2));
}

/// [subtasks]: an entry (and the dataset.json rebuilt from it) gives verify_a a boundary that
/// its Parquet header, its rows and its MCAP metadata do not have. A 3.5 s cut has only the
/// first grasp, so ingest wrote no boundaries (the Replace task needs all its events) and
/// every row's subtask_index is None.
#[test]
fn verify_names_subtask_labels_that_the_files_do_not_carry() {
    let tmp = tempfile::tempdir().unwrap();
    let bad = damaged_copy(tmp.path(), false);
    // Edited by hand in both places it is written, so the entry and dataset.json still agree
    // (gazeline's own writers refuse an entry whose labels the Parquet does not carry).
    let boundary = r#"[{"subtask": "green_pick", "start_frame": 0, "source": "manual"}]"#;
    let entry = bad.join("episodes/verify_a.json");
    let text = std::fs::read_to_string(&entry).unwrap();
    assert_eq!(
        text.matches("\"subtasks\": []").count(),
        1,
        "the precondition: no boundaries"
    );
    std::fs::write(
        &entry,
        text.replace("\"subtasks\": []", &format!("\"subtasks\": {boundary}")),
    )
    .unwrap();
    let manifest = bad.join("dataset.json");
    let text = std::fs::read_to_string(&manifest).unwrap();
    let from = text.find("\"id\": \"verify_a\"").unwrap();
    let at = from + text[from..].find("\"subtasks\": []").unwrap();
    assert!(
        at < text.find("\"id\": \"verify_b\"").unwrap(),
        "within verify_a's entry"
    );
    let edited = format!(
        "{}\"subtasks\": {boundary}{}",
        &text[..at],
        &text[at + "\"subtasks\": []".len()..]
    );
    std::fs::write(&manifest, edited).unwrap();
    // Frame 0 is in green_pick (index 0) by the new boundary; its row says None.
    assert_eq!(
        failures(&bad),
        [
            (
                Check::Subtasks,
                "episodes/verify_a.mcap".to_string(),
                "episode metadata subtasks differ from dataset.json".to_string()
            ),
            (
                Check::Subtasks,
                "episodes/verify_a.parquet".to_string(),
                "row 0: subtask_index None, the boundaries in dataset.json give Some(0)"
                    .to_string()
            ),
            (
                Check::Subtasks,
                "episodes/verify_a.parquet".to_string(),
                "subtask boundaries in the file header differ from dataset.json".to_string()
            ),
        ]
    );
    let text = verify(&bad).unwrap().to_string();
    assert!(
        text.contains("fix      [subtasks] relabel with `gazeline segment DATASET`"),
        "{text}"
    );
}

/// [files]: an episode's MCAP and another's report deleted; in a shards export, a Parquet file
/// that the manifest does not list.
#[test]
fn verify_names_missing_and_unlisted_files() {
    let tmp = tempfile::tempdir().unwrap();
    let bad = damaged_copy(tmp.path(), false);
    std::fs::remove_file(bad.join("episodes/verify_a.mcap")).unwrap();
    std::fs::remove_file(bad.join("reports/verify_b.json")).unwrap();
    let f = failures(&bad);
    let named: Vec<(Check, &str)> = f.iter().map(|x| (x.0, x.1.as_str())).collect();
    assert_eq!(
        named,
        [
            (Check::Files, "episodes/verify_a.mcap"),
            (Check::Files, "reports/verify_b.json")
        ],
        "{f:?}"
    );
    for x in &f {
        assert!(x.2.starts_with("cannot read: "), "{}", x.2);
    }
    assert_eq!(exit_code(&bad), Some(2));

    let tmp = tempfile::tempdir().unwrap();
    let bad = damaged_copy(tmp.path(), true);
    std::fs::copy(
        bad.join("train/shard-00000.parquet"),
        bad.join("train/shard-00099.parquet"),
    )
    .unwrap();
    assert_eq!(
        failures(&bad),
        [(
            Check::Files,
            "train/shard-00099.parquet".to_string(),
            "Parquet file not listed in manifest.json".to_string()
        )]
    );
}

/// [manifest]: dataset.json cut short (a copy that stopped), dataset.json claiming another
/// frame size than the frame tables have, and a shards manifest.json with a field of the wrong
/// type.
#[test]
fn verify_names_a_manifest_that_does_not_read_or_does_not_match_the_files() {
    let tmp = tempfile::tempdir().unwrap();
    let bad = damaged_copy(tmp.path(), false);
    let path = bad.join("dataset.json");
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(&path, &text[..text.len() / 2]).unwrap();
    let f = failures(&bad);
    assert_eq!(f.len(), 1, "{f:?}");
    assert_eq!((f[0].0, f[0].1.as_str()), (Check::Manifest, "dataset.json"));
    assert!(f[0].2.starts_with("line "), "names the line: {}", f[0].2);
    let report = verify(&bad).unwrap().to_string();
    assert!(
        report.contains("fix      [manifest] rebuild dataset.json from the episode entries with `gazeline split DATASET`"),
        "{report}"
    );
    assert_eq!(exit_code(&bad), Some(2));

    // The frame tables are 256 x 256 (the sample camera's size, and the stored size).
    std::fs::write(&path, &text).unwrap();
    assert_eq!(
        text.matches("\"width_px\": 256").count(),
        1,
        "one frame size"
    );
    std::fs::write(
        &path,
        text.replace("\"width_px\": 256", "\"width_px\": 128"),
    )
    .unwrap();
    let f = failures(&bad);
    let names: Vec<&str> = f.iter().map(|x| x.1.as_str()).collect();
    assert_eq!(
        names,
        ["episodes/verify_a.parquet", "episodes/verify_b.parquet"],
        "{f:?}"
    );
    for x in &f {
        assert_eq!(x.0, Check::Manifest);
        assert!(x.2.starts_with("header (fps 5, 256x256, "), "{}", x.2);
        assert!(
            x.2.contains("differs from dataset.json (fps 5, 128x256, "),
            "{}",
            x.2
        );
    }

    let tmp = tempfile::tempdir().unwrap();
    let bad = damaged_copy(tmp.path(), true);
    // Still JSON with its `format` (else the folder is not recognised as shards at all), but a
    // row count that is not a number.
    let path = bad.join("manifest.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let at = text.find("\"rows\": ").unwrap() + "\"rows\": ".len();
    let end = at + text[at..].find(|c: char| !c.is_ascii_digit()).unwrap();
    std::fs::write(&path, format!("{}\"many\"{}", &text[..at], &text[end..])).unwrap();
    let f = failures(&bad);
    assert_eq!(f.len(), 1, "{f:?}");
    assert_eq!(
        (f[0].0, f[0].1.as_str()),
        (Check::Manifest, "manifest.json")
    );
    assert!(f[0].2.starts_with("line "), "names the line: {}", f[0].2);
    assert_eq!(exit_code(&bad), Some(2));
}
