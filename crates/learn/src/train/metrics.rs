//! What a run measured and reports: the per-epoch figures `metrics.json` holds (read back by
//! `inspect` and by `--resume`) and the lines printed at the end. Its own file because other
//! crates read these types without caring how training works.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use gazeline_nn::config::ModelConfig;

/// One epoch's figures (`metrics.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochMetrics {
    pub epoch: usize,
    pub steps: usize,
    pub train_loss: f64,
    /// Policy only: the two parts of the loss.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_action_loss: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_transition_loss: Option<f64>,
    pub val_loss: Option<f64>,
}

/// `metrics.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainMetrics {
    pub epochs: Vec<EpochMetrics>,
    /// Loss of every optimizer step, in order.
    pub step_loss: Vec<f64>,
}

/// What a run did.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    pub out: PathBuf,
    pub config: ModelConfig,
    pub metrics: TrainMetrics,
    pub resumed_from_epoch: Option<usize>,
}

/// The end-of-run lines: where the model went and its losses.
pub fn render_summary(s: &TrainSummary) -> String {
    let mut out = String::new();
    if let Some(e) = s.resumed_from_epoch {
        out.push_str(&format!("resumed after epoch {e}\n"));
    }
    for e in &s.metrics.epochs {
        out.push_str(&format!(
            "epoch {:>3}  steps {:>5}  train loss {:>9.4}  val loss {:>9}\n",
            e.epoch,
            e.steps,
            e.train_loss,
            e.val_loss.map_or("-".to_string(), |v| format!("{v:.4}")),
        ));
    }
    out.push_str(&format!(
        "wrote {} (net {:?}, arch {})\n",
        s.out.display(),
        s.config.net,
        s.config.arch.as_str()
    ));
    out
}
