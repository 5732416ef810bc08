//! Errors of the importers: each names the file, line, table or token it concerns.

use std::path::PathBuf;

/// An import error.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A file or folder could not be read or written.
    #[error("{}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A file the dataset must have is not there.
    #[error("{}: not found; expected {expected}", path.display())]
    Missing {
        /// The file or folder.
        path: PathBuf,
        /// What it should be, and where it comes from.
        expected: String,
    },
    /// A line of a text file (KITTI's `calib.txt`, `times.txt`) is malformed.
    #[error("{}:{line}: {reason}", path.display())]
    Line {
        /// The file.
        path: PathBuf,
        /// 1-based line (0: the file as a whole).
        line: usize,
        /// What is wrong and what was expected.
        reason: String,
    },
    /// A JSON table could not be parsed.
    #[error("{}: {reason}", path.display())]
    Table {
        /// The table file.
        path: PathBuf,
        /// serde's message (with line and column) or what is wrong.
        reason: String,
    },
    /// A record refers to a token that its table does not have, or is inconsistent.
    #[error("{table} {token}: {reason}")]
    Record {
        /// The record's table.
        table: &'static str,
        /// The record's token.
        token: String,
        /// What is wrong, naming the field and the other table.
        reason: String,
    },
    /// An image referenced by a frame is not there or cannot be read.
    #[error("{}: {reason} ({record})", path.display())]
    Image {
        /// The image file.
        path: PathBuf,
        /// The frame it belongs to (sequence, camera, index or token).
        record: String,
        /// What is wrong.
        reason: String,
    },
    /// An option has a value that cannot be used.
    #[error("{name}: {reason}")]
    Invalid {
        /// The option.
        name: String,
        /// What is wrong and what is expected.
        reason: String,
    },
    /// An error of the dataset directory or a trajectory file.
    #[error(transparent)]
    Core(#[from] aftvo_core::Error),
}

impl DataError {
    /// Wraps an I/O error with its path.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        DataError::Io {
            path: path.into(),
            source,
        }
    }

    /// A [`DataError::Invalid`].
    pub fn invalid(name: impl Into<String>, reason: impl Into<String>) -> Self {
        DataError::Invalid {
            name: name.into(),
            reason: reason.into(),
        }
    }
}

/// Result alias of this crate.
pub type Result<T, E = DataError> = std::result::Result<T, E>;
