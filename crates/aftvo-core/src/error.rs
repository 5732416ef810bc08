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

/// Errors of this crate. Variants carry the fields a caller needs to say what to change: the
/// CLI maps `name`s to its flags, a library caller can match on them.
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
    /// An operation needs timestamps that a trajectory does not have.
    #[error("trajectory {trajectory:?} has no timestamps; {needed_for}")]
    NoTimestamps {
        /// The trajectory's name.
        trajectory: String,
        /// What needs them and how to give them.
        needed_for: String,
    },
    /// Two trajectories have no pose in common in time.
    #[error(
        "found no matching timestamps between {first} and {second} with max. time diff {max_diff_s} s and time offset {offset_s} s; check that both use the same clock (seconds), or raise --max-diff / set --offset"
    )]
    NoMatchingStamps {
        /// The first trajectory's name.
        first: String,
        /// The second trajectory's name.
        second: String,
        /// The largest accepted time difference, s.
        max_diff_s: f64,
        /// The offset added to the second's stamps, s.
        offset_s: f64,
    },
    /// A measurement or option names a camera that the rig or dataset does not have.
    #[error("{context}: no camera {camera:?} (it has {})", known.join(", "))]
    UnknownCamera {
        /// The camera asked for.
        camera: String,
        /// The cameras there are.
        known: Vec<String>,
        /// Where (a sequence, a file, a rig).
        context: String,
    },
    /// A dataset has no sequence in a split that is needed.
    #[error("{}: no {} sequence", dir.display(), split.name())]
    EmptySplit {
        /// The dataset directory.
        dir: PathBuf,
        /// The split.
        split: crate::dataset::Split,
    },
    /// A sequence has ground truth (and frames) but no Measurements yet.
    #[error(
        "{}/{sequence} has no measurements.jsonl (an imported dataset has ground truth and frames only); make Measurements first, e.g. `aftvo measurements from-trajectory` and `aftvo dataset assemble`, or MDN-VO on its frames",
        dir.display()
    )]
    NoMeasurements {
        /// The dataset directory.
        dir: PathBuf,
        /// The sequence.
        sequence: String,
    },
    /// An option has a value that cannot be used.
    #[error("{name}: {reason}")]
    InvalidOption {
        /// The option (its library name; the CLI shows it as a flag).
        name: String,
        /// What is wrong and what is expected.
        reason: String,
    },
    /// A name (split, condition, format, …) that is not one of the known ones.
    #[error("unknown {what} {found:?}; expected {expected}")]
    UnknownName {
        /// What kind of name.
        what: &'static str,
        /// The text given.
        found: String,
        /// The accepted names.
        expected: &'static str,
    },
    /// A value could not be serialised (a bug, or a non-finite number in a JSON file).
    #[error("{}: could not serialise: {reason}", path.display())]
    Serialise {
        /// The file being written.
        path: PathBuf,
        /// serde's message.
        reason: String,
    },
    /// A metric cannot be computed with the given options.
    #[error("{0}")]
    Metric(String),
    /// Alignment is impossible (e.g. degenerate, collinear points).
    #[error("{0}")]
    Alignment(String),
    /// A result that would contain NaN or infinity: refused instead of written.
    #[error("{what}: {detail}; nothing was written")]
    NonFinite {
        /// The result (a file, a metric).
        what: String,
        /// Where the first non-finite value is, and where it may come from.
        detail: String,
    },
}

impl Error {
    /// An [`Error::InvalidOption`].
    pub fn invalid(name: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::InvalidOption {
            name: name.into(),
            reason: reason.into(),
        }
    }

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
