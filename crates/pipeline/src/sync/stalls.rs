//! Stalls: gaps in the camera, robot or gripper stream long enough that some grid ticks are
//! stale, found per stream, decided by the [`StallPolicy`] (flag, split or refuse) and worded
//! for the report. Whether a long one splits the session is decided here; `synchronize_parts`
//! cuts the parts.

use serde::{Deserialize, Serialize};

use gazeline_base::error::{Error, Result};
use gazeline_session::Session;

use super::spans::stream_times;
use super::{StallPolicy, SyncOptions};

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

/// The one-line description of a stall for the report's warnings.
pub(super) fn stall_message(s: &Stall, opts: &SyncOptions) -> String {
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
pub(super) fn find_stalls(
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
