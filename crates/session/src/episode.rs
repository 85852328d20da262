//! The canonical dataset unit: fixed-rate frames with images, state, action, gaze and subtask.
//! Readers produce a [`crate::Session`]; `sync` turns it into an [`Episode`]; writers
//! consume Episodes and never learn which device format a session came from.

use serde::{Deserialize, Serialize};

use crate::ImageEncoding;

/// Names of the 10 state (and action) dimensions, in order.
pub const STATE_NAMES: [&str; 10] = [
    "tcp_x_m",
    "tcp_y_m",
    "tcp_z_m",
    "cos_roll",
    "sin_roll",
    "cos_pitch",
    "sin_pitch",
    "cos_yaw",
    "sin_yaw",
    "gripper_closure",
];

/// The state vector of [`STATE_NAMES`] from a TCP position (m, robot base), its roll, pitch and
/// yaw (rad, R = Rz(yaw) Ry(pitch) Rx(roll)) and the gripper closure: angles as cos/sin pairs
/// so that nothing wraps at +-pi. The one encoding, for the sync and the simulator alike.
pub fn encode_state(tcp_in_base_m: [f64; 3], rpy_rad: [f64; 3], closure: f64) -> [f32; 10] {
    let [roll, pitch, yaw] = rpy_rad;
    [
        tcp_in_base_m[0] as f32,
        tcp_in_base_m[1] as f32,
        tcp_in_base_m[2] as f32,
        roll.cos() as f32,
        roll.sin() as f32,
        pitch.cos() as f32,
        pitch.sin() as f32,
        yaw.cos() as f32,
        yaw.sin() as f32,
        closure as f32,
    ]
}

/// One frame of the fixed-rate grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Contiguous from 0; `timestamp_s = frame_index / fps` exactly.
    pub frame_index: u32,
    /// Encoded stored frames (JPEG or PNG bytes, as in the source when the size matches).
    pub image_left: Vec<u8>,
    pub image_right: Vec<u8>,
    /// State (see [`STATE_NAMES`]): TCP xyz (m, base), cos/sin of roll, pitch, yaw, gripper [0, 1].
    pub state: [f32; 10],
    /// `state[t+1] - state[t]`; zero on the last frame.
    pub action: [f32; 10],
    /// True on the last frame, whose action is zero padding rather than a real difference.
    pub action_is_pad: bool,
    /// Gaze in pixels of the stored left/right frame (origin top-left); `None` when invalid.
    pub gaze_left_px: Option<[f32; 2]>,
    pub gaze_right_px: Option<[f32; 2]>,
    /// Valid raw eye-tracker samples aggregated into this frame's gaze (0 when filled or invalid).
    pub gaze_samples: u32,
    /// The gaze was filled across a short gap (blink) rather than measured in this window.
    pub gaze_filled: bool,
    /// Index into the task's subtask names; `None` when segmentation found no fitting events.
    pub subtask_index: Option<u8>,
    /// Audit trail: session time of the grid tick, and the raw clock times used for it.
    pub t_session_s: f64,
    pub camera_frame_index: u64,
    pub t_camera_device_s: f64,
    pub t_camera_session_s: f64,
    /// `t_session_s - t_camera_session_s`: how old the image is at the tick (negative when the
    /// frame was captured after it).
    pub camera_frame_age_s: f64,
    /// The camera had no frame within its tolerance of the tick (a stall): the image is the
    /// nearest one there was, and `camera_frame_age_s` says how far off it is.
    pub camera_stale: bool,
    /// The larger of the distances from the tick to the nearest robot row and to the nearest
    /// gripper sample, in s: how far the interpolated state reaches across missing data.
    pub state_age_s: f64,
    /// The robot or the gripper had no sample within its tolerance of the tick: the state is
    /// interpolated across a gap in the log.
    pub state_stale: bool,
}

impl Frame {
    pub fn timestamp_s(&self, fps: u32) -> f64 {
        self.frame_index as f64 / fps as f64
    }
}

/// Where one subtask starts, and whether a person or the gripper events put it there.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SubtaskBoundary {
    pub subtask: String,
    /// First frame of the subtask.
    pub start_frame: u32,
    /// `events` (found from the gripper) or `manual` (annotations or an overrides file).
    pub source: BoundarySource,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BoundarySource {
    Events,
    Manual,
}

/// A synchronized episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// Episode id (= the session id); names the output files.
    pub id: String,
    pub session_id: String,
    pub task: String,
    pub instruction: Option<String>,
    pub fps: u32,
    /// Stored frame size (both eyes alike).
    pub width_px: u32,
    pub height_px: u32,
    pub image_encoding: ImageEncoding,
    /// Whether the source has a separate right-eye gaze (else `gaze_right_px` is always `None`).
    pub has_right_gaze: bool,
    pub subtask_names: Vec<String>,
    /// One per subtask found, in order; empty when the events did not fit the task.
    pub subtasks: Vec<SubtaskBoundary>,
    /// Session time of frame 0.
    pub t0_session_s: f64,
    pub frames: Vec<Frame>,
}

impl Episode {
    pub fn duration_s(&self) -> f64 {
        self.frames.len() as f64 / self.fps as f64
    }
}
