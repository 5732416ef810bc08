//! Trajectory metrics with evo 1.38's definitions: RPE, APE, their statistics, and the KITTI
//! odometry benchmark metric. Metrics take already associated (and aligned) trajectories and do
//! no I/O; [`crate::eval`] chains association, alignment and a metric the way `evo_rpe` /
//! `evo_ape` do.

mod ape;
mod kitti;
mod rpe;
mod stats;

pub use ape::ape;
pub use kitti::{KITTI_SEGMENT_LENGTHS_M, KittiMetric, KittiSegment, kitti_metric};
pub use rpe::{RpeOptions, id_pairs, rpe};
pub use stats::Statistics;

use serde::Serialize;
use std::str::FromStr;

/// Which part of the error pose `E` a metric measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum PoseRelation {
    /// `‖t(E)‖`, metres.
    Translation,
    /// `‖R(E) − I‖_F`.
    RotationPart,
    /// Rotation angle of `R(E)`, radians.
    RotationAngleRad,
    /// Rotation angle of `R(E)`, degrees.
    RotationAngleDeg,
    /// `‖E − I‖_F`.
    Full,
    /// RPE: `|‖Δp_ref‖ − ‖Δp_est‖|`; APE: same as translation. Metres.
    PointDistance,
    /// RPE only: point distance error divided by the reference distance, percent.
    PointDistanceErrorRatio,
}

impl PoseRelation {
    /// The CLI name (`trans`, `rot-deg`, …).
    pub fn cli_name(self) -> &'static str {
        match self {
            PoseRelation::Translation => "trans",
            PoseRelation::RotationPart => "rot-part",
            PoseRelation::RotationAngleRad => "rot-rad",
            PoseRelation::RotationAngleDeg => "rot-deg",
            PoseRelation::Full => "full",
            PoseRelation::PointDistance => "point-distance",
            PoseRelation::PointDistanceErrorRatio => "point-distance-error-ratio",
        }
    }

    /// evo's wording, for titles.
    pub fn description(self) -> &'static str {
        match self {
            PoseRelation::Translation => "translation part",
            PoseRelation::RotationPart => "rotation part",
            PoseRelation::RotationAngleRad => "rotation angle in radians",
            PoseRelation::RotationAngleDeg => "rotation angle in degrees",
            PoseRelation::Full => "full transformation",
            PoseRelation::PointDistance => "point distance",
            PoseRelation::PointDistanceErrorRatio => "point distance error ratio",
        }
    }

    /// The unit of the error values.
    pub fn unit(self) -> &'static str {
        match self {
            PoseRelation::Translation | PoseRelation::PointDistance => "m",
            PoseRelation::RotationAngleRad => "rad",
            PoseRelation::RotationAngleDeg => "deg",
            PoseRelation::PointDistanceErrorRatio => "%",
            PoseRelation::RotationPart | PoseRelation::Full => "unit-less",
        }
    }
}

impl FromStr for PoseRelation {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(match s {
            "trans" | "trans_part" => PoseRelation::Translation,
            "rot-part" | "rot_part" => PoseRelation::RotationPart,
            "rot-rad" | "angle_rad" => PoseRelation::RotationAngleRad,
            "rot-deg" | "angle_deg" => PoseRelation::RotationAngleDeg,
            "full" => PoseRelation::Full,
            "point-distance" | "point_distance" => PoseRelation::PointDistance,
            "point-distance-error-ratio" | "point_distance_error_ratio" => {
                PoseRelation::PointDistanceErrorRatio
            }
            o => {
                return Err(format!(
                    "unknown pose relation {o:?}; expected trans, rot-deg, rot-rad, rot-part, full, point-distance or point-distance-error-ratio"
                ));
            }
        })
    }
}

/// Unit of the RPE delta.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum DeltaUnit {
    /// Pose index steps.
    Frames,
    /// Travelled path length, metres.
    Meters,
    /// Accumulated rotation angle, degrees.
    Degrees,
    /// Accumulated rotation angle, radians.
    Radians,
}

impl DeltaUnit {
    /// The CLI name.
    pub fn cli_name(self) -> &'static str {
        match self {
            DeltaUnit::Frames => "frames",
            DeltaUnit::Meters => "m",
            DeltaUnit::Degrees => "deg",
            DeltaUnit::Radians => "rad",
        }
    }
}

impl FromStr for DeltaUnit {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(match s {
            "frames" | "f" => DeltaUnit::Frames,
            "m" | "meters" => DeltaUnit::Meters,
            "deg" | "d" => DeltaUnit::Degrees,
            "rad" | "r" => DeltaUnit::Radians,
            o => {
                return Err(format!(
                    "unknown delta unit {o:?}; expected frames, m, deg or rad"
                ));
            }
        })
    }
}

/// The per-pair (RPE) or per-pose (APE) error values and their statistics.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MetricResult {
    /// One error value per pose pair / pose.
    pub errors: Vec<f64>,
    /// For RPE: the second index `j` of each pair (evo's `delta_ids`); for APE: `0..n`.
    pub ids: Vec<usize>,
    /// Statistics of `errors`.
    pub stats: Statistics,
}

impl MetricResult {
    pub(crate) fn new(errors: Vec<f64>, ids: Vec<usize>) -> Self {
        let stats = Statistics::of(&errors);
        MetricResult { errors, ids, stats }
    }
}

/// The scalar error of an error pose `E` for the matrix-based relations.
pub(crate) fn error_of(e: &crate::geometry::Pose, relation: PoseRelation) -> f64 {
    use nalgebra::Matrix3;
    match relation {
        PoseRelation::Translation | PoseRelation::PointDistance => e.translation.norm(),
        PoseRelation::RotationPart => (e.rotation - Matrix3::identity()).norm(),
        PoseRelation::Full => {
            let m = e.matrix() - nalgebra::Matrix4::identity();
            m.norm()
        }
        PoseRelation::RotationAngleRad => e.angle().abs(),
        PoseRelation::RotationAngleDeg => e.angle().abs().to_degrees(),
        PoseRelation::PointDistanceErrorRatio => unreachable!("handled by the RPE itself"),
    }
}
