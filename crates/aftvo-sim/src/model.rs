//! The measurement model: turns a camera's true relative motion into what a learned VO reports —
//! per-camera biases, temporally correlated noise scaled by condition, camera and speed, bursts
//! of failure with falsely small reported uncertainty, miscalibrated sigmas, and a Gaussian
//! mixture of X components whose mean is the reported estimate.

use crate::rng::Rng;
pub use aftvo_core::dataset::Condition;
use aftvo_core::measurement::{Component, Measurement};
use serde::{Deserialize, Serialize};

/// Every constant of the measurement model (TOML-able; defaults are the `nuscenes` preset).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MeasurementConfig {
    /// Master switch: false gives the exact true motion (mixture of one component at the truth).
    pub noise: bool,
    /// Noise std of the translation per frame pair at rest in daylight, m.
    pub sigma_trans_m: f64,
    /// Noise std of the rotation vector per frame pair in daylight, rad.
    pub sigma_rot_rad: f64,
    /// Relative noise increase per m/s of speed.
    pub speed_factor_per_mps: f64,
    /// Noise multipliers for daylight, rain, night.
    pub condition_factor: [f64; 3],
    /// AR(1) correlation of consecutive noise samples of a camera (0 = white).
    pub correlation: f64,
    /// Std of each camera's translation scale bias (scale = 1 + N(0, this)).
    pub scale_bias_std: f64,
    /// Std of each camera's constant rotation-vector bias, rad.
    pub rot_bias_std_rad: f64,
    /// Failure bursts per minute per camera, for daylight, rain, night.
    pub failures_per_minute: [f64; 3],
    /// Mean duration of a failure burst, s.
    pub failure_duration_s: f64,
    /// Std of the translation error during a failure, m.
    pub failure_trans_m: f64,
    /// Std of the rotation error during a failure, rad.
    pub failure_rot_rad: f64,
    /// Reported sigma = true noise std × this (< 1: over-confident).
    pub sigma_report_factor: f64,
    /// Number of mixture components X.
    pub components: usize,
    /// Weight of the main component (others share the rest).
    pub main_weight: f64,
    /// Offset of the side components from the mean, in reported sigmas.
    pub component_spread: f64,
}

impl Default for MeasurementConfig {
    fn default() -> Self {
        MeasurementConfig {
            noise: true,
            sigma_trans_m: 0.02,
            sigma_rot_rad: 0.002,
            speed_factor_per_mps: 0.05,
            condition_factor: [1.0, 1.6, 2.5],
            correlation: 0.6,
            scale_bias_std: 0.02,
            rot_bias_std_rad: 3e-4,
            failures_per_minute: [0.5, 1.5, 3.0],
            failure_duration_s: 1.0,
            failure_trans_m: 0.3,
            failure_rot_rad: 0.03,
            sigma_report_factor: 0.7,
            components: 3,
            main_weight: 0.7,
            component_spread: 1.0,
        }
    }
}

impl MeasurementConfig {
    /// The `ideal` preset: unbiased, white, calibrated noise, one component, no failures — where a
    /// Kalman filter is close to optimal.
    pub fn ideal() -> Self {
        MeasurementConfig {
            correlation: 0.0,
            scale_bias_std: 0.0,
            rot_bias_std_rad: 0.0,
            failures_per_minute: [0.0; 3],
            sigma_report_factor: 1.0,
            components: 1,
            main_weight: 1.0,
            ..Default::default()
        }
    }
}

/// The state of one camera's error process across its measurements.
pub struct CameraNoise {
    scale: f64,
    rot_bias: [f64; 3],
    ar: [f64; 6],
    failure_until_us: i64,
    /// The failure bursts so far, `(start, end)` µs: the renderer over-exposes these frames.
    pub failures: Vec<(i64, i64)>,
}

impl CameraNoise {
    /// Draws the camera's constant biases.
    pub fn new(cfg: &MeasurementConfig, rng: &mut Rng) -> Self {
        let on = cfg.noise;
        let mut n = |s: f64| if on { s * rng.normal() } else { 0.0 };
        CameraNoise {
            scale: 1.0 + n(cfg.scale_bias_std),
            rot_bias: [
                n(cfg.rot_bias_std_rad),
                n(cfg.rot_bias_std_rad),
                n(cfg.rot_bias_std_rad),
            ],
            ar: [0.0; 6],
            failure_until_us: i64::MIN,
            failures: Vec::new(),
        }
    }
}

/// Makes one measurement from the true relative camera motion `truth` over `[t_prev, t]`.
#[allow(clippy::too_many_arguments)]
pub fn measure(
    cfg: &MeasurementConfig,
    state: &mut CameraNoise,
    rng: &mut Rng,
    camera: &str,
    camera_factor: f64,
    condition: Condition,
    speed_mps: f64,
    t_prev: i64,
    t: i64,
    truth: [f64; 6],
) -> Measurement {
    let cond = cfg.condition_factor[condition as usize];
    let level = cond * camera_factor * (1.0 + cfg.speed_factor_per_mps * speed_mps);
    let std = [
        cfg.sigma_trans_m * level,
        cfg.sigma_trans_m * level,
        cfg.sigma_trans_m * level,
        cfg.sigma_rot_rad * level,
        cfg.sigma_rot_rad * level,
        cfg.sigma_rot_rad * level,
    ];
    let reported: [f64; 6] = std.map(|s| s * cfg.sigma_report_factor);
    let mut mu = truth;
    if cfg.noise {
        let rho = cfg.correlation;
        let innov = (1.0 - rho * rho).sqrt();
        for (ar, s) in state.ar.iter_mut().zip(std) {
            *ar = rho * *ar + innov * s * rng.normal();
        }
        for k in 0..3 {
            mu[k] = state.scale * truth[k] + state.ar[k];
            mu[k + 3] = truth[k + 3] + state.rot_bias[k] + state.ar[k + 3];
        }
        let dt_s = (t - t_prev) as f64 / 1e6;
        let rate = cfg.failures_per_minute[condition as usize] / 60.0;
        if t > state.failure_until_us && rng.chance(rate * dt_s) {
            let dur = -cfg.failure_duration_s * (1.0 - rng.uniform()).ln();
            state.failure_until_us = t + (dur * 1e6) as i64;
            state.failures.push((t, state.failure_until_us));
        }
        if t <= state.failure_until_us {
            // Lost tracking or glare: a wrong motion with the usual (small) reported sigma.
            for k in 0..3 {
                mu[k] = truth[k] * rng.range(0.0, 1.0) + cfg.failure_trans_m * rng.normal();
                mu[k + 3] = truth[k + 3] + cfg.failure_rot_rad * rng.normal();
            }
        }
    }
    let mut components = mixture(cfg, rng, mu, reported);
    // Extreme (but valid) configurations can multiply beyond what the Measurement format
    // accepts: keep every value inside it (no preset comes near these limits).
    for c in &mut components {
        c.mu = c.mu.map(|v| v.clamp(-1e4, 1e4));
        c.sigma = c.sigma.map(|v| v.clamp(1e-12, 1e4));
    }
    Measurement {
        camera: camera.to_string(),
        t_prev,
        t,
        mixture: components,
        truth: Some(truth),
    }
}

/// A mixture of `cfg.components` whose weighted mean is exactly `mu`.
fn mixture(
    cfg: &MeasurementConfig,
    rng: &mut Rng,
    mu: [f64; 6],
    sigma: [f64; 6],
) -> Vec<Component> {
    let x = if cfg.noise { cfg.components.max(1) } else { 1 };
    if x == 1 {
        return vec![Component { w: 1.0, mu, sigma }];
    }
    let side_w = (1.0 - cfg.main_weight) / (x - 1) as f64;
    let mut offsets: Vec<[f64; 6]> = (1..x)
        .map(|_| std::array::from_fn(|k| cfg.component_spread * sigma[k] * rng.normal()))
        .collect();
    for k in 0..6 {
        let m = offsets.iter().map(|o| o[k]).sum::<f64>() / offsets.len() as f64;
        for o in &mut offsets {
            o[k] -= m;
        }
    }
    let mut comps = vec![Component {
        w: cfg.main_weight,
        mu,
        sigma,
    }];
    for o in offsets {
        comps.push(Component {
            w: side_w,
            mu: std::array::from_fn(|k| mu[k] + o[k]),
            sigma: sigma.map(|s| s * 1.5),
        });
    }
    comps
}
