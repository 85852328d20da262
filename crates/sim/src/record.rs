//! Rollouts as datasets: each trial is written as the session folder a rig would leave behind
//! (stereo JPEG folders + timestamps CSV, a plain gaze CSV with the predicted gaze, a UR RTDE
//! CSV with the gripper register, `session.toml`, `annotations.toml` with the plates), and the
//! folders are then ingested by `gazeline_pipeline::ingest`, so a rollout dataset is made by
//! the very code that makes every other dataset: MCAP, Parquet, `dataset.json` and reports in
//! the same layout, and `analyze`, `export`, `verify` and Foxglove work on it unchanged.
//!
//! Clocks: session time = step / fps exactly; the camera stamps host Unix time from a fixed
//! epoch ([`HOST_EPOCH_US`]), gaze and robot write session seconds. So the 5 Hz grid lands on
//! the recorded samples and the episode's frames, states and gaze are the simulator's (the
//! gripper through its 0-255 register, i.e. to 1/255).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use gazeline_base::clock::ClockMap;
use gazeline_base::error::{IoContext, Result};
use gazeline_base::fsutil::write_bytes_atomic;
use gazeline_base::geometry::Quat;
use gazeline_pipeline::ingest::{self, ActionLabels, IngestOptions, IngestSummary};
use gazeline_pipeline::sync::SyncOptions;
use gazeline_session::annotations::SceneFacts;
use gazeline_session::config::{
    DisplayedImage, GazeConfig, GazeFormat, GazeUnits, SESSION_FORMAT_VERSION,
};
use gazeline_session::{Annotations, SessionConfig, ANNOTATIONS_FILE, SESSION_FILE};
use gazeline_synth::formats::{micros_6dp, push_rtde_row, py_repr, rtde_header, RtdeRow};
use gazeline_synth::scene::{PLATE_NAMES, TARGET_PLATE};

use crate::env::{decode_state, Event};
use crate::rollout::TrialRun;
use crate::success::Outcome;

/// Host clock of the first frame of every rollout (µs of Unix time, 2027-01-15): fixed, so a
/// rollout's files do not depend on when it ran.
pub const HOST_EPOCH_US: u64 = 1_800_000_000_000_000;
/// Session-relative paths (the layout `synth` writes).
pub const LEFT_DIR: &str = "camera/left";
pub const RIGHT_DIR: &str = "camera/right";
pub const TIMESTAMPS_CSV: &str = "camera/timestamps.csv";
pub const GAZE_FILE: &str = "gaze/gaze.csv";
pub const ROBOT_FILE: &str = "robot/robot_data.csv";
/// Per-trial sidecar (what the dataset cannot hold: exclusions, p and r, events, outcome).
pub const TRIALS_DIR: &str = "trials";

/// The episode id of trial `index` of a system: also the session folder's name.
pub fn episode_id(system: &str, seed: u64, index: usize) -> String {
    format!("sim_{system}_s{seed}_{index:04}")
}

/// One step of the sidecar.
#[derive(Debug, Clone, Serialize)]
pub struct StepSidecar {
    pub step: usize,
    pub state: [f32; 10],
    pub action: [f32; 10],
    pub gaze_left_px: Option<[f32; 2]>,
    pub excluded: bool,
    pub p: Option<f32>,
    pub r: Option<f32>,
    pub events: Vec<Event>,
    pub apples_in_base: [[f64; 3]; 2],
    /// The state-feedback operator's action at this state (`--expert-labels`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub expert_action: Option<[f32; 10]>,
}

/// `trials/<episode>.json`.
#[derive(Debug, Clone, Serialize)]
pub struct TrialSidecar {
    pub episode: String,
    pub trial: usize,
    pub seed: u64,
    pub green_plate: String,
    pub outcome: Outcome,
    pub excluded_steps: Vec<usize>,
    pub steps: Vec<StepSidecar>,
    /// The gaze Transformer's last-layer attention rows (kept steps only; empty otherwise).
    pub attention: Vec<Vec<f32>>,
}

impl TrialSidecar {
    pub fn of(run: &TrialRun, episode: &str, seed: u64) -> TrialSidecar {
        TrialSidecar {
            episode: episode.to_string(),
            trial: run.trial.index,
            seed,
            green_plate: run.trial.green_plate_name().to_string(),
            outcome: run.outcome,
            excluded_steps: run
                .steps
                .iter()
                .filter(|s| s.excluded)
                .map(|s| s.step)
                .collect(),
            steps: run
                .steps
                .iter()
                .map(|s| StepSidecar {
                    step: s.step,
                    state: s.state,
                    action: s.action,
                    gaze_left_px: s.gaze_left_px,
                    excluded: s.excluded,
                    p: s.p,
                    r: s.r,
                    events: s.events.clone(),
                    apples_in_base: s.apples_in_base,
                    expert_action: s.expert_action,
                })
                .collect(),
            attention: run
                .steps
                .iter()
                .filter(|s| !s.excluded)
                .filter_map(|s| s.attention.clone())
                .collect(),
        }
    }

    pub fn write(&self, system_dir: &Path) -> Result<PathBuf> {
        let path = system_dir
            .join(TRIALS_DIR)
            .join(format!("{}.json", self.episode));
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).at(parent)?;
        }
        let json = serde_json::to_string_pretty(self).expect("the sidecar serializes");
        write_bytes_atomic(&path, format!("{json}\n").as_bytes())?;
        Ok(path)
    }
}

fn session_config(run: &TrialRun, episode: &str) -> SessionConfig {
    let rig = run.trial.scene.rig;
    SessionConfig {
        format_version: SESSION_FORMAT_VERSION,
        session_id: episode.to_string(),
        task: "replace".to_string(),
        instruction: Some(gazeline_synth::plan::INSTRUCTION.to_string()),
        camera: gazeline_synth::plan::camera_config(
            &rig,
            ClockMap {
                offset_s: -(HOST_EPOCH_US as f64 / 1e6),
                drift_ppm: 0.0,
            },
        ),
        gaze: GazeConfig {
            format: GazeFormat::PlainCsv,
            file: PathBuf::from(GAZE_FILE),
            clock: ClockMap {
                offset_s: 0.0,
                drift_ppm: 0.0,
            },
            displayed_image: DisplayedImage::Left,
            time_column: None,
            min_confidence: None,
            units: Some(GazeUnits::Px),
            image_size_px: Some([rig.intrinsics.width_px, rig.intrinsics.height_px]),
            columns: None,
            topic: None,
            stamp: None,
            blinks: None,
            stream: None,
            channels: None,
        },
        robot: gazeline_synth::plan::robot_config(
            ROBOT_FILE,
            ClockMap {
                offset_s: 0.0,
                drift_ppm: 0.0,
            },
        ),
        annotations: Some(PathBuf::from(ANNOTATIONS_FILE)),
    }
}

fn annotations(run: &TrialRun) -> Annotations {
    let scene = &run.trial.scene;
    let plate_centers_left_px: BTreeMap<String, [f64; 2]> = (0..3)
        .filter_map(|i| {
            scene
                .left_px_of(scene.plate_top_in_base(i))
                .map(|px| (PLATE_NAMES[i].to_string(), px))
        })
        .collect();
    Annotations {
        subtask_start_s: BTreeMap::new(),
        scene: Some(SceneFacts {
            plate_centers_left_px,
            source_plates: vec![PLATE_NAMES[0].to_string(), PLATE_NAMES[1].to_string()],
            green_plate: run.trial.green_plate_name().to_string(),
            target_plate: PLATE_NAMES[TARGET_PLATE].to_string(),
        }),
        ground_truth: None,
    }
}

/// Write one rollout as a session folder `dir` (created; frames of an earlier run replaced).
pub fn write_session(run: &TrialRun, episode: &str, fps: u32, dir: &Path) -> Result<()> {
    let left = dir.join(LEFT_DIR);
    let right = dir.join(RIGHT_DIR);
    for d in [&left, &right, &dir.join("gaze"), &dir.join("robot")] {
        std::fs::create_dir_all(d).at(d)?;
    }
    let dt_us = 1_000_000 / u64::from(fps.max(1));
    let mut stamps = String::from("frame_index,t_left_s,t_right_s\n");
    let mut gaze = String::from("time,x,y,valid\n");
    let eol = "\r\n";
    let mut robot = rtde_header().join(" ");
    robot.push_str(eol);
    // The state after the last action, so the last frame's action is a real difference.
    let mut states: Vec<[f32; 10]> = run.steps.iter().map(|s| s.state).collect();
    states.push(run.final_world.state());
    for s in &run.steps {
        let name = gazeline_synth::frame_file_name(s.step as u64);
        write_bytes_atomic(&left.join(&name), &s.jpeg[0])?;
        write_bytes_atomic(&right.join(&name), &s.jpeg[1])?;
        let t_us = HOST_EPOCH_US + s.step as u64 * dt_us;
        stamps.push_str(&format!(
            "{},{},{}\n",
            s.step,
            micros_6dp(t_us),
            micros_6dp(t_us)
        ));
        let t_s = s.step as f64 / f64::from(fps);
        match s.gaze_left_px {
            Some([x, y]) => gaze.push_str(&format!(
                "{},{},{},1\n",
                py_repr(t_s),
                py_repr(f64::from(x)),
                py_repr(f64::from(y))
            )),
            None => gaze.push_str(&format!("{},,,0\n", py_repr(t_s))),
        }
    }
    for (k, s) in states.iter().enumerate() {
        let (p, rpy, closure) = decode_state(s);
        let rv = Quat::from_rpy(rpy).to_rotvec();
        push_rtde_row(
            &mut robot,
            &RtdeRow {
                timestamp: k as f64 / f64::from(fps),
                tcp_pose: [p[0], p[1], p[2], rv[0], rv[1], rv[2]],
                tcp_speed: [0.0; 6],
                gripper_raw: (closure * 255.0).round() as i32,
                speed_scaling: 1.0,
                runtime_state: 2,
            },
            eol,
        );
    }
    write_bytes_atomic(&dir.join(TIMESTAMPS_CSV), stamps.as_bytes())?;
    write_bytes_atomic(&dir.join(GAZE_FILE), gaze.as_bytes())?;
    write_bytes_atomic(&dir.join(ROBOT_FILE), robot.as_bytes())?;
    write_bytes_atomic(
        &dir.join(ANNOTATIONS_FILE),
        annotations(run).to_toml().as_bytes(),
    )?;
    let cfg = session_config(run, episode);
    write_bytes_atomic(&dir.join(SESSION_FILE), cfg.to_toml().as_bytes())?;
    Ok(())
}

/// Who [`ExpertLabels`] name as the labeller in each episode's report.
pub const EXPERT_LABEL_SOURCE: &str = "gazeline sim: state-feedback expert (DAgger relabelling)";

/// The expert's actions of each labelled trial, by episode id (`--expert-labels`).
pub type ExpertLabels = BTreeMap<String, Vec<[f32; 10]>>;

/// The expert's actions of a trial, when it was labelled.
pub fn expert_actions(run: &TrialRun) -> Option<Vec<[f32; 10]>> {
    run.steps.iter().map(|s| s.expert_action).collect()
}

/// Ingest the session folders under `sessions` into the dataset `out` at `fps`. Plain
/// rollouts are evaluation data: every episode on the `val` side (`analyze`'s default split
/// finds them). Rollouts with expert labels are training data for the next policy: their
/// actions are the expert's and they split 90/10 like any ingest.
pub fn ingest_sessions(
    sessions: &Path,
    out: &Path,
    fps: u32,
    progress: bool,
    labels: &ExpertLabels,
) -> Result<IngestSummary> {
    let opts = IngestOptions {
        sync: SyncOptions {
            fps,
            ..SyncOptions::default()
        },
        val_fraction: if labels.is_empty() { 1.0 } else { 0.1 },
        progress,
        action_labels: labels
            .iter()
            .map(|(id, actions)| {
                let l = ActionLabels {
                    source: EXPERT_LABEL_SOURCE.to_string(),
                    actions: actions.clone(),
                };
                (id.clone(), l)
            })
            .collect(),
        ..IngestOptions::default()
    };
    ingest::run(&[sessions.to_path_buf()], out, &opts)
}
