//! `config.json` of a model folder (`docs/model.md`): one schema for both networks, so a folder
//! says what it holds and how to rebuild it before a tensor is read.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::encoder::ConvStackConfig;

pub const MODEL_FORMAT: &str = "gazeline-model/1";
pub const CONFIG_FILE: &str = "config.json";
pub const WEIGHTS_FILE: &str = "model.safetensors";
pub const METRICS_FILE: &str = "metrics.json";

/// Which network a folder holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Net {
    Gaze,
    Policy,
}

/// The temporal block between the embedding and the heads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Arch {
    /// Causal Transformer encoder (the paper's model).
    Transformer,
    /// One LSTM layer (the paper's recurrent baseline).
    Lstm,
    /// One Linear + ReLU per step, no memory (the paper's non-sequential baseline).
    Nonseq,
}

impl Net {
    /// Every network, in the spelling of `config.json` and the command line.
    pub const ALL: [Net; 2] = [Net::Gaze, Net::Policy];

    pub fn as_str(self) -> &'static str {
        match self {
            Net::Gaze => "gaze",
            Net::Policy => "policy",
        }
    }
}

impl std::str::FromStr for Net {
    type Err = String;
    fn from_str(s: &str) -> Result<Net, String> {
        Net::ALL
            .into_iter()
            .find(|n| n.as_str() == s)
            .ok_or_else(|| format!("unknown network {s:?}: expected gaze or policy"))
    }
}

impl std::str::FromStr for Arch {
    type Err = String;
    fn from_str(s: &str) -> Result<Arch, String> {
        Arch::ALL
            .into_iter()
            .find(|a| a.as_str() == s)
            .ok_or_else(|| {
                format!("unknown architecture {s:?}: expected transformer, lstm or nonseq")
            })
    }
}

impl Arch {
    /// Every temporal block, in the spelling of `config.json` and the command line.
    pub const ALL: [Arch; 3] = [Arch::Transformer, Arch::Lstm, Arch::Nonseq];

    pub fn as_str(self) -> &'static str {
        match self {
            Arch::Transformer => "transformer",
            Arch::Lstm => "lstm",
            Arch::Nonseq => "nonseq",
        }
    }
}

/// How a gaze point is read from the mixture.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GazeReadout {
    /// The mean of the component with the largest weight.
    MaxWeight,
    /// The component mean where the mixture density is highest.
    Mode,
}

/// Per-dimension mean and std of the training split (z-scoring of state and action).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalization {
    pub state_mean: Vec<f32>,
    pub state_std: Vec<f32>,
    pub action_mean: Vec<f32>,
    pub action_std: Vec<f32>,
}

impl Normalization {
    /// No scaling (models made outside `train`, tests).
    pub fn identity() -> Normalization {
        Normalization {
            state_mean: vec![0.0; 10],
            state_std: vec![1.0; 10],
            action_mean: vec![0.0; 10],
            action_std: vec![1.0; 10],
        }
    }
}

/// Where a model came from (`training` in config.json).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainingInfo {
    pub dataset: String,
    /// sha256 over the training episodes' Parquet hashes, in order.
    pub dataset_sha256: String,
    pub train_episodes: usize,
    pub val_episodes: usize,
    pub seed: u64,
    pub epochs: usize,
    pub steps: usize,
    pub batch_size: usize,
    pub optimizer: String,
    pub learning_rate: f64,
    pub weight_decay: f64,
    pub final_train_loss: Option<f64>,
    pub final_val_loss: Option<f64>,
    pub command: String,
    /// Policy only: the gaze model whose predictions were the gaze input (and the foveae's
    /// centre) in training, in place of the recorded gaze; absent: the recorded gaze.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy_gaze: Option<String>,
}

/// `config.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    pub format: String,
    pub net: Net,
    pub arch: Arch,
    /// Side of the square network input (global image, foveated crop).
    pub image_size: usize,
    /// The global encoder's (gaze) or the foveated encoder's (policy) conv stack.
    pub conv_channels: Vec<usize>,
    pub conv_strides: Vec<usize>,
    /// Spatial-softmax keypoints (the global encoder's last channel count).
    pub keypoints: usize,
    pub d_model: usize,
    pub n_heads: usize,
    pub n_layers: usize,
    pub ff_dim: usize,
    pub dropout: f64,
    pub mdn_components: usize,
    /// Hidden width of the MDN, action and transition MLPs.
    pub mdn_hidden: usize,
    /// W of the positional encoding at inference.
    pub pe_base: f64,
    /// W is drawn uniformly from this range once per minibatch in training.
    pub pe_base_train_range: [f64; 2],
    pub gaze_readout: GazeReadout,
    /// The stored frame size the gaze coordinates refer to, `[w, h]`.
    pub frame_size: [u32; 2],
    pub normalization: Normalization,
    /// How the transition target is measured (`mean_abs_diff`: mean_k |d_{t+1,k} - d_{t,k}|).
    #[serde(default = "default_transition_measure")]
    pub transition_measure: String,
    /// Threshold C of the paper's Algorithm 1.
    #[serde(default = "default_transition_threshold")]
    pub transition_threshold: f64,
    #[serde(default)]
    pub training: Option<TrainingInfo>,
    /// Free-form notes (kept on round trips).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub notes: BTreeMap<String, String>,
}

fn default_transition_measure() -> String {
    "mean_abs_diff".into()
}
fn default_transition_threshold() -> f64 {
    0.9
}

impl ModelConfig {
    /// The paper's sizes for `net`/`arch` (see `docs/model.md`).
    pub fn paper(net: Net, arch: Arch) -> ModelConfig {
        let (conv_channels, conv_strides) = match net {
            Net::Gaze => {
                let c = ConvStackConfig::global_default();
                (c.conv_channels, c.conv_strides)
            }
            Net::Policy => (vec![16, 32, 32, 32], vec![2, 2, 2, 1]),
        };
        ModelConfig {
            format: MODEL_FORMAT.into(),
            net,
            arch,
            image_size: 64,
            keypoints: 16,
            conv_channels,
            conv_strides,
            d_model: 64,
            n_heads: 4,
            n_layers: 2,
            ff_dim: 128,
            dropout: 0.1,
            mdn_components: 8,
            mdn_hidden: 200,
            pe_base: 10000.0,
            pe_base_train_range: [2000.0, 20000.0],
            gaze_readout: GazeReadout::MaxWeight,
            frame_size: [256, 256],
            normalization: Normalization::identity(),
            transition_measure: default_transition_measure(),
            transition_threshold: default_transition_threshold(),
            training: None,
            notes: BTreeMap::new(),
        }
    }

    pub fn conv_stack(&self) -> ConvStackConfig {
        ConvStackConfig {
            conv_channels: self.conv_channels.clone(),
            conv_strides: self.conv_strides.clone(),
        }
    }

    /// Checks what the networks rely on; the message names the key.
    pub fn validate(&self) -> Result<(), String> {
        if self.format != MODEL_FORMAT {
            return Err(format!(
                "format is {:?}, expected {MODEL_FORMAT:?}",
                self.format
            ));
        }
        if self.conv_channels.is_empty() || self.conv_channels.len() != self.conv_strides.len() {
            return Err(
                "conv_channels and conv_strides must have the same, non-zero length".into(),
            );
        }
        if self.net == Net::Gaze && self.conv_channels.last() != Some(&self.keypoints) {
            return Err(format!(
                "the last of conv_channels ({:?}) must equal keypoints ({})",
                self.conv_channels.last(),
                self.keypoints
            ));
        }
        if self.d_model == 0 || !self.d_model.is_multiple_of(2) {
            return Err(format!(
                "d_model must be even and > 0, got {}",
                self.d_model
            ));
        }
        if self.arch == Arch::Transformer
            && (self.n_heads == 0
                || !self.d_model.is_multiple_of(self.n_heads)
                || self.n_layers == 0)
        {
            return Err(format!(
                "d_model ({}) must be a multiple of n_heads ({}) and n_layers > 0",
                self.d_model, self.n_heads
            ));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(format!("dropout must be in [0, 1), got {}", self.dropout));
        }
        let n = &self.normalization;
        for (name, v) in [
            ("state_mean", &n.state_mean),
            ("state_std", &n.state_std),
            ("action_mean", &n.action_mean),
            ("action_std", &n.action_std),
        ] {
            if v.len() != 10 {
                return Err(format!(
                    "normalization.{name} must have 10 values, got {}",
                    v.len()
                ));
            }
        }
        Ok(())
    }

    pub fn load(path: &Path) -> gazeline_base::error::Result<ModelConfig> {
        use gazeline_base::error::{Error, IoContext};
        let text = std::fs::read_to_string(path).at(path)?;
        let cfg: ModelConfig = serde_json::from_str(&text)
            .map_err(|e| Error::invalid(path, format!("line {}: {e}", e.line())))?;
        cfg.validate().map_err(|e| Error::invalid(path, e))?;
        Ok(cfg)
    }
}
