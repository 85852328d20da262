//! `gazeline merge`.

use std::path::PathBuf;
use std::process::ExitCode;

use gazeline_pipeline::merge::MergeOptions;

/// Merge the shard folders of a sharded ingest (`ingest --shard`) into one dataset, or the shard
/// exports of a sharded export (`export --shard`) into one export: the same bytes a single
/// process writes.
#[derive(clap::Args)]
#[command(
    after_help = "Examples:\n  gazeline merge /data/ds /scratch/shards/*          # dataset shards: episodes, reports, dataset.json, the split over the whole\n  gazeline merge /data/ds_lerobot /scratch/exp/*     # export shards (shards or lerobot-v3): re-indexed, statistics exact\n\nEvery hash the shards record is checked; shards of other settings, a missing index and an\nepisode present twice with different bytes are refused. See docs/scale.md."
)]
pub struct Args {
    /// The merged folder (new, empty, or an earlier merge of the same kind).
    out: PathBuf,
    /// The shard folders, in any order.
    #[arg(required = true)]
    shards: Vec<PathBuf>,
    /// Dataset shards: merge even when some sessions failed in a shard (they are left out).
    #[arg(long)]
    allow_failures: bool,
    /// Merge an incomplete set of shards (refused by default: an array task that did not run).
    #[arg(long)]
    allow_missing_shards: bool,
}

pub fn run(args: Args, progress: bool) -> anyhow::Result<ExitCode> {
    let Args {
        out,
        shards,
        allow_failures,
        allow_missing_shards,
    } = args;
    let opts = MergeOptions {
        allow_failures,
        allow_missing_shards,
        progress,
    };
    let _lock = super::lock(&out, "merge")?;
    let merged = gazeline_pipeline::merge::run(&shards, &out, &opts)?;
    out!("{}", merged.render());
    Ok(ExitCode::SUCCESS)
}
