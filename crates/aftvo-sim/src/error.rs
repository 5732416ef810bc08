//! Errors of the simulator.

/// Errors of the simulator and of dataset generation. Option names are the library's field
/// names (`seconds`, `gt_rate_hz`, …); the CLI shows them as its flags.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// An option has a value that cannot be used.
    #[error("{name}: {reason}")]
    InvalidOption {
        /// The option's field name in [`crate::synth::SynthOptions`].
        name: &'static str,
        /// What is wrong and what is expected.
        reason: String,
    },
    /// A simulation or rig TOML file that cannot be read as one.
    #[error("{0}")]
    Toml(String),
    /// A section of the simulation config that does not exist.
    #[error(
        "unknown section {section:?} in the simulation config; expected [driving], [model] or [[camera]]"
    )]
    UnknownSection {
        /// The section's name.
        section: String,
    },
    /// A rig that cannot be simulated.
    #[error("{}{reason}", camera.as_ref().map(|c| format!("camera {c}: ")).unwrap_or_default())]
    InvalidRig {
        /// The camera concerned, if one.
        camera: Option<String>,
        /// What is wrong.
        reason: String,
    },
    /// A replayed trajectory shorter than one sequence.
    #[error("the replayed trajectory lasts {lasts_s:.1} s, shorter than a sequence ({seconds} s)")]
    ReplayTooShort {
        /// Its duration, s.
        lasts_s: f64,
        /// The sequence length asked for, s.
        seconds: f64,
    },
    /// Reading or writing failed.
    #[error(transparent)]
    Core(#[from] aftvo_core::Error),
}

impl SynthError {
    pub(crate) fn invalid(name: &'static str, reason: impl Into<String>) -> Self {
        SynthError::InvalidOption {
            name,
            reason: reason.into(),
        }
    }
}
