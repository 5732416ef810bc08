//! # aftvo-core
//!
//! The ML-free foundation of aftvo: SE(3) geometry on nalgebra (with the one frame-change rule,
//! [`Pose::conjugate`] and [`geometry::adjoint`]), the [`Trajectory`] type, trajectory file
//! formats (TUM, KITTI, EuRoC), the [`measurement::Measurement`] contract between per-camera VO
//! and fusion (its JSON Lines format, its move into the body frame, the import of any VO
//! system's trajectory), the dataset directory and its operations ([`dataset::Dataset`]:
//! splits, query times, writing estimates), timestamp association, alignment, and metrics that
//! reproduce the *evo* toolkit's numbers (RPE, APE) plus the KITTI odometry metric.
//!
//! It is not a place for models, simulation, filters or plotting: those live in the other
//! crates, which build on these types. Nothing here depends on burn, so it compiles and tests in
//! seconds.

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
pub mod validate;

pub use error::{Error, LineProblem, ParseError, Result};
pub use geometry::Pose;
pub use trajectory::Trajectory;
