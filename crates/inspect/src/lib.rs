//! `inspect`: what any gazeline input or output holds, in one screen (or as JSON).
//!
//! Every stream gets the same summary ([`stream`]): how many samples, at which rate and
//! jitter, over which time span (device clock and, in a session, session time), the gaps, and
//! what was dropped and why. A session ([`session`]) adds the problems between its streams; a
//! lone device file or recording ([`devices`]) is read with each reader's defaults. gazeline's
//! own outputs have their reports: MCAP episodes and datasets ([`outputs`]), exports
//! ([`export`]), model folders and Rerun recordings ([`artifacts`]). [`inspect`] finds which
//! from the content ([`gazeline_readers::detect`]), never from the name. Every report is a
//! typed value: `serde` gives its JSON, `Display` ([`text`]) its text, so the command line and
//! any other caller show the same.

use std::path::Path;

use serde::Serialize;

pub mod artifacts;
pub mod devices;
pub mod export;
pub mod outputs;
pub mod session;
pub mod stream;
mod text;

use gazeline_base::error::Result;
use gazeline_readers::DetectedFormat;

pub use devices::{BagInspect, Hdf5Inspect, ImageInspect, XdfInspect};
pub use session::{inspect_session, SessionInspect};
pub use stream::{
    CameraFrameStats, Gap, GapStats, GazeValidity, RateStats, RobotColumns, Span, StreamInspect,
    StreamKind, GAP_FACTOR, LOW_VALIDITY, SPAN_TOLERANCE_S,
};

/// What `inspect` found; one variant per kind of input.
///
/// Extension point: MCAP episodes, dataset folders, exports and models add their own variant
/// (and a `Display` arm) here; [`inspect`] dispatches on [`DetectedFormat`].
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
#[allow(clippy::large_enum_variant)] // one report per command: its size does not matter
pub enum InspectReport {
    /// A session folder: all its streams and the problems between them.
    Session(SessionInspect),
    /// A single device file.
    Stream(StreamInspect),
    /// A single image file.
    Image(ImageInspect),
    /// An MCAP file (a gazeline episode or any other).
    Mcap(outputs::McapInspect),
    /// A gazeline dataset folder.
    Dataset(outputs::DatasetInspect),
    /// An export folder: training shards or a LeRobot dataset.
    Export(export::ExportInspect),
    /// A model folder written by `gazeline train`.
    Model(artifacts::ModelInspect),
    /// A Rerun recording written by `gazeline analyze`.
    Rrd(artifacts::RrdInspect),
    /// A rosbag2 folder: its files and topics.
    Ros2Bag(BagInspect),
    /// An HDF5 episode: its datasets, and the gaze and arm streams at the dataset's rate.
    Hdf5(Hdf5Inspect),
    /// An XDF recording: its streams, each on the recorder's clock.
    Xdf(XdfInspect),
}

/// Inspect a session folder, its `session.toml`, or any single device file.
pub fn inspect(path: &Path) -> Result<InspectReport> {
    if path.is_dir() && artifacts::is_model_dir(path) {
        return Ok(InspectReport::Model(artifacts::inspect_model(path)?));
    }
    if path.is_file() && path.extension().is_some_and(|e| e == "rrd") {
        return Ok(InspectReport::Rrd(artifacts::inspect_rrd(path)?));
    }
    if is_export_dir(path) {
        return Ok(InspectReport::Export(export::inspect_export(path)?));
    }
    let format = gazeline_readers::detect(path)?;
    match &format {
        DetectedFormat::SessionDir | DetectedFormat::SessionFile => {
            let session = gazeline_readers::load_session(path)?;
            Ok(InspectReport::Session(inspect_session(&session)))
        }
        DetectedFormat::Mcap => Ok(InspectReport::Mcap(outputs::inspect_mcap(path)?)),
        DetectedFormat::DatasetDir => Ok(InspectReport::Dataset(outputs::inspect_dataset(path)?)),
        _ => devices::inspect_file(path, format),
    }
}

/// An export folder (training shards, LeRobot v2.x / v3.x), found from its metadata; a folder
/// that is a session or a dataset is that first.
fn is_export_dir(path: &Path) -> bool {
    path.is_dir()
        && !path.join(gazeline_session::SESSION_FILE).is_file()
        && !path
            .join(gazeline_formats::dataset::MANIFEST_FILE)
            .is_file()
        && gazeline_export::detect(path).is_some()
}
