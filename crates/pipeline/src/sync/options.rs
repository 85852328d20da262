//! The knobs of the synchronization ([`SyncOptions`], [`StallPolicy`]) and their defaults,
//! checked before any grid is built. Their own file because ingest, merge, shard recording and
//! the command line all set them without touching the grid.

use serde::{Deserialize, Serialize};

use gazeline_base::error::{Error, Result};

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
    pub(super) fn check(&self) -> Result<()> {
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
