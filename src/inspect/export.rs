//! `inspect` on an export folder: gazeline training shards, or any LeRobot dataset (v2.x or
//! v3.x, gazeline's or not). Format and version come from the content; the checks are the
//! ones LeRobot applies at load (files present, schema = declared features, contiguous
//! indices, timestamps on the fps grid, statistics for every feature) and, for shards, the
//! sizes and hashes the manifest lists.

use std::collections::BTreeMap;
use std::fmt;
use std::fs::File;
use std::path::{Path, PathBuf};

use arrow::array::{Array, AsArray};
use arrow::datatypes::{Float32Type, Float64Type, Int64Type};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ProjectionMask;
use serde::Serialize;
use serde_json::Value;

use gazeline_base::error::{Error, IoContext, Result};
use gazeline_formats::export::{self, ExportFormat};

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

fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).at(path)?;
    serde_json::from_str(&text).map_err(|e| Error::parse(path, e.line() as u64, e.to_string()))
}

fn open(path: &Path) -> Result<ParquetRecordBatchReaderBuilder<File>> {
    let file = File::open(path).at(path)?;
    ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| Error::invalid(path, format!("not a readable Parquet file: {e}")))
}

fn inspect_shards(dir: &Path) -> Result<ExportInspect> {
    let manifest = read_json(&dir.join(export::shards::MANIFEST_FILE))?;
    let mut problems = Vec::new();
    let mut splits = BTreeMap::new();
    let (mut frames, mut episodes, mut bytes) = (0u64, 0u64, 0u64);
    let shards = manifest["shards"].as_array().cloned().unwrap_or_default();
    for s in &shards {
        let rel = s["path"].as_str().unwrap_or("");
        let path = dir.join(rel);
        let listed_eps = s["episodes"].as_array().map_or(0, |e| e.len());
        episodes += listed_eps as u64;
        let rows = s["rows"].as_u64().unwrap_or(0);
        frames += rows;
        bytes += s["bytes"].as_u64().unwrap_or(0);
        if !path.is_file() {
            problems.push(format!("shard {rel} is missing"));
            continue;
        }
        let (sha, size) = gazeline_formats::dataset::sha256_file(&path)?;
        if Some(size) != s["bytes"].as_u64() {
            problems.push(format!(
                "shard {rel}: {size} bytes, the manifest says {}",
                s["bytes"]
            ));
        }
        if Some(sha.as_str()) != s["sha256"].as_str() {
            problems.push(format!("shard {rel}: SHA-256 differs from the manifest"));
        }
        let meta = open(&path)?.metadata().clone();
        let file_rows = meta.file_metadata().num_rows() as u64;
        if file_rows != rows {
            problems.push(format!(
                "shard {rel}: {file_rows} rows, the manifest says {rows}"
            ));
        }
        if meta.num_row_groups() != listed_eps {
            problems.push(format!(
                "shard {rel}: {} row groups for {listed_eps} episodes (expected one per episode)",
                meta.num_row_groups()
            ));
        }
    }
    if let Some(obj) = manifest["splits"].as_object() {
        for (k, v) in obj {
            let n = v["episodes"].as_array().map_or(0, |e| e.len());
            splits.insert(k.clone(), format!("{n} episodes, {} frames", v["frames"]));
        }
    }
    let stats_path = dir.join(export::shards::STATS_FILE);
    if !stats_path.is_file() {
        problems.push("stats.json is missing".into());
    }
    Ok(ExportInspect {
        path: dir.to_path_buf(),
        format: ExportFormat::Shards,
        version: manifest["format"].as_str().unwrap_or("").to_string(),
        fps: manifest["fps"].as_u64(),
        episodes,
        frames,
        tasks: string_list(&manifest["subtask_names"]),
        splits,
        data_files: shards.len(),
        bytes,
        features: export::shards::shard_schema()
            .fields()
            .iter()
            .map(|f| f.name().clone())
            .collect(),
        problems,
    })
}

fn string_list(v: &Value) -> Vec<String> {
    v.as_array()
        .map(|a| {
            a.iter()
                .filter_map(|s| s.as_str().map(String::from))
                .collect()
        })
        .unwrap_or_default()
}

/// Parquet files under `dir/data`, sorted as LeRobot globs them.
fn data_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let Ok(chunks) = std::fs::read_dir(dir.join("data")) else {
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

fn inspect_lerobot(dir: &Path, format: ExportFormat) -> Result<ExportInspect> {
    let info_path = dir.join("meta/info.json");
    let info = read_json(&info_path)?;
    let mut problems = Vec::new();
    let version = info["codebase_version"].as_str().unwrap_or("").to_string();
    let fps = info["fps"].as_f64().filter(|f| *f > 0.0);
    if fps.is_none() {
        problems.push("info.json: fps missing or not > 0".into());
    }
    let features: Vec<String> = info["features"]
        .as_object()
        .map(|o| o.keys().cloned().collect())
        .unwrap_or_default();
    let stored: Vec<String> = info["features"]
        .as_object()
        .map(|o| {
            o.iter()
                .filter(|(_, v)| v["dtype"] != "video")
                .map(|(k, _)| k.clone())
                .collect()
        })
        .unwrap_or_default();
    for required in [
        "timestamp",
        "frame_index",
        "episode_index",
        "index",
        "task_index",
    ] {
        if !features.iter().any(|f| f == required) {
            problems.push(format!(
                "info.json: required feature `{required}` is not declared"
            ));
        }
    }
    for f in &features {
        if f.contains('/') {
            problems.push(format!("feature `{f}` contains `/`"));
        }
        let dtype = info["features"][f]["dtype"].as_str().unwrap_or("");
        if f.contains("image") && dtype != "image" && dtype != "video" {
            problems.push(format!(
                "feature `{f}` has `image` in its name but dtype {dtype}: LeRobot expects (3,1,1) stats for it"
            ));
        }
    }
    let v2 = format == ExportFormat::LerobotV21;
    let meta_files: &[&str] = if v2 {
        &[
            "meta/episodes.jsonl",
            "meta/tasks.jsonl",
            "meta/episodes_stats.jsonl",
        ]
    } else {
        &["meta/tasks.parquet", "meta/stats.json"]
    };
    for m in meta_files {
        if !dir.join(m).is_file() {
            problems.push(format!("{m} is missing (lerobot would try the Hub)"));
        }
    }

    // Tasks.
    let mut tasks = Vec::new();
    if v2 {
        if let Ok(text) = std::fs::read_to_string(dir.join("meta/tasks.jsonl")) {
            for line in text.lines().filter(|l| !l.trim().is_empty()) {
                if let Ok(v) = serde_json::from_str::<Value>(line) {
                    tasks.push(v["task"].as_str().unwrap_or("").to_string());
                }
            }
        }
    } else if let Ok(b) = open(&dir.join("meta/tasks.parquet")) {
        let pandas = b
            .schema()
            .metadata()
            .get("pandas")
            .and_then(|p| serde_json::from_str::<Value>(p).ok());
        let index = pandas.as_ref().map(|p| string_list(&p["index_columns"]));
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
    }

    // Data: schema against the features, contiguous indices, the fps grid.
    let files = data_files(dir);
    if files.is_empty() {
        problems.push("no data files under data/".into());
    }
    let (mut frames, mut bytes) = (0u64, 0u64);
    let mut expected_index = 0i64;
    let mut episode_lengths: BTreeMap<i64, u64> = BTreeMap::new();
    let mut last: Option<(i64, i64, f64)> = None; // (episode, frame, timestamp)
    let mut timestamp_problems = 0u64;
    for path in &files {
        bytes += std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
        let rel = path.strip_prefix(dir).unwrap_or(path).display().to_string();
        let builder = open(path)?;
        let columns: Vec<String> = builder
            .schema()
            .fields()
            .iter()
            .map(|f| f.name().clone())
            .collect();
        if columns.iter().collect::<std::collections::BTreeSet<_>>()
            != stored.iter().collect::<std::collections::BTreeSet<_>>()
        {
            problems.push(format!(
                "{rel}: columns {columns:?} differ from the declared features (lerobot raises CastError)"
            ));
        }
        if v2 {
            let hf = builder.schema().metadata().get("huggingface");
            match hf {
                None => problems.push(format!("{rel}: no `huggingface` schema metadata (lerobot 0.3 needs it)")),
                Some(h) if h.contains("\"List\"") => problems.push(format!(
                    "{rel}: `huggingface` metadata uses datasets-4 `List`; datasets 3.6 cannot read it"
                )),
                _ => {}
            }
        }
        let wanted: Vec<usize> = ["timestamp", "frame_index", "episode_index", "index"]
            .iter()
            .filter_map(|c| builder.schema().index_of(c).ok())
            .collect();
        if wanted.len() < 4 {
            continue;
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
                if i != expected_index {
                    if problems.len() < 50 {
                        problems.push(format!(
                            "{rel}: index {i} at global row {expected_index} (indices must be contiguous)"
                        ));
                    }
                    expected_index = i;
                }
                expected_index += 1;
                *episode_lengths.entry(e).or_insert(0) += 1;
                let t = ts.get(row).copied().unwrap_or(f64::NAN);
                if let (Some((pe, pf, pt)), Some(fps)) = (last, fps) {
                    if pe == e {
                        if f != pf + 1 {
                            problems
                                .push(format!("{rel}: episode {e} frame {f} follows frame {pf}"));
                        }
                        if ((t - pt) - 1.0 / fps).abs() > 1e-4 {
                            timestamp_problems += 1;
                        }
                    } else if e != pe + 1 || f != 0 {
                        problems.push(format!(
                            "{rel}: episode {e} (frame {f}) follows episode {pe}: episodes must be contiguous from frame 0"
                        ));
                    }
                }
                last = Some((e, f, t));
                frames += 1;
            }
        }
    }
    if timestamp_problems > 0 {
        problems.push(format!(
            "{timestamp_problems} timestamp step(s) differ from 1/fps by more than 1e-4 s (lerobot 0.3 refuses to load)"
        ));
    }
    let declared_frames = info["total_frames"].as_u64().unwrap_or(0);
    if declared_frames != frames {
        problems.push(format!(
            "info.json total_frames {declared_frames}, data has {frames} rows"
        ));
    }
    let declared_episodes = info["total_episodes"].as_u64().unwrap_or(0);
    if declared_episodes != episode_lengths.len() as u64 {
        problems.push(format!(
            "info.json total_episodes {declared_episodes}, data has {}",
            episode_lengths.len()
        ));
    }
    // Episode lengths against the metadata.
    if v2 {
        if let Ok(text) = std::fs::read_to_string(dir.join("meta/episodes.jsonl")) {
            for line in text.lines().filter(|l| !l.trim().is_empty()) {
                let Ok(v) = serde_json::from_str::<Value>(line) else {
                    continue;
                };
                let (e, n) = (
                    v["episode_index"].as_i64().unwrap_or(-1),
                    v["length"].as_u64(),
                );
                if episode_lengths.get(&e).copied() != n {
                    problems.push(format!(
                        "episodes.jsonl: episode {e} length {n:?}, data has {:?}",
                        episode_lengths.get(&e)
                    ));
                }
            }
        }
    }
    // Statistics for every feature.
    let stats_path = dir.join("meta/stats.json");
    if let Ok(stats) = read_json(&stats_path) {
        for f in &features {
            if stats.get(f).is_none() {
                problems.push(format!("meta/stats.json has no entry for `{f}`"));
            }
        }
    }
    let mut splits = BTreeMap::new();
    if let Some(obj) = info["splits"].as_object() {
        for (k, v) in obj {
            splits.insert(k.clone(), v.as_str().unwrap_or("").to_string());
        }
    }
    Ok(ExportInspect {
        path: dir.to_path_buf(),
        format,
        version,
        fps: fps.map(|f| f as u64),
        episodes: episode_lengths.len() as u64,
        frames,
        tasks,
        splits,
        data_files: files.len(),
        bytes,
        features,
        problems,
    })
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
        super::write_problems(f, &self.problems)
    }
}
