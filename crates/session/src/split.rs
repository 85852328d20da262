//! The train/val side of an episode, as `dataset.json`, the MCAP metadata and the exports spell it.

use serde::{Deserialize, Serialize};

/// Which side of the split an episode is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
}

impl Split {
    pub fn as_str(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
        }
    }
}
