//! # aftvo-nn
//!
//! The Asynchronous Fusion Transformer (AFT-VO, Kaygusuz et al.) in burn 0.22: token features and
//! the Discretiser ([`features`]), the batcher that pads and masks ([`batch`]), the model
//! ([`model`]), training with resumable checkpoints ([`train`], [`run`]) and causal sliding-window
//! inference with streaming ([`fuse`]), the PyTorch cross-check's reference ([`reference`]);
//! and MDN-VO, the per-camera front end on images ([`mdn`]).
//! The CPU backend is burn's pure-Rust `flex`; CUDA is the `cuda` feature. Other crates reach
//! burn only through this one ([`Device`] and [`DeviceKind`] are re-exported).

#![warn(missing_docs)]

pub mod adam;
pub mod batch;
pub mod bench;
pub mod config;
pub mod data;
pub mod device;
pub mod dropout;
pub mod error;
pub mod features;
pub mod fuse;
pub mod host;
pub mod mdn;
pub mod model;
pub mod reference;
pub mod run;
pub mod train;

pub use config::AftConfig;
pub use device::{Device, DeviceKind};
pub use error::{NnError, Result};
pub use model::Aft;
pub use run::RunDir;
