//! `gazeline __probe-hdf5` (hidden): ingest runs it as a child process on each HDF5 file, so a
//! file that crashes libhdf5 fails its own session, not the whole ingest.

use std::path::PathBuf;
use std::process::ExitCode;

/// Internal: read an HDF5 episode the way ingest will, in a child process of ingest.
#[derive(clap::Args)]
pub struct Args {
    file: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    // Only a crash matters here: ingest's own read reports the file's errors.
    let clock = gazeline_base::clock::ClockMap::IDENTITY;
    let _ = gazeline_readers::hdf5_episode::probe(&args.file, &clock);
    Ok(ExitCode::SUCCESS)
}
