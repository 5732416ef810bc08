//! A fixed-lag Rauch–Tung–Striebel smoother: the EKF's model with a look-ahead, so that it can
//! be compared with the AFT at equal latency.
//!
//! The EKF's twist is a random walk observed directly (each measurement is an average body twist,
//! [`twist_observation`]), so the twist alone is a linear-Gaussian system: a Kalman filter forward
//! over the observations in stamp order (with the EKF's gate), an RTS pass backward. The body's
//! motion between two queries is the integral of the smoothed twist — piecewise linear between
//! observation stamps (the conditional mean of a random walk between two smoothed points),
//! constant before the first and after the last — composed on SE(3).
//!
//! **Look-ahead**: the motion over `[q_{u−1}, q_u]` is decided from the measurements that have
//! *arrived* (their `t`, the later frame's time) by `q_u + lag`; lag 0 is causal. (The EKF with
//! mid-interval stamps answers a query from every update stamped before it, so it sees up to half
//! a frame period past the query.)

use crate::ekf::{EkfConfig, TwistObservation, twist_observation};
use crate::{FilterError, Result};
use aftvo_core::Trajectory;
use aftvo_core::geometry::{Pose, se3_exp};
use aftvo_core::measurement::Measurement;
use nalgebra::{Matrix6, Vector6};
use std::collections::HashMap;

/// One observation's forward-filter result.
#[derive(Clone)]
struct Forward {
    /// Mean and covariance predicted to this stamp (before the update).
    prior: (Vector6<f64>, Matrix6<f64>),
    /// After the update.
    post: (Vector6<f64>, Matrix6<f64>),
    accepted: bool,
}

fn process(cfg: &EkfConfig, dt_s: f64) -> Matrix6<f64> {
    let a = dt_s.abs();
    Matrix6::from_diagonal(&Vector6::new(
        cfg.q_linear * a,
        cfg.q_linear * a,
        cfg.q_linear * a,
        cfg.q_angular * a,
        cfg.q_angular * a,
        cfg.q_angular * a,
    ))
}

/// The twist filter over stamp-ordered observations, recomputed from an index on.
struct TwistFilter<'a> {
    cfg: &'a EkfConfig,
    obs: Vec<&'a TwistObservation>,
    fwd: Vec<Forward>,
}

impl<'a> TwistFilter<'a> {
    /// Inserts an observation in stamp order and refilters from it.
    fn insert(&mut self, o: &'a TwistObservation) {
        let pos = self.obs.partition_point(|x| x.t_us <= o.t_us);
        self.obs.insert(pos, o);
        self.fwd.truncate(pos);
        for i in pos..self.obs.len() {
            let next = self.step(i);
            self.fwd.push(next);
        }
    }

    fn step(&self, i: usize) -> Forward {
        let o = self.obs[i];
        let r = o.r * self.cfg.r_scale;
        let Some(prev) = i.checked_sub(1).map(|j| &self.fwd[j]) else {
            return Forward {
                prior: (o.z, r),
                post: (o.z, r),
                accepted: true,
            };
        };
        let dt = (o.t_us - self.obs[i - 1].t_us) as f64 / 1e6;
        let (x, p) = (prev.post.0, prev.post.1 + process(self.cfg, dt));
        let s = p + r;
        let Some(inv) = s.try_inverse() else {
            return Forward {
                prior: (x, p),
                post: (x, p),
                accepted: false,
            };
        };
        let y = o.z - x;
        let nis = (y.transpose() * inv * y)[(0, 0)];
        let patience = self.cfg.gate_patience;
        let rejected_before = self.fwd[..i]
            .iter()
            .rev()
            .take(patience)
            .take_while(|f| !f.accepted)
            .count();
        let gate_on = patience == 0 || rejected_before < patience;
        if gate_on && self.cfg.gate > 0.0 && nis > self.cfg.gate {
            return Forward {
                prior: (x, p),
                post: (x, p),
                accepted: false,
            };
        }
        let k = p * inv;
        let ikh = Matrix6::identity() - k;
        let post_p = ikh * p * ikh.transpose() + k * r * k.transpose();
        Forward {
            prior: (x, p),
            post: (x + k * y, (post_p + post_p.transpose()) * 0.5),
            accepted: true,
        }
    }

    /// Smoothed twists at the stamps of observations `from..` (RTS backward from the last).
    fn smooth_from(&self, from: usize) -> Vec<Knot> {
        let n = self.obs.len();
        if from >= n {
            return Vec::new();
        }
        let mut out = Vec::with_capacity(n - from);
        let (mut xs, mut ps) = self.fwd[n - 1].post;
        out.push(Knot {
            t_us: self.obs[n - 1].t_us,
            twist: xs,
            cov: ps,
        });
        for i in (from..n - 1).rev() {
            let (xf, pf) = self.fwd[i].post;
            let (xp, pp) = self.fwd[i + 1].prior;
            if let Some(pp_inv) = pp.try_inverse() {
                // Random walk: the transition is the identity, so C = P_f P_p⁻¹.
                let c = pf * pp_inv;
                xs = xf + c * (xs - xp);
                ps = pf + c * (ps - pp) * c.transpose();
            } else {
                (xs, ps) = (xf, pf);
            }
            out.push(Knot {
                t_us: self.obs[i].t_us,
                twist: xs,
                cov: ps,
            });
        }
        out.reverse();
        out
    }
}

/// The smoothed twist at one observation's stamp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Knot {
    /// Stamp, µs.
    pub t_us: i64,
    /// Smoothed body twist `[v, ω]`.
    pub twist: Vector6<f64>,
    /// Its covariance.
    pub cov: Matrix6<f64>,
}

/// Smooths observations (any order) with the twist model of `cfg` (its gate included): the
/// knots of every observation, in stamp order, from everything given.
pub fn smooth(observations: &[TwistObservation], cfg: &EkfConfig) -> Vec<Knot> {
    let mut sorted: Vec<&TwistObservation> = observations.iter().collect();
    sorted.sort_by_key(|o| o.t_us);
    let mut filter = TwistFilter {
        cfg,
        obs: Vec::with_capacity(sorted.len()),
        fwd: Vec::with_capacity(sorted.len()),
    };
    for o in sorted {
        filter.obs.push(o);
        let next = filter.step(filter.obs.len() - 1);
        filter.fwd.push(next);
    }
    filter.smooth_from(0)
}

/// The twist at `t` of piecewise-linear knots (constant outside them).
fn twist_at(knots: &[Knot], t: i64) -> Vector6<f64> {
    let i = knots.partition_point(|k| k.t_us <= t);
    match (i.checked_sub(1).map(|j| knots[j]), knots.get(i)) {
        (Some(a), Some(b)) if b.t_us > a.t_us => {
            let w = (t - a.t_us) as f64 / (b.t_us - a.t_us) as f64;
            a.twist * (1.0 - w) + b.twist * w
        }
        (Some(a), _) => a.twist,
        (None, Some(b)) => b.twist,
        (None, None) => Vector6::zeros(),
    }
}

/// The covariance of the twist at `t`: the nearest knot's.
pub fn twist_cov_at(knots: &[Knot], t: i64) -> Option<Matrix6<f64>> {
    let i = knots.partition_point(|k| k.t_us <= t);
    let before = i.checked_sub(1).map(|j| knots[j]);
    let after = knots.get(i).copied();
    match (before, after) {
        (Some(a), Some(b)) => Some(if t - a.t_us <= b.t_us - t {
            a.cov
        } else {
            b.cov
        }),
        (Some(a), None) => Some(a.cov),
        (None, Some(b)) => Some(b.cov),
        (None, None) => None,
    }
}

/// The body's motion over `[a, b]` by integrating the knots' twist (trapezoids between the
/// knots inside the interval, composed on SE(3)).
pub fn integrate(knots: &[Knot], a: i64, b: i64) -> Pose {
    let mut cuts = vec![a];
    cuts.extend(knots.iter().map(|k| k.t_us).filter(|&t| t > a && t < b));
    cuts.push(b);
    let mut motion = Pose::identity();
    for w in cuts.windows(2) {
        let dt = (w[1] - w[0]) as f64 / 1e6;
        let xi = (twist_at(knots, w[0]) + twist_at(knots, w[1])) * 0.5;
        motion = motion.compose(&se3_exp(&(xi * dt)));
    }
    motion
}

/// Smooths a recorded sequence at the query times (µs, increasing), each interval decided from
/// the measurements arrived by its end + `lag_s`. The result starts at the identity.
pub fn fixed_lag_smoother(
    measurements: &[Measurement],
    extrinsics: &HashMap<String, Pose>,
    queries_us: &[i64],
    cfg: &EkfConfig,
    lag_s: f64,
) -> Result<Trajectory> {
    cfg.validate()?;
    if !(lag_s.is_finite() && lag_s >= 0.0) {
        return Err(FilterError::InvalidConfig {
            name: "lag",
            reason: format!("{lag_s} must be a finite number of seconds ≥ 0"),
        });
    }
    let mut obs: Vec<(i64, TwistObservation)> = Vec::with_capacity(measurements.len());
    for m in measurements {
        let t_bc = extrinsics
            .get(&m.camera)
            .ok_or_else(|| FilterError::unknown_camera(&m.camera, extrinsics))?;
        obs.push((m.t, twist_observation(m, t_bc, cfg.stamp)));
    }
    obs.sort_by_key(|o| o.0);
    let lag_us = (lag_s * 1e6).round() as i64;
    let mut filter = TwistFilter {
        cfg,
        obs: Vec::new(),
        fwd: Vec::new(),
    };
    let mut arrived = 0;
    let mut poses = Vec::with_capacity(queries_us.len());
    let mut current = Pose::identity();
    if !queries_us.is_empty() {
        poses.push(current);
    }
    for q in queries_us.windows(2) {
        let (a, b) = (q[0], q[1]);
        while arrived < obs.len() && obs[arrived].0 <= b + lag_us {
            filter.insert(&obs[arrived].1);
            arrived += 1;
        }
        // Knots from the last one before `a` on (the twist over [a, b] depends only on them).
        let from = filter
            .obs
            .partition_point(|o| o.t_us <= a)
            .saturating_sub(1);
        let knots = filter.smooth_from(from);
        current = current.compose(&integrate(&knots, a, b));
        poses.push(current);
    }
    let stamps = queries_us.iter().map(|&q| q as f64 / 1e6).collect();
    Ok(Trajectory::from_stamped("smoother", stamps, poses))
}

#[cfg(test)]
mod tests {
    use super::*;
    use aftvo_core::measurement::Component;
    use aftvo_core::rng::Rng;

    /// A body moving at 10 m/s along x and turning at 0.1 rad/s, seen by one camera at the body
    /// origin at 10 Hz with noise of sigma 0.05 m and 0.002 rad per frame.
    fn noisy(seed: u64, frames: i64) -> Vec<Measurement> {
        let mut rng = Rng::new(seed);
        (0..frames)
            .map(|k| {
                let mut mu = [1.0, 0.0, 0.0, 0.0, 0.0, 0.01];
                for (d, v) in mu.iter_mut().enumerate() {
                    *v += rng.normal() * if d < 3 { 0.05 } else { 0.002 };
                }
                Measurement {
                    camera: "C".into(),
                    t_prev: k * 100_000,
                    t: (k + 1) * 100_000,
                    mixture: vec![Component {
                        w: 1.0,
                        mu,
                        sigma: [0.05, 0.05, 0.05, 0.002, 0.002, 0.002],
                    }],
                    truth: None,
                }
            })
            .collect()
    }

    fn step_error(t: &Trajectory) -> f64 {
        let truth = Pose::from_vec6(&Vector6::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.01));
        let errs: Vec<f64> = t
            .poses
            .windows(2)
            .skip(5)
            .map(|p| {
                let rel = p[0].relative_to(&p[1]);
                (rel.translation - truth.translation).norm()
            })
            .collect();
        (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt()
    }

    #[test]
    fn more_look_ahead_means_smaller_error_and_lag_zero_matches_the_ekf() {
        let ms = noisy(3, 300);
        let ex: HashMap<String, Pose> = [("C".to_string(), Pose::identity())].into();
        let queries: Vec<i64> = (1..300).map(|k| k * 100_000 + 50_000).collect();
        let cfg = EkfConfig {
            q_linear: 0.5,
            q_angular: 0.001,
            gate: 0.0,
            ..EkfConfig::default()
        };
        let e = |lag| step_error(&fixed_lag_smoother(&ms, &ex, &queries, &cfg, lag).unwrap());
        let (e0, e05, e2) = (e(0.0), e(0.5), e(2.0));
        let (ekf, _) = crate::ekf::run_ekf(&ms, &ex, &queries, &cfg).unwrap();
        let ekf_err = step_error(&ekf);
        assert!(e05 < 0.8 * e0, "lag 0.5 s {e05} vs 0 {e0}");
        assert!(e2 <= e05 * 1.02, "lag 2 s {e2} vs 0.5 s {e05}");
        // With lag 0 it is causal like the EKF, and no worse per step: the EKF's pose at a query
        // carries its pose corrections, the smoother re-estimates each interval's twist from
        // everything arrived by the interval's end.
        assert!(e0 <= ekf_err * 1.05, "lag 0 {e0} vs EKF {ekf_err}");
        // Noise of 0.05 m per frame: the filter reduces it.
        assert!(e05 < 0.05, "{e05}");
    }

    #[test]
    fn constant_twist_is_integrated_exactly_and_bad_lags_are_refused() {
        let knots = vec![Knot {
            t_us: 0,
            twist: Vector6::new(10.0, 0.0, 0.0, 0.0, 0.0, 0.1),
            cov: Matrix6::identity(),
        }];
        let m = integrate(&knots, 0, 1_000_000);
        let exact = se3_exp(&Vector6::new(10.0, 0.0, 0.0, 0.0, 0.0, 0.1));
        assert!((m.translation - exact.translation).norm() < 1e-9);
        let ex: HashMap<String, Pose> = [("C".to_string(), Pose::identity())].into();
        let err = fixed_lag_smoother(&[], &ex, &[0, 1], &EkfConfig::default(), -1.0).unwrap_err();
        assert!(err.to_string().contains("lag"), "{err}");
        let err = fixed_lag_smoother(
            &noisy(1, 2),
            &HashMap::new(),
            &[0, 1],
            &EkfConfig::default(),
            0.0,
        )
        .unwrap_err();
        assert!(err.to_string().contains('C'), "{err}");
    }
}
