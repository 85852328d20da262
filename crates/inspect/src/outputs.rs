//! `inspect` on what gazeline writes: an MCAP episode and a dataset folder.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::Serialize;

use gazeline_base::error::Result;
use gazeline_formats::dataset::{self, Split};
use gazeline_formats::mcap as mcap_writer;
use gazeline_formats::mcap::records::{self, McapSummary};

/// An MCAP file: channels with their counts and rates, metadata, attachments, problems.
#[derive(Debug, Clone, Serialize)]
pub struct McapInspect {
    #[serde(flatten)]
    pub summary: McapSummary,
    /// Seconds between the first and the last message.
    pub duration_s: f64,
    pub problems: Vec<String>,
}

pub fn inspect_mcap(path: &Path) -> Result<McapInspect> {
    let summary = records::summarize(path)?;
    let duration_s = summary
        .log_time_range_ns
        .map(|(a, b)| (b - a) as f64 * 1e-9)
        .unwrap_or(0.0);
    let mut problems = Vec::new();
    if !summary.has_summary_section {
        problems.push(
            "no summary section: the file was not finished (a crashed writer?); readers must scan it"
                .to_string(),
        );
    }
    if !summary.log_time_ordered {
        problems.push("messages are not in log-time order".to_string());
    }
    if summary.profile == "ros2" {
        for c in &summary.channels {
            if c.message_encoding != "cdr" {
                problems.push(format!(
                    "channel {} has message encoding {:?}; the ros2 profile expects cdr",
                    c.topic, c.message_encoding
                ));
            }
            if c.schema_name.is_empty() {
                problems.push(format!("channel {} has no schema", c.topic));
            }
        }
    }
    if summary.metadata(mcap_writer::METADATA_EPISODE).is_some() {
        for topic in [
            mcap_writer::TOPIC_IMAGE_LEFT,
            mcap_writer::TOPIC_JOINT_STATES,
            mcap_writer::TOPIC_GAZE_RAW,
            mcap_writer::TOPIC_STATE,
        ] {
            if summary.channel(topic).is_none_or(|c| c.message_count == 0) {
                problems.push(format!("gazeline episode without messages on {topic}"));
            }
        }
    }
    Ok(McapInspect {
        summary,
        duration_s,
        problems,
    })
}

impl fmt::Display for McapInspect {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = &self.summary;
        writeln!(
            f,
            "MCAP {} (profile {:?}, written by {:?}): {} messages over {:.2} s",
            s.path.display(),
            s.profile,
            s.library,
            s.message_count,
            self.duration_s
        )?;
        writeln!(
            f,
            "  {:<34} {:<40} {:>8} {:>9}",
            "topic", "schema", "messages", "rate"
        )?;
        for c in &s.channels {
            let rate = if self.duration_s > 0.0 && c.message_count > 1 {
                format!("{:.1} Hz", (c.message_count - 1) as f64 / self.duration_s)
            } else {
                "-".into()
            };
            writeln!(
                f,
                "  {:<34} {:<40} {:>8} {:>9}",
                c.topic, c.schema_name, c.message_count, rate
            )?;
        }
        for (name, kv) in &s.metadata {
            let keys: Vec<&str> = kv.keys().map(String::as_str).collect();
            writeln!(f, "  metadata {name}: {}", keys.join(", "))?;
        }
        for a in &s.attachments {
            writeln!(f, "  attachment {} ({})", a.name, a.media_type)?;
        }
        if let Some(ep) = s.metadata(mcap_writer::METADATA_EPISODE) {
            for key in ["id", "split", "fps", "frames", "subtasks"] {
                if let Some(v) = ep.get(key) {
                    writeln!(f, "  episode {key}: {v}")?;
                }
            }
        }
        crate::text::write_problems(f, &self.problems)
    }
}

/// A dataset folder: episodes, frames, split counts, subtask boundaries, problems.
#[derive(Debug, Clone, Serialize)]
pub struct DatasetInspect {
    pub path: PathBuf,
    pub task: String,
    pub fps: u32,
    pub episodes: usize,
    pub frames: u64,
    pub duration_s: f64,
    /// train / val / unassigned -> episodes.
    pub split_counts: BTreeMap<String, usize>,
    /// Episode id -> subtask -> start frame.
    pub subtask_starts: BTreeMap<String, BTreeMap<String, u32>>,
    pub problems: Vec<String>,
}

pub fn inspect_dataset(dir: &Path) -> Result<DatasetInspect> {
    let manifest = dataset::load_manifest(dir)?;
    let mut problems = Vec::new();
    let mut split_counts = BTreeMap::new();
    let mut subtask_starts = BTreeMap::new();
    for e in &manifest.episodes {
        let side = match e.split {
            Some(Split::Train) => "train",
            Some(Split::Val) => "val",
            None => "unassigned",
        };
        *split_counts.entry(side.to_string()).or_insert(0) += 1;
        if e.subtasks.is_empty() {
            problems.push(format!(
                "episode {}: no subtask boundaries (see its report: {})",
                e.id, e.report
            ));
        }
        subtask_starts.insert(
            e.id.clone(),
            e.subtasks
                .iter()
                .map(|b| (b.subtask.clone(), b.start_frame))
                .collect(),
        );
        for (what, rel) in [
            ("MCAP", &e.mcap),
            ("Parquet", &e.parquet),
            ("report", &e.report),
        ] {
            if !dir.join(rel).is_file() {
                problems.push(format!("episode {}: {what} file {rel} is missing", e.id));
            }
        }
    }
    if split_counts.contains_key("unassigned") {
        problems.push(format!(
            "some episodes have no split side: run `gazeline split {}`",
            dir.display()
        ));
    }
    // Episode entries that dataset.json does not list (merged shard folders).
    if let Ok(entries) = dataset::load_episode_entries(dir) {
        let listed: std::collections::BTreeSet<&str> =
            manifest.episodes.iter().map(|e| e.id.as_str()).collect();
        let extra: Vec<String> = entries
            .iter()
            .filter(|e| !listed.contains(e.id.as_str()))
            .map(|e| e.id.clone())
            .collect();
        if !extra.is_empty() {
            problems.push(format!(
                "{} episode(s) not in dataset.json ({}): run `gazeline split {}` to rebuild it",
                extra.len(),
                extra.join(", "),
                dir.display()
            ));
        }
    }
    let frames: u64 = manifest.episodes.iter().map(|e| e.frames as u64).sum();
    Ok(DatasetInspect {
        path: dir.to_path_buf(),
        task: manifest.task.clone(),
        fps: manifest.fps,
        episodes: manifest.episodes.len(),
        frames,
        duration_s: frames as f64 / manifest.fps.max(1) as f64,
        split_counts,
        subtask_starts,
        problems,
    })
}

impl fmt::Display for DatasetInspect {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "dataset {} (task {}, {} fps): {} episodes, {} frames ({:.1} s)",
            self.path.display(),
            self.task,
            self.fps,
            self.episodes,
            self.frames,
            self.duration_s
        )?;
        let counts: Vec<String> = self
            .split_counts
            .iter()
            .map(|(k, v)| format!("{v} {k}"))
            .collect();
        writeln!(f, "  split: {}", counts.join(", "))?;
        for (id, starts) in self.subtask_starts.iter().take(10) {
            let s: Vec<String> = starts.iter().map(|(k, v)| format!("{k}@{v}")).collect();
            writeln!(f, "  {id}: {}", s.join(" "))?;
        }
        if self.subtask_starts.len() > 10 {
            writeln!(
                f,
                "  ... {} more episodes (--json for all)",
                self.subtask_starts.len() - 10
            )?;
        }
        crate::text::write_problems(f, &self.problems)
    }
}
