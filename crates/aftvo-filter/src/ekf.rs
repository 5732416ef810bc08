//! An extended Kalman filter over asynchronous relative-motion measurements, in the manner of ROS
//! `robot_localization` (the EKF the paper compares against) fed with body twists.
//!
//! - **State**: the body pose `T_world_body` (on SE(3), with a 6-dof right-perturbation error
//!   `[δt, δr]`) and the body twist `ξ = [v, ω]` (m/s, rad/s, body frame): 12 error dimensions.
//! - **Process**: constant velocity, `T ← T · Exp(ξ Δt)` (the SE(3) exponential: a constant
//!   twist drives along an arc, and predicting back by `−Δt` undoes it exactly), the twist a
//!   random walk driven by white noise of spectral densities `q_linear` (m²/s³) and `q_angular`
//!   (rad²/s³).
//! - **Measurement**: a camera's relative motion over `[t_prev, t]`, moved into the body frame
//!   through the camera's extrinsics (`T_bc · M · T_bc⁻¹`), its SE(3) logarithm divided by
//!   `t − t_prev` — the constant body twist that explains it — with the covariance of the mixture's moments carried through the adjoint of
//!   `T_bc`. It is stamped at the middle of its interval (where an average twist equals the
//!   instantaneous one to second order) or, as `robot_localization` does with a twist message, at
//!   its end ([`Stamp`]).
//! - **Asynchrony**: updates are applied in stamp order whatever camera they come from. A
//!   measurement that arrives late (its stamp is before ones already applied, e.g. a slow camera,
//!   or a mid-interval stamp) rewinds the filter to the state before it and replays the later ones,
//!   so the result never depends on arrival order ([`AsyncEkf`]).
//! - **Output**: the pose predicted (never smoothed) to any query time from the last update at or
//!   before it.

use crate::{FilterError, Result};
use aftvo_core::geometry::{Pose, adjoint, se3_exp, se3_log};
use aftvo_core::measurement::Measurement;
use nalgebra::{Matrix6, SMatrix, Vector6};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// 12 × 12 covariance of `[δpose, δtwist]`.
pub type Cov12 = SMatrix<f64, 12, 12>;

/// Where in its interval a measurement's twist is stamped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Stamp {
    /// The middle of `[t_prev, t]` (second-order exact for an average twist).
    #[default]
    Mid,
    /// The later frame's time `t` (robot_localization's convention for a twist message).
    End,
}

impl Stamp {
    /// `mid` or `end`.
    pub fn name(self) -> &'static str {
        match self {
            Stamp::Mid => "mid",
            Stamp::End => "end",
        }
    }
}

/// Every tunable of the filter (TOML-able).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EkfConfig {
    /// Spectral density of the linear-velocity random walk (white acceleration), m²/s³.
    pub q_linear: f64,
    /// Spectral density of the angular-velocity random walk, rad²/s³.
    pub q_angular: f64,
    /// Where a measurement is stamped.
    pub stamp: Stamp,
    /// Mahalanobis gate on the innovation (χ² with 6 dof; 16.8 rejects 1 % of consistent
    /// measurements); 0 turns it off.
    pub gate: f64,
    /// After this many consecutive rejections the next measurement is applied whatever its
    /// innovation: a gate that keeps rejecting is locked out by a real change of motion, not
    /// by outliers (with one camera, a failure burst would otherwise end the filter). 0: never.
    pub gate_patience: usize,
    /// Multiplier of every measurement covariance (1 trusts the reported sigmas).
    pub r_scale: f64,
}

impl Default for EkfConfig {
    fn default() -> Self {
        EkfConfig {
            q_linear: 1.0,
            q_angular: 0.01,
            stamp: Stamp::Mid,
            gate: 0.0,
            gate_patience: 3,
            r_scale: 1.0,
        }
    }
}

impl EkfConfig {
    /// The configuration as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// Reads a configuration (missing keys take the defaults).
    pub fn from_toml(text: &str) -> Result<Self> {
        let c: EkfConfig = toml::from_str(text)?;
        c.validate()?;
        Ok(c)
    }

    /// Checks the values.
    pub fn validate(&self) -> Result<()> {
        let ok = |v: f64| v.is_finite() && v >= 0.0;
        for (name, v) in [
            ("q_linear", self.q_linear),
            ("q_angular", self.q_angular),
            ("gate", self.gate),
        ] {
            if !ok(v) {
                return Err(FilterError::InvalidConfig {
                    name,
                    reason: format!("{v} must be a finite number ≥ 0"),
                });
            }
        }
        if !(self.r_scale.is_finite() && self.r_scale > 0.0) {
            return Err(FilterError::InvalidConfig {
                name: "r_scale",
                reason: format!("{} must be > 0", self.r_scale),
            });
        }
        Ok(())
    }
}

/// A measurement as the filter sees it: an average body twist, its covariance and its stamp.
#[derive(Debug, Clone, PartialEq)]
pub struct TwistObservation {
    /// Stamp, µs.
    pub t_us: i64,
    /// Twist `[v, ω]`, body frame.
    pub z: Vector6<f64>,
    /// Its covariance.
    pub r: Matrix6<f64>,
    /// Camera it came from.
    pub camera: String,
}

/// Converts a camera's measurement into a body-frame twist observation.
pub fn twist_observation(m: &Measurement, t_body_cam: &Pose, stamp: Stamp) -> TwistObservation {
    let dt = (m.t - m.t_prev) as f64 / 1e6;
    let z = se3_log(&m.body_motion(t_body_cam)) / dt;
    let r = m.body_covariance(t_body_cam) / (dt * dt);
    let t_us = match stamp {
        Stamp::Mid => m.t_prev + (m.t - m.t_prev) / 2,
        Stamp::End => m.t,
    };
    TwistObservation {
        t_us,
        z,
        r,
        camera: m.camera.clone(),
    }
}

/// The filter's state at one time.
#[derive(Debug, Clone, PartialEq)]
pub struct State {
    /// Time, µs.
    pub t_us: i64,
    /// `T_world_body` (the identity at the first observation).
    pub pose: Pose,
    /// Body twist `[v, ω]`.
    pub twist: Vector6<f64>,
    /// Covariance of `[δpose, δtwist]`.
    pub cov: Cov12,
}

impl State {
    /// The state predicted to `t_us` (before or after its own time) with the constant-velocity model.
    pub fn predict(&self, t_us: i64, cfg: &EkfConfig) -> State {
        let dt = (t_us - self.t_us) as f64 / 1e6;
        if dt == 0.0 {
            return self.clone();
        }
        let m = se3_exp(&(self.twist * dt));
        let mut f = Cov12::identity();
        f.fixed_view_mut::<6, 6>(0, 0)
            .copy_from(&adjoint(&m.inverse()));
        f.fixed_view_mut::<6, 6>(0, 6)
            .copy_from(&(Matrix6::identity() * dt));
        let a = dt.abs();
        let qc = Matrix6::from_diagonal(&Vector6::new(
            cfg.q_linear,
            cfg.q_linear,
            cfg.q_linear,
            cfg.q_angular,
            cfg.q_angular,
            cfg.q_angular,
        ));
        let mut q = Cov12::zeros();
        q.fixed_view_mut::<6, 6>(0, 0)
            .copy_from(&(qc * (a * a * a / 3.0)));
        q.fixed_view_mut::<6, 6>(0, 6)
            .copy_from(&(qc * (dt * a / 2.0)));
        q.fixed_view_mut::<6, 6>(6, 0)
            .copy_from(&(qc * (dt * a / 2.0)));
        q.fixed_view_mut::<6, 6>(6, 6).copy_from(&(qc * a));
        State {
            t_us,
            pose: self.pose.compose(&m),
            twist: self.twist,
            cov: f * self.cov * f.transpose() + q,
        }
    }

    /// The state that starts the filter at an observation: identity pose (known exactly), the
    /// observed twist with its covariance.
    pub fn start(obs: &TwistObservation, cfg: &EkfConfig) -> State {
        let mut cov = Cov12::zeros();
        cov.fixed_view_mut::<6, 6>(6, 6)
            .copy_from(&(obs.r * cfg.r_scale));
        State {
            t_us: obs.t_us,
            pose: Pose::identity(),
            twist: obs.z,
            cov,
        }
    }
}

/// What an update did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateInfo {
    /// Normalised innovation squared `yᵀ S⁻¹ y` (χ² with 6 dof when the filter is consistent).
    pub nis: f64,
    /// Whether the gate let it in.
    pub accepted: bool,
}

/// Predicts `state` to the observation's time and applies it (Joseph-form update), gated.
pub fn update(state: &State, obs: &TwistObservation, cfg: &EkfConfig) -> (State, UpdateInfo) {
    update_gated(state, obs, cfg, true)
}

/// [`update`], with the gate on or off.
pub fn update_gated(
    state: &State,
    obs: &TwistObservation,
    cfg: &EkfConfig,
    gate: bool,
) -> (State, UpdateInfo) {
    let mut s = state.predict(obs.t_us, cfg);
    let r = obs.r * cfg.r_scale;
    let y = obs.z - s.twist;
    let p_tt: Matrix6<f64> = s.cov.fixed_view::<6, 6>(6, 6).into();
    let innov = p_tt + r;
    let Some(inv) = innov.try_inverse() else {
        return (
            s,
            UpdateInfo {
                nis: f64::INFINITY,
                accepted: false,
            },
        );
    };
    let nis = (y.transpose() * inv * y)[(0, 0)];
    if gate && cfg.gate > 0.0 && nis > cfg.gate {
        return (
            s,
            UpdateInfo {
                nis,
                accepted: false,
            },
        );
    }
    let p_xt: SMatrix<f64, 12, 6> = s.cov.fixed_view::<12, 6>(0, 6).into();
    let k = p_xt * inv;
    let dx = k * y;
    let d_pose = Vector6::from(dx.fixed_rows::<6>(0));
    s.pose = s.pose.compose(&se3_exp(&d_pose));
    s.twist += dx.fixed_rows::<6>(6);
    let mut kh = Cov12::zeros();
    kh.fixed_view_mut::<12, 6>(0, 6).copy_from(&k);
    let ikh = Cov12::identity() - kh;
    s.cov = ikh * s.cov * ikh.transpose() + k * r * k.transpose();
    s.cov = (s.cov + s.cov.transpose()) * 0.5;
    (
        s,
        UpdateInfo {
            nis,
            accepted: true,
        },
    )
}

struct Entry {
    obs: TwistObservation,
    after: State,
    info: UpdateInfo,
}

/// Counts of what the filter did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EkfStats {
    /// Observations applied.
    pub updates: usize,
    /// Observations the gate rejected.
    pub rejected: usize,
    /// Observations that arrived before others already applied (out of stamp order).
    pub late: usize,
    /// Updates recomputed because of late arrivals.
    pub replayed: usize,
    /// Mean NIS of the accepted updates.
    pub mean_nis: f64,
}

/// The asynchronous filter: accepts measurements from any camera in any order and answers pose
/// queries at any time up to its latest observation (and beyond, by prediction).
pub struct AsyncEkf {
    cfg: EkfConfig,
    extrinsics: HashMap<String, Pose>,
    entries: Vec<Entry>,
    late: usize,
    replayed: usize,
}

impl AsyncEkf {
    /// A filter for cameras with these `T_body_cam` extrinsics.
    pub fn new(cfg: EkfConfig, extrinsics: HashMap<String, Pose>) -> Result<Self> {
        cfg.validate()?;
        Ok(AsyncEkf {
            cfg,
            extrinsics,
            entries: Vec::new(),
            late: 0,
            replayed: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &EkfConfig {
        &self.cfg
    }

    /// Adds a measurement (any camera, any arrival order).
    pub fn push(&mut self, m: &Measurement) -> Result<()> {
        let t_bc = self
            .extrinsics
            .get(&m.camera)
            .ok_or_else(|| FilterError::unknown_camera(&m.camera, &self.extrinsics))?;
        let obs = twist_observation(m, t_bc, self.cfg.stamp);
        let pos = self.entries.partition_point(|e| e.obs.t_us <= obs.t_us);
        if pos < self.entries.len() {
            self.late += 1;
            self.replayed += self.entries.len() - pos;
        }
        let placeholder = Entry {
            after: State::start(&obs, &self.cfg),
            info: UpdateInfo {
                nis: 0.0,
                accepted: true,
            },
            obs,
        };
        self.entries.insert(pos, placeholder);
        for i in pos..self.entries.len() {
            let (after, info) = if i == 0 {
                (
                    State::start(&self.entries[0].obs, &self.cfg),
                    UpdateInfo {
                        nis: 0.0,
                        accepted: true,
                    },
                )
            } else {
                let rejected_before = self.entries[..i]
                    .iter()
                    .rev()
                    .take(self.cfg.gate_patience)
                    .take_while(|e| !e.info.accepted)
                    .count();
                let gate = self.cfg.gate_patience == 0 || rejected_before < self.cfg.gate_patience;
                update_gated(
                    &self.entries[i - 1].after,
                    &self.entries[i].obs,
                    &self.cfg,
                    gate,
                )
            };
            self.entries[i].after = after;
            self.entries[i].info = info;
        }
        Ok(())
    }

    /// The state (predicted) at `t_us`, from the last update at or before it (or backwards from
    /// the first); `None` before any measurement.
    pub fn state_at(&self, t_us: i64) -> Option<State> {
        let idx = self.entries.partition_point(|e| e.obs.t_us <= t_us);
        let base = &self.entries[idx
            .saturating_sub(1)
            .min(self.entries.len().checked_sub(1)?)];
        Some(base.after.predict(t_us, &self.cfg))
    }

    /// The states right after each update, in stamp order, with what the update did.
    pub fn updates(&self) -> impl Iterator<Item = (&TwistObservation, &State, UpdateInfo)> {
        self.entries.iter().map(|e| (&e.obs, &e.after, e.info))
    }

    /// What the filter did so far.
    pub fn stats(&self) -> EkfStats {
        let accepted: Vec<f64> = self
            .entries
            .iter()
            .skip(1)
            .filter(|e| e.info.accepted)
            .map(|e| e.info.nis)
            .collect();
        EkfStats {
            updates: self.entries.len(),
            rejected: self.entries.iter().filter(|e| !e.info.accepted).count(),
            late: self.late,
            replayed: self.replayed,
            mean_nis: if accepted.is_empty() {
                f64::NAN
            } else {
                accepted.iter().sum::<f64>() / accepted.len() as f64
            },
        }
    }

    /// Poses at the query times (µs), re-anchored so that the first is the identity.
    pub fn trajectory(&self, queries_us: &[i64]) -> aftvo_core::Trajectory {
        let poses: Vec<Pose> = queries_us
            .iter()
            .filter_map(|&q| self.state_at(q).map(|s| s.pose))
            .collect();
        let stamps = queries_us
            .iter()
            .take(poses.len())
            .map(|&q| q as f64 / 1e6)
            .collect();
        let mut t = aftvo_core::Trajectory::from_stamped("ekf", stamps, poses);
        t.rebase_to_first();
        t
    }
}

/// Runs the filter over a recorded sequence and reads it at the query times.
pub fn run_ekf(
    measurements: &[Measurement],
    extrinsics: &HashMap<String, Pose>,
    queries_us: &[i64],
    cfg: &EkfConfig,
) -> Result<(aftvo_core::Trajectory, EkfStats)> {
    let mut f = AsyncEkf::new(*cfg, extrinsics.clone())?;
    for m in measurements {
        f.push(m)?;
    }
    Ok((f.trajectory(queries_us), f.stats()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prediction_moves_with_the_twist_and_grows_the_covariance() {
        let cfg = EkfConfig::default();
        let obs = TwistObservation {
            t_us: 1_000_000,
            z: Vector6::new(10.0, 0.0, 0.0, 0.0, 0.0, 0.1),
            r: Matrix6::identity() * 1e-4,
            camera: "C".into(),
        };
        let s = State::start(&obs, &cfg);
        let f = s.predict(1_500_000, &cfg);
        // Half a second of 10 m/s while turning at 0.1 rad/s: an arc of 5 m, 0.05 rad.
        let arc = f.pose.translation;
        assert!((f.pose.angle() - 0.05).abs() < 1e-12);
        assert!((arc.x - 100.0 * 0.05f64.sin()).abs() < 1e-9, "{arc}");
        assert!(
            (arc.y - 100.0 * (1.0 - 0.05f64.cos())).abs() < 1e-9,
            "{arc}"
        );
        assert!(f.cov[(0, 0)] > 0.0 && f.cov[(6, 6)] > s.cov[(6, 6)]);
        let back = f.predict(1_000_000, &cfg);
        assert!((back.pose.matrix() - s.pose.matrix()).abs().max() < 1e-12);
        // An update with the same twist leaves it and shrinks its variance.
        let (u, info) = update(&s, &obs, &cfg);
        assert!(info.accepted && info.nis < 1e-20);
        assert!(u.cov[(6, 6)] < s.cov[(6, 6)]);
        // A gate rejects an impossible twist.
        let gated = EkfConfig { gate: 16.8, ..cfg };
        let wild = TwistObservation {
            z: Vector6::new(-10.0, 0.0, 0.0, 0.0, 0.0, 0.1),
            ..obs.clone()
        };
        let (g, info) = update(&s, &wild, &gated);
        assert!(!info.accepted && info.nis > 16.8);
        assert_eq!(g.twist, s.twist);
    }
}
