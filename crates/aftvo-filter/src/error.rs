//! Errors of the baselines.

/// Errors of the baselines.
#[derive(Debug, thiserror::Error)]
pub enum FilterError {
    /// A measurement from a camera the filter has no extrinsics for.
    #[error("measurement from camera {camera:?}, which the sequence's meta.json does not list (it has {})", known.join(", "))]
    UnknownCamera {
        /// The measurement's camera.
        camera: String,
        /// The cameras with extrinsics.
        known: Vec<String>,
    },
    /// A configuration value that cannot be used.
    #[error("filter configuration: {name}: {reason}")]
    InvalidConfig {
        /// The key (as in `ekf.toml`).
        name: &'static str,
        /// What is wrong and what is expected.
        reason: String,
    },
    /// A configuration file that is not valid TOML for the filter.
    #[error("filter configuration: {0}")]
    Toml(#[from] toml::de::Error),
    /// An error of the core crate (files, metrics).
    #[error(transparent)]
    Core(#[from] aftvo_core::Error),
}

impl FilterError {
    /// [`FilterError::UnknownCamera`] for a camera missing from `extrinsics`.
    pub(crate) fn unknown_camera(
        camera: &str,
        extrinsics: &std::collections::HashMap<String, aftvo_core::Pose>,
    ) -> Self {
        let mut known: Vec<String> = extrinsics.keys().cloned().collect();
        known.sort();
        FilterError::UnknownCamera {
            camera: camera.to_string(),
            known,
        }
    }
}

/// Result with [`FilterError`].
pub type Result<T> = std::result::Result<T, FilterError>;
