//! Trajectory alignment: Umeyama's least-squares similarity transform between point sets, and
//! the alignment modes of evo (`se3`, `sim3`, scale only, origin).

use crate::error::{Error, Result};
use crate::geometry::Pose;
use crate::trajectory::Trajectory;
use nalgebra::{Matrix3, Vector3};
use std::str::FromStr;

/// How the estimate is aligned to the reference before a metric is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Alignment {
    /// No alignment.
    #[default]
    None,
    /// Rigid Umeyama alignment (evo `-a`).
    Se3,
    /// Similarity Umeyama alignment (evo `-as`).
    Sim3,
    /// Scale only, from Umeyama with scale (evo `-s`).
    Scale,
    /// The first estimated pose is moved onto the first reference pose (evo `--align_origin`).
    Origin,
}

impl FromStr for Alignment {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        match s {
            "none" => Ok(Alignment::None),
            "se3" => Ok(Alignment::Se3),
            "sim3" => Ok(Alignment::Sim3),
            "scale" => Ok(Alignment::Scale),
            "origin" => Ok(Alignment::Origin),
            o => Err(format!(
                "unknown alignment {o:?}; expected none, se3, sim3, scale or origin"
            )),
        }
    }
}

/// A similarity transform `x ↦ s·R·x + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sim3 {
    /// Rotation.
    pub rotation: Matrix3<f64>,
    /// Translation.
    pub translation: Vector3<f64>,
    /// Scale.
    pub scale: f64,
}

/// Umeyama (1991): the `R, t, c` minimising `Σ‖y_i − (c·R·x_i + t)‖²` (`c = 1` unless
/// `with_scale`). Fails when the points are degenerate (fewer than two independent directions).
pub fn umeyama(x: &[Vector3<f64>], y: &[Vector3<f64>], with_scale: bool) -> Result<Sim3> {
    if x.len() != y.len() || x.is_empty() {
        return Err(Error::Alignment(format!(
            "alignment needs two equally long, non-empty point sets (got {} and {})",
            x.len(),
            y.len()
        )));
    }
    let n = x.len() as f64;
    let mean_x = x.iter().sum::<Vector3<f64>>() / n;
    let mean_y = y.iter().sum::<Vector3<f64>>() / n;
    let sigma_x = x.iter().map(|p| (p - mean_x).norm_squared()).sum::<f64>() / n;
    let mut outer = Matrix3::zeros();
    for (px, py) in x.iter().zip(y) {
        outer += (py - mean_y) * (px - mean_x).transpose();
    }
    let cov = outer / n;
    let svd = cov.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(Error::Alignment(
            "SVD of the cross-covariance failed".into(),
        ));
    };
    let d = svd.singular_values;
    if d.iter().filter(|&&s| s > f64::EPSILON).count() < 2 {
        return Err(Error::Alignment(
            "degenerate point configuration (all positions on a line or a point): Umeyama alignment is not possible; use --align none or origin".into(),
        ));
    }
    let mut s = Matrix3::identity();
    if u.determinant() * v_t.determinant() < 0.0 {
        s[(2, 2)] = -1.0;
    }
    let rotation = u * s * v_t;
    let scale = if with_scale {
        (Matrix3::from_diagonal(&d) * s).trace() / sigma_x
    } else {
        1.0
    };
    let translation = mean_y - scale * (rotation * mean_x);
    Ok(Sim3 {
        rotation,
        translation,
        scale,
    })
}

/// Aligns `est` to `reference` in place as evo does (using the first `n` poses if given) and
/// returns the transform applied (`None` for [`Alignment::None`]).
pub fn align_trajectory(
    est: &mut Trajectory,
    reference: &Trajectory,
    mode: Alignment,
    n: Option<usize>,
) -> Result<Option<Sim3>> {
    let take = |t: &Trajectory| -> Vec<Vector3<f64>> {
        let k = n.unwrap_or(t.len()).min(t.len());
        t.poses[..k].iter().map(|p| p.translation).collect()
    };
    match mode {
        Alignment::None => Ok(None),
        Alignment::Se3 | Alignment::Sim3 | Alignment::Scale => {
            if est.len() != reference.len() {
                return Err(Error::Alignment(format!(
                    "alignment needs the same number of poses (estimate {}, reference {})",
                    est.len(),
                    reference.len()
                )));
            }
            let sim = umeyama(&take(est), &take(reference), mode != Alignment::Se3)?;
            match mode {
                Alignment::Scale => est.scale(sim.scale),
                Alignment::Sim3 => {
                    est.scale(sim.scale);
                    est.transform(&Pose::new(sim.rotation, sim.translation));
                }
                _ => est.transform(&Pose::new(sim.rotation, sim.translation)),
            }
            Ok(Some(sim))
        }
        Alignment::Origin => {
            let (Some(e0), Some(r0)) = (est.poses.first(), reference.poses.first()) else {
                return Err(Error::Alignment("cannot align an empty trajectory".into()));
            };
            let to_ref = r0.compose(&e0.inverse());
            est.transform(&to_ref);
            Ok(Some(Sim3 {
                rotation: to_ref.rotation,
                translation: to_ref.translation,
                scale: 1.0,
            }))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::so3_exp;

    fn points() -> Vec<Vector3<f64>> {
        (0..20)
            .map(|i| {
                let f = i as f64;
                Vector3::new(f.sin() * 3.0, f * 0.5, (f * 0.3).cos())
            })
            .collect()
    }

    #[test]
    fn recovers_a_known_similarity() {
        let x = points();
        let r = so3_exp(&Vector3::new(0.3, -0.2, 1.1));
        let t = Vector3::new(4.0, -2.0, 0.5);
        let y: Vec<_> = x.iter().map(|p| 2.5 * (r * p) + t).collect();
        let s = umeyama(&x, &y, true).unwrap();
        assert!((s.rotation - r).abs().max() < 1e-10);
        assert!((s.translation - t).norm() < 1e-9);
        assert!((s.scale - 2.5).abs() < 1e-10);
        let s = umeyama(&x, &y, false).unwrap();
        assert_eq!(s.scale, 1.0);
        assert!((s.rotation - r).abs().max() < 1e-10);
    }

    #[test]
    fn collinear_points_are_degenerate() {
        let x: Vec<_> = (0..5).map(|i| Vector3::new(i as f64, 0.0, 0.0)).collect();
        assert!(umeyama(&x, &x, false).is_err());
    }

    #[test]
    fn origin_alignment_moves_first_pose() {
        let reference = Trajectory::from_poses(
            "r",
            vec![Pose::new(
                so3_exp(&Vector3::new(0.0, 0.0, 1.0)),
                Vector3::new(1.0, 2.0, 3.0),
            )],
        );
        let mut est = Trajectory::from_poses("e", vec![Pose::identity()]);
        align_trajectory(&mut est, &reference, Alignment::Origin, None).unwrap();
        assert!(
            (est.poses[0].matrix() - reference.poses[0].matrix())
                .abs()
                .max()
                < 1e-12
        );
    }
}
