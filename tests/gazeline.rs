//! Tests of the binary, which sits on top of every crate: one test binary, so a change
//! elsewhere relinks it once. Each crate's own integration tests are in
//! `crates/<crate>/tests/<crate>.rs`.

mod common;

#[cfg(feature = "rerun")]
mod analysis;
mod cli;
mod clocks;
mod crash_safety;
#[cfg(feature = "hdf5")]
mod hdf5_episode;
mod sample_logs;
mod segment_cli;
mod verify;
