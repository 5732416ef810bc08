//! Errors of the core crate: every reader error names the file, the line and what was expected.

use std::fmt;
use std::path::PathBuf;

/// What was wrong with one line of an input file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LineProblem {
    /// The line has the wrong number of fields.
    #[error("found {found} fields, expected {expected}")]
    FieldCount {
        /// How many fields the line has.
        found: usize,
        /// A description of the expected count, e.g. `8 (t tx ty tz qx qy qz qw)`.
        expected: String,
    },
    /// A field is not a number.
    #[error("field {field} ({name}) is {text:?}, expected a number")]
    NotANumber {
        /// 1-based field index.
        field: usize,
        /// What the field means.
        name: String,
        /// The text found.
        text: String,
    },
    /// A field is NaN or infinite.
    #[error("field {field} ({name}) is {text:?}, expected a finite number")]
    NotFinite {
        /// 1-based field index.
        field: usize,
        /// What the field means.
        name: String,
        /// The text found.
        text: String,
    },
    /// The rotation part of a pose is not a rotation matrix.
    #[error(
        "rotation is not orthonormal (max |R·Rᵀ − I| = {deviation:.3e}, det = {det:.6}); expected a rotation matrix within {tolerance:.0e}"
    )]
    NonOrthonormal {
        /// Largest element of `|R·Rᵀ − I|`.
        deviation: f64,
        /// Determinant of R.
        det: f64,
        /// The accepted deviation.
        tolerance: f64,
    },
    /// A quaternion is far from unit length (or zero).
    #[error("quaternion has norm {norm:.6}, expected a unit quaternion (1 ± {tolerance})")]
    NonUnitQuaternion {
        /// Its norm.
        norm: f64,
        /// The accepted deviation from 1.
        tolerance: f64,
    },
    /// A timestamp goes back in time (equal stamps are accepted, as in real TUM ground truth).
    #[error(
        "timestamp {this} is before the previous one ({previous}); expected timestamps in increasing order"
    )]
    NonIncreasingTime {
        /// Timestamp of the previous record.
        previous: f64,
        /// Timestamp of this record.
        this: f64,
    },
    /// A JSON record could not be read.
    #[error("{0}")]
    Json(String),
    /// Anything else, with a sentence saying what was expected.
    #[error("{0}")]
    Other(String),
}

/// A parse error located at a line of a file (line 0 means the file as a whole).
#[derive(Debug, Clone, PartialEq)]
pub struct ParseError {
    /// The file (or a label such as `<stdin>`).
    pub path: PathBuf,
    /// 1-based line number; 0 when the problem concerns the whole file.
    pub line: usize,
    /// What was wrong.
    pub problem: LineProblem,
}

impl fmt::Display for ParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line == 0 {
            write!(f, "{}: {}", self.path.display(), self.problem)
        } else {
            write!(f, "{}:{}: {}", self.path.display(), self.line, self.problem)
        }
    }
}

impl std::error::Error for ParseError {}

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written.
    #[error("{}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A file has invalid content.
    #[error(transparent)]
    Parse(#[from] ParseError),
    /// Trajectories cannot be associated or compared.
    #[error("{0}")]
    Trajectory(String),
    /// A metric cannot be computed with the given options.
    #[error("{0}")]
    Metric(String),
    /// Alignment is impossible (e.g. degenerate, collinear points).
    #[error("{0}")]
    Alignment(String),
}

impl Error {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}

/// Result alias of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
