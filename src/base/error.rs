//! The crate's error type. Every error that concerns a file names the file
//! and the cause, so that a user running a cohort from a script can act on it.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The operating system refused a read or write. (The OS error is
    /// part of the message, not a chained source, so it is printed once.)
    #[error("{}: {cause}", path.display())]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
    /// A file was read but its content is not acceptable.
    #[error("{}: {reason}", path.display())]
    Format { path: PathBuf, reason: String },
    /// A string given by the user (type name, option) could not be parsed.
    #[error("{0}")]
    Parse(String),
    /// Arguments or data that are well-formed but cannot be used.
    #[error("{0}")]
    Invalid(String),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Encoding a record or report (values built in memory) as JSON.
impl From<serde_json::Error> for Error {
    fn from(e: serde_json::Error) -> Error {
        Error::Invalid(format!("cannot encode JSON: {e}"))
    }
}

impl Error {
    pub fn io(path: &Path, source: std::io::Error) -> Error {
        Error::Io {
            path: path.to_path_buf(),
            cause: source,
        }
    }
    pub fn format(path: &Path, reason: impl Into<String>) -> Error {
        Error::Format {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }
}
