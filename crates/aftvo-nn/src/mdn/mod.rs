//! MDN-VO: per-camera visual odometry from images with uncertainty (the paper's front end).
//!
//! [`config`] (TOML), [`model`] (FlowNetS encoder, LSTM, mixture head, the NLL), [`data`] (frame
//! pairs of a dataset directory's frame indexes with their ground-truth motion), [`train`]
//! (resumable training), [`predict`] (Measurements per camera stream), [`host`] (the CNN at
//! inference on the CPU), [`import`] (a PyTorch
//! FlowNetS checkpoint into the encoder).

pub mod config;
pub mod data;
pub mod host;
pub mod host_train;
pub mod import;
pub mod model;
pub mod predict;
pub mod reference;
pub mod train;

pub use config::MdnConfig;
pub use model::MdnVo;
