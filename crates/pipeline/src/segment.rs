//! Subtask segmentation from gripper events.
//!
//! A task file names the ordered subtasks and the gripper event that ends each (`grasp` = the
//! closing edge, `release` = the opening edge, `end` = the episode end). Events come from the
//! raw gripper signal with hysteresis (two thresholds) and a minimum dwell, so chatter near a
//! threshold never makes an event. Manual boundaries win and are marked as manual; an episode
//! whose events do not fit the task gets a warning and no boundaries at all.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::ingest::EpisodeReport;
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_session::config::toml_error;
use gazeline_session::episode::{BoundarySource, Episode, SubtaskBoundary};

/// A gripper event kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// Closing edge.
    Grasp,
    /// Opening edge.
    Release,
    /// The end of the episode (only for the last subtask).
    End,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SubtaskDef {
    pub name: String,
    pub ends_at: EventKind,
}

/// Hysteresis thresholds on the gripper closure (0 open .. 1 closed) and the dwell.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperEvents {
    /// Closure above this (from below `open_below`) is closed.
    #[serde(default = "default_close_above")]
    pub close_above: f64,
    /// Closure below this (from above `close_above`) is open.
    #[serde(default = "default_open_below")]
    pub open_below: f64,
    /// A new state must hold this long to count as an event.
    #[serde(default = "default_min_dwell")]
    pub min_dwell_s: f64,
}

fn default_close_above() -> f64 {
    0.3
}
fn default_open_below() -> f64 {
    0.15
}
fn default_min_dwell() -> f64 {
    0.25
}

impl Default for GripperEvents {
    fn default() -> Self {
        GripperEvents {
            close_above: default_close_above(),
            open_below: default_open_below(),
            min_dwell_s: default_min_dwell(),
        }
    }
}

/// A task file (`schemas/task.schema.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskDef {
    pub name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub instruction: Option<String>,
    pub subtasks: Vec<SubtaskDef>,
    #[serde(default)]
    pub gripper: GripperEvents,
}

/// The Replace task shipped with gazeline (`tasks/replace.toml` holds the same text).
pub const REPLACE_TASK_TOML: &str = include_str!("../../../tasks/replace.toml");

impl TaskDef {
    pub fn replace() -> TaskDef {
        Self::parse(REPLACE_TASK_TOML, Path::new("tasks/replace.toml"))
            .expect("the built-in Replace task parses")
    }

    pub fn load(path: &Path) -> Result<TaskDef> {
        let text = std::fs::read_to_string(path).at(path)?;
        Self::parse(&text, path)
    }

    pub fn parse(text: &str, path: &Path) -> Result<TaskDef> {
        let t: TaskDef = toml::from_str(text).map_err(|e| toml_error(path, text, e))?;
        if t.subtasks.is_empty() {
            return Err(Error::invalid(path, "a task needs at least one subtask"));
        }
        for (i, s) in t.subtasks.iter().enumerate() {
            let last = i + 1 == t.subtasks.len();
            if last != (s.ends_at == EventKind::End) {
                return Err(Error::invalid(
                    path,
                    format!(
                        "subtask {:?}: `ends_at = \"end\"` is for the last subtask only, and the last must have it",
                        s.name
                    ),
                ));
            }
        }
        if t.gripper.open_below.partial_cmp(&t.gripper.close_above)
            != Some(std::cmp::Ordering::Less)
        {
            return Err(Error::invalid(
                path,
                "gripper.open_below must be below gripper.close_above (hysteresis)",
            ));
        }
        Ok(t)
    }

    /// The built-in task of this name, if any.
    pub fn builtin(name: &str) -> Option<TaskDef> {
        (name == "replace").then(TaskDef::replace)
    }

    /// The file a task that is not built in is read from, in the session folder:
    /// `<task>.task.toml`.
    pub fn file_name(task: &str) -> String {
        format!("{task}.task.toml")
    }

    pub fn names(&self) -> Vec<String> {
        self.subtasks.iter().map(|s| s.name.clone()).collect()
    }
}

/// A gripper event found in the signal.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Event {
    pub kind: EventKind,
    pub t_session_s: f64,
}

/// Find grasp and release events in a closure signal `(t_session_s, closure)` sorted by time.
/// Hysteresis and dwell decide *that* an edge happened; its time is the edge's onset (where
/// the gripper started to move), found back from the threshold crossing, so that a slow
/// gripper does not shift the boundary by the time it takes to reach the threshold.
pub fn find_events(signal: &[(f64, f64)], cfg: &GripperEvents) -> Vec<Event> {
    let mut events = Vec::new();
    let Some(&(_, c0)) = signal.first() else {
        return events;
    };
    let mut closed = c0 >= cfg.close_above;
    // A candidate change waits for the dwell before it becomes an event.
    let mut pending: Option<(EventKind, f64, usize)> = None;
    let mut prev = signal[0];
    for (i, &(t, c)) in signal.iter().enumerate() {
        let crossing = |thr: f64| -> f64 {
            let (tp, cp) = prev;
            if (c - cp).abs() < 1e-12 {
                t
            } else {
                tp + (thr - cp) / (c - cp) * (t - tp)
            }
        };
        match pending {
            Some((kind, te, at)) => {
                let still = match kind {
                    EventKind::Grasp => c > cfg.open_below,
                    _ => c < cfg.close_above,
                };
                if !still {
                    pending = None;
                } else if t - te >= cfg.min_dwell_s {
                    events.push(Event {
                        kind,
                        t_session_s: onset(signal, at, kind),
                    });
                    closed = kind == EventKind::Grasp;
                    pending = None;
                }
            }
            None => {
                if !closed && c >= cfg.close_above {
                    pending = Some((EventKind::Grasp, crossing(cfg.close_above), i));
                } else if closed && c <= cfg.open_below {
                    pending = Some((EventKind::Release, crossing(cfg.open_below), i));
                }
            }
        }
        prev = (t, c);
    }
    // A change that holds until the end of the recording still counts if it dwelt long enough.
    if let (Some((kind, te, at)), Some(&(t_last, _))) = (pending, signal.last()) {
        if t_last - te >= cfg.min_dwell_s {
            events.push(Event {
                kind,
                t_session_s: onset(signal, at, kind),
            });
        }
    }
    events
}

/// How far back from a threshold crossing the onset of an edge is looked for.
const ONSET_LOOKBACK_S: f64 = 2.0;
/// Closure change (of the full 0..1 range) that counts as "started to move".
const ONSET_EPSILON: f64 = 0.01;

/// The onset of the edge that crossed a threshold at sample `at`: the last sample before it
/// still within [`ONSET_EPSILON`] of the level the gripper left (the lowest closure in the
/// look-back window for a grasp, the highest for a release).
fn onset(signal: &[(f64, f64)], at: usize, kind: EventKind) -> f64 {
    let t_cross = signal[at].0;
    let start = signal[..at].partition_point(|(t, _)| *t < t_cross - ONSET_LOOKBACK_S);
    let window = &signal[start..at];
    let grasp = kind == EventKind::Grasp;
    let level = window.iter().map(|s| s.1).fold(
        if grasp {
            f64::INFINITY
        } else {
            f64::NEG_INFINITY
        },
        |a, b| if grasp { a.min(b) } else { a.max(b) },
    );
    window
        .iter()
        .rev()
        .find(|(_, c)| {
            if grasp {
                *c <= level + ONSET_EPSILON
            } else {
                *c >= level - ONSET_EPSILON
            }
        })
        .map(|s| s.0)
        .unwrap_or(t_cross)
}

/// Outcome of segmenting one episode (the `segmentation` of the ingest report).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Segmentation {
    pub boundaries: Vec<SubtaskBoundary>,
    pub events: Vec<Event>,
    /// Set when the events did not fit the task (then `boundaries` is empty).
    pub warning: Option<String>,
}

/// Manual subtask starts for one episode: subtask name -> start, in session time or frames.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ManualStarts {
    #[serde(default)]
    pub start_s: BTreeMap<String, f64>,
    #[serde(default)]
    pub start_frame: BTreeMap<String, u32>,
}

/// An overrides file: `[episodes.<id>]` with `start_s.<subtask> = t` or `start_frame.<subtask> = i`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Overrides {
    #[serde(default)]
    pub episodes: BTreeMap<String, ManualStarts>,
}

impl Overrides {
    pub fn load(path: &Path) -> Result<Overrides> {
        let text = std::fs::read_to_string(path).at(path)?;
        toml::from_str(&text).map_err(|e| toml_error(path, &text, e))
    }
}

/// First frame at or after `t_session_s`.
fn frame_at_or_after(episode: &Episode, t_session_s: f64) -> u32 {
    let i = episode
        .frames
        .partition_point(|f| f.t_session_s < t_session_s - 1e-9);
    i.min(episode.frames.len().saturating_sub(1)) as u32
}

/// Segment `episode` by the events in `closure_signal`, unless `manual` gives the starts.
/// Writes `subtask_index` into every frame and fills `episode.subtasks`.
pub fn segment_episode(
    episode: &mut Episode,
    task: &TaskDef,
    closure_signal: &[(f64, f64)],
    manual: Option<&ManualStarts>,
) -> Segmentation {
    episode.subtask_names = task.names();
    let events = find_events(closure_signal, &task.gripper);
    let mut warning = None;
    let boundaries: Vec<SubtaskBoundary> =
        if let Some(m) = manual.filter(|m| !m.start_s.is_empty() || !m.start_frame.is_empty()) {
            match manual_boundaries(episode, task, m) {
                Ok(b) => b,
                Err(msg) => {
                    warning = Some(msg);
                    Vec::new()
                }
            }
        } else {
            match event_boundaries(episode, task, &events) {
                Ok(b) => b,
                Err(msg) => {
                    warning = Some(msg);
                    Vec::new()
                }
            }
        };
    apply_boundaries(episode, &boundaries);
    Segmentation {
        boundaries,
        events,
        warning,
    }
}

/// Write `subtask_index` per frame from boundaries (None everywhere when there are none).
pub fn apply_boundaries(episode: &mut Episode, boundaries: &[SubtaskBoundary]) {
    episode.subtasks = boundaries.to_vec();
    for f in &mut episode.frames {
        f.subtask_index = if boundaries.is_empty() {
            None
        } else {
            let k = boundaries.partition_point(|b| b.start_frame <= f.frame_index);
            Some(k.saturating_sub(1) as u8)
        };
    }
}

fn event_boundaries(
    episode: &Episode,
    task: &TaskDef,
    events: &[Event],
) -> std::result::Result<Vec<SubtaskBoundary>, String> {
    let mut out = vec![SubtaskBoundary {
        subtask: task.subtasks[0].name.clone(),
        start_frame: 0,
        source: BoundarySource::Events,
    }];
    let t_first = episode.frames.first().map(|f| f.t_session_s).unwrap_or(0.0);
    let t_last = episode.frames.last().map(|f| f.t_session_s).unwrap_or(0.0);
    let mut next_event = 0usize;
    for (i, def) in task.subtasks.iter().enumerate() {
        if def.ends_at == EventKind::End {
            break;
        }
        let found = events[next_event..]
            .iter()
            .position(|e| e.kind == def.ends_at && e.t_session_s > t_first);
        let Some(off) = found else {
            let kinds: Vec<String> = events
                .iter()
                .map(|e| format!("{:?} at {:.2} s", e.kind, e.t_session_s).to_lowercase())
                .collect();
            return Err(format!(
                "gripper events do not fit task {:?}: subtask {:?} ends at a {:?} event but none follows; \
                 events found: [{}]; no boundaries written (add manual starts to annotations.toml or an overrides file)",
                task.name,
                def.name,
                def.ends_at,
                kinds.join(", ")
            ).to_lowercase());
        };
        let e = events[next_event + off];
        if off > 0 {
            // Skipped events of the other kind mean the signal does not follow the task.
            return Err(format!(
                "gripper events do not fit task {:?}: {} unexpected event(s) before the end of {:?}; no boundaries written",
                task.name, off, def.name
            ));
        }
        next_event += off + 1;
        if e.t_session_s > t_last {
            return Err(format!(
                "gripper events do not fit task {:?}: the event ending {:?} is after the last frame; no boundaries written",
                task.name, def.name
            ));
        }
        out.push(SubtaskBoundary {
            subtask: task.subtasks[i + 1].name.clone(),
            start_frame: frame_at_or_after(episode, e.t_session_s),
            source: BoundarySource::Events,
        });
    }
    check_increasing(&out)?;
    Ok(out)
}

fn manual_boundaries(
    episode: &Episode,
    task: &TaskDef,
    m: &ManualStarts,
) -> std::result::Result<Vec<SubtaskBoundary>, String> {
    for name in m.start_s.keys().chain(m.start_frame.keys()) {
        if !task.subtasks.iter().any(|s| &s.name == name) {
            return Err(format!(
                "manual boundary names subtask {name:?}, which task {:?} does not have (it has {:?})",
                task.name,
                task.names()
            ));
        }
    }
    let mut out = Vec::new();
    for (i, def) in task.subtasks.iter().enumerate() {
        let start = if i == 0 {
            Some(0)
        } else if let Some(&f) = m.start_frame.get(&def.name) {
            Some(f)
        } else {
            m.start_s
                .get(&def.name)
                .map(|&t| frame_at_or_after(episode, t))
        };
        match start {
            Some(f) => out.push(SubtaskBoundary {
                subtask: def.name.clone(),
                start_frame: f,
                source: BoundarySource::Manual,
            }),
            None => {
                return Err(format!(
                    "manual boundaries give no start for subtask {:?}; give every subtask after the first",
                    def.name
                ))
            }
        }
    }
    check_increasing(&out)?;
    Ok(out)
}

fn check_increasing(b: &[SubtaskBoundary]) -> std::result::Result<(), String> {
    for w in b.windows(2) {
        if w[1].start_frame <= w[0].start_frame {
            return Err(format!(
                "subtask {:?} would start at frame {}, not after {:?} at frame {}; no boundaries written",
                w[1].subtask, w[1].start_frame, w[0].subtask, w[0].start_frame
            ));
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// `gazeline segment`: segment the episodes of a dataset again.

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

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp_signal() -> Vec<(f64, f64)> {
        // 125 Hz, closed 2.0..5.0 and 8.0..11.0 (ramps of 0.4 s), with chatter at 6.0.
        (0..1500)
            .map(|k| {
                let t = k as f64 * 0.008;
                let up = |t0: f64| ((t - t0) / 0.4).clamp(0.0, 1.0);
                let mut c = 0.65 * (up(2.0) - up(5.0) + up(8.0) - up(11.0));
                if (6.0..6.05).contains(&t) {
                    c = 0.35; // a spike shorter than the dwell
                }
                (t, c)
            })
            .collect()
    }

    #[test]
    fn events_with_hysteresis_and_dwell() {
        let ev = find_events(&ramp_signal(), &GripperEvents::default());
        let kinds: Vec<EventKind> = ev.iter().map(|e| e.kind).collect();
        assert_eq!(
            kinds,
            [
                EventKind::Grasp,
                EventKind::Release,
                EventKind::Grasp,
                EventKind::Release
            ]
        );
        // The edges start moving at 2.0 (closing) and 5.0 (opening): within one sample plus
        // the 1 % onset band (0.4 s * 0.01 / 0.65).
        assert!((ev[0].t_session_s - 2.0).abs() < 0.021, "{ev:?}");
        assert!((ev[1].t_session_s - 5.0).abs() < 0.021, "{ev:?}");
        assert!((ev[2].t_session_s - 8.0).abs() < 0.021, "{ev:?}");
    }

    #[test]
    fn replace_task_is_valid() {
        let t = TaskDef::replace();
        assert_eq!(
            t.names(),
            ["green_pick", "green_place", "red_pick", "red_place"]
        );
    }

    #[test]
    fn bad_task_files_are_refused() {
        let err = TaskDef::parse(
            "name = \"x\"\n[[subtasks]]\nname = \"a\"\nends_at = \"grasp\"\n",
            Path::new("x.toml"),
        )
        .unwrap_err();
        assert!(err.to_string().contains("last must have it"), "{err}");
        let err = TaskDef::parse("name = 3\n", Path::new("y.toml")).unwrap_err();
        assert!(err.to_string().starts_with("y.toml:1:"), "{err}");
    }
}
