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
