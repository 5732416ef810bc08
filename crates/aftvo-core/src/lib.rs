//! # aftvo-core
//!
//! The ML-free foundation of aftvo: SE(3) geometry on nalgebra, the [`Trajectory`] type,
//! trajectory file formats (TUM, KITTI, EuRoC), timestamp association, alignment, and metrics
//! that reproduce the *evo* toolkit's numbers (RPE, APE) plus the KITTI odometry metric.
//!
//! It is not a place for models, datasets or plotting: those live in the other crates, which
//! build on these types. Nothing here depends on burn, so it compiles and tests in seconds.

#![warn(missing_docs)]

pub mod align;
pub mod dataset;
pub mod error;
pub mod eval;
pub mod formats;
pub mod geometry;
pub mod measurement;
pub mod metrics;
pub mod rng;
pub mod sync;
pub mod trajectory;

pub use error::{Error, LineProblem, ParseError, Result};
pub use geometry::Pose;
pub use trajectory::Trajectory;
