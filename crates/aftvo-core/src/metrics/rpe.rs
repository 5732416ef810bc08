//! Relative pose error (Sturm et al. 2012, evo's definition):
//! `E_ij = (Q_i⁻¹ Q_j)⁻¹ (P_i⁻¹ P_j)` for pose pairs `(i, j)` chosen by a delta.

use super::{DeltaUnit, MetricResult, PoseRelation, error_of};
use crate::error::{Error, Result};
use crate::geometry::{Pose, quaternion_to_rotvec, rotation_angle};
use crate::trajectory::Trajectory;
use nalgebra::UnitQuaternion;

/// Options of the RPE (evo's defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RpeOptions {
    /// What to measure of the error pose.
    pub relation: PoseRelation,
    /// Distance between the two poses of a pair.
    pub delta: f64,
    /// Unit of `delta`.
    pub delta_unit: DeltaUnit,
    /// Relative tolerance on delta in all-pairs mode (evo `--delta_tol`, 0.1).
    pub rel_delta_tol: f64,
    /// Every pose starts a pair (instead of consecutive, non-overlapping pairs).
    pub all_pairs: bool,
    /// Choose the pairs on the reference instead of the estimate.
    pub pairs_from_reference: bool,
}

impl Default for RpeOptions {
    fn default() -> Self {
        RpeOptions {
            relation: PoseRelation::Translation,
            delta: 1.0,
            delta_unit: DeltaUnit::Frames,
            rel_delta_tol: 0.1,
            all_pairs: false,
            pairs_from_reference: false,
        }
    }
}

/// The index pairs `(i, j)` of `poses` that are `delta` apart (evo's `id_pairs_from_delta`).
pub fn id_pairs(poses: &[Pose], opts: &RpeOptions) -> Result<Vec<(usize, usize)>> {
    let n = poses.len();
    let delta = opts.delta;
    if delta < 0.0 || !delta.is_finite() {
        return Err(Error::Metric(format!(
            "delta must be a positive number, got {delta}"
        )));
    }
    if !(opts.rel_delta_tol.is_finite() && (0.0..=1.0).contains(&opts.rel_delta_tol)) {
        return Err(Error::invalid(
            "delta_tol",
            format!(
                "expected a relative tolerance in [0, 1], got {}",
                opts.rel_delta_tol
            ),
        ));
    }
    let pairs: Vec<(usize, usize)> = match opts.delta_unit {
        DeltaUnit::Frames => {
            if delta.fract() != 0.0 || delta < 1.0 {
                return Err(Error::Metric(format!(
                    "delta must be a positive integer for delta unit frames, got {delta}"
                )));
            }
            let d = delta as usize;
            if opts.all_pairs {
                (0..n).filter(|i| i + d < n).map(|i| (i, i + d)).collect()
            } else {
                let ids: Vec<usize> = (0..n).step_by(d).collect();
                ids.windows(2).map(|w| (w[0], w[1])).collect()
            }
        }
        DeltaUnit::Meters => {
            pairs_by_path(poses, delta, delta * opts.rel_delta_tol, opts.all_pairs)
        }
        DeltaUnit::Degrees | DeltaUnit::Radians => {
            let degrees = opts.delta_unit == DeltaUnit::Degrees;
            let bound = if degrees { 180.0 } else { std::f64::consts::PI };
            if delta > bound {
                return Err(Error::Metric(format!(
                    "delta angle must be within [0, {bound}]"
                )));
            }
            let tol = delta * opts.rel_delta_tol;
            let (d, t) = if degrees {
                (delta.to_radians(), tol.to_radians())
            } else {
                (delta, tol)
            };
            pairs_by_angle(poses, d, t, opts.all_pairs)
        }
    };
    if pairs.is_empty() {
        return Err(Error::Metric(format!(
            "no pose pairs are {} {} apart in a trajectory of {} poses; use a smaller --delta",
            delta,
            opts.delta_unit.cli_name(),
            n
        )));
    }
    Ok(pairs)
}

fn pairs_by_path(poses: &[Pose], delta: f64, tol: f64, all_pairs: bool) -> Vec<(usize, usize)> {
    if poses.is_empty() {
        return Vec::new();
    }
    if all_pairs {
        let traj = Trajectory::from_poses("", poses.to_vec());
        let dist = traj.distances();
        let mut out = Vec::new();
        for i in 0..dist.len().saturating_sub(1) {
            // First index minimising |d_j − d_i − delta| over j > i.
            let mut best = i + 1;
            let mut best_err = f64::INFINITY;
            for (j, dj) in dist.iter().enumerate().skip(i + 1) {
                let err = ((dj - dist[i]) - delta).abs();
                if err < best_err {
                    best_err = err;
                    best = j;
                }
            }
            if best_err <= tol {
                out.push((i, best));
            }
        }
        out
    } else {
        let mut ids = vec![0usize];
        let mut current = 0.0;
        for i in 1..poses.len() {
            current += (poses[i].translation - poses[i - 1].translation).norm();
            if current >= delta {
                ids.push(i);
                current = 0.0;
            }
        }
        ids.windows(2).map(|w| (w[0], w[1])).collect()
    }
}

fn pairs_by_angle(poses: &[Pose], delta: f64, tol: f64, all_pairs: bool) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    if all_pairs {
        // evo compares quaternions here (scipy `Rotation` of each pose, then `inv() * other`).
        let (lo, hi) = (delta - tol, delta + tol);
        let quats: Vec<UnitQuaternion<f64>> = poses.iter().map(|p| p.unit_quaternion()).collect();
        for i in 0..poses.len().saturating_sub(1) {
            for j in i + 1..poses.len() {
                let rel = quats[i].inverse() * quats[j];
                let a = quaternion_to_rotvec([rel.w, rel.i, rel.j, rel.k]).norm();
                if lo <= a && a <= hi {
                    out.push((i, j));
                }
            }
        }
    } else {
        let mut acc = 0.0;
        let mut start = 0;
        for i in 0..poses.len().saturating_sub(1) {
            acc += rotation_angle(&(poses[i].rotation.transpose() * poses[i + 1].rotation));
            if acc >= delta {
                out.push((start, i + 1));
                acc = 0.0;
                start = i + 1;
            }
        }
    }
    out
}

/// RPE of `est` against `reference` (same length, already associated).
pub fn rpe(reference: &Trajectory, est: &Trajectory, opts: &RpeOptions) -> Result<MetricResult> {
    if reference.len() != est.len() {
        return Err(Error::Metric(format!(
            "trajectories must have the same number of poses (reference {}, estimate {}); give timestamps so they can be associated",
            reference.len(),
            est.len()
        )));
    }
    let pair_source = if opts.pairs_from_reference {
        reference
    } else {
        est
    };
    let pairs = id_pairs(&pair_source.poses, opts)?;
    let q = &reference.poses;
    let p = &est.poses;
    let mut ids: Vec<usize> = pairs.iter().map(|&(_, j)| j).collect();
    let errors: Vec<f64> = match opts.relation {
        PoseRelation::PointDistance | PoseRelation::PointDistanceErrorRatio => {
            let mut errors = Vec::with_capacity(pairs.len());
            let mut kept = Vec::with_capacity(pairs.len());
            for (&(i, j), &id) in pairs.iter().zip(&ids) {
                let d_ref = (q[i].translation - q[j].translation).norm();
                let d_est = (p[i].translation - p[j].translation).norm();
                let e = (d_ref - d_est).abs();
                if opts.relation == PoseRelation::PointDistance {
                    errors.push(e);
                    kept.push(id);
                } else if d_ref != 0.0 {
                    errors.push(e / d_ref * 100.0);
                    kept.push(id);
                }
            }
            ids = kept;
            errors
        }
        relation => pairs
            .iter()
            .map(|&(i, j)| {
                let q_rel = q[i].relative_to(&q[j]);
                let p_rel = p[i].relative_to(&p[j]);
                error_of(&q_rel.relative_to(&p_rel), relation)
            })
            .collect(),
    };
    Ok(MetricResult::new(errors, ids))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::so3_exp;
    use nalgebra::Vector3;

    fn line(n: usize, step: f64, yaw: f64) -> Vec<Pose> {
        (0..n)
            .map(|i| {
                Pose::new(
                    so3_exp(&Vector3::new(0.0, 0.0, yaw * i as f64)),
                    Vector3::new(step * i as f64, 0.0, 0.0),
                )
            })
            .collect()
    }

    #[test]
    fn identical_trajectories_have_zero_error() {
        let t = Trajectory::from_poses("a", line(10, 1.0, 0.1));
        for rel in [
            PoseRelation::Translation,
            PoseRelation::RotationAngleDeg,
            PoseRelation::Full,
        ] {
            let r = rpe(
                &t,
                &t,
                &RpeOptions {
                    relation: rel,
                    ..Default::default()
                },
            )
            .unwrap();
            assert_eq!(r.stats.n, 9);
            assert!(r.stats.max < 1e-12);
        }
    }

    #[test]
    fn scaled_translation_gives_known_error() {
        let a = Trajectory::from_poses("a", line(5, 1.0, 0.0));
        let b = Trajectory::from_poses("b", line(5, 1.1, 0.0));
        let r = rpe(&a, &b, &RpeOptions::default()).unwrap();
        for e in &r.errors {
            assert!((e - 0.1).abs() < 1e-12);
        }
        assert_eq!(r.ids, vec![1, 2, 3, 4]);
    }

    #[test]
    fn pairs_by_frames_and_path() {
        let poses = line(10, 0.5, 0.0);
        let o = |d: f64, u, all| RpeOptions {
            delta: d,
            delta_unit: u,
            all_pairs: all,
            ..Default::default()
        };
        assert_eq!(
            id_pairs(&poses, &o(3.0, DeltaUnit::Frames, false)).unwrap(),
            vec![(0, 3), (3, 6), (6, 9)]
        );
        assert_eq!(
            id_pairs(&poses, &o(8.0, DeltaUnit::Frames, true)).unwrap(),
            vec![(0, 8), (1, 9)]
        );
        assert_eq!(
            id_pairs(&poses, &o(1.0, DeltaUnit::Meters, false)).unwrap()[0],
            (0, 2)
        );
        assert_eq!(
            id_pairs(&poses, &o(4.0, DeltaUnit::Meters, true)).unwrap(),
            vec![(0, 8), (1, 9)]
        );
        assert!(id_pairs(&poses, &o(1.5, DeltaUnit::Frames, false)).is_err());
        assert!(id_pairs(&poses, &o(20.0, DeltaUnit::Frames, false)).is_err());
    }

    #[test]
    fn pairs_by_angle() {
        let poses = line(10, 0.0, 0.1);
        let o = RpeOptions {
            delta: 0.3,
            delta_unit: DeltaUnit::Radians,
            ..Default::default()
        };
        let p = id_pairs(&poses, &o).unwrap();
        assert_eq!(p[0].0, 0);
        assert!(p[0].1 == 3 || p[0].1 == 4);
    }

    #[test]
    fn different_lengths_are_an_error() {
        let a = Trajectory::from_poses("a", line(5, 1.0, 0.0));
        let b = Trajectory::from_poses("b", line(4, 1.0, 0.0));
        assert!(rpe(&a, &b, &RpeOptions::default()).is_err());
    }
}
