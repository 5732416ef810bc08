//! Absolute pose error (Kümmerle et al. 2009, evo's definition): `E_i = P_i⁻¹ Q_i`, or the
//! position difference for the translation relation.

use super::{MetricResult, PoseRelation, error_of};
use crate::error::{Error, Result};
use crate::trajectory::Trajectory;

/// APE of `est` against `reference` (same length, already associated and aligned).
pub fn ape(
    reference: &Trajectory,
    est: &Trajectory,
    relation: PoseRelation,
) -> Result<MetricResult> {
    if reference.len() != est.len() {
        return Err(Error::Metric(format!(
            "trajectories must have the same number of poses (reference {}, estimate {}); give timestamps so they can be associated",
            reference.len(),
            est.len()
        )));
    }
    let errors: Vec<f64> = match relation {
        PoseRelation::PointDistanceErrorRatio => {
            return Err(Error::Metric(
                "point-distance-error-ratio is defined for the RPE only".into(),
            ));
        }
        PoseRelation::Translation | PoseRelation::PointDistance => est
            .poses
            .iter()
            .zip(&reference.poses)
            .map(|(p, q)| (p.translation - q.translation).norm())
            .collect(),
        rel => est
            .poses
            .iter()
            .zip(&reference.poses)
            .map(|(p, q)| error_of(&p.relative_to(q), rel))
            .collect(),
    };
    let ids = (0..errors.len()).collect();
    Ok(MetricResult::new(errors, ids))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Pose, so3_exp};
    use nalgebra::Vector3;

    #[test]
    fn offset_and_rotation_errors() {
        let q = Trajectory::from_poses("q", vec![Pose::identity(); 3]);
        let p = Trajectory::from_poses(
            "p",
            vec![
                Pose::new(
                    so3_exp(&Vector3::new(0.0, 0.2, 0.0)),
                    Vector3::new(3.0, 4.0, 0.0)
                );
                3
            ],
        );
        let r = ape(&q, &p, PoseRelation::Translation).unwrap();
        assert_eq!(r.stats.mean, 5.0);
        let r = ape(&q, &p, PoseRelation::RotationAngleRad).unwrap();
        assert!((r.stats.mean - 0.2).abs() < 1e-12);
        assert!(ape(&q, &p, PoseRelation::PointDistanceErrorRatio).is_err());
    }
}
