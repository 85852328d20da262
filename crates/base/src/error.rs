//! Typed errors of the library. Each carries the file, the line or record, and what was
//! expected, so the binary can print one message a user can act on.

use std::path::{Path, PathBuf};

/// Everything that can go wrong in gazeline's library.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Reading or writing a file failed at the OS level.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A line or record of an input file does not have the expected shape.
    /// `line` is 1-based; `record` says which record when the file has no lines (MCAP, Parquet).
    #[error("{}:{line}: {message}", path.display())]
    Parse {
        path: PathBuf,
        line: u64,
        message: String,
    },
    /// A whole file (or folder) is unusable: a missing column, an unknown format, a missing stream.
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
    /// A request that makes no sense regardless of the files (bad flag combination).
    #[error("{0}")]
    Usage(String),
    /// Another error, with what gazeline was doing when it happened; the chain of sources
    /// (`{:#}` in anyhow) prints both, as `context: cause`.
    #[error("{context}")]
    Context {
        context: String,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

/// The library's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.as_ref().to_path_buf(),
            source,
        }
    }

    pub fn parse(path: impl AsRef<Path>, line: u64, message: impl Into<String>) -> Self {
        Error::Parse {
            path: path.as_ref().to_path_buf(),
            line,
            message: message.into(),
        }
    }

    pub fn invalid(path: impl AsRef<Path>, message: impl Into<String>) -> Self {
        Error::Invalid {
            path: path.as_ref().to_path_buf(),
            message: message.into(),
        }
    }

    /// `source`, with what was being done when it happened.
    pub fn context(
        context: impl Into<String>,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        Error::Context {
            context: context.into(),
            source: Box::new(source),
        }
    }
}

/// Say what was being done when an error happened: `.context(|| format!("reading {}", p))`.
pub trait ResultContext<T> {
    fn context<C: Into<String>>(self, context: impl FnOnce() -> C) -> Result<T>;
}

impl<T, E: std::error::Error + Send + Sync + 'static> ResultContext<T>
    for std::result::Result<T, E>
{
    fn context<C: Into<String>>(self, context: impl FnOnce() -> C) -> Result<T> {
        self.map_err(|e| Error::context(context(), e))
    }
}

/// Attach a path to an `io::Result`, so no I/O error reaches the user without its file.
pub trait IoContext<T> {
    fn at(self, path: impl AsRef<Path>) -> Result<T>;
}

impl<T> IoContext<T> for std::io::Result<T> {
    fn at(self, path: impl AsRef<Path>) -> Result<T> {
        self.map_err(|e| Error::io(path, e))
    }
}
