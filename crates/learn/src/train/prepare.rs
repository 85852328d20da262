//! What `train` sets up before the first step: the policy's predicted gaze, the train/val
//! split, the model config with the data's frame size and the training split's normalization,
//! and `--init`'s weights. Its own file because it is all about the data and the config, not
//! about optimising.

use std::path::Path;

use candle_core::Device;

use super::data::{self, TrainEpisode};
use super::init::Params;
use super::TrainOptions;
use gazeline_base::error::{Error, Result};
use gazeline_formats::dataset::Split;
use gazeline_nn::config::{ModelConfig, Normalization};
use gazeline_nn::io::Model;

/// Smallest std the z-scoring divides by, per dimension of the 10-d state (x, y, z in m; cos,
/// sin of roll, pitch, yaw; gripper closure): a physical scale below which variation is noise.
/// Unfloored, a dimension the demonstrations barely move (the tool's roll: std 3e-5) turns a
/// closed loop's harmless 4 degree drift into z-scores near 90, far outside anything trained.
const STATE_STD_FLOOR: [f32; 10] = [0.01, 0.01, 0.01, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05];
/// The same for the per-step action: a target the demonstrations hold to within 1e-5 is not
/// worth a tenth of the loss (it would be fitting numerical jitter).
const ACTION_STD_FLOOR: [f32; 10] = [
    0.002, 0.002, 0.002, 0.002, 0.002, 0.002, 0.002, 0.002, 0.002, 0.01,
];

/// Mean and std per dimension, std floored at `floor` (see [`STATE_STD_FLOOR`]).
fn mean_std(rows: impl Iterator<Item = [f32; 10]>, floor: &[f32; 10]) -> (Vec<f32>, Vec<f32>) {
    let mut sum = [0f64; 10];
    let mut sq = [0f64; 10];
    let mut n = 0f64;
    for r in rows {
        for k in 0..10 {
            sum[k] += r[k] as f64;
            sq[k] += (r[k] as f64).powi(2);
        }
        n += 1.0;
    }
    let n = n.max(1.0);
    let mean: Vec<f32> = sum.iter().map(|s| (s / n) as f32).collect();
    let std = (0..10)
        .map(|k| {
            let v = (sq[k] / n - (sum[k] / n).powi(2)).max(0.0).sqrt();
            (v as f32).max(floor[k])
        })
        .collect();
    (mean, std)
}

pub fn normalization(train: &[&TrainEpisode]) -> Normalization {
    let (state_mean, state_std) = mean_std(
        train.iter().flat_map(|e| e.state.iter().copied()),
        &STATE_STD_FLOOR,
    );
    let (action_mean, action_std) = mean_std(
        train.iter().flat_map(|e| {
            e.action
                .iter()
                .zip(&e.action_is_pad)
                .filter(|(_, pad)| !**pad)
                .map(|(a, _)| *a)
        }),
        &ACTION_STD_FLOOR,
    );
    Normalization {
        state_mean,
        state_std,
        action_mean,
        action_std,
    }
}

/// Overwrites the freshly initialised parameters with a model folder's weights (`--init`):
/// the file must hold exactly the parameters this config builds, with their shapes.
pub(super) fn init_from_model(dir: &Path, params: &Params, dev: &Device) -> Result<()> {
    let path = dir.join(gazeline_nn::config::WEIGHTS_FILE);
    let tensors = candle_core::safetensors::load(&path, dev)
        .map_err(|e| Error::invalid(&path, format!("reading the --init weights: {e}")))?;
    let names: Vec<String> = params.sorted().into_iter().map(|(n, _)| n).collect();
    let extra: Vec<&String> = tensors.keys().filter(|k| !names.contains(k)).collect();
    if !extra.is_empty() {
        return Err(Error::invalid(
            &path,
            format!(
                "--init: tensors this model does not have: {extra:?}; expected a model of the \
                 same net, arch and sizes as the one being trained"
            ),
        ));
    }
    params.set_from(&tensors).map_err(|e| {
        Error::invalid(
            &path,
            format!(
                "--init: {e}; expected a model of the same net, arch and sizes as the one \
                 being trained"
            ),
        )
    })?;
    tracing::info!("initialised from {}", dir.display());
    Ok(())
}

/// Replaces every episode's gaze by the gaze model in `dir`'s prediction (one causal pass per
/// episode, the closed loop's readout) and crops the foveae there. Returns what
/// `config.json` records: the model folder and the sha256 of its weights.
pub(super) fn predicted_gaze(
    episodes: &mut [TrainEpisode],
    dir: &Path,
    dev: &Device,
    show_progress: bool,
) -> Result<String> {
    let gaze = match gazeline_nn::io::load(dir, dev)? {
        Model::Gaze(g) => g,
        Model::Policy(_) => {
            return Err(Error::invalid(
                dir,
                "holds a policy network; the policy's gaze comes from a gaze model",
            ))
        }
    };
    let weights = dir.join(gazeline_nn::config::WEIGHTS_FILE);
    let (sha, _) = gazeline_base::fsutil::sha256_file(&weights)?;
    let frame_size = gaze.config().frame_size;
    let pb = gazeline_base::progress::bar(episodes.len() as u64, "gaze", show_progress);
    for ep in episodes.iter_mut() {
        if ep.frame_size != frame_size {
            return Err(Error::invalid(
                dir,
                format!(
                    "the gaze model takes {frame_size:?} frames, episode {} has {:?}",
                    ep.id, ep.frame_size
                ),
            ));
        }
        let predicted = crate::eval::predict(&gaze, ep, dev)
            .map_err(|e| Error::invalid(dir, format!("episode {}: {e}", ep.id)))?;
        data::refoveate(ep, &predicted.gaze_px, dir)?;
        ep.encoded = Vec::new();
        pb.inc(1);
    }
    pb.finish_and_clear();
    tracing::info!(
        "policy gaze: {} episodes' gaze predicted by {}",
        episodes.len(),
        dir.display()
    );
    Ok(format!(
        "{} (model.safetensors sha256 {sha})",
        dir.display()
    ))
}

/// The non-empty episodes as (train, val) by their split; an episode without a side trains.
pub(super) fn split_episodes<'a>(
    input: &Path,
    episodes: &'a [TrainEpisode],
) -> Result<(Vec<&'a TrainEpisode>, Vec<&'a TrainEpisode>)> {
    let (train_eps, val_eps): (Vec<&TrainEpisode>, Vec<&TrainEpisode>) = episodes
        .iter()
        .filter(|e| !e.is_empty())
        .partition(|e| e.split != Some(Split::Val));
    if train_eps.is_empty() {
        return Err(Error::invalid(
            input,
            "no training episodes (every episode is in the val split)",
        ));
    }
    Ok((train_eps, val_eps))
}

/// `opts.model` with the data's frame size (one for every episode) and the training split's
/// normalization, validated.
pub(super) fn model_config(
    input: &Path,
    opts: &TrainOptions,
    episodes: &[TrainEpisode],
    train_eps: &[&TrainEpisode],
) -> Result<ModelConfig> {
    let frame_size = train_eps[0].frame_size;
    if let Some(e) = episodes.iter().find(|e| e.frame_size != frame_size) {
        return Err(Error::invalid(
            input,
            format!(
                "episode {} has frames of {:?}, others {:?}; train on one frame size",
                e.id, e.frame_size, frame_size
            ),
        ));
    }
    let mut cfg = opts.model.clone();
    cfg.frame_size = frame_size;
    cfg.normalization = normalization(train_eps);
    cfg.validate()
        .map_err(|e| Error::invalid(input, format!("model config: {e}")))?;
    Ok(cfg)
}
