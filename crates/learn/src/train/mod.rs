//! `gazeline train`: fits a gaze or policy predictor on a dataset's training split with AdamW,
//! seeded and reproducible, validating each epoch, checkpointing for `--resume`, and writing a
//! model folder (`model.safetensors`, `config.json`, `metrics.json`; `docs/model.md`).
//!
//! Randomness (initial weights, episode order, dropout, the positional-encoding base W drawn
//! once per minibatch) all comes from gazeline's seeded generator, one stream per epoch, so a
//! resumed run continues exactly as an uninterrupted one.

pub mod batch;
pub mod data;
pub mod init;
pub mod optim;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use batch::Batch;
use data::{LoadOptions, Source, TrainEpisode};
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_base::rng::{mix64, Rng};
use gazeline_formats::dataset::Split;
use gazeline_nn::config::{
    ModelConfig, Normalization, TrainingInfo, CONFIG_FILE, METRICS_FILE, WEIGHTS_FILE,
};
use gazeline_nn::io::{build, Model};
use gazeline_nn::layers::Dropout;
use gazeline_nn::DeviceSpec;
use gazeline_nn::{Arch, Net};
use init::{seeded_var_builder, LstmInit, Params};
use optim::AdamW;

const CHECKPOINT_DIR: &str = "checkpoint";
/// In the checkpoint folder, beside the weights.
const STATE_FILE: &str = "state.json";
const OPTIMIZER_FILE: &str = "optimizer.safetensors";

/// Everything `train` needs besides the input and output folders.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// The network to build (sizes, arch); `normalization` and `training` are filled in here.
    pub model: ModelConfig,
    pub epochs: usize,
    /// Episodes per minibatch.
    pub batch_size: usize,
    pub learning_rate: f64,
    pub weight_decay: f64,
    /// Global gradient-norm clip (0 = none).
    pub grad_clip: f64,
    pub seed: u64,
    /// Stop after this many optimizer steps in all (tests, smoke runs).
    pub max_steps: Option<usize>,
    /// Continue from `MODEL_DIR/checkpoint` when it is there.
    pub resume: bool,
    pub show_progress: bool,
    /// Where to train (`--device`). Bytes are reproducible on the CPU; CUDA kernels sum in
    /// their own orders, so a GPU run is reproducible only to rounding.
    pub device: DeviceSpec,
    /// The command line, recorded in `config.json`.
    pub command: String,
    /// Policy only: SD (m) of the noise injected into the TCP position of the demonstrations'
    /// states, with the action target corrected to match (`batch::StateNoise`); 0 = none.
    /// Drawn from its own seeded stream per epoch, so the gaze models and a noise-free run
    /// are unchanged by it. Recorded in `config.json` through the command line.
    pub state_noise_m: f64,
    /// Start from this model folder's weights instead of the seeded initialisation (same net,
    /// arch and sizes; every tensor must be there with its shape). The optimizer starts fresh.
    /// Recorded in `config.json` through the command line. Ignored when `--resume` finds a
    /// checkpoint (the checkpoint's weights win).
    pub init: Option<PathBuf>,
    /// More datasets (or shards) whose episodes join the input's, each with its own split:
    /// demonstrations plus the expert-labelled rollouts of a DAgger round. Episode ids must
    /// differ across them.
    pub extra_inputs: Vec<PathBuf>,
    /// Policy only: a gaze model folder whose predicted gaze replaces the recorded gaze as the
    /// policy's gaze input, with the foveae cropped there (the paper's policy "uses the
    /// sequence of gaze position inferred from the gaze predictor"), so that training sees the
    /// gaze the closed loop gives. Recorded in `config.json` (`training.policy_gaze`).
    pub policy_gaze: Option<PathBuf>,
    /// LSTM only: the input- and forget-gate biases the run starts with (`init::LstmInit`),
    /// also over `init`'s weights. Ignored when `--resume` finds a checkpoint. Recorded in
    /// `config.json` through the command line.
    pub lstm_init: LstmInit,
}

impl TrainOptions {
    pub fn new(net: Net, arch: Arch) -> TrainOptions {
        TrainOptions {
            model: ModelConfig::paper(net, arch),
            epochs: 30,
            batch_size: 8,
            learning_rate: 1e-3,
            weight_decay: 1e-4,
            grad_clip: 1.0,
            seed: 0,
            max_steps: None,
            resume: false,
            show_progress: false,
            device: DeviceSpec::Cpu,
            command: String::new(),
            state_noise_m: 0.0,
            init: None,
            extra_inputs: Vec::new(),
            policy_gaze: None,
            lstm_init: LstmInit::Pytorch,
        }
    }
}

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

#[derive(Debug, Clone, Serialize, Deserialize)]
struct CheckpointState {
    epochs_done: usize,
    steps: usize,
    optimizer_t: usize,
    metrics: TrainMetrics,
    config: ModelConfig,
}

/// What a run did.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    pub out: PathBuf,
    pub config: ModelConfig,
    pub metrics: TrainMetrics,
    pub resumed_from_epoch: Option<usize>,
}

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

/// Loss of one batch; `dropout` and `pe_base` as for training or evaluation.
fn batch_loss(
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

fn cerr(path: &Path) -> impl Fn(candle_core::Error) -> Error + '_ {
    move |e| Error::invalid(path, format!("training: {e}"))
}

/// Overwrites the freshly initialised parameters with a model folder's weights (`--init`):
/// the file must hold exactly the parameters this config builds, with their shapes.
fn init_from_model(dir: &Path, params: &Params, dev: &Device) -> Result<()> {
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

/// Trains on `input` (a dataset folder or training shards) and writes the model to `out`.
pub fn train(input: &Path, out: &Path, opts: &TrainOptions) -> Result<TrainSummary> {
    let dev = opts.device.open()?;
    tracing::info!("training on {}", opts.device);
    if opts.lstm_init != LstmInit::Pytorch && opts.model.arch != Arch::Lstm {
        return Err(Error::invalid(
            input,
            format!(
                "the {} LSTM initialisation is for --arch lstm",
                opts.lstm_init.as_str()
            ),
        ));
    }
    let source = Source::detect(input)?;
    if opts.policy_gaze.is_some() && opts.model.net != Net::Policy {
        return Err(Error::invalid(
            input,
            "a gaze model's gaze is an input of policy training only",
        ));
    }
    // With a gaze model the foveae are cropped after its predictions, from the stored frames.
    let load_opts = LoadOptions {
        fovea: opts.model.net == Net::Policy && opts.policy_gaze.is_none(),
        encoded: opts.policy_gaze.is_some(),
    };
    let mut episodes = data::load(&source, load_opts)?;
    let mut names = vec![source.path().display().to_string()];
    for extra in &opts.extra_inputs {
        let more = data::load(&Source::detect(extra)?, load_opts)?;
        if let Some(e) = more.iter().find(|e| episodes.iter().any(|o| o.id == e.id)) {
            return Err(Error::invalid(
                extra,
                format!(
                    "episode {} is also in {}: train on datasets with distinct episodes",
                    e.id, names[0]
                ),
            ));
        }
        episodes.extend(more);
        names.push(extra.display().to_string());
    }
    let policy_gaze = match &opts.policy_gaze {
        Some(dir) => Some(predicted_gaze(
            &mut episodes,
            dir,
            &dev,
            opts.show_progress,
        )?),
        None => None,
    };
    let (train_eps, val_eps) = split_episodes(input, &episodes)?;
    let cfg = model_config(input, opts, &episodes, &train_eps)?;

    let params = Params::default();
    let mut trainer = Trainer::new(input, opts, cfg, &params, &dev)?;
    let ckpt_dir = out.join(CHECKPOINT_DIR);
    let mut resumed_from_epoch = None;
    if opts.resume && ckpt_dir.join(STATE_FILE).is_file() {
        trainer.resume(&ckpt_dir, &params)?;
        resumed_from_epoch = Some(trainer.epochs_done);
    } else {
        if let Some(init) = &opts.init {
            init_from_model(init, &params, &dev)?;
        }
        // After --init too: a trained model's other weights, with memory gates that can hold
        // the plate from the first frames to the red grasp (spans up to the longest episode).
        if opts.lstm_init == LstmInit::Chrono {
            let t_max = train_eps.iter().map(|e| e.state.len()).max().unwrap_or(0);
            let n = init::chrono_lstm_gates(&params, opts.seed, t_max).map_err(cerr(input))?;
            tracing::info!("chrono gate biases in {n} LSTM(s), T_max {t_max} frames");
        }
    }
    let stopped = trainer.run_epochs(&train_eps, &val_eps, &ckpt_dir)?;

    let Trainer {
        mut cfg,
        vars,
        metrics,
        steps,
        ..
    } = trainer;
    let mut info = training_info(
        &names.join(" + "),
        opts,
        &train_eps,
        val_eps.len(),
        &metrics,
        steps,
    );
    info.policy_gaze = policy_gaze;
    cfg.training = Some(info);
    if stopped {
        tracing::info!("stopped after {steps} steps (--max-steps)");
    }
    write_model(out, &cfg, &vars, &metrics)?;
    Ok(TrainSummary {
        out: out.to_path_buf(),
        config: cfg,
        metrics,
        resumed_from_epoch,
    })
}

/// Replaces every episode's gaze by the gaze model in `dir`'s prediction (one causal pass per
/// episode, the closed loop's readout) and crops the foveae there. Returns what
/// `config.json` records: the model folder and the sha256 of its weights.
fn predicted_gaze(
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
fn split_episodes<'a>(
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
fn model_config(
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

/// Provenance for `config.json`: the data, the schedule and the final losses.
fn training_info(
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

/// A model being trained, its optimizer and how far it got.
struct Trainer<'a> {
    /// Named in the errors.
    input: &'a Path,
    opts: &'a TrainOptions,
    dev: &'a Device,
    cfg: ModelConfig,
    model: Model,
    vars: Vec<(String, candle_core::Var)>,
    optimizer: AdamW,
    metrics: TrainMetrics,
    epochs_done: usize,
    steps: usize,
}

impl<'a> Trainer<'a> {
    /// The network of `cfg` with seeded initial weights (registered in `params`).
    fn new(
        input: &'a Path,
        opts: &'a TrainOptions,
        cfg: ModelConfig,
        params: &Params,
        dev: &'a Device,
    ) -> Result<Trainer<'a>> {
        let model = build(&cfg, seeded_var_builder(params, opts.seed, dev)).map_err(cerr(input))?;
        let vars = params.sorted();
        let optimizer =
            AdamW::new(&vars, opts.learning_rate, opts.weight_decay).map_err(cerr(input))?;
        Ok(Trainer {
            input,
            opts,
            dev,
            cfg,
            model,
            vars,
            optimizer,
            metrics: TrainMetrics::default(),
            epochs_done: 0,
            steps: 0,
        })
    }

    /// Weights, optimizer moments, metrics and position from the checkpoint in `ckpt_dir`,
    /// which must have been made with this config.
    fn resume(&mut self, ckpt_dir: &Path, params: &Params) -> Result<()> {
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

    fn step_limit_reached(&self) -> bool {
        self.opts.max_steps.is_some_and(|m| self.steps >= m)
    }

    /// The remaining epochs, each validated and checkpointed. Returns whether `--max-steps`
    /// stopped the run before the last epoch.
    fn run_epochs(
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

    /// Writes the checkpoint after `epochs_done` epochs.
    fn checkpoint(&self, ckpt_dir: &Path) -> Result<()> {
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

/// Safetensors bytes of named tensors (names sorted by the format; `format: pt` metadata as
/// `safetensors.torch.save_file` writes, so PyTorch tools take the file as theirs).
pub fn safetensors_bytes(tensors: &BTreeMap<String, Tensor>) -> candle_core::Result<Vec<u8>> {
    let meta: HashMap<String, String> = [("format".to_string(), "pt".to_string())].into();
    safetensors::serialize(tensors.iter().map(|(k, v)| (k.as_str(), v)), Some(meta))
        .map_err(|e| candle_core::Error::msg(e.to_string()))
}

fn weights_map(vars: &[(String, candle_core::Var)]) -> BTreeMap<String, Tensor> {
    vars.iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect()
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut text =
        serde_json::to_string_pretty(value).map_err(|e| Error::invalid(path, e.to_string()))?;
    text.push('\n');
    gazeline_base::fsutil::write_bytes_atomic(path, text.as_bytes())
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

fn write_model(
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

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny(net: Net, arch: Arch) -> ModelConfig {
        let mut m = ModelConfig::paper(net, arch);
        m.conv_channels = if net == Net::Gaze {
            vec![4, 4, 4, 4, 16]
        } else {
            vec![4, 4]
        };
        m.conv_strides = if net == Net::Gaze {
            vec![2, 2, 2, 1, 1]
        } else {
            vec![2, 2]
        };
        m.d_model = 8;
        m.n_heads = 2;
        m.n_layers = 2;
        m.ff_dim = 16;
        m.mdn_hidden = 12;
        m
    }

    /// A tiny network of `net`/`arch` with seeded weights, and its parameters by name.
    fn tiny_model(
        net: Net,
        arch: Arch,
        seed: u64,
        dev: &Device,
    ) -> candle_core::Result<(Params, Model)> {
        let params = Params::default();
        let model = build(&tiny(net, arch), seeded_var_builder(&params, seed, dev))?;
        Ok((params, model))
    }

    /// A minibatch of `b` episodes of `l` steps with seeded random images, gaze and states.
    fn random_batch(b: usize, l: usize, seed: u64, dev: &Device) -> candle_core::Result<Batch> {
        let mut rng = Rng::new(seed);
        let mut rand = |n: usize, lo: f64, hi: f64| -> Vec<f32> {
            (0..n).map(|_| rng.uniform(lo, hi) as f32).collect()
        };
        Ok(Batch {
            images: Tensor::from_vec(
                rand(b * l * 2 * 3 * 64 * 64, 0.0, 1.0),
                (b, l, 2, 3, 64, 64),
                dev,
            )?,
            gaze_target: Tensor::from_vec(rand(b * l * 2, -0.9, 0.9), (b, l, 2), dev)?,
            gaze_mask: Tensor::ones((b, l), candle_core::DType::F32, dev)?,
            gaze_input: Tensor::from_vec(rand(b * l * 2, -0.9, 0.9), (b, l, 2), dev)?,
            state: Tensor::from_vec(rand(b * l * 10, -1.0, 1.0), (b, l, 10), dev)?,
            action: Tensor::from_vec(rand(b * l * 10, -1.0, 1.0), (b, l, 10), dev)?,
            action_mask: Tensor::ones((b, l), candle_core::DType::F32, dev)?,
            step_mask: Tensor::ones((b, l - 1), candle_core::DType::F32, dev)?,
        })
    }

    /// What a GPU runs (candle's generic conv2d and softmax instead of gazeline's CPU kernels)
    /// gives the same loss and gradients: a `cuda` build changes where the maths runs, not what.
    #[test]
    fn generic_ops_give_the_cpu_kernels_loss_and_gradients() -> candle_core::Result<()> {
        use gazeline_nn::device::with_generic_ops;
        let dev = Device::Cpu;
        for (net, arch) in [
            (Net::Gaze, Arch::Transformer),
            (Net::Gaze, Arch::Lstm),
            (Net::Policy, Arch::Transformer),
        ] {
            let (params, model) = tiny_model(net, arch, 5, &dev)?;
            let batch = random_batch(2, 4, 21, &dev)?;
            let run = || -> candle_core::Result<(f32, candle_core::backprop::GradStore)> {
                let mut drng = Rng::new(2);
                let mut dropout = Some(Dropout {
                    p: 0.1,
                    rng: &mut drng,
                });
                let (loss, _) = batch_loss(&model, &batch, 5000.0, &mut dropout)?;
                Ok((loss.to_scalar::<f32>()?, loss.backward()?))
            };
            let (loss_cpu, grads_cpu) = run()?;
            let (loss_generic, grads_generic) = with_generic_ops(run)?;
            let what = format!("{net:?}/{}", arch.as_str());
            assert!(
                (loss_cpu - loss_generic).abs() <= 1e-5 * loss_cpu.abs().max(1.0),
                "{what}: loss {loss_cpu} vs {loss_generic}"
            );
            for (name, var) in &params.sorted() {
                let a = grads_cpu.get(var.as_tensor()).expect("gradient");
                let b = grads_generic.get(var.as_tensor()).expect("gradient");
                let scale = a.abs()?.max_all()?.to_scalar::<f32>()?;
                let diff = (a - b)?.abs()?.max_all()?.to_scalar::<f32>()?;
                // + 1e-6: a conv bias before the spatial softmax has a zero gradient.
                assert!(
                    diff <= 1e-4 * scale + 1e-6,
                    "{what}: {name} gradient differs by {diff} (max {scale})"
                );
            }
        }
        Ok(())
    }

    /// candle's fast kernels have no backward and stop gradients silently: every parameter of
    /// every network must get a non-zero gradient from its training loss.
    #[test]
    fn every_parameter_gets_a_gradient() -> candle_core::Result<()> {
        let dev = Device::Cpu;
        for (net, arch) in [
            (Net::Gaze, Arch::Transformer),
            (Net::Gaze, Arch::Lstm),
            (Net::Gaze, Arch::Nonseq),
            (Net::Policy, Arch::Transformer),
            (Net::Policy, Arch::Lstm),
        ] {
            let (params, model) = tiny_model(net, arch, 3, &dev)?;
            let batch = random_batch(2, 5, 9, &dev)?;
            let mut drng = Rng::new(1);
            let mut dropout = Some(Dropout {
                p: 0.1,
                rng: &mut drng,
            });
            let (loss, _) = batch_loss(&model, &batch, 5000.0, &mut dropout)?;
            let grads = loss.backward()?;
            let vars = params.sorted();
            assert!(vars.len() > 10);
            for (name, var) in &vars {
                let g = grads
                    .get(var.as_tensor())
                    .unwrap_or_else(|| panic!("{net:?}/{}: no gradient for {name}", arch.as_str()));
                let s = g.abs()?.sum_all()?.to_scalar::<f32>()?;
                assert!(
                    s > 0.0 && s.is_finite(),
                    "{net:?}/{}: {name} gradient {s}",
                    arch.as_str()
                );
            }
        }
        Ok(())
    }

    #[test]
    fn seeded_initialisation_does_not_depend_on_construction_order() -> candle_core::Result<()> {
        let dev = Device::Cpu;
        let cfg = tiny(Net::Gaze, Arch::Transformer);
        let p1 = Params::default();
        build(&cfg, seeded_var_builder(&p1, 11, &dev))?;
        let p2 = Params::default();
        let vb = seeded_var_builder(&p2, 11, &dev);
        // Ask for one tensor first, out of the usual order: its value must not change.
        let _ = vb.pp("mdn").pp("4").get_with_hints(
            (6 * cfg.mdn_components, cfg.mdn_hidden),
            "weight",
            candle_nn::Init::Const(0.0),
        );
        let _ = build(&cfg, vb);
        for ((n1, v1), (n2, v2)) in p1.sorted().iter().zip(p2.sorted().iter()) {
            assert_eq!(n1, n2);
            if n1 != "mdn.4.weight" {
                let d = (v1.as_tensor() - v2.as_tensor())?
                    .abs()?
                    .sum_all()?
                    .to_scalar::<f32>()?;
                assert_eq!(d, 0.0, "{n1}");
            }
        }
        Ok(())
    }

    #[test]
    fn chrono_initialisation_spreads_the_lstm_forget_gates_and_touches_nothing_else(
    ) -> candle_core::Result<()> {
        let dev = Device::Cpu;
        let values = |p: &Params| -> candle_core::Result<Vec<(String, Vec<f32>)>> {
            p.sorted()
                .into_iter()
                .map(|(n, v)| Ok((n, v.as_tensor().flatten_all()?.to_vec1::<f32>()?)))
                .collect()
        };
        let (params, _) = tiny_model(Net::Gaze, Arch::Lstm, 5, &dev)?;
        let before = values(&params)?;
        assert_eq!(init::chrono_lstm_gates(&params, 5, 60)?, 1);
        let after = values(&params)?;
        let h = tiny(Net::Gaze, Arch::Lstm).d_model;
        for ((name, b), (_, a)) in before.iter().zip(&after) {
            if name.ends_with("lstm.bias_ih_l0") {
                let f = &a[h..2 * h];
                assert!(f.iter().all(|&x| (0.0..=59f32.ln()).contains(&x)), "{f:?}");
                // Spread, not one span: some cells start with spans of tens of steps.
                assert!(f.iter().any(|&x| x > 20f32.ln()), "{f:?}");
                assert!(f.iter().any(|&x| x < 10f32.ln()), "{f:?}");
                for k in 0..h {
                    assert_eq!(a[k], -a[h + k], "input gate {k}");
                }
                assert_eq!(a[2 * h..], b[2 * h..], "cell and output gates unchanged");
            } else if name.ends_with("lstm.bias_hh_l0") {
                assert!(a[..2 * h].iter().all(|&x| x == 0.0));
                assert_eq!(a[2 * h..], b[2 * h..]);
            } else {
                assert_eq!(a, b, "{name} changed");
            }
        }
        // Seeded: the same seed gives the same biases, another seed others.
        let (again, _) = tiny_model(Net::Gaze, Arch::Lstm, 5, &dev)?;
        init::chrono_lstm_gates(&again, 5, 60)?;
        assert_eq!(values(&again)?, after);
        let (other, _) = tiny_model(Net::Gaze, Arch::Lstm, 5, &dev)?;
        init::chrono_lstm_gates(&other, 6, 60)?;
        assert_ne!(values(&other)?, after);
        // A network without an LSTM has nothing to rewrite.
        let (tf, _) = tiny_model(Net::Gaze, Arch::Transformer, 5, &dev)?;
        assert_eq!(init::chrono_lstm_gates(&tf, 5, 60)?, 0);
        Ok(())
    }
}
