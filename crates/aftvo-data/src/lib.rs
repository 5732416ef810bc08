//! # aftvo-data
//!
//! Importers of real datasets into aftvo's dataset directory ([`aftvo_core::dataset`]):
//! [`kitti`] (KITTI odometry: stereo cameras from `calib.txt`, `times.txt`, `poses/XX.txt`) and
//! [`nuscenes`] (the v1.0 JSON tables, streamed: six asynchronous cameras with every frame, key
//! frames and sweeps, and the ego pose of every camera and lidar frame as the ground truth).
//! An imported dataset has ground truth, each camera's intrinsics and frame index
//! (`frames/<CAMERA>.jsonl`) with image paths relative to the original dataset's folder (recorded
//! as `root` in `dataset.json`): nothing is copied. Measurements come later, from MDN-VO or
//! `aftvo measurements …`.
//!
//! Errors name the record: the file and line of a malformed `calib.txt`, the table and token of
//! a dangling reference (`sample_data 3b90…: ego_pose_token … not found in ego_pose.json`), the
//! frame of a missing image. Nothing here depends on burn.

#![warn(missing_docs)]

pub mod depth;
pub mod error;
pub mod image;
pub mod kitti;
pub mod nuscenes;
pub mod write;

pub use error::{DataError, Result};
pub use write::{ImportSummary, ImportedSequence, write_dataset};
