//! `gazeline evaluate`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use gazeline_learn::eval::{self, SplitFilter};

/// Table I: successful-gaze rate and pixel distance of gaze models on a dataset split.
#[derive(clap::Args)]
#[command(
    after_help = "Example:\n  gazeline evaluate /tmp/ds --model sample_logs/models/gaze_transformer --model sample_logs/models/gaze_lstm --split val"
)]
pub struct Args {
    dataset: PathBuf,
    /// A gaze model folder; repeat to compare models.
    #[arg(long, required = true)]
    model: Vec<PathBuf>,
    /// train | val | all
    #[arg(long, default_value = "val")]
    split: String,
    /// Print JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// cpu, or cuda / cuda:N in a build with `--features cuda`.
    #[arg(long, default_value = "cpu")]
    device: gazeline_nn::DeviceSpec,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let Args {
        dataset,
        model,
        split,
        json,
        device,
    } = args;
    let split = SplitFilter::parse(&split)?;
    let table = eval::evaluate_models(&dataset, &model, split, device)
        .with_context(|| format!("evaluating on {}", dataset.display()))?;
    if json {
        outln!("{}", serde_json::to_string_pretty(&table)?);
    } else {
        out!("{}", eval::render_table(&table));
    }
    Ok(ExitCode::SUCCESS)
}
