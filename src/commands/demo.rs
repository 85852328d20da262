//! `gazeline demo`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

/// The whole flow on sample_logs/ with the shipped models: ingest, split, segment, export, analyze.
#[derive(clap::Args)]
#[command(after_help = "Example:\n  cargo run --release -- demo --out out/demo")]
pub struct Args {
    /// Where every output goes.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    /// The sessions and models (sample_logs/ of the repository by default).
    #[arg(long, default_value = "sample_logs")]
    sample_logs: PathBuf,
}

pub fn run(args: Args, progress: bool) -> anyhow::Result<ExitCode> {
    let Args { out, sample_logs } = args;
    let summary = gazeline_sim::demo::run(&sample_logs, &out, progress)
        .with_context(|| format!("running the demo into {}", out.display()))?;
    out!("{summary}");
    Ok(ExitCode::SUCCESS)
}
