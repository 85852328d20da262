//! `annotations.toml`: manual subtask boundaries and scene facts used by the metrics.
//! Everything is optional; `synth` writes the ground truth here.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::config::toml_error;
use gazeline_base::error::{IoContext, Result};

pub const ANNOTATIONS_FILE: &str = "annotations.toml";

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Annotations {
    /// Manual subtask boundaries: subtask name -> start time in session seconds. The first
    /// subtask starts at the episode start; each later one at its listed time.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub subtask_start_s: BTreeMap<String, f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene: Option<SceneFacts>,
    /// Set by `synth`: the generator's own record of what happened, for checks.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ground_truth: Option<GroundTruth>,
}

/// Facts about the scene that the metrics need.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFacts {
    /// Plate name -> centre in left-image pixels of the stored frame at the session start.
    pub plate_centers_left_px: BTreeMap<String, [f64; 2]>,
    /// Names of the source plates (those that can hold the green apple).
    pub source_plates: Vec<String>,
    /// The plate that held the green apple at the start.
    pub green_plate: String,
    pub target_plate: String,
}

/// What `synth` knows for sure; ingest never reads it for processing, tests compare against it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroundTruth {
    /// Gripper events in session time, in order.
    pub events: Vec<TrueEvent>,
    /// Subtask name -> start (session s), as the generator defined the phases.
    pub subtask_start_s: BTreeMap<String, f64>,
    /// Generator rates, so `inspect` can be checked against them.
    pub camera_fps: f64,
    pub gaze_hz: f64,
    pub robot_hz: f64,
    /// Plate centres in the robot base frame (m).
    pub plate_centers_in_base_m: BTreeMap<String, [f64; 3]>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrueEvent {
    /// `grasp` (gripper closing) or `release` (opening).
    pub kind: String,
    pub t_session_s: f64,
}

impl Annotations {
    pub fn load(file: &Path) -> Result<Annotations> {
        let text = std::fs::read_to_string(file).at(file)?;
        toml::from_str(&text).map_err(|e| toml_error(file, &text, e))
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("annotations serialize")
    }
}
