//! `gazeline analyze`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use gazeline_learn::analysis::AnalyzeOptions;
use gazeline_learn::eval::SplitFilter;

/// Run gaze models over episodes: attention maps, gaze metrics, a Rerun recording, figures.
#[derive(clap::Args)]
#[command(
    after_help = "Examples:\n  gazeline analyze /tmp/ds --model sample_logs/models/gaze_transformer --baseline sample_logs/models/gaze_lstm --baseline sample_logs/models/gaze_nonseq --rrd /tmp/analysis.rrd --figures /tmp/figures --report /tmp/report.json\n  rerun /tmp/analysis.rrd\n  gazeline analyze /tmp/ds --model M --episodes replace_s7_0001 --connect rerun+http://127.0.0.1:9876/proxy"
)]
pub struct Args {
    dataset: PathBuf,
    /// The gaze model whose attention is analyzed (a Transformer for M and S).
    #[arg(long)]
    model: PathBuf,
    /// A baseline gaze model to compare (repeatable).
    #[arg(long)]
    baseline: Vec<PathBuf>,
    /// train | val | all
    #[arg(long, default_value = "val")]
    split: String,
    /// Comma-separated episode ids (instead of a split).
    #[arg(long, value_delimiter = ',')]
    episodes: Option<Vec<String>>,
    /// Write the Rerun recording here (open with `rerun OUT.rrd`).
    #[arg(long)]
    rrd: Option<PathBuf>,
    /// Stream to a running Rerun viewer instead (e.g. rerun+http://127.0.0.1:9876/proxy).
    #[arg(long)]
    connect: Option<String>,
    /// Write the figures into this folder, each as NAME.png and NAME.svg (docs/analysis.md).
    #[arg(long)]
    figures: Option<PathBuf>,
    /// Write every figure's numbers as JSON.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Encoder layer whose attention is analyzed (default: the last).
    #[arg(long)]
    layer: Option<usize>,
    /// cpu, or cuda / cuda:N in a build with `--features cuda`.
    #[arg(long, default_value = "cpu")]
    device: gazeline_nn::DeviceSpec,
}

pub fn run(args: Args, progress: bool) -> anyhow::Result<ExitCode> {
    let Args {
        dataset,
        model,
        baseline,
        split,
        episodes,
        rrd,
        connect,
        figures,
        report,
        layer,
        device,
    } = args;
    if rrd.is_none() && connect.is_none() && figures.is_none() && report.is_none() {
        tracing::info!("no --rrd, --connect, --figures or --report: printing the table only");
    }
    let opts = AnalyzeOptions {
        model,
        baselines: baseline,
        split: SplitFilter::parse(&split)?,
        episodes,
        rrd,
        connect,
        figures,
        report,
        layer,
        show_progress: progress,
        device,
    };
    let report = gazeline_learn::analysis::run(&dataset, &opts)
        .with_context(|| format!("analyzing {}", dataset.display()))?;
    out!("{}", gazeline_learn::analysis::render_table(&report));
    Ok(ExitCode::SUCCESS)
}
