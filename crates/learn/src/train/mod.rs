//! `gazeline train`: fits a gaze or policy predictor on a dataset's training split with AdamW,
//! seeded and reproducible, validating each epoch, checkpointing for `--resume`, and writing a
//! model folder (`model.safetensors`, `config.json`, `metrics.json`; `docs/model.md`).
//!
//! Randomness (initial weights, episode order, dropout, the positional-encoding base W drawn
//! once per minibatch) all comes from gazeline's seeded generator, one stream per epoch, so a
//! resumed run continues exactly as an uninterrupted one.
//!
//! Here: the options, the `train` entry point that ties the steps together, and the `Trainer`
//! state they share. `prepare`: split, policy gaze, model config, `--init`; `epoch`: the loop,
//! its steps and validation; `checkpoint`: saving and `--resume`; `output`: the model folder
//! and config.json's provenance; `metrics`: `metrics.json` and the end-of-run summary.

pub mod batch;
pub mod data;
pub mod init;
pub mod optim;

mod checkpoint;
mod epoch;
mod metrics;
mod output;
mod prepare;

pub use epoch::evaluate;
pub use metrics::{render_summary, EpochMetrics, TrainMetrics, TrainSummary};
pub use output::safetensors_bytes;
pub use prepare::normalization;

use std::path::{Path, PathBuf};

use candle_core::Device;

use checkpoint::{CHECKPOINT_DIR, STATE_FILE};
use data::{LoadOptions, Source};
use gazeline_base::error::{Error, Result};
use gazeline_nn::config::ModelConfig;
use gazeline_nn::io::{build, Model};
use gazeline_nn::DeviceSpec;
use gazeline_nn::{Arch, Net};
use init::{seeded_var_builder, LstmInit, Params};
use optim::AdamW;
use output::{training_info, write_model};
use prepare::{init_from_model, model_config, predicted_gaze, split_episodes};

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

    /// Refuse settings that contradict each other, before anything is read or written (the
    /// command line runs it before it takes the output lock).
    pub fn check(&self) -> Result<()> {
        if !(self.state_noise_m.is_finite() && self.state_noise_m >= 0.0) {
            return Err(Error::Usage(format!(
                "--state-noise-m {}: expected a standard deviation in metres, 0 or more",
                self.state_noise_m
            )));
        }
        let policy = self.model.net == Net::Policy;
        if self.state_noise_m > 0.0 && !policy {
            return Err(Error::Usage(
                "--state-noise-m is for --net policy: the gaze predictor has no state input".into(),
            ));
        }
        if self.policy_gaze.is_some() && !policy {
            return Err(Error::Usage(
                "--policy-gaze is for --net policy: it sets the policy's gaze input".into(),
            ));
        }
        Ok(())
    }
}

fn cerr(path: &Path) -> impl Fn(candle_core::Error) -> Error + '_ {
    move |e| Error::invalid(path, format!("training: {e}"))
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Tensor;
    use gazeline_base::rng::Rng;
    use gazeline_nn::layers::Dropout;

    use super::batch::Batch;
    use super::epoch::batch_loss;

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
