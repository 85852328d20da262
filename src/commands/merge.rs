//! `gazeline merge`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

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
    let export_shard = shards
        .iter()
        .any(|d| gazeline_formats::export::merge::is_export_shard(d));
    let dataset_shard = shards
        .iter()
        .any(|d| gazeline_pipeline::merge::is_dataset_shard(d));
    let _lock = super::lock(&out, "merge")?;
    match (dataset_shard, export_shard) {
        (true, true) => anyhow::bail!(
            "the folders mix dataset shards (shard.json) and export shards ({}): merge one kind at a time",
            gazeline_formats::export::merge::EXPORT_SHARD_FILE
        ),
        (false, true) => {
            let opts = gazeline_formats::export::merge::ExportMergeOptions {
                allow_missing_shards,
                progress,
            };
            let summary = gazeline_formats::export::merge::merge_exports(&shards, &out, &opts)
                .with_context(|| format!("merging export shards into {}", out.display()))?;
            out!("{}", gazeline_formats::export::render_summary(&summary));
        }
        _ => {
            let opts = MergeOptions {
                allow_failures,
                allow_missing_shards,
                progress,
            };
            let summary = gazeline_pipeline::merge::merge_datasets(&shards, &out, &opts)
                .with_context(|| format!("merging dataset shards into {}", out.display()))?;
            out!("{}", gazeline_pipeline::merge::render_summary(&summary));
        }
    }
    Ok(ExitCode::SUCCESS)
}
