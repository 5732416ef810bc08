//! # aftvo-experiment
//!
//! The experiment pipeline of aftvo as a library, along the steps it takes:
//!
//! - [`methods`]: every method that turns a sequence's measurements into a trajectory — one
//!   camera, the EKF (with its grid search), interpolation fusion, the AFT — behind one
//!   [`methods::Estimator`];
//! - [`runs`]: training runs (named configurations, progress, reuse and resumption);
//! - [`tables`]: one function per table of the paper (I camera sets, II modules, III
//!   conditions) and per study beyond it (camera loss, the `ideal` preset), returning typed rows;
//! - [`results`]: the [`results::Row`] with its [`results::Table`] and [`methods::Method`]
//!   enums, CSV and JSON;
//! - [`report`]: the markdown of each section;
//! - [`plot`]: top views and curves with plotters (PNG/SVG);
//! - [`paper`]: the whole report (`aftvo experiment paper`) and `aftvo demo`.
//!
//! The CLI (`aftvo`) holds the argument parsing and the printing; everything here is callable
//! and tested without spawning it.

#![warn(missing_docs)]

pub mod error;
pub mod mdn;
pub mod methods;
pub mod paper;
pub mod plot;
pub mod progress;
pub mod report;
pub mod results;
pub mod runs;
pub mod sources;
pub mod tables;

pub use error::{ExperimentError, Result};
