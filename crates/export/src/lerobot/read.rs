//! Reading back: the parts of a LeRobot dataset's metadata that `verify` and `inspect` check,
//! from any LeRobot dataset (gazeline's or not): unknown keys are ignored, absent ones `None`.
//! Its own file because it is public and serves the callers outside, not the writer.

use std::collections::BTreeMap;
use std::path::Path;

use serde::de::IgnoredAny;
use serde::Deserialize;

use crate::{read_json, Ordered};
use gazeline_base::error::Result;

/// `meta/info.json`, as far as gazeline reads it back.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Info {
    pub codebase_version: Option<String>,
    pub fps: Option<f64>,
    pub total_episodes: Option<u64>,
    pub total_frames: Option<u64>,
    /// Split name -> `"start:end"` episode range, in file order.
    pub splits: Option<Ordered<String>>,
    /// By name (sorted).
    #[serde(default)]
    pub features: BTreeMap<String, InfoFeature>,
}

/// One feature of `info.json`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct InfoFeature {
    /// `image`, `video`, `float32`, ...
    pub dtype: Option<String>,
}

/// Read `meta/info.json` (the path of the file).
pub fn read_info(path: &Path) -> Result<Info> {
    read_json(path, "a LeRobot meta/info.json")
}

/// Only `codebase_version` of `info.json`, `None` when it does not read: how a LeRobot folder
/// is recognised, even with an `info.json` damaged elsewhere.
pub(crate) fn read_codebase_version(path: &Path) -> Option<String> {
    #[derive(Deserialize)]
    struct VersionOnly {
        codebase_version: String,
    }
    let text = std::fs::read_to_string(path).ok()?;
    serde_json::from_str::<VersionOnly>(&text)
        .ok()
        .map(|v| v.codebase_version)
}

/// The feature names `meta/stats.json` has entries for.
pub fn read_stats_keys(path: &Path) -> Result<std::collections::BTreeSet<String>> {
    let stats: BTreeMap<String, IgnoredAny> = read_json(path, "a LeRobot meta/stats.json")?;
    Ok(stats.into_keys().collect())
}

/// One line of v2.1 `meta/tasks.jsonl`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct TaskLine {
    pub task: Option<String>,
}

/// One line of v2.1 `meta/episodes.jsonl`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct EpisodeLine {
    pub episode_index: Option<i64>,
    pub length: Option<u64>,
}

/// The non-blank lines of a `.jsonl` file's text, each read as `T` (or why not).
pub fn jsonl_lines<'a, T: serde::de::DeserializeOwned + 'a>(
    text: &'a str,
) -> impl Iterator<Item = serde_json::Result<T>> + 'a {
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(serde_json::from_str)
}

/// The [`PANDAS_METADATA_KEY`](super::PANDAS_METADATA_KEY) schema metadata of v3
/// `tasks.parquet`, as far as gazeline reads it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct PandasMeta {
    #[serde(default)]
    index_columns: Vec<IndexColumn>,
}

/// pandas names an index column by its name, or describes a range index with an object.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
enum IndexColumn {
    Name(String),
    Other(IgnoredAny),
}

impl PandasMeta {
    /// Parse the metadata's JSON text; `None` when it is not the pandas metadata object.
    pub fn parse(text: &str) -> Option<PandasMeta> {
        serde_json::from_str(text).ok()
    }

    /// The columns that make the DataFrame index, by name.
    pub fn index_columns(&self) -> Vec<String> {
        self.index_columns
            .iter()
            .filter_map(|c| match c {
                IndexColumn::Name(n) => Some(n.clone()),
                IndexColumn::Other(_) => None,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lerobot::layout::INFO_FILE;
    use crate::write_json;
    use serde_json::json;

    #[test]
    fn info_reads_back_what_the_writer_declares() {
        let tmp = tempfile::tempdir().unwrap();
        let mut splits = Ordered::default();
        splits.push("train", json!("0:2"));
        splits.push("val", json!("2:3"));
        let mut features = Ordered::default();
        features.push(
            "timestamp",
            json!({"dtype": "float32", "shape": [1], "names": null}),
        );
        features.push(
            "observation.images.left",
            json!({"dtype": "image", "shape": [2, 2, 3]}),
        );
        let mut info = Ordered::default();
        info.push("codebase_version", json!("v3.0"));
        info.push("total_episodes", json!(3));
        info.push("total_frames", json!(30));
        info.push("fps", json!(5));
        info.push("splits", json!(splits));
        info.push("features", json!(features));
        write_json(tmp.path(), INFO_FILE, &info).unwrap();
        let path = tmp.path().join(INFO_FILE);
        let read = read_info(&path).unwrap();
        assert_eq!(read.codebase_version.as_deref(), Some("v3.0"));
        assert_eq!(
            (read.total_episodes, read.total_frames, read.fps),
            (Some(3), Some(30), Some(5.0))
        );
        let ranges: Vec<(&str, &str)> = read
            .splits
            .as_ref()
            .unwrap()
            .iter()
            .map(|(k, v)| (k, v.as_str()))
            .collect();
        assert_eq!(ranges, [("train", "0:2"), ("val", "2:3")]);
        // By name, sorted.
        let names: Vec<&str> = read.features.keys().map(String::as_str).collect();
        assert_eq!(names, ["observation.images.left", "timestamp"]);
        assert_eq!(read.features["timestamp"].dtype.as_deref(), Some("float32"));
        assert_eq!(read_codebase_version(&path).as_deref(), Some("v3.0"));
    }

    #[test]
    fn malformed_metadata_names_the_file() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("info.json");
        std::fs::write(
            &path,
            "{\n  \"codebase_version\": \"v2.1\",\n  \"total_frames\": \"many\"\n}\n",
        )
        .unwrap();
        let err = read_info(&path).unwrap_err().to_string();
        assert!(err.starts_with(&format!("{}:3:", path.display())), "{err}");
        assert!(err.contains("expected a LeRobot meta/info.json"), "{err}");
        // The version alone still reads: the folder is recognised.
        assert_eq!(read_codebase_version(&path).as_deref(), Some("v2.1"));

        let stats = tmp.path().join("stats.json");
        std::fs::write(&stats, "[1, 2]\n").unwrap();
        let err = read_stats_keys(&stats).unwrap_err().to_string();
        assert!(err.starts_with(&format!("{}:1:", stats.display())), "{err}");
        std::fs::write(&stats, "{\"action\": {\"min\": [0]}, \"index\": 3}\n").unwrap();
        let keys: Vec<String> = read_stats_keys(&stats).unwrap().into_iter().collect();
        assert_eq!(keys, ["action", "index"]);
    }

    #[test]
    fn line_files_and_pandas_metadata() {
        let text = "{\"episode_index\": 0, \"length\": 7}\n\n{\"episode_index\": 1}\nnot json\n";
        let lines: Vec<serde_json::Result<EpisodeLine>> = jsonl_lines(text).collect();
        assert_eq!(lines.len(), 3);
        let first = lines[0].as_ref().unwrap();
        assert_eq!((first.episode_index, first.length), (Some(0), Some(7)));
        assert_eq!(lines[1].as_ref().unwrap().length, None);
        assert!(lines[2].is_err());

        let pandas = PandasMeta::parse(
            "{\"index_columns\": [{\"kind\": \"range\"}, \"task\"], \"columns\": []}",
        )
        .unwrap();
        assert_eq!(pandas.index_columns(), ["task"]);
        assert!(PandasMeta::parse("{}").unwrap().index_columns().is_empty());
        assert_eq!(PandasMeta::parse("{\"index_columns\": 3}"), None);
    }
}
