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

use std::collections::{BTreeMap, BTreeSet};

use serde::{Deserialize, Serialize};

use gazeline_base::error::{Error, Result};
use gazeline_base::geometry::Quat;
use gazeline_readers::camera::{load_image, LoadedImage};
use gazeline_session::config::DisplayedImage;
use gazeline_session::episode::{Episode, Frame};
use gazeline_session::{ImageEncoding, RobotSample, Session};

/// What to do with a stall (a stream without samples around some ticks) longer than
/// [`SyncOptions::max_stall_s`]. Shorter stalls are always kept and flagged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum StallPolicy {
    /// Keep every tick and flag the stale ones, however long the stall.
    Flag,
    /// End the episode before the stall and start a new one after it (`<id>_part<N>`); the
    /// ticks inside it are counted in the report, not written.
    #[default]
    Split,
    /// Fail the session with an error naming the stream, the lines and the times.
    Refuse,
}

impl std::str::FromStr for StallPolicy {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "flag" => Ok(StallPolicy::Flag),
            "split" => Ok(StallPolicy::Split),
            "refuse" => Ok(StallPolicy::Refuse),
            _ => Err(format!("expected flag, split or refuse, got {s:?}")),
        }
    }
}

/// Knobs of the synchronization; the defaults are the paper's setting.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SyncOptions {
    /// Grid rate (the paper's sequences are 5 Hz).
    pub fps: u32,
    /// A tick farther than this from the nearest camera frame is camera-stale; default half a
    /// grid period.
    pub camera_tolerance_s: Option<f64>,
    /// A tick farther than this from the nearest robot row (or gripper sample) is state-stale;
    /// default half a grid period.
    pub state_tolerance_s: Option<f64>,
    /// Longest stall (gap between two samples of the camera, robot or gripper) that is kept and
    /// flagged whatever the policy.
    pub max_stall_s: f64,
    /// What to do with longer stalls.
    pub stall: StallPolicy,
    /// Width of the window (centred on the tick) whose gaze samples are aggregated.
    pub gaze_window_s: f64,
    /// Longest time between the valid gaze samples either side of an empty window that is
    /// filled by linear interpolation (a blink); longer is invalid. Blinks last 0.1-0.4 s.
    pub gaze_fill_max_s: f64,
    /// Stored frame size; frames of another size are resized and re-encoded.
    pub width_px: u32,
    pub height_px: u32,
}

/// Default of [`SyncOptions::gaze_fill_max_s`]: covers a 0.4 s blink with the samples that
/// bracket it.
pub const DEFAULT_BLINK_FILL_MAX_S: f64 = 0.5;
/// Default of [`SyncOptions::max_stall_s`].
pub const DEFAULT_MAX_STALL_S: f64 = 1.0;

impl Default for SyncOptions {
    fn default() -> Self {
        SyncOptions {
            fps: 5,
            camera_tolerance_s: None,
            state_tolerance_s: None,
            max_stall_s: DEFAULT_MAX_STALL_S,
            stall: StallPolicy::default(),
            gaze_window_s: 0.1,
            gaze_fill_max_s: DEFAULT_BLINK_FILL_MAX_S,
            width_px: 256,
            height_px: 256,
        }
    }
}

impl SyncOptions {
    pub fn camera_tolerance(&self) -> f64 {
        self.camera_tolerance_s.unwrap_or(0.5 / self.fps as f64)
    }

    pub fn state_tolerance(&self) -> f64 {
        self.state_tolerance_s.unwrap_or(0.5 / self.fps as f64)
    }

    /// Refuse settings that would make a meaningless grid, naming the flag.
    fn check(&self) -> Result<()> {
        if self.fps == 0 {
            return Err(Error::Usage("--fps must be at least 1".into()));
        }
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::Usage(format!(
                    "{name} must be a positive number of seconds, got {v}"
                )))
            }
        };
        positive("--camera-tolerance", self.camera_tolerance())?;
        positive("--state-tolerance", self.state_tolerance())?;
        positive("--gaze-window", self.gaze_window_s)?;
        for (name, v) in [
            ("--max-stall", self.max_stall_s),
            ("--gaze-fill-max", self.gaze_fill_max_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::Usage(format!(
                    "{name} must be zero or a positive number of seconds, got {v}"
                )));
            }
        }
        Ok(())
    }
}

/// Why a grid tick produced no frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TickDrop {
    /// Inside a stall longer than `max_stall_s`, where the policy split the episode.
    LongStall,
}

/// The stream a stall is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StallStream {
    Camera,
    Robot,
    Gripper,
}

impl StallStream {
    pub fn as_str(self) -> &'static str {
        match self {
            StallStream::Camera => "camera",
            StallStream::Robot => "robot",
            StallStream::Gripper => "gripper",
        }
    }
}

/// What was done with a stall.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StallOutcome {
    /// Its ticks are frames, flagged stale.
    Flagged,
    /// The episode was split there; its stale ticks are counted in `ticks_dropped`.
    Split,
}

/// A gap in one stream long enough that some ticks inside it are stale.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stall {
    pub stream: StallStream,
    /// The stream's file and the lines of the samples either side of the gap.
    pub file: std::path::PathBuf,
    pub line_before: u64,
    pub line_after: u64,
    /// Session times of those two samples.
    pub t_before_session_s: f64,
    pub t_after_session_s: f64,
    /// Ticks inside the gap farther than the tolerance from both samples.
    pub stale_ticks: u64,
    pub outcome: StallOutcome,
}

impl Stall {
    pub fn gap_s(&self) -> f64 {
        self.t_after_session_s - self.t_before_session_s
    }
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

/// A gap longer than this in a stream, inside the episode, is reported (a clock jump, a pause).
pub const MAX_QUIET_GAP_S: f64 = 1.0;
/// A robot, gripper or gaze stream that starts this much later, or ends this much earlier, than
/// the camera is warned about: the episode (or its valid gaze) is cut there.
pub const EDGE_MISMATCH_S: f64 = 0.3;
/// Below this share of frames with a valid (measured or filled) gaze, the summary warns.
pub const MIN_GAZE_VALID_FRACTION: f64 = 0.5;

/// (name, report, (session time, line) of each kept sample) of one stream.
type StreamTimes<'a> = (&'a str, &'a gazeline_session::StreamReport, Vec<(f64, u64)>);

fn stream_times(session: &Session) -> [StreamTimes<'_>; 4] {
    [
        (
            "camera",
            &session.camera.report,
            session
                .camera
                .frames
                .iter()
                .map(|f| (f.t_session_s, f.line))
                .collect(),
        ),
        (
            "gaze",
            &session.gaze.report,
            session
                .gaze
                .samples
                .iter()
                .map(|s| (s.t_session_s, s.line))
                .collect(),
        ),
        (
            "robot",
            &session.robot.report,
            session
                .robot
                .samples
                .iter()
                .map(|s| (s.t_session_s, s.line))
                .collect(),
        ),
        (
            "gripper",
            &session.gripper.report,
            session
                .gripper
                .samples
                .iter()
                .map(|s| (s.t_session_s, s.line))
                .collect(),
        ),
    ]
}

/// Warnings about the streams' coverage of the episode: a stream that starts late or ends
/// early against the camera (so the episode, or its valid gaze, is cut short), a gaze stream
/// outside the episode altogether (a clock mapping), and long gaps in the gaze.
fn stream_warnings(session: &Session, episode_span: (f64, f64), out: &mut Vec<String>) {
    let (t0, t1) = episode_span;
    let streams = stream_times(session);
    let spans: Vec<Option<(f64, f64)>> = streams
        .iter()
        .map(|(_, _, t)| Some((t.first()?.0, t.last()?.0)))
        .collect();
    for (i, (name, report, times)) in streams.iter().enumerate() {
        // A gripper column of the robot file says the same as the robot stream.
        if *name == "gripper" && report.file == session.robot.report.file {
            continue;
        }
        let file = report.file.display();
        let (Some(first), Some(last), Some((s0, s1))) = (times.first(), times.last(), spans[i])
        else {
            continue;
        };
        // Measured against the camera's span: the frames are what the operator saw, and the
        // other streams are expected to cover them.
        let Some((o0, o1)) = spans[0] else {
            continue;
        };
        let edges = *name != "camera";
        if edges && *name == "gaze" && (s1 < t0 || s0 > t1) {
            out.push(format!(
                "{file}: the gaze stream spans session time {s0:.3} s to {s1:.3} s, entirely outside the episode's {t0:.3} s to {t1:.3} s: every frame's gaze is invalid; check gaze.clock in session.toml"
            ));
            continue;
        }
        if edges && s1 < o1 - EDGE_MISMATCH_S {
            out.push(format!(
                "{file}:{}: the {name} stream ends at session time {:.3} s, {:.3} s before the camera's last frame{}",
                last.1,
                s1,
                o1 - s1,
                if *name == "gaze" { ": the frames after it have no gaze" } else { ": the episode stops there" }
            ));
        }
        if edges && s0 > o0 + EDGE_MISMATCH_S {
            out.push(format!(
                "{file}:{}: the {name} stream starts at session time {:.3} s, {:.3} s after the camera's first frame{}",
                first.1,
                s0,
                s0 - o0,
                if *name == "gaze" { ": the frames before it have no gaze" } else { ": the episode starts there" }
            ));
        }
        // The camera's, robot's and gripper's gaps are stalls, reported as such.
        if *name != "gaze" {
            continue;
        }
        let gap = times
            .windows(2)
            .filter(|w| w[1].0 > t0 && w[0].0 < t1)
            .map(|w| (w[1].0 - w[0].0, w[0], w[1]))
            .filter(|(d, _, _)| *d > MAX_QUIET_GAP_S)
            .max_by(|a, b| a.0.total_cmp(&b.0));
        if let Some((d, a, b)) = gap {
            out.push(format!(
                "{file}:{}: the {name} stream has no sample for {d:.3} s (session time {:.3} s to {:.3} s, lines {} to {}): a clock jump or a recording pause inside the episode",
                b.1, a.0, b.0, a.1, b.1
            ));
        }
    }
}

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

/// The one-line description of a stall for the report's warnings.
fn stall_message(s: &Stall, opts: &SyncOptions) -> String {
    format!(
        "{}:{}: the {} stream has no sample for {:.3} s (session time {:.3} s to {:.3} s, lines {} to {}): {} ticks {}",
        s.file.display(),
        s.line_after,
        s.stream.as_str(),
        s.gap_s(),
        s.t_before_session_s,
        s.t_after_session_s,
        s.line_before,
        s.line_after,
        s.stale_ticks,
        match s.outcome {
            StallOutcome::Flagged => "kept and flagged stale".to_string(),
            StallOutcome::Split => format!(
                "dropped and the episode split there (longer than --max-stall {} s)",
                opts.max_stall_s
            ),
        }
    )
}

/// The gaps of the camera, robot and gripper streams with at least one stale tick, each with
/// its stale tick range, decided by the policy. `Refuse` fails on the first long one.
fn find_stalls(
    session: &Session,
    opts: &SyncOptions,
    t_start: f64,
    n_ticks: u64,
) -> Result<Vec<(Stall, (u64, u64))>> {
    let dt = 1.0 / opts.fps as f64;
    let streams = stream_times(session);
    let mut out = Vec::new();
    for (name, report, times) in &streams {
        let (stream, tol) = match *name {
            "camera" => (StallStream::Camera, opts.camera_tolerance()),
            "robot" => (StallStream::Robot, opts.state_tolerance()),
            // A gripper column of the robot file has the robot's gaps.
            "gripper" if report.file != session.robot.report.file => {
                (StallStream::Gripper, opts.state_tolerance())
            }
            _ => continue,
        };
        for w in times.windows(2) {
            let ((ta, la), (tb, lb)) = (w[0], w[1]);
            if tb - ta <= 2.0 * tol {
                continue;
            }
            // Stale ticks: t - ta > tol and tb - t > tol, within the grid.
            let lo = ((ta + tol - t_start) / dt).floor() as i64 + 1;
            let hi = ((tb - tol - t_start) / dt).ceil() as i64 - 1;
            let (lo, hi) = (lo.max(0), hi.min(n_ticks as i64 - 1));
            // Exact checks at the edges (the float arithmetic above is only a bracket).
            let stale = |k: i64| {
                let t = t_start + k as f64 * dt;
                t - ta > tol && tb - t > tol
            };
            let (mut lo, mut hi) = (lo, hi);
            while lo <= hi && !stale(lo) {
                lo += 1;
            }
            while hi >= lo && !stale(hi) {
                hi -= 1;
            }
            if lo > hi {
                continue;
            }
            let long = tb - ta > opts.max_stall_s;
            let outcome = match (long, opts.stall) {
                (true, StallPolicy::Split) => StallOutcome::Split,
                (true, StallPolicy::Refuse) => {
                    return Err(Error::invalid(
                        &report.file,
                        format!(
                            "line {lb}: the {name} stream has no sample for {:.3} s (session time {ta:.3} s to {tb:.3} s, lines {la} to {lb}), longer than --max-stall {} s, and --stall refuse was given: fix the recording, or ingest with --stall split (cut the episode there) or --stall flag (keep and flag the frames)",
                            tb - ta,
                            opts.max_stall_s
                        ),
                    ));
                }
                _ => StallOutcome::Flagged,
            };
            out.push((
                Stall {
                    stream,
                    file: report.file.clone(),
                    line_before: la,
                    line_after: lb,
                    t_before_session_s: ta,
                    t_after_session_s: tb,
                    stale_ticks: (hi - lo + 1) as u64,
                    outcome,
                },
                (lo as u64, hi as u64),
            ));
        }
    }
    out.sort_by(|a, b| a.1.cmp(&b.1).then(a.0.stream.cmp(&b.0.stream)));
    Ok(out)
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

/// The episode's span: where camera, robot and gripper overlap.
struct Spans {
    start: f64,
    end: f64,
}

/// The first and last session time of a stream; a stream without samples is an error that
/// names its file, how many records it had and why they went.
fn stream_span(
    name: &str,
    r: &gazeline_session::StreamReport,
    first: Option<f64>,
    last: Option<f64>,
) -> Result<(f64, f64)> {
    match (first, last) {
        (Some(a), Some(b)) => Ok((a, b)),
        _ => Err(Error::invalid(
            &r.file,
            format!(
                "no usable {name} samples ({} records, all dropped{}); nothing to synchronize: fix or replace this file",
                r.records,
                r.warnings
                    .first()
                    .map(|w| format!(", first: {w}"))
                    .unwrap_or_default()
            ),
        )),
    }
}

/// How far (s) the streams' common end may fall short of a tick and still make it: a
/// microsecond, well above f64 rounding of Unix-time stamps, well below any sample period.
const GRID_END_SLACK_S: f64 = 1e-6;

/// The time range that camera, robot and gripper all cover: the episode's. An empty or
/// implausibly long overlap is a clock problem, reported with every stream's span.
fn overlap(session: &Session) -> Result<Spans> {
    let cam = &session.camera.frames;
    let robot = &session.robot.samples;
    let gripper = &session.gripper.samples;
    let dir = &session.dir;
    let (c0, c1) = stream_span(
        "camera",
        &session.camera.report,
        cam.first().map(|f| f.t_session_s),
        cam.last().map(|f| f.t_session_s),
    )?;
    let (r0, r1) = stream_span(
        "robot",
        &session.robot.report,
        robot.first().map(|s| s.t_session_s),
        robot.last().map(|s| s.t_session_s),
    )?;
    let (g0, g1) = stream_span(
        "gripper",
        &session.gripper.report,
        gripper.first().map(|s| s.t_session_s),
        gripper.last().map(|s| s.t_session_s),
    )?;
    let t_start = c0.max(r0).max(g0);
    let t_end = c1.min(r1).min(g1);
    if t_end <= t_start {
        return Err(Error::invalid(
            dir,
            format!(
                "the streams do not overlap in session time (camera {c0:.3}..{c1:.3} s, robot \
                 {r0:.3}..{r1:.3} s, gripper {g0:.3}..{g1:.3} s); check the clock offsets in session.toml"
            ),
        ));
    }

    // A grid over days of "overlap" is a wrong clock or timestamp, not a recording; without
    // this bound a bad timestamp would make a loop of billions of ticks.
    const MAX_EPISODE_S: f64 = 24.0 * 3600.0;
    if t_end - t_start > MAX_EPISODE_S {
        return Err(Error::invalid(
            dir,
            format!(
                "the streams overlap for {:.0} s (camera {c0:.3}..{c1:.3} s, robot {r0:.3}..{r1:.3} s, gripper {g0:.3}..{g1:.3} s), more than 24 h: a timestamp or a clock offset in session.toml is wrong",
                t_end - t_start
            ),
        ));
    }
    Ok(Spans {
        start: t_start,
        end: t_end,
    })
}

/// The frames built so far on the grid, and which raw samples they used.
struct Grid<'a, 'b> {
    session: &'a Session,
    opts: &'a SyncOptions,
    /// (session time, normalized point, sample index) of every gaze sample with a point.
    valid_gaze: &'a [(f64, [f64; 2], usize)],
    /// The same for the right image's points of a per-eye tracker.
    valid_gaze_right: &'a [(f64, [f64; 2], usize)],
    frames: Vec<Frame>,
    used_cam: BTreeSet<usize>,
    used_robot: BTreeSet<usize>,
    used_gaze: BTreeSet<usize>,
    /// Camera frames whose images did not decode (shared by the parts of a session).
    undecodable: &'b mut BTreeSet<usize>,
    /// The stored encoding of the first frame's left image.
    encoding: Option<ImageEncoding>,
}

/// The gaze of one grid tick, before it is put in pixels.
struct TickGaze {
    /// Normalized point; `None` when the tick's gaze is invalid.
    norm: Option<[f64; 2]>,
    /// Raw samples aggregated (0 when filled or invalid).
    samples: u32,
    /// Interpolated across a short gap rather than measured.
    filled: bool,
}

impl Grid<'_, '_> {
    /// Add the frame of grid tick `k` at session time `t`.
    fn tick(&mut self, k: u64, t: f64, report: &mut SyncReport) -> Result<()> {
        let opts = self.opts;
        let (ci, left, right) = self.camera_frame(k, t, report)?;
        let cf = &self.session.camera.frames[ci];
        let mono = cf.right_path == cf.left_path;
        let (image_left, enc_l, resized_l) = store_image(left, &cf.left_path, opts)?;
        let (image_right, resized_r) = if mono {
            (image_left.clone(), resized_l)
        } else {
            let (image, _, resized) = store_image(right, &cf.right_path, opts)?;
            (image, resized)
        };
        if resized_l || resized_r {
            report.frames_resized += 1;
        }
        self.encoding.get_or_insert(enc_l);
        self.used_cam.insert(ci);
        let camera_frame_age_s = t - cf.t_session_s;
        let camera_stale = camera_frame_age_s.abs() > opts.camera_tolerance();

        let state = self.robot_state(t);
        let state_age_s = self.state_age(t);
        let state_stale = state_age_s > opts.state_tolerance();
        report.frames_camera_stale += u64::from(camera_stale);
        report.frames_state_stale += u64::from(state_stale);
        let gaze = self.gaze(self.valid_gaze, t);
        match (gaze.norm.is_some(), gaze.filled) {
            (true, false) => report.gaze_frames_valid += 1,
            (true, true) => report.gaze_frames_filled += 1,
            (false, _) => report.gaze_frames_invalid += 1,
        }
        let to_px = |norm: Option<[f64; 2]>| {
            norm.map(|p| {
                [
                    (p[0] * opts.width_px as f64) as f32,
                    (p[1] * opts.height_px as f64) as f32,
                ]
            })
        };
        let gaze_px = to_px(gaze.norm);
        let (gaze_left_px, gaze_right_px) = if self.session.gaze.per_eye {
            // Each eye into its own image (the reader refuses displayed_image = right).
            (gaze_px, to_px(self.gaze(self.valid_gaze_right, t).norm))
        } else if mono {
            // One scene camera: both images are the one the gaze is in.
            (gaze_px, gaze_px)
        } else {
            match self.session.config.gaze.displayed_image {
                DisplayedImage::Left => (gaze_px, None),
                DisplayedImage::Right => (None, gaze_px),
            }
        };

        self.frames.push(Frame {
            frame_index: self.frames.len() as u32,
            image_left,
            image_right,
            state,
            action: [0.0; 10],
            action_is_pad: false,
            gaze_left_px,
            gaze_right_px,
            gaze_samples: gaze.samples,
            gaze_filled: gaze.filled,
            subtask_index: None,
            t_session_s: t,
            camera_frame_index: cf.frame_index,
            t_camera_device_s: cf.t_left_device_s,
            t_camera_session_s: cf.t_session_s,
            camera_frame_age_s,
            camera_stale,
            state_age_s,
            state_stale,
        });
        Ok(())
    }

    /// The camera frame nearest `t` (by its left capture time; a tie goes to the earlier
    /// frame) whose two images decode, and the images. A frame that does not decode is passed
    /// over for the next nearest and warned about once.
    fn camera_frame(
        &mut self,
        k: u64,
        t: f64,
        report: &mut SyncReport,
    ) -> Result<(usize, LoadedImage, LoadedImage)> {
        let cam = &self.session.camera.frames;
        // Candidates outward from t: the two neighbours of t, then alternately by distance.
        let i = cam.partition_point(|f| f.t_session_s < t);
        let (mut before, mut after) = (i.checked_sub(1), (i < cam.len()).then_some(i));
        let mut first_bad: Option<String> = None;
        loop {
            let pick = match (before, after) {
                (Some(b), Some(a)) => {
                    if t - cam[b].t_session_s <= cam[a].t_session_s - t {
                        before = b.checked_sub(1);
                        b
                    } else {
                        after = (a + 1 < cam.len()).then_some(a + 1);
                        a
                    }
                }
                (Some(b), None) => {
                    before = b.checked_sub(1);
                    b
                }
                (None, Some(a)) => {
                    after = (a + 1 < cam.len()).then_some(a + 1);
                    a
                }
                (None, None) => {
                    return Err(Error::invalid(
                        &self.session.camera.report.file,
                        format!(
                            "none of the {} camera frames' images decode (the first: {}); nothing to write: check the frames the timestamps point to",
                            cam.len(),
                            first_bad.as_deref().unwrap_or("see the earlier ticks")
                        ),
                    ))
                }
            };
            if self.undecodable.contains(&pick) {
                continue;
            }
            let cf = &cam[pick];
            // One scene camera: its frame is both images, read once.
            let loaded = load_image(&cf.left_path).and_then(|l| {
                let r = if cf.right_path == cf.left_path {
                    l.clone()
                } else {
                    load_image(&cf.right_path)?
                };
                Ok((l, r))
            });
            match loaded {
                Ok((left, right)) => return Ok((pick, left, right)),
                Err(e) => {
                    self.undecodable.insert(pick);
                    first_bad.get_or_insert_with(|| e.to_string());
                    if report.warnings.len() < gazeline_session::MAX_WARNINGS_KEPT {
                        report.warnings.push(format!(
                            "tick {k}: camera frame {} passed over for the next nearest: {e}",
                            cf.frame_index
                        ));
                    }
                }
            }
        }
    }

    /// The larger of the distances from `t` to the nearest robot row and gripper sample.
    fn state_age(&self, t: f64) -> f64 {
        fn age<T>(items: &[T], t: f64, time: impl Fn(&T) -> f64) -> f64 {
            nearest(items, t, &time).map_or(f64::INFINITY, |i| (time(&items[i]) - t).abs())
        }
        let r = age(&self.session.robot.samples, t, |s| s.t_session_s);
        let g = age(&self.session.gripper.samples, t, |s| s.t_session_s);
        r.max(g)
    }

    /// The state vector at `t`: TCP position, roll/pitch/yaw as cos/sin pairs (no wrap at
    /// +-pi), gripper closure; pose and gripper interpolated between their bracketing rows.
    fn robot_state(&mut self, t: f64) -> [f32; 10] {
        let (pos, rot, (ia, ib)) = interpolate_pose(&self.session.robot.samples, t);
        self.used_robot.insert(ia);
        self.used_robot.insert(ib);
        let raw = interpolate_scalar(
            &self.session.gripper.samples,
            t,
            |s| s.t_session_s,
            |s| s.raw,
        );
        gazeline_session::episode::encode_state(
            pos,
            rot.to_rpy(),
            self.session.config.robot.gripper.closure(raw),
        )
    }

    /// The gaze at `t`: the per-axis median of the valid samples in the window around it,
    /// else a blink-length gap filled by interpolating its two sides, else invalid.
    fn gaze(&mut self, valid_gaze: &[(f64, [f64; 2], usize)], t: f64) -> TickGaze {
        let half = self.opts.gaze_window_s * 0.5;
        let lo = valid_gaze.partition_point(|(ts, _, _)| *ts < t - half);
        let hi = valid_gaze.partition_point(|(ts, _, _)| *ts < t + half);
        if hi > lo {
            let xs: Vec<f64> = valid_gaze[lo..hi].iter().map(|(_, p, _)| p[0]).collect();
            let ys: Vec<f64> = valid_gaze[lo..hi].iter().map(|(_, p, _)| p[1]).collect();
            self.used_gaze
                .extend(valid_gaze[lo..hi].iter().map(|(_, _, i)| *i));
            return TickGaze {
                norm: Some([median(xs), median(ys)]),
                samples: (hi - lo) as u32,
                filled: false,
            };
        }
        // lo == hi: the last valid sample before the window is lo-1, the next is hi.
        match (
            lo.checked_sub(1).and_then(|i| valid_gaze.get(i)),
            valid_gaze.get(hi),
        ) {
            (Some(&(ta, pa, _)), Some(&(tb, pb, _))) if tb - ta <= self.opts.gaze_fill_max_s => {
                let w = ((t - ta) / (tb - ta)).clamp(0.0, 1.0);
                TickGaze {
                    norm: Some([pa[0] + w * (pb[0] - pa[0]), pa[1] + w * (pb[1] - pa[1])]),
                    samples: 0,
                    filled: true,
                }
            }
            _ => TickGaze {
                norm: None,
                samples: 0,
                filled: false,
            },
        }
    }
}

/// `action[t] = state[t+1] - state[t]`; the last frame's action is zero and flagged.
fn fill_actions(frames: &mut [Frame]) {
    let n = frames.len();
    for i in 0..n {
        if i + 1 < n {
            let next = frames[i + 1].state;
            let f = &mut frames[i];
            for ((a, n), s) in f.action.iter_mut().zip(next).zip(f.state) {
                *a = n - s;
            }
        } else {
            frames[i].action = [0.0; 10];
            frames[i].action_is_pad = true;
        }
    }
}

/// Keep the source bytes when the frame already has the stored size; else resize and
/// re-encode (JPEG q90, deterministic).
fn store_image(
    img: LoadedImage,
    path: &std::path::Path,
    opts: &SyncOptions,
) -> Result<(Vec<u8>, ImageEncoding, bool)> {
    if img.width_px == opts.width_px && img.height_px == opts.height_px {
        return Ok((img.bytes, img.encoding, false));
    }
    let decoded = image::load_from_memory(&img.bytes)
        .map_err(|e| Error::invalid(path, format!("image does not decode: {e}")))?;
    let resized = decoded
        .resize_exact(
            opts.width_px,
            opts.height_px,
            image::imageops::FilterType::Triangle,
        )
        .to_rgb8();
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
        .encode_image(&resized)
        .map_err(|e| Error::invalid(path, format!("re-encoding failed: {e}")))?;
    Ok((out, ImageEncoding::Jpeg, true))
}

/// Index of the element whose time is nearest `t` (elements sorted by time).
fn nearest<T>(items: &[T], t: f64, time: impl Fn(&T) -> f64) -> Option<usize> {
    if items.is_empty() {
        return None;
    }
    let i = items.partition_point(|x| time(x) < t);
    let candidates = [i.checked_sub(1), (i < items.len()).then_some(i)];
    candidates.into_iter().flatten().min_by(|&a, &b| {
        (time(&items[a]) - t)
            .abs()
            .total_cmp(&(time(&items[b]) - t).abs())
    })
}

/// The bracketing indices (a, b) with time(a) <= t <= time(b), clamped at the ends, and the
/// weight of b.
fn bracket<T>(items: &[T], t: f64, time: impl Fn(&T) -> f64) -> (usize, usize, f64) {
    let i = items.partition_point(|x| time(x) <= t);
    if i == 0 {
        return (0, 0, 0.0);
    }
    if i >= items.len() {
        let last = items.len() - 1;
        return (last, last, 0.0);
    }
    let (a, b) = (i - 1, i);
    let (ta, tb) = (time(&items[a]), time(&items[b]));
    let w = if tb > ta { (t - ta) / (tb - ta) } else { 0.0 };
    (a, b, w.clamp(0.0, 1.0))
}

fn interpolate_pose(robot: &[RobotSample], t: f64) -> ([f64; 3], Quat, (usize, usize)) {
    let (a, b, w) = bracket(robot, t, |s| s.t_session_s);
    let (sa, sb) = (&robot[a], &robot[b]);
    let pos = [
        sa.tcp_in_base_m[0] + w * (sb.tcp_in_base_m[0] - sa.tcp_in_base_m[0]),
        sa.tcp_in_base_m[1] + w * (sb.tcp_in_base_m[1] - sa.tcp_in_base_m[1]),
        sa.tcp_in_base_m[2] + w * (sb.tcp_in_base_m[2] - sa.tcp_in_base_m[2]),
    ];
    let qa = Quat::from_rotvec(sa.tcp_rotvec_rad);
    let qb = Quat::from_rotvec(sb.tcp_rotvec_rad);
    (pos, qa.slerp(qb, w), (a, b))
}

fn interpolate_scalar<T>(
    items: &[T],
    t: f64,
    time: impl Fn(&T) -> f64,
    value: impl Fn(&T) -> f64,
) -> f64 {
    let (a, b, w) = bracket(items, t, &time);
    let (va, vb) = (value(&items[a]), value(&items[b]));
    va + w * (vb - va)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_and_bracket() {
        let ts = [0.0, 1.0, 2.0, 3.0];
        assert_eq!(nearest(&ts, 1.4, |x| *x), Some(1));
        assert_eq!(nearest(&ts, 1.6, |x| *x), Some(2));
        assert_eq!(nearest(&ts, -5.0, |x| *x), Some(0));
        assert_eq!(nearest(&ts, 9.0, |x| *x), Some(3));
        assert_eq!(bracket(&ts, 1.25, |x| *x), (1, 2, 0.25));
        assert_eq!(bracket(&ts, 3.0, |x| *x), (3, 3, 0.0));
        assert_eq!(bracket(&ts, -1.0, |x| *x), (0, 0, 0.0));
    }

    #[test]
    fn median_even_and_odd() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), 2.5);
    }
}
