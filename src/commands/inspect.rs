//! `gazeline inspect`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

/// Describe a session folder, a device file, an MCAP episode or a dataset.
#[derive(clap::Args)]
#[command(
    after_help = "Examples:\n  gazeline inspect sample_logs/replace_s7_0000\n  gazeline inspect sample_logs/replace_s7_0000/gaze/gazedata.gz --json"
)]
pub struct Args {
    path: PathBuf,
    /// Machine-readable output.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let Args { path, json } = args;
    let report = gazeline_inspect::inspect(&path)
        .with_context(|| format!("inspecting {}", path.display()))?;
    if json {
        outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        out!("{report}");
    }
    Ok(ExitCode::SUCCESS)
}
