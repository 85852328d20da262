//! `gazeline ingest`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use gazeline_pipeline::ingest::{IngestOptions, Shard};
use gazeline_pipeline::sync::SyncOptions;

/// Convert sessions into a dataset of MCAP + Parquet episodes (with split and subtasks).
#[derive(clap::Args)]
#[command(
    after_help = "Examples:\n  gazeline ingest sample_logs --out /tmp/ds\n  gazeline ingest /data/sessions --out /data/ds --shard 3/8   # one share of a batch array"
)]
pub struct Args {
    /// Session folders, or folders that contain session folders.
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    #[arg(long)]
    out: PathBuf,
    /// Rate of the episode grid (frames per second).
    #[arg(long, default_value_t = 5)]
    fps: u32,
    /// Worker threads (default: all cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// Take only a deterministic share K of N of the sessions.
    #[arg(long)]
    shard: Option<Shard>,
    /// Longest gaze gap filled by interpolation, in seconds.
    #[arg(long, default_value_t = 0.3)]
    gaze_fill_max: f64,
}

/// Exit code 2 when some session failed (the summary lists them).
pub fn run(args: Args, progress: bool) -> anyhow::Result<ExitCode> {
    let Args {
        inputs,
        out,
        fps,
        jobs,
        shard,
        gaze_fill_max,
    } = args;
    let opts = IngestOptions {
        sync: SyncOptions {
            fps,
            gaze_fill_max_s: gaze_fill_max,
            ..SyncOptions::default()
        },
        jobs,
        shard,
        progress,
        // Damaged .h5 files can crash libhdf5 itself: read each in a child first.
        hdf5_probe_exe: cfg!(feature = "hdf5")
            .then(std::env::current_exe)
            .and_then(|r| r.ok()),
        ..IngestOptions::default()
    };
    let _lock = super::lock(&out, "ingest")?;
    let summary = gazeline_pipeline::ingest::run(&inputs, &out, &opts)
        .with_context(|| format!("ingesting into {}", out.display()))?;
    out!("{}", gazeline_pipeline::ingest::render_summary(&summary));
    Ok(if summary.failures.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}
