//! The checkpoint behind `--resume`: after each epoch the weights, the optimizer's moments and
//! the run's position go to `MODEL_DIR/checkpoint`, and a resumed run loads them back and goes
//! on exactly as an uninterrupted one. Its own file because saving and loading must agree.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::init::Params;
use super::metrics::TrainMetrics;
use super::optim::AdamW;
use super::output::{safetensors_bytes, weights_map, write_json};
use super::{cerr, Trainer};
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_nn::config::{ModelConfig, WEIGHTS_FILE};

pub(super) const CHECKPOINT_DIR: &str = "checkpoint";
/// In the checkpoint folder, beside the weights.
pub(super) const STATE_FILE: &str = "state.json";
const OPTIMIZER_FILE: &str = "optimizer.safetensors";

#[derive(Debug, Clone, Serialize, Deserialize)]
struct CheckpointState {
    epochs_done: usize,
    steps: usize,
    optimizer_t: usize,
    metrics: TrainMetrics,
    config: ModelConfig,
}

impl Trainer<'_> {
    /// Weights, optimizer moments, metrics and position from the checkpoint in `ckpt_dir`,
    /// which must have been made with this config.
    pub(super) fn resume(&mut self, ckpt_dir: &Path, params: &Params) -> Result<()> {
        let state_path = ckpt_dir.join(STATE_FILE);
        let text = std::fs::read_to_string(&state_path).at(&state_path)?;
        let state: CheckpointState =
            serde_json::from_str(&text).map_err(|e| Error::invalid(&state_path, e.to_string()))?;
        if state.config != self.cfg {
            return Err(Error::invalid(
                &state_path,
                "the checkpoint was made with another model config or dataset; remove it or train into another folder",
            ));
        }
        let wpath = ckpt_dir.join(WEIGHTS_FILE);
        let weights = candle_core::safetensors::load(&wpath, self.dev)
            .map_err(|e| Error::invalid(&wpath, e.to_string()))?;
        params.set_from(&weights).map_err(cerr(&wpath))?;
        let opath = ckpt_dir.join(OPTIMIZER_FILE);
        let moments = candle_core::safetensors::load(&opath, self.dev)
            .map_err(|e| Error::invalid(&opath, e.to_string()))?;
        self.optimizer
            .load_state(&moments, state.optimizer_t)
            .map_err(cerr(&opath))?;
        self.epochs_done = state.epochs_done;
        self.steps = state.steps;
        self.metrics = state.metrics;
        tracing::info!(
            "resuming from {} after epoch {}",
            ckpt_dir.display(),
            self.epochs_done
        );
        Ok(())
    }

    /// Writes the checkpoint after `epochs_done` epochs.
    pub(super) fn checkpoint(&self, ckpt_dir: &Path) -> Result<()> {
        save_checkpoint(
            ckpt_dir,
            &self.vars,
            &self.optimizer,
            &CheckpointState {
                epochs_done: self.epochs_done,
                steps: self.steps,
                optimizer_t: self.optimizer.t(),
                metrics: self.metrics.clone(),
                config: self.cfg.clone(),
            },
        )
    }
}

fn save_checkpoint(
    dir: &Path,
    vars: &[(String, candle_core::Var)],
    optimizer: &AdamW,
    state: &CheckpointState,
) -> Result<()> {
    let w = dir.join(WEIGHTS_FILE);
    gazeline_base::fsutil::write_bytes_atomic(
        &w,
        &safetensors_bytes(&weights_map(vars)).map_err(cerr(&w))?,
    )?;
    let o = dir.join(OPTIMIZER_FILE);
    gazeline_base::fsutil::write_bytes_atomic(
        &o,
        &safetensors_bytes(&optimizer.state()).map_err(cerr(&o))?,
    )?;
    // Written last: a checkpoint counts once its state names the epoch.
    write_json(&dir.join(STATE_FILE), state)
}
