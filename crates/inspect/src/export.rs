//! `inspect` on an export folder: gazeline training shards, or any LeRobot dataset (v2.x or
//! v3.x, gazeline's or not). Format and version come from the content; the checks are the
//! ones LeRobot applies at load (files present, schema = declared features, contiguous
//! indices, timestamps on the fps grid, statistics for every feature) and, for shards, the
//! sizes and hashes the manifest lists.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::fs::File;
use std::path::{Path, PathBuf};

use arrow::array::{Array, AsArray};
use arrow::datatypes::{Float32Type, Float64Type, Int64Type};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ProjectionMask;
use serde::Serialize;

use gazeline_base::error::{Error, IoContext, Result};
use gazeline_export::{self as export, lerobot, shards, ExportFormat};

/// What an export folder holds.
#[derive(Debug, Clone, Serialize)]
pub struct ExportInspect {
    pub path: PathBuf,
    pub format: ExportFormat,
    /// `gazeline-shards/1`, or LeRobot's `codebase_version`.
    pub version: String,
    pub fps: Option<u64>,
    pub episodes: u64,
    pub frames: u64,
    pub tasks: Vec<String>,
    /// Split name -> episodes.
    pub splits: BTreeMap<String, String>,
    pub data_files: usize,
    pub bytes: u64,
    pub features: Vec<String>,
    pub problems: Vec<String>,
}

pub fn inspect_export(dir: &Path) -> Result<ExportInspect> {
    match export::detect(dir) {
        Some(ExportFormat::Shards) => inspect_shards(dir),
        Some(format) => inspect_lerobot(dir, format),
        None => Err(Error::invalid(dir, "not an export folder")),
    }
}

fn open(path: &Path) -> Result<ParquetRecordBatchReaderBuilder<File>> {
    let file = File::open(path).at(path)?;
    ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| Error::invalid(path, format!("not a readable Parquet file: {e}")))
}

fn inspect_shards(dir: &Path) -> Result<ExportInspect> {
    let manifest = shards::read_manifest(&dir.join(shards::MANIFEST_FILE))?;
    let mut problems = Vec::new();
    let (mut frames, mut episodes, mut bytes) = (0u64, 0u64, 0u64);
    for s in &manifest.shards {
        episodes += s.episodes.len() as u64;
        frames += s.rows;
        bytes += s.bytes;
        check_shard(dir, s, &mut problems)?;
    }
    let splits = manifest
        .splits
        .iter()
        .map(|(k, v)| {
            (
                k.to_string(),
                format!("{} episodes, {} frames", v.episodes.len(), v.frames),
            )
        })
        .collect();
    if !dir.join(shards::STATS_FILE).is_file() {
        problems.push(format!("{} is missing", shards::STATS_FILE));
    }
    Ok(ExportInspect {
        path: dir.to_path_buf(),
        format: ExportFormat::Shards,
        version: manifest.format,
        fps: Some(u64::from(manifest.fps)),
        episodes,
        frames,
        tasks: manifest.subtask_names,
        splits,
        data_files: manifest.shards.len(),
        bytes,
        features: shards::shard_schema()
            .fields()
            .iter()
            .map(|f| f.name().clone())
            .collect(),
        problems,
    })
}

/// One shard against the manifest: present, its size and hash, rows, one row group per episode.
fn check_shard(dir: &Path, s: &shards::ShardInfo, problems: &mut Vec<String>) -> Result<()> {
    let rel = &s.path;
    let path = dir.join(rel);
    if !path.is_file() {
        problems.push(format!("shard {rel} is missing"));
        return Ok(());
    }
    let (sha, size) = gazeline_formats::dataset::sha256_file(&path)?;
    if size != s.bytes {
        problems.push(format!(
            "shard {rel}: {size} bytes, the manifest says {}",
            s.bytes
        ));
    }
    if sha != s.sha256 {
        problems.push(format!("shard {rel}: SHA-256 differs from the manifest"));
    }
    let meta = open(&path)?.metadata().clone();
    let file_rows = meta.file_metadata().num_rows() as u64;
    if file_rows != s.rows {
        problems.push(format!(
            "shard {rel}: {file_rows} rows, the manifest says {}",
            s.rows
        ));
    }
    if meta.num_row_groups() != s.episodes.len() {
        problems.push(format!(
            "shard {rel}: {} row groups for {} episodes (expected one per episode)",
            meta.num_row_groups(),
            s.episodes.len()
        ));
    }
    Ok(())
}

/// Parquet files under `dir/data`, sorted as LeRobot globs them.
fn data_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let Ok(chunks) = std::fs::read_dir(dir.join(lerobot::DATA_DIR)) else {
        return out;
    };
    for chunk in chunks.flatten() {
        if let Ok(files) = std::fs::read_dir(chunk.path()) {
            out.extend(
                files
                    .flatten()
                    .map(|f| f.path())
                    .filter(|p| p.extension().is_some_and(|e| e == "parquet")),
            );
        }
    }
    out.sort();
    out
}

/// The columns every LeRobot dataset has.
const REQUIRED_FEATURES: [&str; 5] = [
    "timestamp",
    "frame_index",
    "episode_index",
    "index",
    "task_index",
];

fn inspect_lerobot(dir: &Path, format: ExportFormat) -> Result<ExportInspect> {
    let info = lerobot::read_info(&dir.join(lerobot::INFO_FILE))?;
    let mut problems = Vec::new();
    let fps = info.fps.filter(|f| *f > 0.0);
    if fps.is_none() {
        problems.push("info.json: fps missing or not > 0".into());
    }
    let features: Vec<String> = info.features.keys().cloned().collect();
    check_features(&info, &mut problems);
    let v2 = format == ExportFormat::LerobotV21;
    let meta_files: &[&str] = if v2 {
        &[
            lerobot::EPISODES_JSONL_FILE,
            lerobot::TASKS_JSONL_FILE,
            lerobot::EPISODES_STATS_JSONL_FILE,
        ]
    } else {
        &[lerobot::TASKS_PARQUET_FILE, lerobot::STATS_FILE]
    };
    for m in meta_files {
        if !dir.join(m).is_file() {
            problems.push(format!("{m} is missing (lerobot would try the Hub)"));
        }
    }
    let tasks = if v2 {
        v21_tasks(dir)
    } else {
        v3_tasks(dir, &mut problems)
    };

    let files = data_files(dir);
    if files.is_empty() {
        problems.push("no data files under data/".into());
    }
    let data = scan_data(dir, &files, &info, v2, fps, &mut problems)?;
    if data.timestamp_problems > 0 {
        problems.push(format!(
            "{} timestamp step(s) differ from 1/fps by more than 1e-4 s (lerobot 0.3 refuses to load)",
            data.timestamp_problems
        ));
    }
    let declared_frames = info.total_frames.unwrap_or(0);
    if declared_frames != data.frames {
        problems.push(format!(
            "info.json total_frames {declared_frames}, data has {} rows",
            data.frames
        ));
    }
    let declared_episodes = info.total_episodes.unwrap_or(0);
    if declared_episodes != data.episode_lengths.len() as u64 {
        problems.push(format!(
            "info.json total_episodes {declared_episodes}, data has {}",
            data.episode_lengths.len()
        ));
    }
    if v2 {
        check_v21_episode_lengths(dir, &data.episode_lengths, &mut problems);
    }
    // Every declared video feature has its MP4 files.
    for (f, spec) in &info.features {
        if spec.dtype.as_deref() != Some("video") {
            continue;
        }
        let found = count_videos(&dir.join(lerobot::VIDEOS_DIR), f);
        if found == 0 {
            problems.push(format!(
                "video feature `{f}` has no .mp4 file under {}/",
                lerobot::VIDEOS_DIR
            ));
        }
    }
    // Statistics for every feature (LeRobot keeps none of language columns).
    if let Ok(stats) = lerobot::read_stats_keys(&dir.join(lerobot::STATS_FILE)) {
        for f in &features {
            let language = info.features[f].dtype.as_deref() == Some("language");
            if !language && !stats.contains(f) {
                problems.push(format!("{} has no entry for `{f}`", lerobot::STATS_FILE));
            }
        }
    }
    let splits = info
        .splits
        .iter()
        .flat_map(|s| s.iter())
        .map(|(k, v)| (k.to_string(), v.clone()))
        .collect();
    Ok(ExportInspect {
        path: dir.to_path_buf(),
        format,
        version: info.codebase_version.unwrap_or_default(),
        fps: fps.map(|f| f as u64),
        episodes: data.episode_lengths.len() as u64,
        frames: data.frames,
        tasks,
        splits,
        data_files: files.len(),
        bytes: data.bytes,
        features,
        problems,
    })
}

/// MP4 files of a camera under `videos/` in either layout (v3 `<key>/chunk-*/`, v2.1
/// `chunk-*/<key>/`).
fn count_videos(videos: &Path, key: &str) -> usize {
    let mp4s = |d: &Path| {
        std::fs::read_dir(d)
            .map(|it| {
                it.flatten()
                    .filter(|e| e.path().extension().is_some_and(|x| x == "mp4"))
                    .count()
            })
            .unwrap_or(0)
    };
    let chunks = |d: &Path| -> Vec<std::path::PathBuf> {
        std::fs::read_dir(d)
            .map(|it| it.flatten().map(|e| e.path()).collect())
            .unwrap_or_default()
    };
    let v3: usize = chunks(&videos.join(key)).iter().map(|c| mp4s(c)).sum();
    let v21: usize = chunks(videos).iter().map(|c| mp4s(&c.join(key))).sum();
    v3 + v21
}

/// The declared features: the required ones present, names LeRobot accepts.
fn check_features(info: &lerobot::Info, problems: &mut Vec<String>) {
    for required in REQUIRED_FEATURES {
        if !info.features.contains_key(required) {
            problems.push(format!(
                "info.json: required feature `{required}` is not declared"
            ));
        }
    }
    for (f, spec) in &info.features {
        if f.contains('/') {
            problems.push(format!("feature `{f}` contains `/`"));
        }
        let dtype = spec.dtype.as_deref().unwrap_or("");
        if f.contains("image") && dtype != "image" && dtype != "video" {
            problems.push(format!(
                "feature `{f}` has `image` in its name but dtype {dtype}: LeRobot expects (3,1,1) stats for it"
            ));
        }
    }
}

/// v2.1 tasks, from `tasks.jsonl` (lines that do not read are skipped).
fn v21_tasks(dir: &Path) -> Vec<String> {
    let Ok(text) = std::fs::read_to_string(dir.join(lerobot::TASKS_JSONL_FILE)) else {
        return Vec::new();
    };
    lerobot::jsonl_lines::<lerobot::TaskLine>(&text)
        .flatten()
        .map(|t| t.task.unwrap_or_default())
        .collect()
}

/// v3 tasks, from `tasks.parquet`'s pandas index column.
fn v3_tasks(dir: &Path, problems: &mut Vec<String>) -> Vec<String> {
    let mut tasks = Vec::new();
    let Ok(b) = open(&dir.join(lerobot::TASKS_PARQUET_FILE)) else {
        return tasks;
    };
    let index = b
        .schema()
        .metadata()
        .get(lerobot::PANDAS_METADATA_KEY)
        .and_then(|p| lerobot::PandasMeta::parse(p))
        .map(|p| p.index_columns());
    if index.as_ref().is_none_or(|i| i.is_empty()) {
        problems.push(
            "meta/tasks.parquet has no pandas index: lerobot returns task indices instead of strings"
                .into(),
        );
    }
    if let Some(col) = index.and_then(|i| i.first().cloned()) {
        if let Ok(reader) = b.build() {
            for batch in reader.flatten() {
                if let Some(a) = batch.column_by_name(&col) {
                    if let Some(s) = a.as_string_opt::<i32>() {
                        tasks.extend(s.iter().map(|t| t.unwrap_or("").to_string()));
                    }
                }
            }
        }
    }
    tasks
}

/// What the data files hold, read as LeRobot checks them at load.
#[derive(Default)]
struct DataScan {
    frames: u64,
    bytes: u64,
    /// Rows per `episode_index`.
    episode_lengths: BTreeMap<i64, u64>,
    /// Steps between frames of an episode that are off 1/fps by more than 1e-4 s.
    timestamp_problems: u64,
}

/// The row cursor across data files: the next expected `index`, and the last row's (episode,
/// frame, timestamp).
struct RowCursor {
    expected_index: i64,
    last: Option<(i64, i64, f64)>,
}

/// The data files: schema against the declared features, contiguous indices, the fps grid.
fn scan_data(
    dir: &Path,
    files: &[PathBuf],
    info: &lerobot::Info,
    v2: bool,
    fps: Option<f64>,
    problems: &mut Vec<String>,
) -> Result<DataScan> {
    let stored: BTreeSet<&str> = info
        .features
        .iter()
        .filter(|(_, v)| v.dtype.as_deref() != Some("video"))
        .map(|(k, _)| k.as_str())
        .collect();
    let mut scan = DataScan::default();
    let mut cursor = RowCursor {
        expected_index: 0,
        last: None,
    };
    for path in files {
        scan.bytes += std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
        let rel = path.strip_prefix(dir).unwrap_or(path).display().to_string();
        let builder = open(path)?;
        let columns: Vec<String> = builder
            .schema()
            .fields()
            .iter()
            .map(|f| f.name().clone())
            .collect();
        if columns.iter().map(String::as_str).collect::<BTreeSet<_>>() != stored {
            problems.push(format!(
                "{rel}: columns {columns:?} differ from the declared features (lerobot raises CastError)"
            ));
        }
        if v2 {
            match builder.schema().metadata().get(lerobot::HF_METADATA_KEY) {
                None => problems.push(format!("{rel}: no `huggingface` schema metadata (lerobot 0.3 needs it)")),
                Some(h) if h.contains("\"List\"") => problems.push(format!(
                    "{rel}: `huggingface` metadata uses datasets-4 `List`; datasets 3.6 cannot read it"
                )),
                _ => {}
            }
        }
        scan_rows(path, &rel, builder, fps, &mut scan, &mut cursor, problems)?;
    }
    Ok(scan)
}

/// The index columns of one data file, row by row.
fn scan_rows(
    path: &Path,
    rel: &str,
    builder: ParquetRecordBatchReaderBuilder<File>,
    fps: Option<f64>,
    scan: &mut DataScan,
    cursor: &mut RowCursor,
    problems: &mut Vec<String>,
) -> Result<()> {
    let wanted: Vec<usize> = ["timestamp", "frame_index", "episode_index", "index"]
        .iter()
        .filter_map(|c| builder.schema().index_of(c).ok())
        .collect();
    if wanted.len() < 4 {
        return Ok(());
    }
    let mask = ProjectionMask::roots(builder.parquet_schema(), wanted);
    let reader = builder
        .with_projection(mask)
        .build()
        .map_err(|e| Error::invalid(path, format!("reading Parquet: {e}")))?;
    for batch in reader {
        let batch = batch.map_err(|e| Error::invalid(path, format!("reading Parquet: {e}")))?;
        let col = |n: &str| batch.column_by_name(n);
        let ts: Vec<f64> = match col("timestamp") {
            Some(a) if a.data_type() == &arrow::datatypes::DataType::Float32 => a
                .as_primitive::<Float32Type>()
                .values()
                .iter()
                .map(|&v| f64::from(v))
                .collect(),
            Some(a) => a
                .as_primitive_opt::<Float64Type>()
                .map_or(Vec::new(), |p| p.values().to_vec()),
            None => Vec::new(),
        };
        let ints = |n: &str| -> Vec<i64> {
            col(n)
                .and_then(|a| a.as_primitive_opt::<Int64Type>())
                .map_or(Vec::new(), |p| p.values().to_vec())
        };
        let (fi, ei, ix) = (ints("frame_index"), ints("episode_index"), ints("index"));
        for row in 0..batch.num_rows() {
            let (Some(&f), Some(&e), Some(&i)) = (fi.get(row), ei.get(row), ix.get(row)) else {
                continue;
            };
            if i != cursor.expected_index {
                if problems.len() < 50 {
                    problems.push(format!(
                        "{rel}: index {i} at global row {} (indices must be contiguous)",
                        cursor.expected_index
                    ));
                }
                cursor.expected_index = i;
            }
            cursor.expected_index += 1;
            *scan.episode_lengths.entry(e).or_insert(0) += 1;
            let t = ts.get(row).copied().unwrap_or(f64::NAN);
            if let (Some((pe, pf, pt)), Some(fps)) = (cursor.last, fps) {
                if pe == e {
                    if f != pf + 1 {
                        problems.push(format!("{rel}: episode {e} frame {f} follows frame {pf}"));
                    }
                    if ((t - pt) - 1.0 / fps).abs() > 1e-4 {
                        scan.timestamp_problems += 1;
                    }
                } else if e != pe + 1 || f != 0 {
                    problems.push(format!(
                        "{rel}: episode {e} (frame {f}) follows episode {pe}: episodes must be contiguous from frame 0"
                    ));
                }
            }
            cursor.last = Some((e, f, t));
            scan.frames += 1;
        }
    }
    Ok(())
}

/// v2.1 `episodes.jsonl` lengths against the rows of each episode (lines that do not read are
/// skipped).
fn check_v21_episode_lengths(
    dir: &Path,
    episode_lengths: &BTreeMap<i64, u64>,
    problems: &mut Vec<String>,
) {
    let Ok(text) = std::fs::read_to_string(dir.join(lerobot::EPISODES_JSONL_FILE)) else {
        return;
    };
    for line in lerobot::jsonl_lines::<lerobot::EpisodeLine>(&text).flatten() {
        let (e, n) = (line.episode_index.unwrap_or(-1), line.length);
        if episode_lengths.get(&e).copied() != n {
            problems.push(format!(
                "episodes.jsonl: episode {e} length {n:?}, data has {:?}",
                episode_lengths.get(&e)
            ));
        }
    }
}

impl fmt::Display for ExportInspect {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{} export {} ({}): {} episodes, {} frames at {} fps, {} data files ({:.1} MB)",
            self.format,
            self.path.display(),
            self.version,
            self.episodes,
            self.frames,
            self.fps.map_or("?".into(), |v| v.to_string()),
            self.data_files,
            self.bytes as f64 / 1e6
        )?;
        let splits: Vec<String> = self
            .splits
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect();
        writeln!(f, "  splits: {}", splits.join(", "))?;
        writeln!(f, "  tasks: {}", self.tasks.join(", "))?;
        writeln!(f, "  features: {}", self.features.join(", "))?;
        crate::text::write_problems(f, &self.problems)
    }
}
