//! `DATASET/shard.json`: the record a sharded ingest (`ingest --shard K/N`) leaves in its
//! folder, and that `gazeline merge` reads back: the shard, the options that shape the bytes,
//! the split to assign over the whole, and every file's SHA-256. Its own module so that ingest
//! (which writes it) and merge (which reads it) share it without knowing each other.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::sync::{StallPolicy, SyncOptions};
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_base::fsutil::{sha256_file, write_bytes_atomic};
use gazeline_base::shard::Shard;
use gazeline_formats::dataset::{self, SplitSettings};

/// The `format` of `shard.json`.
pub const SHARD_FORMAT: &str = "gazeline-ingest-shard/1";
/// `DATASET/shard.json` of a sharded ingest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardRecord {
    /// Always [`SHARD_FORMAT`].
    pub format: String,
    pub gazeline_version: String,
    pub shard: ShardIndex,
    /// The options that shape the episodes' bytes.
    pub options: RecordedOptions,
    /// The split the merge assigns over the whole (a shard assigns none).
    pub split: SplitSettings,
    /// Sessions this shard took, and those it left to the other shards.
    pub sessions: u64,
    pub skipped_by_shard: u64,
    /// Sessions that failed in this shard (the merge refuses such a shard unless allowed).
    pub failures: Vec<FailedSession>,
    /// Every file of every episode in the folder, sorted by path.
    pub files: Vec<FileHash>,
}

/// `K/N`, 1-based.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardIndex {
    pub index: u32,
    pub count: u32,
}

/// The ingest options recorded in `shard.json` ([`SyncOptions`] as data).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordedOptions {
    pub fps: u32,
    pub camera_tolerance_s: Option<f64>,
    pub state_tolerance_s: Option<f64>,
    pub max_stall_s: f64,
    pub stall: StallPolicy,
    pub gaze_window_s: f64,
    pub gaze_fill_max_s: f64,
    pub width_px: u32,
    pub height_px: u32,
    /// Whether HDF5 files were read in a child process first (no effect on the bytes).
    pub hdf5_probe: bool,
}

impl RecordedOptions {
    pub fn new(sync: &SyncOptions, hdf5_probe: bool) -> RecordedOptions {
        RecordedOptions {
            fps: sync.fps,
            camera_tolerance_s: sync.camera_tolerance_s,
            state_tolerance_s: sync.state_tolerance_s,
            max_stall_s: sync.max_stall_s,
            stall: sync.stall,
            gaze_window_s: sync.gaze_window_s,
            gaze_fill_max_s: sync.gaze_fill_max_s,
            width_px: sync.width_px,
            height_px: sync.height_px,
            hdf5_probe,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FailedSession {
    pub dir: String,
    pub error: String,
}

/// One file with its hash, the path relative to the dataset folder.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileHash {
    pub path: String,
    pub sha256: String,
    pub bytes: u64,
}

/// What a sharded ingest ran, as its record states it.
#[derive(Debug)]
pub struct ShardRun<'a> {
    pub shard: Shard,
    pub sync: &'a SyncOptions,
    /// Whether HDF5 files were read in a child process first.
    pub hdf5_probe: bool,
    /// The split a single-process ingest would assign, recorded unless the folder's
    /// `dataset.json` already states one.
    pub split: SplitSettings,
    /// Sessions taken (converted or failed), and those left to the other shards.
    pub sessions: u64,
    pub skipped_by_shard: u64,
    pub failures: &'a [(PathBuf, Error)],
}

/// Write `shard.json` at the end of a sharded ingest: every episode now in the folder (this
/// run's and earlier runs' of the same shard) with the hashes of its four files.
pub fn write_shard_record(out: &Path, run: &ShardRun<'_>) -> Result<()> {
    let entries = dataset::load_episode_entries(out).unwrap_or_default();
    let mut rel_paths: Vec<String> = entries
        .iter()
        .flat_map(|e| {
            [
                dataset::entry_rel_path(&e.id),
                e.parquet.clone(),
                e.mcap.clone(),
                e.report.clone(),
            ]
        })
        .collect();
    rel_paths.sort();
    let files = rel_paths
        .par_iter()
        .map(|rel| {
            let (sha256, bytes) = sha256_file(&out.join(rel))?;
            Ok(FileHash {
                path: rel.clone(),
                sha256,
                bytes,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let split = dataset::load_manifest(out)
        .map(|m| m.split)
        .unwrap_or_else(|_| run.split.clone());
    let mut failures: Vec<FailedSession> = run
        .failures
        .iter()
        .map(|(dir, e)| FailedSession {
            dir: dir.display().to_string(),
            error: e.to_string(),
        })
        .collect();
    failures.sort_by(|a, b| a.dir.cmp(&b.dir));
    let record = ShardRecord {
        format: SHARD_FORMAT.into(),
        gazeline_version: env!("CARGO_PKG_VERSION").into(),
        shard: ShardIndex {
            index: run.shard.k,
            count: run.shard.n,
        },
        options: RecordedOptions::new(run.sync, run.hdf5_probe),
        split,
        sessions: run.sessions,
        skipped_by_shard: run.skipped_by_shard,
        failures,
        files,
    };
    let path = out.join(dataset::SHARD_FILE);
    write_bytes_atomic(&path, to_json(&path, &record)?.as_bytes())
}

/// Read a shard folder's `shard.json`.
pub fn read_shard_record(dir: &Path) -> Result<ShardRecord> {
    let path = dir.join(dataset::SHARD_FILE);
    if !path.is_file() {
        return Err(Error::invalid(
            dir,
            format!(
                "no {}: not the output of `gazeline ingest --shard K/N` (or that run did not \
                 finish: run it again)",
                dataset::SHARD_FILE
            ),
        ));
    }
    let text = std::fs::read_to_string(&path).at(&path)?;
    let record: ShardRecord = serde_json::from_str(&text).map_err(|e| {
        Error::parse(
            &path,
            e.line() as u64,
            format!("expected a {SHARD_FORMAT} shard record: {e}"),
        )
    })?;
    if record.format != SHARD_FORMAT {
        return Err(Error::invalid(
            &path,
            format!("format `{}`, expected `{SHARD_FORMAT}`", record.format),
        ));
    }
    Ok(record)
}

/// Pretty JSON with a final newline, as every record of a sharded run is written.
pub(crate) fn to_json<T: Serialize>(path: &Path, value: &T) -> Result<String> {
    serde_json::to_string_pretty(value)
        .map(|s| s + "\n")
        .map_err(|e| Error::invalid(path, format!("does not serialize: {e}")))
}
