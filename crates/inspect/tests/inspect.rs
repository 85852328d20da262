//! `inspect` through the library API: one test binary, each file a module.
//! - `device_formats`: the device formats of real rigs beyond the first three, each read and
//!   inspected on its fixture and on malformed variants written from it;
//! - `reports`: sessions, device files, datasets and exports as `inspect` reports them.

#[path = "../../../tests/common/mod.rs"]
mod common;

mod device_formats;
mod reports;
