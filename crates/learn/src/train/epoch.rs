//! The training loop: epochs over the training episodes in a seeded order, one AdamW step per
//! minibatch, and the validation loss after each epoch. Its own file because it is the part
//! that runs for hours and the one to read for what a step does.

use std::path::Path;

use candle_core::{Device, Tensor};

use super::batch::{self, Batch};
use super::data::TrainEpisode;
use super::metrics::EpochMetrics;
use super::{cerr, Trainer};
use gazeline_base::error::{Error, Result};
use gazeline_base::rng::{mix64, Rng};
use gazeline_nn::config::ModelConfig;
use gazeline_nn::io::Model;
use gazeline_nn::layers::Dropout;
use gazeline_nn::Net;

/// Loss of one batch; `dropout` and `pe_base` as for training or evaluation.
pub(super) fn batch_loss(
    model: &Model,
    b: &Batch,
    pe_base: f64,
    dropout: &mut Option<Dropout<'_>>,
) -> candle_core::Result<(Tensor, Option<(f64, f64)>)> {
    match model {
        Model::Gaze(m) => {
            let out = m.forward(&b.images, pe_base, dropout)?;
            Ok((m.loss(&out, &b.gaze_target, &b.gaze_mask)?, None))
        }
        Model::Policy(m) => {
            let out = m.forward(&b.images, &b.gaze_input, &b.state, pe_base, dropout)?;
            let (a, t) = m.loss(&out, &b.action, &b.action_mask, &b.step_mask)?;
            let parts = (a.to_scalar::<f32>()? as f64, t.to_scalar::<f32>()? as f64);
            Ok(((a + t)?, Some(parts)))
        }
    }
}

/// Loss sums over the minibatches of one epoch.
#[derive(Default)]
struct EpochSums {
    loss: f64,
    action: f64,
    transition: f64,
    batches: usize,
}

impl EpochSums {
    fn add(&mut self, loss: f64, parts: Option<(f64, f64)>) {
        self.loss += loss;
        if let Some((a, t)) = parts {
            self.action += a;
            self.transition += t;
        }
        self.batches += 1;
    }

    /// The epoch's means (the policy's two parts only for a policy).
    fn metrics(
        &self,
        epoch: usize,
        steps: usize,
        policy: bool,
        val_loss: Option<f64>,
    ) -> EpochMetrics {
        let nf = self.batches.max(1) as f64;
        EpochMetrics {
            epoch,
            steps,
            train_loss: self.loss / nf,
            train_action_loss: policy.then_some(self.action / nf),
            train_transition_loss: policy.then_some(self.transition / nf),
            val_loss,
        }
    }
}

impl Trainer<'_> {
    fn step_limit_reached(&self) -> bool {
        self.opts.max_steps.is_some_and(|m| self.steps >= m)
    }

    /// The remaining epochs, each validated and checkpointed. Returns whether `--max-steps`
    /// stopped the run before the last epoch.
    pub(super) fn run_epochs(
        &mut self,
        train_eps: &[&TrainEpisode],
        val_eps: &[&TrainEpisode],
        ckpt_dir: &Path,
    ) -> Result<bool> {
        let opts = self.opts;
        let batches_per_epoch = train_eps.len().div_ceil(opts.batch_size.max(1));
        let total = (opts.epochs * batches_per_epoch) as u64;
        let pb = gazeline_base::progress::bar(total, "train", opts.show_progress);
        pb.set_position(self.steps as u64);
        let mut stopped = false;
        for epoch in self.epochs_done..opts.epochs {
            if self.step_limit_reached() {
                stopped = true;
                break;
            }
            let t0 = std::time::Instant::now();
            let sums = self.epoch(train_eps, epoch, |loss| {
                pb.inc(1);
                pb.set_message(format!("epoch {} loss {loss:.4}", epoch + 1));
            })?;
            let val_loss =
                evaluate(&self.model, val_eps, &self.cfg, self.dev).map_err(cerr(self.input))?;
            let policy = self.cfg.net == Net::Policy;
            let m = sums.metrics(epoch + 1, self.steps, policy, val_loss);
            // Seconds go to the log, not metrics.json: outputs stay byte-identical across runs.
            tracing::info!(
                "epoch {}: train loss {:.4}, val loss {} ({:.1} s)",
                epoch + 1,
                m.train_loss,
                val_loss.map_or("-".to_string(), |v| format!("{v:.4}")),
                t0.elapsed().as_secs_f64()
            );
            self.metrics.epochs.push(m);
            if sums.batches > 0 {
                self.epochs_done = epoch + 1;
                self.checkpoint(ckpt_dir)?;
            }
        }
        pb.finish_and_clear();
        Ok(stopped)
    }

    /// One pass over the training episodes in the epoch's seeded order, up to `--max-steps`;
    /// `on_step` gets each minibatch's loss.
    fn epoch(
        &mut self,
        train_eps: &[&TrainEpisode],
        epoch: usize,
        mut on_step: impl FnMut(f64),
    ) -> Result<EpochSums> {
        let opts = self.opts;
        let [w_lo, w_hi] = self.cfg.pe_base_train_range;
        let mut rng = Rng::new(mix64(opts.seed ^ mix64(epoch as u64 + 1)));
        let mut order: Vec<usize> = (0..train_eps.len()).collect();
        for i in (1..order.len()).rev() {
            order.swap(i, rng.below(i as u64 + 1) as usize);
        }
        let mut noise_rng = Rng::stream(mix64(opts.seed ^ mix64(epoch as u64 + 1)), "state_noise");
        let mut sums = EpochSums::default();
        for chunk in order.chunks(opts.batch_size.max(1)) {
            if self.step_limit_reached() {
                break;
            }
            let eps: Vec<&TrainEpisode> = chunk.iter().map(|&i| train_eps[i]).collect();
            let noise = (opts.state_noise_m > 0.0).then(|| batch::StateNoise {
                sigma_m: opts.state_noise_m,
                rng: &mut noise_rng,
            });
            let b =
                Batch::with_noise(&eps, &self.cfg, self.dev, noise).map_err(cerr(self.input))?;
            let pe_base = rng.uniform(w_lo, w_hi);
            let mut dropout = Some(Dropout {
                p: self.cfg.dropout,
                rng: &mut rng,
            });
            let (loss, parts) = self.step(&b, pe_base, &mut dropout)?;
            sums.add(loss, parts);
            self.metrics.step_loss.push(loss);
            on_step(loss);
        }
        Ok(sums)
    }

    /// One optimizer step on a minibatch; returns its loss (and the policy's two parts).
    fn step(
        &mut self,
        b: &Batch,
        pe_base: f64,
        dropout: &mut Option<Dropout<'_>>,
    ) -> Result<(f64, Option<(f64, f64)>)> {
        let input = self.input;
        let (loss, parts) = batch_loss(&self.model, b, pe_base, dropout).map_err(cerr(input))?;
        let value = loss.to_scalar::<f32>().map_err(cerr(input))? as f64;
        if !value.is_finite() {
            return Err(Error::invalid(
                input,
                format!(
                    "loss became {value} at step {}; lower --lr or check the data",
                    self.steps
                ),
            ));
        }
        let grads = loss.backward().map_err(cerr(input))?;
        self.optimizer
            .step(&self.vars, &grads, self.opts.grad_clip)
            .map_err(cerr(input))?;
        self.steps += 1;
        Ok((value, parts))
    }
}

/// Mean loss over the validation episodes (W = the inference base, no dropout).
pub fn evaluate(
    model: &Model,
    val: &[&TrainEpisode],
    cfg: &ModelConfig,
    dev: &Device,
) -> candle_core::Result<Option<f64>> {
    if val.is_empty() {
        return Ok(None);
    }
    let mut sum = 0.0;
    for ep in val {
        let b = Batch::new(&[*ep], cfg, dev)?;
        let (loss, _) = batch_loss(model, &b, cfg.pe_base, &mut None)?;
        sum += loss.to_scalar::<f32>()? as f64;
    }
    Ok(Some(sum / val.len() as f64))
}
