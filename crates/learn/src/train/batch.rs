//! Minibatches: episodes padded to the longest, with masks so padding never reaches a loss.
//! A causal model never lets a padded step (always at the end) affect a real one.

use candle_core::{Device, Result, Tensor};

use super::data::TrainEpisode;
use gazeline_nn::config::{ModelConfig, Net};
use gazeline_nn::mdn::px_to_norm;

pub struct Batch {
    /// `[B, L, 2, 3, S, S]` in [0, 1]: global images (gaze) or foveated crops (policy).
    pub images: Tensor,
    /// `[B, L, 2]` human gaze, normalized; `gaze_mask` [B, L] is 1 where it is valid.
    pub gaze_target: Tensor,
    pub gaze_mask: Tensor,
    /// `[B, L, 2]` the policy's gaze input: the human gaze, the last valid one across gaps.
    pub gaze_input: Tensor,
    /// `[B, L, 10]` z-scored.
    pub state: Tensor,
    pub action: Tensor,
    /// `[B, L]`: real frames whose action is not padding.
    pub action_mask: Tensor,
    /// `[B, max(L-1, 1)]`: steps t with a real t+1.
    pub step_mask: Tensor,
}

/// RGB8 HWC to f32 CHW in [0, 1], appended to `out`.
fn push_chw(hwc: &[u8], side: usize, out: &mut Vec<f32>) {
    for c in 0..3 {
        for p in 0..side * side {
            out.push(f32::from(hwc.get(p * 3 + c).copied().unwrap_or(0)) / 255.0);
        }
    }
}

/// Noise injected into the policy's demonstrations ("DART"-style, Laskey et al. 2017): each
/// real frame's TCP position in the state input moves by an independent N(0, sigma) per axis
/// (m), and the action target becomes the step back to the demonstrated next state
/// (a_t - delta). The images still show the demonstrated arm, so the net learns to correct a
/// position error that the state reports: what a closed loop needs once its own actions have
/// drifted off the demonstrations. The gripper and the orientation are left alone.
pub struct StateNoise<'a> {
    pub sigma_m: f64,
    pub rng: &'a mut gazeline_base::rng::Rng,
}

/// The TCP position's dimensions in the state and action (`tcp_x_m, tcp_y_m, tcp_z_m`).
const TCP_DIMS: usize = 3;

impl Batch {
    pub fn new(eps: &[&TrainEpisode], cfg: &ModelConfig, dev: &Device) -> Result<Batch> {
        Batch::with_noise(eps, cfg, dev, None)
    }

    /// [`Batch::new`] with [`StateNoise`] on the state input and action target (policy only;
    /// the draws are made frame by frame in episode order, so a seed gives one batch).
    pub fn with_noise(
        eps: &[&TrainEpisode],
        cfg: &ModelConfig,
        dev: &Device,
        mut noise: Option<StateNoise<'_>>,
    ) -> Result<Batch> {
        let b = eps.len();
        let l = eps.iter().map(|e| e.len()).max().unwrap_or(0);
        let s = cfg.image_size;
        if s != super::data::FOVEA_SIDE_PX as usize {
            candle_core::bail!(
                "image_size {s} is not supported: the data loader makes 64x64 inputs"
            );
        }
        let [w, h] = cfg.frame_size;
        let n = &cfg.normalization;
        let img_len = 2 * 3 * s * s;
        let mut images: Vec<f32> = Vec::with_capacity(b * l * img_len);
        let mut gaze_target: Vec<f32> = Vec::with_capacity(b * l * 2);
        let mut gaze_mask: Vec<f32> = Vec::with_capacity(b * l);
        let mut gaze_input: Vec<f32> = Vec::with_capacity(b * l * 2);
        let mut state: Vec<f32> = Vec::with_capacity(b * l * 10);
        let mut action: Vec<f32> = Vec::with_capacity(b * l * 10);
        let mut action_mask: Vec<f32> = Vec::with_capacity(b * l);
        let steps = l.saturating_sub(1).max(1);
        let mut step_mask: Vec<f32> = Vec::with_capacity(b * steps);
        for ep in eps {
            let mut last_gaze = [0f32, 0.0];
            for t in 0..l {
                let real = t < ep.len();
                if real {
                    let eyes = if cfg.net == Net::Policy {
                        &ep.fovea[t]
                    } else {
                        &ep.global[t]
                    };
                    for eye in eyes {
                        push_chw(eye, s, &mut images);
                    }
                } else {
                    images.resize(images.len() + img_len, 0.0);
                }
                let g = if real { ep.gaze_px[t] } else { None };
                match g {
                    Some(p) => {
                        let q = px_to_norm(p, w, h);
                        gaze_target.extend_from_slice(&q);
                        gaze_mask.push(1.0);
                        last_gaze = q;
                    }
                    None => {
                        gaze_target.extend_from_slice(&[0.0, 0.0]);
                        gaze_mask.push(0.0);
                    }
                }
                gaze_input.extend_from_slice(&last_gaze);
                let mut delta = [0f32; TCP_DIMS];
                if let (true, Some(nz)) = (real && cfg.net == Net::Policy, noise.as_mut()) {
                    for d in delta.iter_mut() {
                        *d = (nz.sigma_m * nz.rng.normal()) as f32;
                    }
                }
                for k in 0..10 {
                    let (sv, av) = if real {
                        let d = delta.get(k).copied().unwrap_or(0.0);
                        (ep.state[t][k] + d, ep.action[t][k] - d)
                    } else {
                        (0.0, 0.0)
                    };
                    state.push(if real {
                        (sv - n.state_mean[k]) / n.state_std[k]
                    } else {
                        0.0
                    });
                    action.push(if real {
                        (av - n.action_mean[k]) / n.action_std[k]
                    } else {
                        0.0
                    });
                }
                action_mask.push(if real && !ep.action_is_pad[t] {
                    1.0
                } else {
                    0.0
                });
            }
            for t in 0..steps {
                step_mask.push(if t + 1 < ep.len() { 1.0 } else { 0.0 });
            }
        }
        Ok(Batch {
            images: Tensor::from_vec(images, (b, l, 2, 3, s, s), dev)?,
            gaze_target: Tensor::from_vec(gaze_target, (b, l, 2), dev)?,
            gaze_mask: Tensor::from_vec(gaze_mask, (b, l), dev)?,
            gaze_input: Tensor::from_vec(gaze_input, (b, l, 2), dev)?,
            state: Tensor::from_vec(state, (b, l, 10), dev)?,
            action: Tensor::from_vec(action, (b, l, 10), dev)?,
            action_mask: Tensor::from_vec(action_mask, (b, l), dev)?,
            step_mask: Tensor::from_vec(step_mask, (b, steps), dev)?,
        })
    }
}
