//! `gazeline segment`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

/// Segment the episodes into subtasks again (gripper events, a task file, manual overrides).
#[derive(clap::Args)]
#[command(
    after_help = "Examples:\n  gazeline segment /tmp/ds\n  gazeline segment /tmp/ds --overrides fixes.toml   # [episodes.<id>] start_s.<subtask> = t or start_frame.<subtask> = i\n  gazeline segment /tmp/ds --task my_task.toml"
)]
pub struct Args {
    dataset: PathBuf,
    /// A task TOML (ordered subtasks and the gripper event that ends each); default: the
    /// built-in task of each episode's task name.
    #[arg(long)]
    task: Option<PathBuf>,
    /// Manual subtask starts per episode; they win over events and existing boundaries.
    #[arg(long)]
    overrides: Option<PathBuf>,
}

/// Exit code 2 when some episode failed (the summary lists them).
pub fn run(args: Args, progress: bool) -> anyhow::Result<ExitCode> {
    let Args {
        dataset,
        task,
        overrides,
    } = args;
    let _lock = super::lock(&dataset, "segment")?;
    let summary = gazeline_pipeline::resegment::run_with_progress(
        &dataset,
        task.as_deref(),
        overrides.as_deref(),
        progress,
    )
    .with_context(|| format!("segmenting {}", dataset.display()))?;
    out!("{}", gazeline_pipeline::resegment::render_summary(&summary));
    Ok(if summary.failures.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}
