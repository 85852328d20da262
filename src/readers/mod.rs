//! Readers of device formats. Each turns one device file into typed samples on session time
//! and a [`StreamReport`](crate::session::StreamReport) that accounts for every raw record.

pub mod camera;
pub mod gripper_csv;
pub mod rtde;
pub mod tobii_g3;

use std::path::Path;

use crate::error::Result;
use crate::session::Session;

/// Read a whole session folder.
pub fn load_session(dir: &Path) -> Result<Session> {
    let _ = dir;
    todo!("readers helper")
}
