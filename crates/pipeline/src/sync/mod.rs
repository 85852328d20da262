//! Session (streams on their own rates, already on session time) -> Episode (a fixed-rate grid).
//!
//! Every grid tick at `t0 + k / fps` from the start to the end of the streams' overlap becomes
//! a frame, so `timestamp = frame_index / fps` is true time and every action spans one period.
//! Per tick: the nearest decodable camera frame, the robot state interpolated (linear position,
//! slerp rotation, linear gripper), and the gaze as the per-axis median of the valid eye-tracker
//! samples in the tick's window (filled across blinks, else invalid). A tick farther than a
//! stream's tolerance from that stream's nearest sample is *stale* and flagged per frame; a
//! stall longer than [`SyncOptions::max_stall_s`] is split at or refused, as the
//! [`StallPolicy`] says. `docs/sync.md` is the full contract.

mod grid;
mod options;
mod spans;
mod stalls;

use std::collections::{BTreeMap, BTreeSet};

use serde::{Deserialize, Serialize};

use gazeline_base::error::{Error, Result};
use gazeline_session::config::DisplayedImage;
use gazeline_session::episode::{Episode, Frame};
use gazeline_session::{ImageEncoding, Session};

use grid::{fill_actions, Grid};
use spans::{overlap, stream_span, stream_warnings};
use stalls::{find_stalls, stall_message};

pub use options::{StallPolicy, SyncOptions, DEFAULT_BLINK_FILL_MAX_S, DEFAULT_MAX_STALL_S};
pub use spans::{EDGE_MISMATCH_S, MAX_QUIET_GAP_S};
pub use stalls::{Stall, StallOutcome, StallStream};

/// Why a grid tick produced no frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TickDrop {
    /// Inside a stall longer than `max_stall_s`, where the policy split the episode.
    LongStall,
}

/// What the synchronization did with the session's samples (for one episode; a session split
/// at a long stall has one report per part).
// Deserialize: the episode report (ingest) is read back by verify and segment.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SyncReport {
    /// Grid ticks of this episode, written or dropped (= frames + the dropped ones).
    pub ticks: u64,
    pub frames: u64,
    pub ticks_dropped: BTreeMap<TickDrop, u64>,
    /// Frames whose camera frame is farther than the camera tolerance from the tick.
    pub frames_camera_stale: u64,
    /// Frames whose robot or gripper sample is farther than the state tolerance from the tick.
    pub frames_state_stale: u64,
    /// The stalls inside this episode's span (and, for a split one, the one that ends it).
    pub stalls: Vec<Stall>,
    /// `(part, parts)`, 1-based, when the session was split at long stalls.
    pub part: Option<(u32, u32)>,
    /// Raw camera frames chosen for at least one grid frame.
    pub camera_frames_used: u64,
    /// Raw camera frames passed over because an image did not decode (each warned once).
    pub camera_frames_undecodable: u64,
    /// Raw gaze samples aggregated into some frame's gaze.
    pub gaze_samples_used: u64,
    /// Raw robot rows that bracket some tick (used by the interpolation).
    pub robot_samples_used: u64,
    pub gaze_frames_valid: u64,
    pub gaze_frames_filled: u64,
    pub gaze_frames_invalid: u64,
    /// Frames whose images were resized to the stored size.
    pub frames_resized: u64,
    /// Session-time span covered by the grid.
    pub t_start_session_s: f64,
    pub t_end_session_s: f64,
    pub warnings: Vec<String>,
}

/// Below this share of frames with a valid (measured or filled) gaze, the summary warns.
pub const MIN_GAZE_VALID_FRACTION: f64 = 0.5;

/// How far (s) the streams' common end may fall short of a tick and still make it: a
/// microsecond, well above f64 rounding of Unix-time stamps, well below any sample period.
const GRID_END_SLACK_S: f64 = 1e-6;

/// Build the episode of `session` on the grid of `opts`, when it is one piece (see
/// [`synchronize_parts`] for sessions split at long stalls). Subtasks are left empty (see
/// `segment`).
pub fn synchronize(session: &Session, opts: &SyncOptions) -> Result<(Episode, SyncReport)> {
    let mut parts = synchronize_parts(session, opts)?;
    if parts.len() != 1 {
        return Err(Error::invalid(
            &session.dir,
            format!(
                "the session splits into {} episodes at stalls longer than {} s; read them with synchronize_parts",
                parts.len(),
                opts.max_stall_s
            ),
        ));
    }
    Ok(parts.remove(0))
}

/// Build the episodes of `session`: one, or one per part between the long stalls that
/// [`StallPolicy::Split`] splits at. Each part's report counts the ticks of the stall that
/// ends it.
pub fn synchronize_parts(
    session: &Session,
    opts: &SyncOptions,
) -> Result<Vec<(Episode, SyncReport)>> {
    opts.check()?;
    let spans = overlap(session)?;
    // A gaze file without one readable record is the wrong file or a broken one, not a session
    // where the eyes were lost (those records exist, with no point).
    stream_span(
        "gaze",
        &session.gaze.report,
        session.gaze.samples.first().map(|s| s.t_session_s),
        session.gaze.samples.last().map(|s| s.t_session_s),
    )?;
    let (t_start, t_end) = (spans.start, spans.end);
    let dt = 1.0 / opts.fps as f64;
    // A last sample that is on a tick but read as a hair before it still makes that tick:
    // Unix times in seconds as f64 carry up to 0.12 us of rounding (a frame stamped
    // 1800000029.800000 reads 29.7999999 s into the session).
    let n_ticks = ((t_end - t_start + GRID_END_SLACK_S) / dt).floor() as u64 + 1;
    let tick_time = |k: u64| t_start + k as f64 * dt;
    let mut warnings = Vec::new();
    stream_warnings(session, (t_start, t_end), &mut warnings);

    let stalls = find_stalls(session, opts, t_start, n_ticks)?;
    // Ticks inside a stall that splits the episode.
    let mut dropped: BTreeSet<u64> = BTreeSet::new();
    for (s, (k0, k1)) in &stalls {
        if s.outcome == StallOutcome::Split {
            dropped.extend(*k0..=*k1);
        }
    }
    let valid_gaze: Vec<(f64, [f64; 2], usize)> = session
        .gaze
        .samples
        .iter()
        .enumerate()
        .filter_map(|(i, s)| s.point.map(|p| (s.t_session_s, p.in_norm, i)))
        .collect();
    // A per-eye tracker's right-image points (empty otherwise).
    let valid_gaze_right: Vec<(f64, [f64; 2], usize)> = session
        .gaze
        .samples
        .iter()
        .enumerate()
        .filter_map(|(i, s)| s.point_right.map(|p| (s.t_session_s, p, i)))
        .collect();

    // Parts: maximal runs of kept ticks.
    let mut runs: Vec<(u64, u64)> = Vec::new();
    let mut k = 0;
    while k < n_ticks {
        if dropped.contains(&k) {
            k += 1;
            continue;
        }
        let a = k;
        while k < n_ticks && !dropped.contains(&k) {
            k += 1;
        }
        runs.push((a, k - 1));
    }
    if runs.is_empty() {
        return Err(Error::invalid(
            &session.dir,
            "every grid tick is inside a long stall; nothing to write (see --stall and --max-stall)",
        ));
    }

    let mut undecodable = BTreeSet::new();
    let mut parts = Vec::with_capacity(runs.len());
    let n_parts = runs.len();
    for (p, &(k0, k1)) in runs.iter().enumerate() {
        // The dropped ticks after this run (up to the next) belong to its report; those
        // before the first run to the first.
        let next = runs.get(p + 1).map_or(n_ticks, |r| r.0);
        let prev_end = if p == 0 { 0 } else { k0 };
        let dropped_here = dropped.range(prev_end..next).count() as u64;
        let mut report = SyncReport {
            t_start_session_s: tick_time(k0),
            t_end_session_s: tick_time(k1),
            ticks: (k1 - k0 + 1) + dropped_here,
            part: (n_parts > 1).then_some((p as u32 + 1, n_parts as u32)),
            ..Default::default()
        };
        if dropped_here > 0 {
            report
                .ticks_dropped
                .insert(TickDrop::LongStall, dropped_here);
        }
        // Each stall in exactly one report: the part its first stale tick is in, or (a split
        // one, whose ticks are dropped) the part it ends.
        report.stalls = stalls
            .iter()
            .filter(|(_, (s0, _))| (prev_end..next).contains(s0))
            .map(|(s, _)| s.clone())
            .collect();
        if p == 0 {
            report.warnings = warnings.clone();
        }
        let mut grid = Grid {
            session,
            opts,
            valid_gaze: &valid_gaze,
            valid_gaze_right: &valid_gaze_right,
            frames: Vec::with_capacity((k1 - k0 + 1) as usize),
            used_cam: BTreeSet::new(),
            used_robot: BTreeSet::new(),
            used_gaze: BTreeSet::new(),
            undecodable: &mut undecodable,
            encoding: None,
        };
        for k in k0..=k1 {
            grid.tick(k, tick_time(k), &mut report)?;
        }
        let Grid {
            mut frames,
            used_cam,
            used_robot,
            used_gaze,
            encoding,
            ..
        } = grid;
        fill_actions(&mut frames);
        report.frames = frames.len() as u64;
        report.camera_frames_used = used_cam.len() as u64;
        report.robot_samples_used = used_robot.len() as u64;
        report.gaze_samples_used = used_gaze.len() as u64;
        let mut episode = episode_of(session, opts, tick_time(k0), encoding, frames);
        if n_parts > 1 {
            episode.id = format!("{}_part{}", episode.id, p + 1);
        }
        parts.push((episode, report));
    }
    // Frames skipped over for a bad image: counted once, in the first part.
    parts[0].1.camera_frames_undecodable = undecodable.len() as u64;

    let frames: u64 = parts.iter().map(|(_, r)| r.frames).sum();
    let gaze_ok: u64 = parts
        .iter()
        .map(|(_, r)| r.gaze_frames_valid + r.gaze_frames_filled)
        .sum();
    let first = &mut parts[0].1;
    if gaze_ok == 0 {
        first.warnings.push(format!(
            "{}: no valid gaze in any frame ({} records, {} with a gaze point): every frame's gaze is invalid; check the eye tracker's file and gaze.clock in session.toml",
            session.gaze.report.file.display(),
            session.gaze.report.records,
            valid_gaze.len()
        ));
    } else if (gaze_ok as f64) < MIN_GAZE_VALID_FRACTION * frames as f64 {
        first.warnings.push(format!(
            "{}: only {gaze_ok} of {frames} frames ({:.0} %) have a valid gaze (below {:.0} %): check the eye tracker's calibration and file",
            session.gaze.report.file.display(),
            100.0 * gaze_ok as f64 / frames as f64,
            100.0 * MIN_GAZE_VALID_FRACTION
        ));
    }
    for (_, r) in &mut parts {
        for s in &r.stalls {
            if r.warnings.len() < gazeline_session::MAX_WARNINGS_KEPT {
                r.warnings.push(stall_message(s, opts));
            }
        }
    }
    Ok(parts)
}

/// The episode of `frames`: its header from the session config and the grid's settings.
fn episode_of(
    session: &Session,
    opts: &SyncOptions,
    t_start: f64,
    encoding: Option<ImageEncoding>,
    frames: Vec<Frame>,
) -> Episode {
    let cfg = &session.config;
    Episode {
        id: cfg.session_id.clone(),
        session_id: cfg.session_id.clone(),
        task: cfg.task.clone(),
        instruction: cfg.instruction.clone(),
        fps: opts.fps,
        width_px: opts.width_px,
        height_px: opts.height_px,
        image_encoding: encoding.unwrap_or(ImageEncoding::Jpeg),
        has_right_gaze: cfg.gaze.displayed_image == DisplayedImage::Right,
        subtask_names: Vec::new(),
        subtasks: Vec::new(),
        t0_session_s: t_start,
        frames,
    }
}
