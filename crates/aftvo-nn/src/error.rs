//! Errors of runs, training and fusion.

use std::path::PathBuf;

/// Errors of runs, training and fusion.
#[derive(Debug, thiserror::Error)]
pub enum NnError {
    /// Data or files of the project.
    #[error(transparent)]
    Core(#[from] aftvo_core::Error),
    /// A model file could not be written or read.
    #[error("{}: {message}", path.display())]
    Store {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A configuration that cannot be read or used.
    #[error("{}{reason}", path.as_ref().map(|p| format!("{}: ", p.display())).unwrap_or_default())]
    Config {
        /// The file it came from, if any.
        path: Option<PathBuf>,
        /// What is wrong.
        reason: String,
    },
    /// A run's `run.json` that cannot be read or written.
    #[error("{}: {reason}", path.display())]
    RunState {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Resuming a run that has not finished an epoch.
    #[error("{}: nothing to resume (no finished epoch); start without --resume", dir.display())]
    NothingToResume {
        /// The run directory.
        dir: PathBuf,
    },
    /// Starting a run in a directory that already holds one.
    #[error("{} already holds a run; use --resume to continue it or choose another --out", dir.display())]
    RunExists {
        /// The run directory.
        dir: PathBuf,
    },
    /// Loading a run that has no finished epoch.
    #[error("{}: no run.json — has this run finished an epoch?", dir.display())]
    Unfinished {
        /// The run directory.
        dir: PathBuf,
    },
    /// Training diverged.
    #[error("epoch {epoch}: the loss became {loss}; lower the learning rate")]
    Diverged {
        /// The epoch.
        epoch: usize,
        /// The loss.
        loss: f64,
    },
    /// A device that this build cannot use.
    #[error("{0}")]
    Device(String),
    /// Query times outside the measurements' span (beyond the extrapolation limit).
    #[error(
        "{what}: {before} query times before and {after} after the measurements' span [{span_start_s:.3}, {span_end_s:.3}] s by more than the extrapolation limit of {limit_s} s; aftvo does not invent motion there: fuse the queries inside the span (or raise --extrapolate)"
    )]
    Uncovered {
        /// The input.
        what: String,
        /// Queries earlier than the span.
        before: usize,
        /// Queries later than the span.
        after: usize,
        /// First measurement's start, s.
        span_start_s: f64,
        /// Last measurement's end, s.
        span_end_s: f64,
        /// The limit, s.
        limit_s: f64,
    },
    /// A window with no measurement of the run's cameras, inside the stream.
    #[error(
        "no measurement of the run's cameras in the window [{start_s:.3}, {end_s:.3}] s that decides the queries up to {query_s:.3} s: the input has a gap longer than the window; fuse the parts before and after it separately or use a longer --window-seconds"
    )]
    Gap {
        /// Window start, s.
        start_s: f64,
        /// Window end, s.
        end_s: f64,
        /// The last query it decides, s.
        query_s: f64,
    },
}

/// Result alias.
pub type Result<T> = std::result::Result<T, NnError>;
