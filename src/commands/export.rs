//! `gazeline export`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use gazeline_formats::export::merge::ExportShard;
use gazeline_formats::export::{ExportFormat, ExportOptions};

use super::shard::ShardArg;

/// Export a dataset as training shards or a LeRobot dataset (v3.0 or v2.1).
#[derive(clap::Args)]
#[command(
    after_help = "Examples:\n  gazeline export /tmp/ds --format shards --out /tmp/shards\n  gazeline export /tmp/ds --format lerobot-v3 --out /tmp/ds_lerobot   # lerobot >= 0.4\n  gazeline export /tmp/ds --format lerobot-v2.1 --out /tmp/ds_v21      # lerobot 0.3.x, openpi, GR00T\n  gazeline export /data/ds --format lerobot-v3 --out /scratch/exp/$SLURM_ARRAY_TASK_ID --shard auto   # one share; then gazeline merge"
)]
pub struct Args {
    dataset: PathBuf,
    /// shards | lerobot-v3 | lerobot-v2.1
    #[arg(long)]
    format: ExportFormat,
    #[arg(long)]
    out: PathBuf,
    /// Shards: target size of one shard, in MB (whole episodes; one may exceed it).
    #[arg(long, default_value_t = 256)]
    shard_size_mb: u64,
    /// LeRobot v3: data file size in MB (`data_files_size_in_mb`).
    #[arg(long, default_value_t = 100)]
    data_file_size_mb: u64,
    /// Export only the K-th of N contiguous shares of the episodes (in export order), with
    /// `export-shard.json` for `gazeline merge`; `auto`: K and N from the array task's
    /// environment (docs/scale.md).
    #[arg(long, value_name = "K/N|auto")]
    shard: Option<ShardArg>,
    /// The shard count for `--shard auto` where the engine does not give it (Kubernetes);
    /// default: GAZELINE_SHARD_COUNT.
    #[arg(long, value_name = "N")]
    shard_count: Option<u32>,
}

pub fn run(args: Args, progress: bool) -> anyhow::Result<ExitCode> {
    let Args {
        dataset,
        format,
        out,
        shard_size_mb,
        data_file_size_mb,
        shard,
        shard_count,
    } = args;
    let shard = super::shard::resolve(shard, shard_count)?;
    let opts = ExportOptions {
        shard_target_bytes: shard_size_mb * 1024 * 1024,
        data_file_size_mb,
        progress,
        shard: shard.map(|s| ExportShard { k: s.k, n: s.n }),
        ..ExportOptions::new(format)
    };
    let _lock = super::lock(&out, "export")?;
    let summary = gazeline_formats::export::run(&dataset, &out, &opts)
        .with_context(|| format!("exporting {} as {format}", dataset.display()))?;
    out!("{}", gazeline_formats::export::render_summary(&summary));
    Ok(ExitCode::SUCCESS)
}
