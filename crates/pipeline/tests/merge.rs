//! `gazeline merge`: shard folders of a sharded ingest, and shard exports, merged into the
//! bytes a single process writes; and the refusals (other settings, an episode twice with
//! other bytes, a damaged file, a missing shard), each with its message.

use crate::common::files_under;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use gazeline_base::shard::Shard;
use gazeline_export::merge::{merge_exports, ExportMergeOptions};
use gazeline_export::{self as export, ExportFormat, ExportOptions};
use gazeline_formats::dataset;
use gazeline_pipeline::ingest::{self, IngestOptions};
use gazeline_pipeline::merge::{self, merge_datasets, MergeOptions};
use gazeline_pipeline::shard_record;
use gazeline_pipeline::sync::SyncOptions;

const SHARDS: u32 = 3;

struct Fixture {
    sessions: PathBuf,
    single: PathBuf,
    shards: Vec<PathBuf>,
}

fn opts() -> IngestOptions {
    IngestOptions {
        val_fraction: 0.34,
        ..IngestOptions::default()
    }
}

/// Five synthetic sessions ingested once in one process and once as 3 shards.
fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let root = tempfile::tempdir().unwrap().keep();
        let sessions = root.join("sessions");
        gazeline_synth::generate(&sessions, 5, 33).unwrap();
        let single = root.join("single");
        let s = ingest::run(std::slice::from_ref(&sessions), &single, &opts()).unwrap();
        assert!(s.failures.is_empty());
        let shards = (1..=SHARDS)
            .map(|k| {
                let dir = root.join(format!("shard{k}"));
                let o = IngestOptions {
                    shard: Some(Shard { k, n: SHARDS }),
                    ..opts()
                };
                let s = ingest::run(std::slice::from_ref(&sessions), &dir, &o).unwrap();
                assert!(s.failures.is_empty());
                dir
            })
            .collect();
        Fixture {
            sessions,
            single,
            shards,
        }
    })
}

/// `files_under` without the merge's own record.
fn dataset_files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut files = files_under(dir);
    files.remove(Path::new(dataset::MERGE_FILE));
    files
}

fn copy_dir(from: &Path, to: &Path) {
    for (rel, bytes) in files_under(from) {
        let p = to.join(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, bytes).unwrap();
    }
}

/// The first shard with episodes, and another one.
fn two_shards(f: &Fixture) -> (usize, usize) {
    let a = (0..f.shards.len())
        .find(|&i| dataset::load_manifest(&f.shards[i]).is_ok())
        .unwrap();
    (a, (a + 1) % f.shards.len())
}

/// The shards with shard `i` replaced by `dir`.
fn with(f: &Fixture, i: usize, dir: &Path) -> Vec<PathBuf> {
    let mut v = f.shards.clone();
    v[i] = dir.to_path_buf();
    v
}

fn merge_err(shards: &[PathBuf]) -> String {
    let out = tempfile::tempdir().unwrap();
    merge_datasets(shards, &out.path().join("m"), &MergeOptions::default())
        .unwrap_err()
        .to_string()
}

#[test]
fn merged_shards_equal_a_single_ingest_byte_for_byte() {
    let f = fixture();
    let out = tempfile::tempdir().unwrap();
    let merged = out.path().join("merged");
    let s = merge_datasets(&f.shards, &merged, &MergeOptions::default()).unwrap();
    assert_eq!((s.shards, s.episodes), (3, 5));
    assert_eq!((s.train, s.val), (3, 2));
    let single = files_under(&f.single);
    let got = dataset_files(&merged);
    assert_eq!(
        got.keys().collect::<Vec<_>>(),
        single.keys().collect::<Vec<_>>()
    );
    for (rel, bytes) in &single {
        assert!(got[rel] == *bytes, "{} differs", rel.display());
    }
    // The history names every shard.
    let history = merge::read_merge_record(&merged).unwrap();
    assert_eq!(history.episodes, 5);
    let indices: Vec<u32> = history.shards.iter().map(|s| s.shard.index).collect();
    assert_eq!(indices, [1, 2, 3]);

    // Again into the same folder, shards in another order: the same bytes.
    let mut reversed = f.shards.clone();
    reversed.reverse();
    merge_datasets(&reversed, &merged, &MergeOptions::default()).unwrap();
    assert!(dataset_files(&merged) == got);
}

#[test]
fn a_shard_made_with_other_options_is_refused() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let other = tmp.path().join("shard2_fps10");
    let o = IngestOptions {
        shard: Some(Shard { k: 2, n: SHARDS }),
        sync: SyncOptions {
            max_stall_s: 2.0,
            ..SyncOptions::default()
        },
        ..opts()
    };
    ingest::run(std::slice::from_ref(&f.sessions), &other, &o).unwrap();
    let err = merge_err(&with(f, 1, &other));
    assert!(
        err.starts_with(&format!("{}:", other.join("shard.json").display()))
            && err.contains("option `max_stall_s` is 2, but")
            && err.contains("has 1: shards of one dataset must be made with the same gazeline"),
        "{err}"
    );
}

#[test]
fn an_episode_twice_with_other_bytes_is_refused() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    // Shard 2 with one episode of shard 1 in it whose report differs by a byte, recorded as
    // shard 2's own (a consistent shard.json): same id, other bytes.
    let (a, b) = two_shards(f);
    let first = dataset::load_manifest(&f.shards[a]).unwrap().episodes[0].clone();
    let two = tmp.path().join("other");
    copy_dir(&f.shards[b], &two);
    std::fs::create_dir_all(two.join("episodes")).unwrap();
    std::fs::create_dir_all(two.join("reports")).unwrap();
    for rel in [
        dataset::entry_rel_path(&first.id),
        first.parquet.clone(),
        first.mcap.clone(),
    ] {
        std::fs::copy(f.shards[a].join(&rel), two.join(&rel)).unwrap();
    }
    let report = std::fs::read_to_string(f.shards[a].join(&first.report)).unwrap();
    std::fs::write(
        two.join(&first.report),
        report.replacen("\"episode\"", "\"episode\" ", 1),
    )
    .unwrap();
    let settings = shard_record::read_shard_record(&two).unwrap().split;
    dataset::rebuild_manifest(&two, &settings).unwrap();
    let mut record = shard_record::read_shard_record(&two).unwrap();
    record.files = record_files(&two);
    std::fs::write(
        two.join(dataset::SHARD_FILE),
        serde_json::to_string_pretty(&record).unwrap(),
    )
    .unwrap();
    let err = merge_err(&with(f, b, &two));
    let (here, there) = if a < b {
        (two.clone(), f.shards[a].clone())
    } else {
        // The other shard comes first: the difference is found at shard a's report.
        (f.shards[a].clone(), two.clone())
    };
    assert!(
        err.starts_with(&format!("{}:", here.join(&first.report).display()))
            && err.contains(&format!(
                "episode `{}` is also in {} with different bytes",
                first.id,
                there.display()
            )),
        "{err}"
    );
}

/// The files of every episode in `dir`, hashed, as a sharded ingest records them.
fn record_files(dir: &Path) -> Vec<shard_record::FileHash> {
    let mut files: Vec<shard_record::FileHash> = dataset::load_episode_entries(dir)
        .unwrap()
        .iter()
        .flat_map(|e| {
            [
                dataset::entry_rel_path(&e.id),
                e.parquet.clone(),
                e.mcap.clone(),
                e.report.clone(),
            ]
        })
        .map(|rel| {
            let (sha256, bytes) = dataset::sha256_file(&dir.join(&rel)).unwrap();
            shard_record::FileHash {
                path: rel,
                sha256,
                bytes,
            }
        })
        .collect();
    files.sort_by(|a, b| a.path.cmp(&b.path));
    files
}

#[test]
fn a_damaged_file_is_refused() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let (a, _) = two_shards(f);
    let damaged = tmp.path().join("damaged");
    copy_dir(&f.shards[a], &damaged);
    let entry = dataset::load_manifest(&damaged).unwrap().episodes[0].clone();
    let mcap = damaged.join(&entry.mcap);
    let mut bytes = std::fs::read(&mcap).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x40;
    std::fs::write(&mcap, &bytes).unwrap();
    let err = merge_err(&with(f, a, &damaged));
    assert!(
        err.starts_with(&format!("{}: sha256 ", mcap.display()))
            && err.contains("but shard.json records")
            && err.contains(
                "the file was damaged or changed after the shard was written; re-run that shard"
            ),
        "{err}"
    );
}

#[test]
fn a_missing_or_repeated_shard_is_refused() {
    let f = fixture();
    let err = merge_err(&[f.shards[0].clone(), f.shards[2].clone()]);
    assert_eq!(
        err,
        "shard(s) 2/3 missing: run those array tasks (or pass --allow-missing-shards to merge what is there)"
    );
    let err = merge_err(&[f.shards[0].clone(), f.shards[0].clone()]);
    assert!(err.starts_with("shard 1/3 is given twice"), "{err}");
    let err = merge_err(std::slice::from_ref(&f.single));
    assert!(
        err.contains("no shard.json: not the output of `gazeline ingest --shard K/N`"),
        "{err}"
    );
}

/// Shard exports of the single-process dataset, merged, equal its single-process export, file
/// for file (statistics included: they are files of the export).
fn export_merge_equals_single(format: ExportFormat, base: ExportOptions) {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let single = tmp.path().join("single");
    export::run(&f.single, &single, &base).unwrap();
    let parts: Vec<PathBuf> = (1..=SHARDS)
        .map(|k| {
            let dir = tmp.path().join(format!("part{k}"));
            let o = ExportOptions {
                shard: Some(Shard { k, n: SHARDS }),
                ..base.clone()
            };
            export::run(&f.single, &dir, &o).unwrap();
            dir
        })
        .collect();
    let merged = tmp.path().join("merged");
    let s = merge_exports(&parts, &merged, &ExportMergeOptions::default()).unwrap();
    assert_eq!((s.format, s.episodes, s.val_episodes), (format, 5, 2));
    let want = files_under(&single);
    let got = files_under(&merged);
    assert_eq!(
        got.keys().collect::<Vec<_>>(),
        want.keys().collect::<Vec<_>>()
    );
    for (rel, bytes) in &want {
        assert!(got[rel] == *bytes, "{format}: {} differs", rel.display());
    }
}

#[test]
fn merged_shard_exports_equal_the_single_export() {
    export_merge_equals_single(
        ExportFormat::Shards,
        ExportOptions {
            // One episode per file: the merge must roll over where the writer does.
            shard_target_bytes: 1,
            ..ExportOptions::new(ExportFormat::Shards)
        },
    );
}

#[test]
fn merged_lerobot_v3_exports_equal_the_single_export() {
    export_merge_equals_single(
        ExportFormat::LerobotV3,
        ExportOptions::new(ExportFormat::LerobotV3),
    );
}

#[test]
fn a_damaged_shard_export_file_is_refused() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let parts: Vec<PathBuf> = (1..=2)
        .map(|k| {
            let dir = tmp.path().join(format!("part{k}"));
            let o = ExportOptions {
                shard: Some(Shard { k, n: 2 }),
                ..ExportOptions::new(ExportFormat::LerobotV3)
            };
            export::run(&f.single, &dir, &o).unwrap();
            dir
        })
        .collect();
    let data = parts[1].join("data/chunk-000/file-000.parquet");
    let mut bytes = std::fs::read(&data).unwrap();
    bytes.truncate(bytes.len() - 100);
    std::fs::write(&data, &bytes).unwrap();
    let err = merge_exports(
        &parts,
        &tmp.path().join("m"),
        &ExportMergeOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.starts_with(&format!("{}: sha256 ", data.display()))
            && err.contains("the file was damaged or changed after the shard was exported"),
        "{err}"
    );
}
