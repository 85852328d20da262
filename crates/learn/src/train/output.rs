//! The model folder a run writes: the weights as safetensors PyTorch reads, `metrics.json`,
//! and `config.json` with its provenance (the data's hash, the schedule, the final losses).
//! Its own file because these bytes are the run's result and must stay identical across runs.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::Tensor;
use serde::Serialize;
use sha2::{Digest, Sha256};

use super::data::TrainEpisode;
use super::metrics::TrainMetrics;
use super::{cerr, TrainOptions};
use gazeline_base::error::{Error, Result};
use gazeline_nn::config::{ModelConfig, TrainingInfo, CONFIG_FILE, METRICS_FILE, WEIGHTS_FILE};

fn dataset_hash(train: &[&TrainEpisode]) -> String {
    let mut h = Sha256::new();
    for e in train {
        h.update(e.id.as_bytes());
        h.update([0]);
        h.update(e.sha256.as_bytes());
        h.update([0]);
    }
    format!("{:x}", h.finalize())
}

/// Provenance for `config.json`: the data, the schedule and the final losses.
pub(super) fn training_info(
    dataset: &str,
    opts: &TrainOptions,
    train_eps: &[&TrainEpisode],
    val_episodes: usize,
    metrics: &TrainMetrics,
    steps: usize,
) -> TrainingInfo {
    let last = metrics.epochs.last();
    TrainingInfo {
        dataset: dataset.to_string(),
        dataset_sha256: dataset_hash(train_eps),
        train_episodes: train_eps.len(),
        val_episodes,
        seed: opts.seed,
        epochs: metrics.epochs.len(),
        steps,
        batch_size: opts.batch_size,
        optimizer: format!(
            "AdamW(betas=(0.9, 0.999), eps=1e-8, grad_clip={})",
            opts.grad_clip
        ),
        learning_rate: opts.learning_rate,
        weight_decay: opts.weight_decay,
        final_train_loss: last.map(|e| e.train_loss),
        final_val_loss: last.and_then(|e| e.val_loss),
        command: opts.command.clone(),
        policy_gaze: None,
    }
}

/// Safetensors bytes of named tensors (names sorted by the format; `format: pt` metadata as
/// `safetensors.torch.save_file` writes, so PyTorch tools take the file as theirs).
pub fn safetensors_bytes(tensors: &BTreeMap<String, Tensor>) -> candle_core::Result<Vec<u8>> {
    let meta: HashMap<String, String> = [("format".to_string(), "pt".to_string())].into();
    safetensors::serialize(tensors.iter().map(|(k, v)| (k.as_str(), v)), Some(meta))
        .map_err(|e| candle_core::Error::msg(e.to_string()))
}

pub(super) fn weights_map(vars: &[(String, candle_core::Var)]) -> BTreeMap<String, Tensor> {
    vars.iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect()
}

pub(super) fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut text =
        serde_json::to_string_pretty(value).map_err(|e| Error::invalid(path, e.to_string()))?;
    text.push('\n');
    gazeline_base::fsutil::write_bytes_atomic(path, text.as_bytes())
}

pub(super) fn write_model(
    out: &Path,
    cfg: &ModelConfig,
    vars: &[(String, candle_core::Var)],
    metrics: &TrainMetrics,
) -> Result<()> {
    let w = out.join(WEIGHTS_FILE);
    gazeline_base::fsutil::write_bytes_atomic(
        &w,
        &safetensors_bytes(&weights_map(vars)).map_err(cerr(&w))?,
    )?;
    write_json(&out.join(METRICS_FILE), metrics)?;
    write_json(&out.join(CONFIG_FILE), cfg)
}
