//! The policy predictor (`net: "policy"`): both eyes' foveated crops → conv + global average
//! pooling → `embed` of [fovea_left, fovea_right, gaze, state] = e_t → positional encoding →
//! `temporal` → d_t → `head` (action a_t); `transition` maps e_t to p_t, the prediction of the
//! representation transition r_{t+1} = mean_k |d_{t+1,k} - d_{t,k}|.

use candle_core::{Module, Result, Tensor, D};
use candle_nn::VarBuilder;

use super::config::{ModelConfig, Net};
use super::encoder::FovealEncoder;
use super::layers::{maybe_dropout, positional_encoding, Dropout, Linear, Mlp3};
use super::temporal::{mean_abs_diff, Temporal, TemporalState};

#[derive(Debug, Clone)]
pub struct PolicyPredictor {
    cfg: ModelConfig,
    fovea: FovealEncoder,
    embed: Linear,
    temporal: Temporal,
    head: Mlp3,
    transition: Mlp3,
}

pub struct PolicyOutput {
    /// `[B, L, 10]`, normalized action.
    pub action: Tensor,
    /// `[B, L]`: p_t, the predicted r_{t+1}.
    pub transition: Tensor,
    /// `[B, L, d]`: the temporal block's outputs d_t.
    pub hidden: Tensor,
    /// `[B, L, d]`, detached: d_t as inference computes it (no dropout, the configured
    /// positional base), when this forward differed from inference. The transition target r
    /// is taken from these: from the training pass, dropout's noise in d inflates
    /// |d_{t+1} - d_t| and p learns to over-predict the r a live episode gives, so Algorithm 1
    /// then excludes nearly every step.
    pub inference_hidden: Option<Tensor>,
    pub attention: Vec<Tensor>,
}

/// What the paper's Algorithm 1 did over one recorded episode.
#[derive(Debug, Clone, PartialEq)]
pub struct ExecutionTrace {
    /// Frames whose step was deleted from the sequences (r_t < C p_{t-1}).
    pub excluded: Vec<usize>,
    /// Per frame: p_t, r_t (None on the first frame) and the predicted (normalized) action.
    pub p: Vec<f32>,
    pub r: Vec<Option<f32>>,
    pub action: Vec<[f32; 10]>,
    /// The positional index each kept frame ran at.
    pub position: Vec<usize>,
}

/// Incremental state of a live episode under Algorithm 1: the temporal block's state (KV cache
/// or LSTM cell), the position the next kept step takes, and d and p of the last kept step
/// (what r_t and the exclusion test compare against). Cloning is cheap (tensors are shared).
#[derive(Debug, Clone)]
pub struct PolicyStream {
    state: TemporalState,
    position: usize,
    prev: Option<(Tensor, f32)>,
}

impl PolicyStream {
    /// The positional index the next kept step runs at (= steps kept so far).
    pub fn position(&self) -> usize {
        self.position
    }
}

/// What one incremental step gave.
#[derive(Debug, Clone)]
pub struct PolicyStep {
    /// The predicted action, normalized (z-scored as in training).
    pub action: [f32; 10],
    /// p_t, the predicted r_{t+1}.
    pub p: f32,
    /// r_t = mean_k |d_t - d_prev| against the last kept step (`None` on the first step).
    pub r: Option<f32>,
    /// The step was deleted from the sequences (r_t < C p_{t-1}); its action is still the
    /// one executed, as in the paper's Algorithm 1.
    pub excluded: bool,
    /// The positional index this step ran at.
    pub position: usize,
    /// Per Transformer layer, the head-averaged attention row `[1, position + 1]`.
    pub attention: Vec<Tensor>,
}

impl PolicyPredictor {
    pub fn new(cfg: &ModelConfig, vb: VarBuilder) -> Result<PolicyPredictor> {
        if cfg.net != Net::Policy {
            candle_core::bail!("config is for net {:?}, not policy", cfg.net);
        }
        cfg.validate().map_err(candle_core::Error::msg)?;
        let c_last = *cfg.conv_channels.last().unwrap_or(&0);
        let d = cfg.d_model;
        Ok(PolicyPredictor {
            cfg: cfg.clone(),
            fovea: FovealEncoder::new(&cfg.conv_stack(), vb.pp("fovea"))?,
            embed: Linear::new(2 * c_last + 2 + 10, d, vb.pp("embed"))?,
            temporal: Temporal::new(cfg, vb.pp("temporal"))?,
            head: Mlp3::new(d, cfg.mdn_hidden, 10, vb.pp("head"))?,
            transition: Mlp3::new(d, cfg.mdn_hidden, 1, vb.pp("transition"))?,
        })
    }

    pub fn config(&self) -> &ModelConfig {
        &self.cfg
    }

    /// e_t for `crops` [B, L, 2, 3, S, S], `gaze` [B, L, 2], `state` [B, L, 10].
    fn embedding(&self, crops: &Tensor, gaze: &Tensor, state: &Tensor) -> Result<Tensor> {
        let dims = crops.dims();
        let (b, l) = (dims[0], dims[1]);
        let s = self.cfg.image_size;
        let f = self.fovea.forward(&crops.reshape((b * l * 2, 3, s, s))?)?;
        let c = f.dim(1)?;
        let f = f.reshape((b, l, 2 * c))?;
        self.embed
            .forward(&Tensor::cat(&[&f, gaze, state], D::Minus1)?)
    }

    pub fn forward(
        &self,
        crops: &Tensor,
        gaze: &Tensor,
        state: &Tensor,
        pe_base: f64,
        dropout: &mut Option<Dropout<'_>>,
    ) -> Result<PolicyOutput> {
        let e = self.embedding(crops, gaze, state)?;
        let transition = self.transition.forward(&e)?.squeeze(D::Minus1)?;
        let inference_hidden = if dropout.is_some() || pe_base != self.cfg.pe_base {
            // Only the temporal block reruns (the conv encoder has no dropout); no gradient.
            let mut none = None;
            let x = self.with_positions(&e.detach(), self.cfg.pe_base)?;
            Some(self.temporal.forward(&x, &mut none)?.hidden.detach())
        } else {
            None
        };
        let x = self.with_positions(&e, pe_base)?;
        let x = maybe_dropout(&x, dropout)?;
        let out = self.temporal.forward(&x, dropout)?;
        Ok(PolicyOutput {
            action: self.head.forward(&out.hidden)?,
            transition,
            hidden: out.hidden,
            inference_hidden,
            attention: out.attention,
        })
    }

    /// `e` [B, L, d] plus the positional encoding of positions 0..L (sequential blocks only).
    fn with_positions(&self, e: &Tensor, pe_base: f64) -> Result<Tensor> {
        if !self.temporal.is_sequential() {
            return Ok(e.clone());
        }
        let (_, l, _) = e.dims3()?;
        let positions: Vec<usize> = (0..l).collect();
        e.broadcast_add(&positional_encoding(
            &positions,
            self.cfg.d_model,
            pe_base,
            e.device(),
        )?)
    }

    /// MSE(a) over steps where `action_mask` [B, L] is 1, plus MSE(p_t, r_{t+1}) with r
    /// detached and computed from d as inference computes it, over steps t where both t and
    /// t+1 are real (`step_mask` [B, L-1]).
    pub fn loss(
        &self,
        out: &PolicyOutput,
        action_target: &Tensor,
        action_mask: &Tensor,
        step_mask: &Tensor,
    ) -> Result<(Tensor, Tensor)> {
        let n_a = action_mask.sum_all()?.to_scalar::<f32>()?.max(1.0) as f64;
        let se = (&out.action - action_target)?.sqr()?.mean(D::Minus1)?;
        let action_loss = ((se * action_mask)?.sum_all()? / n_a)?;
        let l = out.hidden.dim(1)?;
        if l < 2 {
            let zero = action_loss.zeros_like()?;
            return Ok((action_loss, zero));
        }
        let d = match &out.inference_hidden {
            Some(d) => d.clone(),
            None => out.hidden.detach(),
        };
        let r_next = mean_abs_diff(&d.narrow(1, 1, l - 1)?, &d.narrow(1, 0, l - 1)?)?;
        let p = out.transition.narrow(1, 0, l - 1)?;
        let n_s = step_mask.sum_all()?.to_scalar::<f32>()?.max(1.0) as f64;
        let trans_loss = (((p - r_next)?.sqr()? * step_mask)?.sum_all()? / n_s)?;
        Ok((action_loss, trans_loss))
    }

    /// A fresh incremental state for one live episode (`like`: any tensor on the device).
    pub fn start(&self, like: &Tensor) -> Result<PolicyStream> {
        Ok(PolicyStream {
            state: self.temporal.start(1, like)?,
            position: 0,
            prev: None,
        })
    }

    /// One step of a live episode: `crops_t` [2, 3, S, S] in [0, 1], `gaze_t` [2] (normalized),
    /// `state_t` [10] (z-scored). With `threshold` `Some(C)` this is one iteration of
    /// Algorithm 1, exactly as [`PolicyPredictor::execute`] runs it offline: if r_t < C p_{t-1}
    /// the step is deleted (the stream is left as it was). With `None` every step is kept.
    pub fn step(
        &self,
        crops_t: &Tensor,
        gaze_t: &Tensor,
        state_t: &Tensor,
        stream: &mut PolicyStream,
        threshold: Option<f32>,
    ) -> Result<PolicyStep> {
        let one = |t: &Tensor| -> Result<Tensor> { t.unsqueeze(0)?.unsqueeze(0) };
        let e_t = self
            .embedding(&one(crops_t)?, &one(gaze_t)?, &one(state_t)?)?
            .squeeze(0)?; // [1, d]
        let p_t = self
            .transition
            .forward(&e_t)?
            .flatten_all()?
            .to_vec1::<f32>()?[0];
        let mut x = e_t;
        if self.temporal.is_sequential() {
            x = x.broadcast_add(&positional_encoding(
                &[stream.position],
                self.cfg.d_model,
                self.cfg.pe_base,
                x.device(),
            )?)?;
        }
        let mut st = stream.state.clone();
        let (d_t, attention) = self.temporal.step(&x, &mut st)?;
        let a: Vec<f32> = self.head.forward(&d_t)?.flatten_all()?.to_vec1()?;
        let r_t = match &stream.prev {
            Some((d_prev, _)) => Some(
                mean_abs_diff(&d_t, d_prev)?
                    .flatten_all()?
                    .to_vec1::<f32>()?[0],
            ),
            None => None,
        };
        let excluded = match (threshold, &stream.prev, r_t) {
            (Some(c), Some((_, p_prev)), Some(r)) => r < c * p_prev,
            _ => false,
        };
        let mut action = [0f32; 10];
        for (o, v) in action.iter_mut().zip(&a) {
            *o = *v;
        }
        let position = stream.position;
        if !excluded {
            stream.state = st;
            stream.prev = Some((d_t, p_t));
            stream.position += 1;
        }
        Ok(PolicyStep {
            action,
            p: p_t,
            r: r_t,
            excluded,
            position,
            attention,
        })
    }

    /// The paper's Algorithm 1 over one recorded episode (`crops` [L, 2, 3, S, S], `gaze`
    /// [L, 2], `state` [L, 10]): steps run one at a time with the incremental state; after step
    /// t, if r_t < C p_{t-1}, the step is deleted (the state is rolled back and the position
    /// does not advance).
    pub fn execute(&self, crops: &Tensor, gaze: &Tensor, state: &Tensor) -> Result<ExecutionTrace> {
        let l = crops.dim(0)?;
        let c = self.cfg.transition_threshold as f32;
        let e_all = self.embedding(
            &crops.unsqueeze(0)?,
            &gaze.unsqueeze(0)?,
            &state.unsqueeze(0)?,
        )?;
        let e_all = e_all.squeeze(0)?; // [L, d]
        let mut st: TemporalState = self.temporal.start(1, &e_all)?;
        let mut trace = ExecutionTrace {
            excluded: Vec::new(),
            p: Vec::with_capacity(l),
            r: Vec::with_capacity(l),
            action: Vec::with_capacity(l),
            position: Vec::with_capacity(l),
        };
        let mut position = 0usize;
        let mut prev: Option<(Tensor, f32)> = None; // (d of the last kept step, its p)
        for t in 0..l {
            let e_t = e_all.narrow(0, t, 1)?;
            let p_t = self
                .transition
                .forward(&e_t)?
                .flatten_all()?
                .to_vec1::<f32>()?[0];
            let mut x = e_t.clone();
            if self.temporal.is_sequential() {
                x = x.broadcast_add(&positional_encoding(
                    &[position],
                    self.cfg.d_model,
                    self.cfg.pe_base,
                    x.device(),
                )?)?;
            }
            let saved = st.clone();
            let (d_t, _) = self.temporal.step(&x, &mut st)?;
            let a: Vec<f32> = self.head.forward(&d_t)?.flatten_all()?.to_vec1()?;
            let r_t = match &prev {
                Some((d_prev, _)) => Some(
                    mean_abs_diff(&d_t, d_prev)?
                        .flatten_all()?
                        .to_vec1::<f32>()?[0],
                ),
                None => None,
            };
            let exclude = matches!((&prev, r_t), (Some((_, p_prev)), Some(r)) if r < c * p_prev);
            let mut action = [0f32; 10];
            for (o, v) in action.iter_mut().zip(&a) {
                *o = *v;
            }
            trace.p.push(p_t);
            trace.r.push(r_t);
            trace.action.push(action);
            trace.position.push(position);
            if exclude {
                st = saved;
                trace.excluded.push(t);
            } else {
                prev = Some((d_t, p_t));
                position += 1;
            }
        }
        Ok(trace)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};
    use candle_nn::VarMap;

    /// The live step API makes the same decisions as the offline `execute`, at thresholds that
    /// keep every step (C = 0), exclude step 1 (C = +1e9 or -1e9, by the sign of p_0) and one
    /// between. (The weights are candle's unseeded random init, so only the extremes are sure
    /// to take each branch.)
    #[test]
    fn step_matches_execute() {
        let base = ModelConfig::paper(Net::Policy, crate::config::Arch::Transformer);
        let dev = Device::Cpu;
        let vm = VarMap::new();
        let s = base.image_size;
        let l = 12;
        // A still scene for a few steps, then motion.
        let mut crops = Vec::new();
        for t in 0..l {
            let v = if t < 5 {
                0.5
            } else {
                (t as f32 * 0.37).sin().abs()
            };
            crops.push((Tensor::ones((2, 3, s, s), DType::F32, &dev).unwrap() * v as f64).unwrap());
        }
        let crops = Tensor::stack(&crops, 0).unwrap();
        let gaze = Tensor::zeros((l, 2), DType::F32, &dev).unwrap();
        let state = Tensor::arange(0f32, (l * 10) as f32, &dev)
            .unwrap()
            .reshape((l, 10))
            .unwrap()
            .affine(0.01, 0.0)
            .unwrap();
        let mut seen = Vec::new();
        for threshold in [0.0, 3.0, 1e9, -1e9] {
            let cfg = ModelConfig {
                transition_threshold: threshold,
                ..base.clone()
            };
            // The same VarMap: the same weights for every threshold.
            let vb = VarBuilder::from_varmap(&vm, DType::F32, &dev);
            let model = PolicyPredictor::new(&cfg, vb).unwrap();
            let trace = model.execute(&crops, &gaze, &state).unwrap();
            let mut stream = model.start(&state).unwrap();
            let mut excluded = Vec::new();
            for t in 0..l {
                let out = model
                    .step(
                        &crops.get(t).unwrap(),
                        &gaze.get(t).unwrap(),
                        &state.get(t).unwrap(),
                        &mut stream,
                        Some(threshold as f32),
                    )
                    .unwrap();
                if out.excluded {
                    excluded.push(t);
                }
                assert_eq!(out.position, trace.position[t], "C = {threshold}");
                for (a, b) in out.action.iter().zip(&trace.action[t]) {
                    assert!(
                        (a - b).abs() < 1e-4,
                        "C = {threshold}, step {t}: {a} vs {b}"
                    );
                }
            }
            assert_eq!(excluded, trace.excluded, "C = {threshold}");
            seen.push(excluded.len());
        }
        // r_t >= 0 (a mean absolute difference): with C = 0 no step is excluded; with C = +-1e9
        // step 1 is, for p_0 > 0 or p_0 < 0 (whatever sign the random head gives).
        assert_eq!(seen[0], 0, "{seen:?}");
        assert!(seen[2] > 0 || seen[3] > 0, "{seen:?}");
    }
}
