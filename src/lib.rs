//! gazeline: gaze-teleoperation recordings to datasets, and what gaze models remember.
//!
//! The data flow (see `docs/ARCHITECTURE.md`): [`readers`] turn device files into a
//! [`session::Session`]; [`sync`] makes an [`episode::Episode`]; [`segment`] and [`split`] label
//! it; [`writers`] put it on disk as MCAP and Parquet; [`dataset`] keeps the manifest;
//! [`ingest`] runs the whole chain over many sessions; [`synth`] makes sessions to test on.

pub mod analysis;
pub mod cdr;
pub mod clock;
pub mod dataset;
pub mod demo;
pub mod episode;
pub mod error;
pub mod eval;
pub mod export;
pub mod fsutil;
#[doc(hidden)]
pub mod fuzzing;
pub mod geometry;
pub mod ingest;
pub mod inspect;
pub mod lock;
pub mod mcap_read;
pub mod model;
pub mod progress;
pub mod readers;
pub mod ros2;
pub mod segment;
pub mod session;
pub mod split;
pub mod stats;
pub mod sync;
pub mod synth;
pub mod train;
pub mod verify;
pub mod writers;

pub use error::{Error, Result};
