//! One module per command: its clap `Args` (help text and examples) and its `run`, which calls
//! the library and prints the command's summary on stdout.

pub mod analyze;
pub mod clocks;
pub mod demo;
pub mod evaluate;
pub mod export;
pub mod ingest;
pub mod inspect;
pub mod merge;
pub mod probe_hdf5;
pub mod segment;
pub mod sim;
pub mod split;
pub mod synth;
pub mod train;
pub mod verify;

use anyhow::Context;

/// The output folder's lock, held until the command returns (see `gazeline_base::lock`).
pub fn lock(
    dir: &std::path::Path,
    command: &str,
) -> anyhow::Result<gazeline_base::lock::OutputLock> {
    gazeline_base::lock::OutputLock::acquire(dir, command)
        .with_context(|| format!("locking {} for {command}", dir.display()))
}
