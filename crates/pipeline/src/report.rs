//! `DATASET/reports/<episode>.json`: what ingest did with every raw record of a session, the
//! sync's drops and the segmentation. Written by ingest, read back by `verify` and rewritten by
//! `gazeline segment`, all through [`EpisodeReport`].

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::segment::Segmentation;
use crate::sync::SyncReport;
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_session::StreamReport;

/// Per-stream accounting in the episode report: every raw record is kept or dropped by the
/// reader (with a reason); every kept one is written to the MCAP; some are used by frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StreamAccount {
    #[serde(flatten)]
    pub reader: StreamReport,
    pub written_to_mcap: u64,
    pub used_by_frames: u64,
}

/// `DATASET/reports/<episode>.json`, written by ingest, read back by `verify` (the session
/// folder) and rewritten by `segment` (the segmentation). Unknown keys are refused: a rewrite
/// through this type would drop them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeReport {
    pub episode: String,
    pub session_dir: PathBuf,
    pub streams: BTreeMap<String, StreamAccount>,
    pub sync: SyncReport,
    pub segmentation: Segmentation,
    pub mcap_messages: BTreeMap<String, u64>,
    /// Who gave the episode's actions when they are not `state[t+1] - state[t]` (DAgger
    /// relabelling, `IngestOptions::action_labels`); absent for a recording.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action_labels: Option<String>,
}

impl EpisodeReport {
    /// Read a report (the path of the file).
    pub fn read(path: &Path) -> Result<EpisodeReport> {
        let text = std::fs::read_to_string(path).at(path)?;
        serde_json::from_str(&text).map_err(|e| {
            let message = match e.classify() {
                serde_json::error::Category::Data => {
                    format!("expected an ingest report of this gazeline: {e}")
                }
                _ => format!("not a JSON report: {e}"),
            };
            Error::parse(path, e.line() as u64, message)
        })
    }

    /// Write the report to `path` atomically: pretty JSON and a final newline.
    pub fn write(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| Error::invalid(path, format!("report does not serialize: {e}")))?;
        gazeline_base::fsutil::write_bytes_atomic(path, (text + "\n").as_bytes())
    }
}
