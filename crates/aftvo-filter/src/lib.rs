//! # aftvo-filter
//!
//! The classical baselines the AFT is measured against, over the same [`Measurement`]s:
//!
//! - [`ekf`]: an extended Kalman filter (pose + body twist, constant velocity) that applies every
//!   camera's measurement asynchronously in time order, like ROS `robot_localization`, with a grid
//!   search of its process noise ([`tune`]);
//! - [`interp`]: interpolation fusion — each camera interpolated to the query times and averaged
//!   with inverse-variance weights (the synchronising approach; it looks into the future);
//! - [`smoother`]: a fixed-lag RTS smoother with the EKF's model, for comparisons at equal
//!   look-ahead;
//! - [`single`]: one camera dead-reckoned (the MDN-VO row of the paper's Table III).
//!
//! Nothing here depends on burn.

#![warn(missing_docs)]

pub mod ekf;
pub mod interp;
pub mod single;
pub mod smoother;
pub mod tune;

mod error;

pub use aftvo_core::measurement::Measurement;
pub use error::{FilterError, Result};
