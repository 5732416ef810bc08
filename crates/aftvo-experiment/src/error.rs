//! Errors of the experiment pipeline.

use std::path::PathBuf;

/// Errors of the experiment pipeline: those of the crates it drives, plus its own.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// Files, datasets, metrics.
    #[error(transparent)]
    Core(#[from] aftvo_core::Error),
    /// The EKF and the other baselines.
    #[error(transparent)]
    Filter(#[from] aftvo_filter::FilterError),
    /// Training and fusion with the AFT.
    #[error(transparent)]
    Nn(#[from] aftvo_nn::NnError),
    /// Generating a synthetic dataset.
    #[error(transparent)]
    Sim(#[from] aftvo_sim::SynthError),
    /// A plot could not be drawn or written.
    #[error("{}: {reason}", path.display())]
    Plot {
        /// The output file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// An option of an experiment that cannot be used.
    #[error("{name}: {reason}")]
    InvalidOption {
        /// The option's field name.
        name: &'static str,
        /// What is wrong and what is expected.
        reason: String,
    },
    /// A step failed; `what` says which (a method on a sequence, a configuration file).
    #[error("{what}")]
    In {
        /// The step.
        what: String,
        /// Why it failed.
        #[source]
        source: Box<ExperimentError>,
    },
}

/// Result alias.
pub type Result<T, E = ExperimentError> = std::result::Result<T, E>;

/// Adds the step to an error, like anyhow's `with_context`.
pub(crate) trait Context<T> {
    fn within(self, what: impl FnOnce() -> String) -> Result<T>;
}

impl<T, E: Into<ExperimentError>> Context<T> for std::result::Result<T, E> {
    fn within(self, what: impl FnOnce() -> String) -> Result<T> {
        self.map_err(|e| ExperimentError::In {
            what: what(),
            source: Box::new(e.into()),
        })
    }
}
