//! `gazeline verify`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

/// Check a dataset or export folder: hashes, MCAP CRCs and indexes, Parquet schema and
/// counts, split and subtask labels. Exit code 0 only when every check holds.
#[derive(clap::Args)]
#[command(
    after_help = "Examples:\n  gazeline verify /tmp/ds\n  gazeline verify /tmp/shards --json\n\nExit codes: 0 every check holds, 2 some check failed (each is listed), 1 not a dataset or export folder."
)]
pub struct Args {
    path: PathBuf,
    /// Machine-readable output.
    #[arg(long)]
    json: bool,
}

/// Exit code 2 when some check failed (the report lists each).
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let Args { path, json } = args;
    let report = gazeline_pipeline::verify::verify(&path)
        .with_context(|| format!("verifying {}", path.display()))?;
    if json {
        outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        out!("{report}");
    }
    Ok(if report.ok() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}
