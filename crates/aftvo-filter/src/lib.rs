//! # aftvo-filter
//!
//! The classical baselines the AFT is measured against, over the same [`Measurement`]s:
//!
//! - [`ekf`]: an extended Kalman filter (pose + body twist, constant velocity) that applies every
//!   camera's measurement asynchronously in time order, like ROS `robot_localization`, with a grid
//!   search of its process noise ([`tune`]);
//! - [`interp`]: interpolation fusion — each camera interpolated to the query times and averaged
//!   with inverse-variance weights (the synchronising approach; it looks into the future);
//! - [`single`]: one camera dead-reckoned (the MDN-VO row of the paper's Table III).
//!
//! Nothing here depends on burn.

#![warn(missing_docs)]

pub mod ekf;
pub mod interp;
pub mod single;
pub mod tune;

use aftvo_core::Pose;
use aftvo_core::dataset::SequenceMeta;
pub use aftvo_core::measurement::Measurement;
use std::collections::HashMap;

/// Errors of the baselines.
#[derive(Debug, thiserror::Error)]
pub enum FilterError {
    /// A measurement from a camera the filter has no extrinsics for.
    #[error("measurement from camera {0:?}, which the sequence's meta.json does not list")]
    UnknownCamera(String),
    /// A bad configuration value.
    #[error("filter configuration: {0}")]
    Config(String),
    /// An error of the core crate (files, metrics).
    #[error(transparent)]
    Core(#[from] aftvo_core::Error),
}

/// Result with [`FilterError`].
pub type Result<T> = std::result::Result<T, FilterError>;

/// Every camera's `T_body_cam` of a sequence.
pub fn extrinsics(meta: &SequenceMeta) -> HashMap<String, Pose> {
    meta.cameras
        .iter()
        .map(|c| (c.name.clone(), c.pose()))
        .collect()
}
