//! `gazeline split`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

/// Assign train/val sides by episode (stable when episodes are added).
#[derive(clap::Args)]
#[command(
    after_help = "Example:\n  gazeline split /tmp/ds --val 0.1 --seed 0 --stratify green_plate"
)]
pub struct Args {
    dataset: PathBuf,
    /// Fraction of the episodes in val, in [0, 1].
    #[arg(long, default_value_t = 0.1, value_parser = fraction)]
    val: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Stratify by an episode key (`green_plate` for Replace).
    #[arg(long)]
    stratify: Option<String>,
}

/// `--val`: refused before the dataset's lock is taken (or its folder made).
fn fraction(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        _ => Err("expected a fraction of the episodes in [0, 1], e.g. 0.1 for a tenth".into()),
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let Args {
        dataset,
        val,
        seed,
        stratify,
    } = args;
    let _lock = super::lock(&dataset, "split")?;
    let sides = gazeline_pipeline::split::run(&dataset, val, seed, stratify.as_deref())
        .with_context(|| format!("splitting {}", dataset.display()))?;
    let n_val = sides
        .values()
        .filter(|s| **s == gazeline_pipeline::split::Side::Val)
        .count();
    outln!(
        "split {}: {} train, {} val (seed {seed}{})",
        dataset.display(),
        sides.len() - n_val,
        n_val,
        stratify
            .map(|s| format!(", stratified by {s}"))
            .unwrap_or_default()
    );
    Ok(ExitCode::SUCCESS)
}
