//! The floor every other gazeline crate stands on: typed errors that name the file and line,
//! clock maps, geometry, exact statistics, the seeded RNG, atomic writes, the output lock,
//! progress bars and video files through ffmpeg. Nothing here knows a dataset format, a session
//! or a command.

pub mod clock;
pub mod error;
pub mod fsutil;
pub mod geometry;
pub mod kinematics;
pub mod lock;
pub mod progress;
pub mod rng;
pub mod shard;
pub mod stats;
pub mod video;

pub use error::{Error, IoContext, Result};
