//! `gazeline synth`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

/// Write synthetic Replace-task sessions in real device formats.
#[derive(clap::Args)]
#[command(after_help = "Example:\n  gazeline synth --out /tmp/sessions --sessions 40 --seed 1")]
pub struct Args {
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 3)]
    sessions: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// Prints each session folder written; the count goes to stderr.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let Args {
        out,
        sessions,
        seed,
    } = args;
    let dirs = gazeline_synth::generate(&out, sessions, seed)
        .with_context(|| format!("writing synthetic sessions to {}", out.display()))?;
    for d in &dirs {
        outln!("{}", d.display());
    }
    eprintln!(
        "wrote {} synthetic Replace session(s) (seed {seed}) to {}",
        dirs.len(),
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}
