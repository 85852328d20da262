//! The Replace task as a closed-loop environment (`gazeline sim`).
//!
//! Why: gazeline trains gaze and policy networks and analyses them on recordings, but a
//! recording cannot say whether a trained policy would do the task: its errors never compound
//! and its gaze never has to find the plate by itself. Here the networks act. Each step (at the
//! episode rate, 5 Hz by default) the world ([`env::World`]: TCP pose, gripper, two apples) is
//! rendered by `synth`'s own renderer into both eyes' 256x256 frames, stored as the dataset
//! stores them (JPEG, decoded back); the gaze predictor steps incrementally on the 64x64
//! global images; the foveae are cropped at its gaze exactly as training crops them; the policy
//! steps incrementally on foveae, gaze and state with the paper's Algorithm 1; its action
//! `a_t = s_{t+1} - s_t` moves the arm within the UR5's limits, and the apples move only when
//! the gripper closes around them.
//!
//! - [`env`]: the world, its rules, the trial's seeded scene, the renderers.
//! - [`agent`]: what acts: [`agent::ModelAgent`] (the networks + Algorithm 1) and the scripted
//!   agents the tests use ([`agent::PlannerReplay`]).
//! - [`expert`]: a state-feedback operator that carries on with the task from any world: the
//!   DAgger labeller (`--expert-labels`) and a test that every state the rules allow can be
//!   recovered.
//! - [`rollout`]: one trial, start to end, with its per-step record.
//! - [`success`]: the paper's per-subtask success and Wilson intervals.
//! - [`report`]: the table, the JSON report, the figure (like the paper's Fig. accuracy).
//! - [`record`]: rollouts written as an ingested dataset (MCAP + Parquet + `dataset.json`).
//! - [`system`]: one system over N trials: run, write, ingest, summarize.
//! - `rrd` (feature `rerun`): a Rerun recording per trial (gaze, attention, exclusions).
//! - [`demo`]: `gazeline demo`, the whole flow on `sample_logs/` ending in a few closed-loop
//!   trials; it lives here because this is the one crate above every stage it runs.
//!
//! Everything is a function of `(seed, trial index)` and the models: `--trials N --seed S`
//! gives the same bytes on every run and thread count.

pub mod agent;
pub mod demo;
pub mod env;
pub mod expert;
pub mod record;
pub mod report;
pub mod rollout;
#[cfg(feature = "rerun")]
pub mod rrd;
pub mod study;
pub mod success;
pub mod system;

use serde::Serialize;

/// What can go wrong in a simulation run.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A file could not be read or written (model folders, outputs).
    #[error(transparent)]
    Base(#[from] gazeline_base::Error),
    /// A network step failed (shape mismatch between a model and the simulator's inputs).
    #[error("network step failed: {0}")]
    Network(#[from] candle_core::Error),
}

pub type Result<T, E = SimError> = std::result::Result<T, E>;

/// The environment's settings. The defaults are the ones `docs/sim.md` states.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Config {
    /// Control rate (steps per second): the episode rate the models were trained at.
    pub fps: u32,
    /// A trial that has not placed the red apple by then fails its remaining subtasks.
    pub time_limit_s: f64,
    /// Algorithm 1's exclusion of stationary steps (on in the paper).
    pub exclusion: bool,
    /// The exclusion threshold C; `None`: the policy's `transition_threshold` (0.9).
    pub threshold: Option<f32>,
    /// An apple is grasped only if its centre is this close to the TCP when the fingers close
    /// to its width.
    pub grasp_radius_m: f64,
    /// How far the fingers press into a held apple (what stops them short of its diameter).
    pub max_squeeze_m: f64,
    /// UR5 limits applied to each commanded step.
    pub max_tcp_speed_m_s: f64,
    pub max_rotation_rad_s: f64,
    /// Gripper closure change per second (a 2F-140 closes its stroke in about 0.3-0.5 s).
    pub max_gripper_rate_per_s: f64,
    /// The TCP box (base frame, m): above the table by the fingers' reach, within the arm's.
    pub workspace_min_m: [f64; 3],
    pub workspace_max_m: [f64; 3],
    /// Linear substeps per step in which grasps and releases are resolved.
    pub substeps: usize,
    /// JPEG quality of the stored frames (synth's), so the networks see what training saw.
    pub jpeg_quality: u8,
    /// Label every step with the [`expert::Expert`]'s action, and write the rollout dataset
    /// with those actions in place of `s_{t+1} - s_t` (DAgger's relabelling).
    pub expert_labels: bool,
    /// Take the policy's gripper target as a close/open command: at or above this closure
    /// the gripper closes fully (the fingers stop on an apple), below it opens fully. `None`:
    /// the target is the finger position to go to (the paper's action).
    pub binary_gripper_at: Option<f64>,
}

impl Default for Config {
    fn default() -> Config {
        Config {
            fps: 5,
            time_limit_s: 30.0,
            exclusion: true,
            threshold: None,
            grasp_radius_m: 0.02,
            max_squeeze_m: 0.005,
            max_tcp_speed_m_s: 1.0,
            max_rotation_rad_s: std::f64::consts::PI,
            max_gripper_rate_per_s: 3.0,
            workspace_min_m: [0.2, -0.45, 0.02],
            workspace_max_m: [0.8, 0.45, 0.5],
            substeps: 8,
            jpeg_quality: gazeline_synth::JPEG_QUALITY,
            expert_labels: false,
            binary_gripper_at: None,
        }
    }
}

impl Config {
    /// Steps in a trial: the time limit at the control rate.
    pub fn max_steps(&self) -> usize {
        (self.time_limit_s * f64::from(self.fps)).round() as usize
    }
}
