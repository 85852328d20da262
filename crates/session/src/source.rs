//! Provenance: the raw files an episode was made from, with their hashes.

use std::path::Path;

use serde::{Deserialize, Serialize};

use gazeline_base::error::Result;
use gazeline_base::fsutil::sha256_file;

/// A raw input file and its content hash, for provenance.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceFile {
    /// Relative to the session folder.
    pub path: String,
    /// Lowercase hex SHA-256 of the content.
    pub sha256: String,
    pub bytes: u64,
}

impl SourceFile {
    /// Hash `session_dir/relative` by streaming it (files can be gigabytes); the path is kept
    /// relative and `/`-separated.
    pub fn hash(session_dir: &Path, relative: &Path) -> Result<SourceFile> {
        let (sha256, bytes) = sha256_file(&session_dir.join(relative))?;
        let path = relative
            .components()
            .map(|c| c.as_os_str().to_string_lossy())
            .collect::<Vec<_>>()
            .join("/");
        Ok(SourceFile {
            path,
            sha256,
            bytes,
        })
    }
}
