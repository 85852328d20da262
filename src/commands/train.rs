//! `gazeline train`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::builder::{PossibleValuesParser, TypedValueParser};

use gazeline_learn::train::init::LstmInit;
use gazeline_learn::train::TrainOptions;
use gazeline_nn::{Arch, Net};

/// Train a gaze or policy predictor (candle; CPU, or CUDA with `--features cuda`) on a dataset or training shards.
#[derive(clap::Args)]
#[command(
    after_help = "Examples:\n  gazeline train /tmp/ds --net gaze --arch transformer --out /tmp/models/gaze_transformer\n  gazeline train /tmp/shards --net policy --arch transformer --epochs 20 --out /tmp/models/policy\n  gazeline train /tmp/ds --arch lstm --out /tmp/models/gaze_lstm --resume   # continue after a stop"
)]
pub struct Args {
    /// A dataset folder (`gazeline ingest`) or training shards (`gazeline export --format shards`).
    input: PathBuf,
    /// More datasets or shards to train on with it (each keeps its own split), e.g. the
    /// expert-labelled rollouts of `gazeline sim --expert-labels` beside the demonstrations.
    more_inputs: Vec<PathBuf>,
    #[arg(long, default_value = "gaze", value_parser = net_parser())]
    net: Net,
    #[arg(long, default_value = "transformer", value_parser = arch_parser())]
    arch: Arch,
    /// Model folder to write (model.safetensors, config.json, metrics.json, checkpoint/).
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 30)]
    epochs: usize,
    /// Episodes per minibatch.
    #[arg(long, default_value_t = 8)]
    batch_size: usize,
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    #[arg(long, default_value_t = 1e-4)]
    weight_decay: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Stop after this many optimizer steps (smoke runs).
    #[arg(long)]
    max_steps: Option<usize>,
    /// Continue from OUT/checkpoint when it exists.
    #[arg(long)]
    resume: bool,
    /// Width of the embedding and temporal block (default 64).
    #[arg(long)]
    d_model: Option<usize>,
    /// Transformer encoder layers (default 2).
    #[arg(long)]
    layers: Option<usize>,
    /// Attention heads (default 4).
    #[arg(long)]
    heads: Option<usize>,
    /// Dropout (default 0.1).
    #[arg(long)]
    dropout: Option<f64>,
    /// cpu, or cuda / cuda:N in a build with `--features cuda`.
    #[arg(long, default_value = "cpu")]
    device: gazeline_nn::DeviceSpec,
    /// Policy only: SD in metres of the noise injected into the demonstrations' TCP position,
    /// with the action target corrected back to the demonstration (0 = none).
    #[arg(long, default_value_t = 0.0)]
    state_noise_m: f64,
    /// Start from this model folder's weights (same net, arch and sizes) instead of the seeded
    /// initialisation: fine-tuning. The optimizer starts fresh.
    #[arg(long)]
    init: Option<PathBuf>,
    /// Policy only: train on this gaze model's predicted gaze (foveae cropped there) instead of
    /// the recorded gaze, the gaze the policy gets in `gazeline sim`.
    #[arg(long)]
    policy_gaze: Option<PathBuf>,
    /// LSTM only: `pytorch` (every gate bias uniform, forget gates near 0.5) or `chrono`
    /// (forget-gate biases spread so that cells start remembering up to an episode's length;
    /// Tallec and Ollivier 2018). With --init, chrono rewrites those biases of the model's
    /// weights.
    #[arg(long, default_value = "pytorch", value_parser = lstm_init_parser())]
    lstm_init: LstmInit,
}

// gazeline-nn knows no clap: the possible values are its names, listed here.
fn net_parser() -> impl TypedValueParser<Value = Net> {
    PossibleValuesParser::new(Net::ALL.map(Net::as_str)).try_map(|s| s.parse::<Net>())
}

fn arch_parser() -> impl TypedValueParser<Value = Arch> {
    PossibleValuesParser::new(Arch::ALL.map(Arch::as_str)).try_map(|s| s.parse::<Arch>())
}

fn lstm_init_parser() -> impl TypedValueParser<Value = LstmInit> {
    PossibleValuesParser::new(LstmInit::ALL.map(LstmInit::as_str))
        .try_map(|s| s.parse::<LstmInit>())
}

pub fn run(args: Args, progress: bool) -> anyhow::Result<ExitCode> {
    let opts = options(&args, progress);
    opts.check()?;
    let _lock = super::lock(&args.out, "train")?;
    let summary = gazeline_learn::train::train(&args.input, &args.out, &opts)
        .with_context(|| format!("training on {}", args.input.display()))?;
    out!("{}", gazeline_learn::train::render_summary(&summary));
    Ok(ExitCode::SUCCESS)
}

/// The paper's model and schedule, with what the command line overrides.
fn options(args: &Args, progress: bool) -> TrainOptions {
    let mut opts = TrainOptions::new(args.net, args.arch);
    let m = &mut opts.model;
    m.d_model = args.d_model.unwrap_or(m.d_model);
    m.n_layers = args.layers.unwrap_or(m.n_layers);
    m.n_heads = args.heads.unwrap_or(m.n_heads);
    m.dropout = args.dropout.unwrap_or(m.dropout);
    opts.epochs = args.epochs;
    opts.batch_size = args.batch_size;
    opts.learning_rate = args.lr;
    opts.weight_decay = args.weight_decay;
    opts.seed = args.seed;
    opts.max_steps = args.max_steps;
    opts.resume = args.resume;
    opts.show_progress = progress;
    opts.device = args.device;
    opts.command = command_line();
    opts.state_noise_m = args.state_noise_m;
    opts.init = args.init.clone();
    opts.extra_inputs = args.more_inputs.clone();
    opts.policy_gaze = args.policy_gaze.clone();
    opts.lstm_init = args.lstm_init;
    opts
}

/// The command line as typed, for provenance (`training.command` in config.json).
fn command_line() -> String {
    let args: Vec<String> = std::env::args().collect();
    let mut parts = vec!["gazeline".to_string()];
    parts.extend(args.into_iter().skip(1));
    parts.join(" ")
}
