//! The error type for data problems (bad files, bad headers, bad options).
//!
//! Programmer mistakes are assertions; everything a user can cause is an [`Error`] that
//! names the file, the field and what was expected. The CLI maps every `Error` to exit 2.

use std::path::PathBuf;

/// A data or usage error, naming what was wrong and where.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The operating system refused a read or write.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A header field of an input file is invalid.
    #[error("{path}: header field `{field}`: {message}")]
    Header {
        /// The file.
        path: PathBuf,
        /// The header field (e.g. `dim[3]`, `vox_offset`, `srow_x`).
        field: String,
        /// What was found and what was expected.
        message: String,
    },
    /// The file is not of the expected format or is truncated/corrupt.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The grid geometry read from a file cannot be trusted.
    #[error("{path}: {source}")]
    Grid {
        /// The file.
        path: PathBuf,
        /// The geometry problem.
        #[source]
        source: crate::volume::GridError,
    },
    /// An option or argument is invalid.
    #[error("{0}")]
    Usage(String),
    /// A phantom definition is invalid or unknown.
    #[error("phantom {name}: {message}")]
    Phantom {
        /// The phantom name or file.
        name: String,
        /// What is wrong.
        message: String,
    },
    /// The input holds nothing to extract (e.g. an empty mask).
    #[error("{0}")]
    Empty(String),
    /// The caller cancelled the run ([`crate::pipeline::Progress::cancelled`]); nothing
    /// was written after the stage that was running.
    #[error("interrupted: the run was cancelled between two stages")]
    Interrupted,
}

/// Result alias.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// Shorthand for [`Error::Header`].
    pub fn header(
        path: impl Into<PathBuf>,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        Error::Header {
            path: path.into(),
            field: field.into(),
            message: message.into(),
        }
    }

    /// Shorthand for [`Error::Format`].
    pub fn format(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::Format {
            path: path.into(),
            message: message.into(),
        }
    }

    /// Shorthand for [`Error::Io`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}
