//! The Measurement: the contract between a per-camera VO stage and fusion — one camera's relative
//! motion between its frames at `t_prev` and `t`, in that camera's frame, as a Gaussian mixture
//! over the 6-DoF vector `[tx, ty, tz, rx, ry, rz]`.
//!
//! On disk: JSON Lines, one measurement per line, sorted by `t` (integer microseconds):
//! `{"camera":"CAM_FRONT","t_prev":…,"t":…,"mixture":[{"w":0.7,"mu":[6],"sigma":[6]},…],"truth":[6]}`
//! (`truth` is optional: the simulator writes it, real sources do not).
//!
//! Modules: the type and its moments here, the file format in `jsonl`, the import of any VO
//! system's trajectory in `import`, the move into the body frame (mean and covariance, one rule
//! for every fusion method) in `frame`, one camera's dead reckoning in `dead_reckon`, the bounded reordering
//! buffer of live streams in `reorder`.

mod dead_reckon;
mod frame;
mod import;
mod jsonl;
mod reorder;

pub use dead_reckon::dead_reckon;
pub use frame::BodyGaussian;
pub use import::{FromTrajectory, measurements_from_trajectory};
pub use jsonl::{
    format_measurements, parse_measurements, read_measurements, sort_measurements,
    write_measurements,
};
pub use reorder::{Arrival, Reorder};

use serde::{Deserialize, Serialize};

/// Largest |timestamp| of a measurement, µs (about 3000 years: far from `i64` overflow).
pub const MAX_ABS_TIME_US: i64 = 100_000_000_000_000_000;
/// Longest interval `t − t_prev` of a measurement, µs (one minute).
pub const MAX_INTERVAL_US: i64 = 60_000_000;

/// One Gaussian component with diagonal covariance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Component {
    /// Mixture weight (the weights of a measurement sum to 1).
    pub w: f64,
    /// Mean 6-DoF vector.
    pub mu: [f64; 6],
    /// Standard deviations (> 0).
    pub sigma: [f64; 6],
}

/// One camera's relative-motion estimate between two of its frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Measurement {
    /// Camera name (e.g. `CAM_FRONT`).
    pub camera: String,
    /// Time of the earlier frame, µs.
    pub t_prev: i64,
    /// Time of the later frame, µs.
    pub t: i64,
    /// The mixture over `[tx, ty, tz, rx, ry, rz]`.
    pub mixture: Vec<Component>,
    /// The true relative motion, when known (simulation).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth: Option<[f64; 6]>,
}

impl Measurement {
    /// The mixture's mean `Σ w·μ`.
    pub fn mean(&self) -> [f64; 6] {
        let mut m = [0.0; 6];
        for c in &self.mixture {
            for (k, v) in m.iter_mut().enumerate() {
                *v += c.w * c.mu[k];
            }
        }
        m
    }

    /// The mixture's per-dimension variance `Σ w (σ² + μ²) − mean²` (moment matching).
    pub fn variance(&self) -> [f64; 6] {
        let mean = self.mean();
        let mut v = [0.0; 6];
        for c in &self.mixture {
            for (k, x) in v.iter_mut().enumerate() {
                *x += c.w * (c.sigma[k] * c.sigma[k] + c.mu[k] * c.mu[k]);
            }
        }
        for (k, x) in v.iter_mut().enumerate() {
            *x -= mean[k] * mean[k];
            *x = x.max(0.0);
        }
        v
    }

    pub(crate) fn validate(&self) -> std::result::Result<(), String> {
        if self.camera.is_empty() {
            return Err("camera name is empty".into());
        }
        if self.camera.chars().any(char::is_control) {
            return Err(format!(
                "camera name {:?} holds control characters",
                self.camera
            ));
        }
        if self.t <= self.t_prev {
            return Err(format!(
                "t ({}) must be after t_prev ({})",
                self.t, self.t_prev
            ));
        }
        if self.t_prev.abs() > MAX_ABS_TIME_US || self.t.abs() > MAX_ABS_TIME_US {
            return Err(format!(
                "t_prev/t ({}, {}) are beyond ±{MAX_ABS_TIME_US} µs; expected microseconds of a real clock",
                self.t_prev, self.t
            ));
        }
        if self.t - self.t_prev > MAX_INTERVAL_US {
            return Err(format!(
                "t − t_prev is {} s; expected a frame pair at most {} s apart",
                (self.t - self.t_prev) as f64 / 1e6,
                MAX_INTERVAL_US / 1_000_000
            ));
        }
        if self.mixture.is_empty() || self.mixture.len() > 64 {
            return Err(format!(
                "mixture has {} components; expected 1 to 64",
                self.mixture.len()
            ));
        }
        let mut sum = 0.0;
        for (i, c) in self.mixture.iter().enumerate() {
            if !(c.w.is_finite() && c.w >= 0.0) {
                return Err(format!(
                    "component {i}: weight {} must be a finite number ≥ 0",
                    c.w
                ));
            }
            if c.mu.iter().any(|v| !(v.is_finite() && v.abs() <= 1e4)) {
                return Err(format!(
                    "component {i}: mu has a value that is not finite or beyond ±1e4; expected metres and radians of one frame pair"
                ));
            }
            if c.sigma
                .iter()
                .any(|v| !(v.is_finite() && (1e-12..=1e4).contains(v)))
            {
                return Err(format!(
                    "component {i}: every sigma must be a number in [1e-12, 1e4]"
                ));
            }
            sum += c.w;
        }
        if (sum - 1.0).abs() > 1e-6 {
            return Err(format!("mixture weights sum to {sum}, expected 1"));
        }
        if let Some(t) = &self.truth
            && t.iter().any(|v| !v.is_finite())
        {
            return Err("truth has a non-finite value".into());
        }
        Ok(())
    }
}
