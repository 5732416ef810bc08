//! Moving a camera's measurement into the body frame: one rule, used by every fusion method
//! (the AFT's input features, the EKF, interpolation, dead reckoning).
//!
//! A measurement `M` is a camera's relative motion between two of its frames, in the camera's
//! frame. The same motion of the body is the conjugation `T_bc · M · T_bc⁻¹`
//! ([`Pose::conjugate`]). Its uncertainty moves to first order with the SE(3) adjoint:
//! `Σ_body = Ad(T_bc) · Σ_cam · Ad(T_bc)ᵀ` ([`adjoint`]), with `Σ_cam` the *full* covariance of
//! the mixture (component covariances plus the spread of the component means). The lever arm
//! of a camera mounted away from the body origin turns rotation uncertainty into translation
//! uncertainty (`[t]× R` block), so the rotation-only or diagonal-only shortcuts underestimate
//! the body-frame variance; `tests::adjoint_rule_matches_monte_carlo` checks the rule against
//! sampling.

use super::{Component, Measurement};
use crate::geometry::{Pose, adjoint};
use nalgebra::{Matrix6, Vector6};

/// A Gaussian over the body-frame 6-DoF vector `[tx, ty, tz, rx, ry, rz]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyGaussian {
    /// Mean 6-vector of the body motion.
    pub mean: Vector6<f64>,
    /// Its full covariance.
    pub cov: Matrix6<f64>,
}

impl BodyGaussian {
    /// The per-dimension standard deviations (square roots of the covariance's diagonal).
    pub fn sigma(&self) -> [f64; 6] {
        std::array::from_fn(|k| self.cov[(k, k)].max(0.0).sqrt())
    }
}

fn conjugated_vec6(mean: &[f64; 6], t_body_cam: &Pose) -> Vector6<f64> {
    t_body_cam
        .conjugate(&Pose::from_vec6(&Vector6::from(*mean)))
        .to_vec6()
}

impl Component {
    /// This component's (diagonal) covariance.
    pub fn covariance(&self) -> Matrix6<f64> {
        Matrix6::from_diagonal(&Vector6::from(self.sigma.map(|s| s * s)))
    }

    /// This component moved into the body frame: mean conjugated, covariance through the adjoint.
    pub fn to_body(&self, t_body_cam: &Pose) -> BodyGaussian {
        let a = adjoint(t_body_cam);
        BodyGaussian {
            mean: conjugated_vec6(&self.mu, t_body_cam),
            cov: a * self.covariance() * a.transpose(),
        }
    }
}

impl Measurement {
    /// The mixture's full covariance `Σ w (Σ_k + μ_k μ_kᵀ) − m mᵀ` (moment matching); its
    /// diagonal is [`Measurement::variance`].
    pub fn covariance(&self) -> Matrix6<f64> {
        let mean = Vector6::from(self.mean());
        let mut c = Matrix6::zeros();
        for k in &self.mixture {
            let mu = Vector6::from(k.mu);
            c += (k.covariance() + mu * mu.transpose()) * k.w;
        }
        c -= mean * mean.transpose();
        // Clamp round-off below zero on the diagonal, as `variance` does.
        for d in 0..6 {
            c[(d, d)] = c[(d, d)].max(0.0);
        }
        c
    }

    /// The body's relative motion over `[t_prev, t]`: the mixture mean's pose conjugated by the
    /// camera's extrinsics `T_body_cam`.
    pub fn body_motion(&self, t_body_cam: &Pose) -> Pose {
        t_body_cam.conjugate(&Pose::from_vec6(&Vector6::from(self.mean())))
    }

    /// The mixture's full covariance carried into the body frame: `Ad(T_bc) · Σ · Ad(T_bc)ᵀ`.
    pub fn body_covariance(&self, t_body_cam: &Pose) -> Matrix6<f64> {
        let a = adjoint(t_body_cam);
        a * self.covariance() * a.transpose()
    }

    /// The moment-matched mixture moved into the body frame.
    pub fn to_body(&self, t_body_cam: &Pose) -> BodyGaussian {
        BodyGaussian {
            mean: self.body_motion(t_body_cam).to_vec6(),
            cov: self.body_covariance(t_body_cam),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::so3_exp;
    use crate::rng::Rng;
    use nalgebra::Vector3;

    fn rig() -> Pose {
        // A side camera 1.5 m above and 1 m ahead of the body origin, looking left.
        Pose::new(
            so3_exp(&Vector3::new(-1.2, 0.3, 1.1)),
            Vector3::new(1.0, 0.6, 1.5),
        )
    }

    fn mixture() -> Measurement {
        Measurement {
            camera: "CAM".into(),
            t_prev: 0,
            t: 83_000,
            mixture: vec![
                Component {
                    w: 0.6,
                    mu: [0.02, -0.01, 0.9, 0.004, 0.02, -0.003],
                    sigma: [0.04, 0.03, 0.06, 0.01, 0.02, 0.008],
                },
                Component {
                    w: 0.4,
                    mu: [0.05, 0.01, 0.7, -0.004, 0.035, 0.002],
                    sigma: [0.05, 0.02, 0.08, 0.012, 0.015, 0.01],
                },
            ],
            truth: None,
        }
    }

    /// Sample covariance of the body-frame 6-vectors of mixture samples drawn in the camera frame.
    fn monte_carlo(m: &Measurement, t_bc: &Pose, n: usize) -> (Vector6<f64>, Matrix6<f64>) {
        let mut rng = Rng::new(7);
        let mut samples = Vec::with_capacity(n);
        for _ in 0..n {
            let u = rng.uniform();
            let mut acc = 0.0;
            let mut pick = &m.mixture[m.mixture.len() - 1];
            for c in &m.mixture {
                acc += c.w;
                if u < acc {
                    pick = c;
                    break;
                }
            }
            let v: [f64; 6] = std::array::from_fn(|k| pick.mu[k] + pick.sigma[k] * rng.normal());
            samples.push(conjugated_vec6(&v, t_bc));
        }
        let mean = samples.iter().sum::<Vector6<f64>>() / n as f64;
        let cov = samples
            .iter()
            .map(|s| (s - mean) * (s - mean).transpose())
            .sum::<Matrix6<f64>>()
            / (n - 1) as f64;
        (mean, cov)
    }

    /// Largest element of `|a − b|`, each scaled by `sqrt(b_ii b_jj)` (a correlation-sized error).
    fn scaled_gap(a: &Matrix6<f64>, b: &Matrix6<f64>) -> f64 {
        let mut worst: f64 = 0.0;
        for i in 0..6 {
            for j in 0..6 {
                let s = (b[(i, i)] * b[(j, j)]).sqrt();
                worst = worst.max((a[(i, j)] - b[(i, j)]).abs() / s);
            }
        }
        worst
    }

    #[test]
    fn adjoint_rule_matches_monte_carlo() {
        let (m, t_bc) = (mixture(), rig());
        let (mc_mean, mc_cov) = monte_carlo(&m, &t_bc, 200_000);
        let g = m.to_body(&t_bc);
        let gap = scaled_gap(&g.cov, &mc_cov);
        eprintln!("full adjoint rule vs Monte Carlo: worst scaled gap {gap:.4}");
        assert!(gap < 0.03, "adjoint rule off by {gap}");
        for k in 0..6 {
            let tol = 0.01 * mc_cov[(k, k)].sqrt();
            assert!((g.mean[k] - mc_mean[k]).abs() < tol, "mean {k}");
        }
        // The shortcuts the project used before are visibly wrong on the same samples: the
        // diagonal of the moment-matched covariance only (no cross terms from the component
        // means), and the rotation-only rule (no lever arm).
        let a = adjoint(&t_bc);
        let diag_only = a * Matrix6::from_diagonal(&Vector6::from(m.variance())) * a.transpose();
        let diag_gap = scaled_gap(&diag_only, &mc_cov);
        let mut rot_only = Matrix6::zeros();
        let r = t_bc.rotation;
        let c = m.covariance();
        rot_only
            .fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(r * c.fixed_view::<3, 3>(0, 0) * r.transpose()));
        rot_only
            .fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(r * c.fixed_view::<3, 3>(3, 3) * r.transpose()));
        let rot_gap = scaled_gap(&rot_only, &mc_cov);
        eprintln!("diagonal-only rule {diag_gap:.4}, rotation-only rule {rot_gap:.4}");
        assert!(diag_gap > 5.0 * gap && rot_gap > 5.0 * gap);
    }

    #[test]
    fn identity_extrinsics_keep_the_camera_moments() {
        let m = mixture();
        let g = m.to_body(&Pose::identity());
        assert!((g.cov - m.covariance()).abs().max() < 1e-15);
        for (k, v) in m.variance().iter().enumerate() {
            assert!((m.covariance()[(k, k)] - v).abs() < 1e-15);
            assert!((g.sigma()[k] - v.sqrt()).abs() < 1e-12);
        }
        for (k, v) in m.mean().iter().enumerate() {
            assert!((g.mean[k] - v).abs() < 1e-12);
        }
    }

    #[test]
    fn a_component_moves_like_a_one_component_mixture() {
        let m = mixture();
        let one = Measurement {
            mixture: vec![Component {
                w: 1.0,
                ..m.mixture[0].clone()
            }],
            ..m
        };
        let (a, b) = (one.mixture[0].to_body(&rig()), one.to_body(&rig()));
        assert!((a.cov - b.cov).abs().max() < 1e-15);
        assert!((a.mean - b.mean).abs().max() < 1e-12);
    }
}
