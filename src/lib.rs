//! gazeline: gaze-teleoperation recordings to datasets, and what gaze models remember.
//!
//! The data flow (see `docs/ARCHITECTURE.md`): [`readers`] turn device files into a
//! [`session::Session`]; [`sync`] makes an [`episode::Episode`]; [`writers`] put it on disk.

pub mod cdr;
pub mod clock;
pub mod episode;
pub mod error;
pub mod fsutil;
pub mod geometry;
pub mod mcap_read;
pub mod readers;
pub mod ros2;
pub mod session;
pub mod synth;
pub mod writers;

pub use error::{Error, Result};
