//! `gazeline ingest`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use gazeline_pipeline::ingest::IngestOptions;

use gazeline_base::shard::{self, ShardArg};
use gazeline_pipeline::sync::{self, StallPolicy, SyncOptions};

/// Convert sessions into a dataset of MCAP + Parquet episodes (with split and subtasks).
#[derive(clap::Args)]
#[command(
    after_help = "Examples:\n  gazeline ingest sample_logs --out /tmp/ds\n  gazeline ingest /data/sessions --out /data/ds --shard 3/8   # one share of a batch array\n  gazeline ingest /data/sessions --out /scratch/shards/$SLURM_ARRAY_TASK_ID --shard auto   # inside sbatch --array=0-7"
)]
pub struct Args {
    /// Session folders, or folders that contain session folders.
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    #[arg(long)]
    out: PathBuf,
    /// Rate of the episode grid (frames per second, at least 1).
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..))]
    fps: u32,
    /// Worker threads (default: all cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// Take only a deterministic share K of N of the sessions (by a hash of the session id), and
    /// leave `shard.json` for `gazeline merge`; `auto`: K and N from the array task's
    /// environment (Slurm SLURM_ARRAY_TASK_*, Kubernetes JOB_COMPLETION_INDEX; docs/scale.md).
    #[arg(long, value_name = "K/N|auto")]
    shard: Option<ShardArg>,
    /// The shard count for `--shard auto` where the engine does not give it (Kubernetes);
    /// default: GAZELINE_SHARD_COUNT.
    #[arg(long, value_name = "N")]
    shard_count: Option<u32>,
    /// Longest time between two valid gaze samples that is filled by linear interpolation
    /// (a blink; they last 0.1-0.4 s), in seconds. Longer gaps leave the frames' gaze invalid.
    #[arg(long, default_value_t = sync::DEFAULT_BLINK_FILL_MAX_S, value_name = "S")]
    gaze_fill_max: f64,
    /// A tick farther than this from the nearest camera frame is flagged camera_stale, in
    /// seconds (default: half a grid period).
    #[arg(long, value_name = "S")]
    camera_tolerance: Option<f64>,
    /// A tick farther than this from the nearest robot row or gripper sample is flagged
    /// state_stale, in seconds (default: half a grid period).
    #[arg(long, value_name = "S")]
    state_tolerance: Option<f64>,
    /// Stalls (a camera, robot or gripper gap) up to this long are kept and flagged, in seconds.
    #[arg(long, default_value_t = sync::DEFAULT_MAX_STALL_S, value_name = "S")]
    max_stall: f64,
    /// What to do with longer stalls: split (end the episode there, go on in a new one,
    /// `<id>_part<N>`), refuse (fail the session) or flag (keep and flag every tick).
    #[arg(long, default_value = "split", value_name = "POLICY")]
    stall: StallPolicy,
}

/// Exit code 2 when some session failed (the summary lists them).
pub fn run(args: Args, progress: bool) -> anyhow::Result<ExitCode> {
    let Args {
        inputs,
        out,
        fps,
        jobs,
        shard,
        shard_count,
        gaze_fill_max,
        camera_tolerance,
        state_tolerance,
        max_stall,
        stall,
    } = args;
    let shard = shard::resolve(shard, shard_count)?;
    let opts = IngestOptions {
        sync: SyncOptions {
            fps,
            gaze_fill_max_s: gaze_fill_max,
            camera_tolerance_s: camera_tolerance,
            state_tolerance_s: state_tolerance,
            max_stall_s: max_stall,
            stall,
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
