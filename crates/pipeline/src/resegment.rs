//! `gazeline segment`: segment the episodes of a dataset again from the gripper signal in each
//! MCAP (the algorithm is [`crate::segment`]), with manual starts from an overrides file, and
//! rewrite only the files whose labels changed.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use crate::report::EpisodeReport;
use crate::segment::{apply_boundaries, segment_episode, ManualStarts, Overrides, TaskDef};
use gazeline_base::error::{Error, Result};
use gazeline_session::episode::{BoundarySource, Episode, SubtaskBoundary};
/// Where the subtask starts of an episode came from in a `gazeline segment` run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StartsFrom {
    /// The overrides file's entry for the episode.
    Overrides,
    /// The episode's existing manual boundaries (from `annotations.toml` or an earlier override).
    KeptManual,
    /// Gripper events read back from the episode MCAP.
    Events,
}

/// What `gazeline segment` did to one episode.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeSegmentOutcome {
    pub id: String,
    pub starts_from: StartsFrom,
    /// The boundaries now in the episode's files (empty when the events did not fit).
    pub boundaries: Vec<SubtaskBoundary>,
    pub warning: Option<String>,
    /// The subtask labels changed: the Parquet, the MCAP, the entry and the report were
    /// rewritten. (An unchanged episode keeps its files byte for byte.)
    pub changed: bool,
    /// Files rewritten, relative to the dataset folder.
    pub rewritten: Vec<String>,
}

/// The result of `gazeline segment` over a dataset.
#[derive(Debug, Default)]
pub struct SegmentSummary {
    pub dataset: std::path::PathBuf,
    /// The task file given with `--task`, else `None` (each episode's built-in task).
    pub task_file: Option<std::path::PathBuf>,
    /// Sorted by id.
    pub episodes: Vec<EpisodeSegmentOutcome>,
    /// (episode id or file, error): episodes that could not be segmented, overrides for
    /// episodes the dataset does not have.
    pub failures: Vec<(String, Error)>,
}

/// `gazeline segment DATASET [--task FILE] [--overrides FILE]`: segment every episode again
/// from the gripper signal in its MCAP, with manual starts from `overrides` (which win) or the
/// episode's own manual boundaries, and rewrite the files whose labels changed (Parquet, MCAP
/// via [`gazeline_formats::mcap::relabel`], entry, the `segmentation` of the report), then
/// `dataset.json`. One bad episode does not stop the others: it is listed in `failures`.
pub fn run(
    dataset_dir: &Path,
    task: Option<&Path>,
    overrides: Option<&Path>,
) -> Result<SegmentSummary> {
    run_with_progress(dataset_dir, task, overrides, false)
}

/// [`run`], with a progress bar when `progress`.
pub fn run_with_progress(
    dataset_dir: &Path,
    task: Option<&Path>,
    overrides: Option<&Path>,
    progress: bool,
) -> Result<SegmentSummary> {
    use rayon::prelude::*;

    let task_def = task.map(TaskDef::load).transpose()?;
    let overrides_def = overrides
        .map(Overrides::load)
        .transpose()?
        .unwrap_or_default();
    let entries = gazeline_formats::dataset::load_episode_entries(dataset_dir)?;
    let mut summary = SegmentSummary {
        dataset: dataset_dir.to_path_buf(),
        task_file: task.map(Path::to_path_buf),
        ..Default::default()
    };
    if let Some(path) = overrides {
        for id in overrides_def.episodes.keys() {
            if !entries.iter().any(|e| &e.id == id) {
                summary.failures.push((
                    path.display().to_string(),
                    Error::invalid(
                        path,
                        format!("[episodes.{id}]: the dataset has no episode {id:?}"),
                    ),
                ));
            }
        }
    }
    let bar = gazeline_base::progress::bar(entries.len() as u64, "segment", progress);
    let results: Vec<(String, Result<EpisodeSegmentOutcome>)> = entries
        .par_iter()
        .map(|entry| {
            let manual = overrides_def.episodes.get(&entry.id);
            let r = resegment_episode(dataset_dir, entry, task_def.as_ref(), manual);
            bar.inc(1);
            (entry.id.clone(), r)
        })
        .collect();
    bar.finish_and_clear();
    for (id, r) in results {
        match r {
            Ok(o) => summary.episodes.push(o),
            Err(e) => summary.failures.push((id, e)),
        }
    }
    summary.episodes.sort_by(|a, b| a.id.cmp(&b.id));
    if summary.episodes.iter().any(|e| e.changed) {
        let settings = gazeline_formats::dataset::load_manifest(dataset_dir)
            .map(|m| m.split)
            .unwrap_or_default();
        gazeline_formats::dataset::rebuild_manifest(dataset_dir, &settings)?;
    }
    Ok(summary)
}

/// The one-screen summary printed at the end of `gazeline segment`.
pub fn render_summary(s: &SegmentSummary) -> String {
    use std::fmt::Write;
    let mut o = String::new();
    let count =
        |f: &dyn Fn(&EpisodeSegmentOutcome) -> bool| s.episodes.iter().filter(|e| f(e)).count();
    let _ = writeln!(o, "dataset  {}", s.dataset.display());
    let _ = writeln!(
        o,
        "task     {}",
        match &s.task_file {
            Some(p) => p.display().to_string(),
            None => "each episode's own (built in)".to_string(),
        }
    );
    let _ = writeln!(
        o,
        "episodes {} segmented: {} relabelled, {} unchanged; {} failed",
        s.episodes.len(),
        count(&|e| e.changed),
        count(&|e| !e.changed),
        s.failures.len()
    );
    let _ = writeln!(
        o,
        "starts   {} from gripper events, {} from overrides, {} kept manual, {} without boundaries",
        count(&|e| e.starts_from == StartsFrom::Events && !e.boundaries.is_empty()),
        count(&|e| e.starts_from == StartsFrom::Overrides && !e.boundaries.is_empty()),
        count(&|e| e.starts_from == StartsFrom::KeptManual && !e.boundaries.is_empty()),
        count(&|e| e.boundaries.is_empty())
    );
    for e in s.episodes.iter().filter(|e| e.changed) {
        let starts: Vec<String> = e
            .boundaries
            .iter()
            .map(|b| format!("{}@{}", b.subtask, b.start_frame))
            .collect();
        let _ = writeln!(o, "relabel  {}: [{}]", e.id, starts.join(", "));
    }
    for e in &s.episodes {
        if let Some(w) = &e.warning {
            let _ = writeln!(o, "warning  {}: {w}", e.id);
        }
    }
    for (what, err) in &s.failures {
        let _ = writeln!(o, "FAILED   {what}: {err}");
    }
    o
}

/// The gripper closure signal `(t_session_s, closure)` of an episode MCAP: the gripper's own
/// stream (`/robot/gripper_raw`, `[raw, closure]`) when the session had a gripper file, else the
/// `gripper` joint of `/robot/joint_states`; the same samples ingest segmented from.
pub fn closure_signal_from_mcap(mcap_path: &Path) -> Result<Vec<(f64, f64)>> {
    use gazeline_formats::mcap::{
        read_episode_metadata, GRIPPER_JOINT_NAME, TOPIC_GRIPPER_RAW, TOPIC_JOINT_STATES,
    };
    use gazeline_formats::ros2::msgs::{Float64MultiArray, JointState};
    let meta = read_episode_metadata(mcap_path)?;
    let t_origin_s: f64 = meta
        .get("t_origin_s")
        .and_then(|t| t.parse().ok())
        .ok_or_else(|| {
            Error::invalid(
                mcap_path,
                "`episode` metadata has no numeric `t_origin_s` (session time of log time 0)",
            )
        })?;
    let t_session = |log_time_ns: u64| log_time_ns as f64 * 1e-9 + t_origin_s;
    let messages = gazeline_formats::mcap::records::read_messages(
        mcap_path,
        &[TOPIC_GRIPPER_RAW, TOPIC_JOINT_STATES],
    )?;
    let own_file = messages.iter().any(|m| m.topic == TOPIC_GRIPPER_RAW);
    let mut signal = Vec::new();
    for m in &messages {
        if own_file && m.topic == TOPIC_GRIPPER_RAW {
            let a: Float64MultiArray = m
                .decode()
                .map_err(|e| Error::invalid(mcap_path, e.to_string()))?;
            if let Some(&closure) = a.data.get(1) {
                signal.push((t_session(m.log_time_ns), closure));
            }
        } else if !own_file && m.topic == TOPIC_JOINT_STATES {
            let js: JointState = m
                .decode()
                .map_err(|e| Error::invalid(mcap_path, e.to_string()))?;
            let closure = js
                .name
                .iter()
                .position(|n| n == GRIPPER_JOINT_NAME)
                .and_then(|k| js.position.get(k));
            if let Some(&closure) = closure {
                signal.push((t_session(m.log_time_ns), closure));
            }
        }
    }
    Ok(signal)
}

/// The task an episode is segmented with when `--task` is not given: the built-in of its
/// task name, else `<task>.task.toml` in the session folder named by its report (as ingest).
fn default_task(
    dataset_dir: &Path,
    entry: &gazeline_formats::dataset::EpisodeEntry,
    task: &str,
) -> Result<TaskDef> {
    if let Some(t) = TaskDef::builtin(task) {
        return Ok(t);
    }
    let session_dir = EpisodeReport::read(&dataset_dir.join(&entry.report))
        .ok()
        .map(|r| r.session_dir);
    match session_dir.map(|d| d.join(TaskDef::file_name(task))) {
        Some(path) if path.is_file() => TaskDef::load(&path),
        _ => Err(Error::Usage(format!(
            "episode {:?}: task {task:?} is not built in and its session's {} is not at hand; pass --task FILE",
            entry.id,
            TaskDef::file_name(task)
        ))),
    }
}

fn resegment_episode(
    dataset_dir: &Path,
    entry: &gazeline_formats::dataset::EpisodeEntry,
    task: Option<&TaskDef>,
    overrides: Option<&ManualStarts>,
) -> Result<EpisodeSegmentOutcome> {
    use gazeline_formats::frame_table;

    let parquet_path = dataset_dir.join(&entry.parquet);
    let mcap_path = dataset_dir.join(&entry.mcap);
    let report_path = dataset_dir.join(&entry.report);
    // The labels only, first: an unchanged episode never loads its images.
    let old =
        frame_table::read_episode_with(&parquet_path, frame_table::Images::Skip)?.into_episode();
    let task = match task {
        Some(t) => t.clone(),
        None => default_task(dataset_dir, entry, &old.task)?,
    };
    let kept_manual = kept_manual_starts(&old);
    let overrides = overrides.filter(|m| !m.start_s.is_empty() || !m.start_frame.is_empty());
    let (manual, starts_from) = match (overrides, &kept_manual) {
        (Some(m), _) => (Some(m), StartsFrom::Overrides),
        (None, Some(m)) => (Some(m), StartsFrom::KeptManual),
        (None, None) => (None, StartsFrom::Events),
    };
    let signal = closure_signal_from_mcap(&mcap_path)?;
    let mut relabelled = old.clone();
    let seg = segment_episode(&mut relabelled, &task, &signal, manual);
    if let Some(w) = &seg.warning {
        tracing::warn!("{}: {w}", old.id);
    }

    let report = match EpisodeReport::read(&report_path) {
        Ok(r) => Some(r),
        Err(Error::Io { source, .. }) if source.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => return Err(e),
    };
    let old_warning = report.as_ref().and_then(|r| r.segmentation.warning.clone());
    let labels = |e: &Episode| {
        (
            e.subtask_names.clone(),
            e.subtasks.clone(),
            e.frames.iter().map(|f| f.subtask_index).collect::<Vec<_>>(),
        )
    };
    let changed = labels(&old) != labels(&relabelled) || old_warning != seg.warning;

    let mut rewritten = Vec::new();
    if changed {
        rewrite_frame_table(&parquet_path, &relabelled)?;
        rewritten.push(entry.parquet.clone());
    }
    // The MCAP also follows when only it is behind (an interrupted earlier run).
    let behind = mcap_behind(&mcap_path, &relabelled, entry)?;
    if changed || behind {
        gazeline_formats::mcap::relabel(&mcap_path, &relabelled, entry.split)?;
        rewritten.push(entry.mcap.clone());
    }
    if entry.subtasks != relabelled.subtasks {
        let mut e = entry.clone();
        e.subtasks = relabelled.subtasks.clone();
        gazeline_formats::dataset::write_episode_entry(dataset_dir, &e)?;
        rewritten.push(gazeline_formats::dataset::entry_rel_path(&e.id));
    }
    if let (true, Some(mut report)) = (changed, report) {
        // Only the segmentation changes; the rest is written back as it was read.
        report.segmentation = seg.clone();
        report.write(&report_path)?;
        rewritten.push(entry.report.clone());
    }
    Ok(EpisodeSegmentOutcome {
        id: old.id,
        starts_from,
        boundaries: relabelled.subtasks,
        warning: seg.warning,
        changed,
        rewritten,
    })
}

/// The episode's manual boundaries as starts by frame, when it has some (they are kept).
fn kept_manual_starts(episode: &Episode) -> Option<ManualStarts> {
    let manual = || {
        episode
            .subtasks
            .iter()
            .filter(|b| b.source == BoundarySource::Manual)
    };
    manual().next().is_some().then(|| ManualStarts {
        start_s: BTreeMap::new(),
        start_frame: manual()
            .map(|b| (b.subtask.clone(), b.start_frame))
            .collect(),
    })
}

/// Write the frame table again, images included, with the relabelled subtasks.
fn rewrite_frame_table(parquet_path: &Path, relabelled: &Episode) -> Result<()> {
    use gazeline_formats::frame_table;
    let mut full = frame_table::read_episode(parquet_path)?.into_episode();
    apply_boundaries(&mut full, &relabelled.subtasks);
    full.subtask_names = relabelled.subtask_names.clone();
    frame_table::write_episode(parquet_path, &full).map(drop)
}

/// The MCAP's `episode` metadata differs from the relabelled episode (subtasks, names) or the
/// entry's split.
fn mcap_behind(
    mcap_path: &Path,
    relabelled: &Episode,
    entry: &gazeline_formats::dataset::EpisodeEntry,
) -> Result<bool> {
    let meta = gazeline_formats::mcap::read_episode_metadata(mcap_path)?;
    Ok(
        meta.get("subtasks").map(String::as_str) != Some(json_text(&relabelled.subtasks).as_str())
            || meta.get("subtask_names").map(String::as_str)
                != Some(json_text(&relabelled.subtask_names).as_str())
            || meta.get("split").map(String::as_str)
                != Some(entry.split.map(|s| s.as_str()).unwrap_or("")),
    )
}

/// A metadata value as the MCAP writer spells it (compact JSON).
fn json_text<T: Serialize + ?Sized>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}
