//! The KITTI odometry benchmark metric (Geiger et al. 2012, `evaluate_odometry.cpp` of the
//! devkit): for every start frame (step 10) and segment length 100…800 m of travelled ground-truth
//! path, the relative pose error over the segment, as translational error in % of the length and
//! rotational error in degrees per metre (reported ×100, per 100 m).
//!
//! The devkit computes in single precision; aftvo uses double precision, so figures agree with it
//! to float precision, not to the last digit.

use crate::error::{Error, Result};
use crate::trajectory::Trajectory;
use serde::Serialize;

/// Segment lengths of the benchmark, metres.
pub const KITTI_SEGMENT_LENGTHS_M: [f64; 8] =
    [100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0];

/// Start frames are this many frames apart (one second at KITTI's 10 Hz).
const STEP_FRAMES: usize = 10;

/// Mean errors of the segments of one length.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KittiSegment {
    /// Segment length, metres.
    pub length_m: f64,
    /// Number of segments evaluated.
    pub n: usize,
    /// Mean translational error, percent of the segment length.
    pub t_err_pct: f64,
    /// Mean rotational error, degrees per 100 m.
    pub r_err_deg_per_100m: f64,
}

/// The KITTI metric: per segment length and overall (mean over all segments, as the devkit).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KittiMetric {
    /// Always `"kitti"` (for JSON consumers).
    pub metric: &'static str,
    /// Number of segments over all lengths.
    pub n: usize,
    /// Overall translational error, percent.
    pub t_err_pct: f64,
    /// Overall rotational error, degrees per 100 m.
    pub r_err_deg_per_100m: f64,
    /// Overall rotational error, degrees per metre (the devkit's unit).
    pub r_err_deg_per_m: f64,
    /// Per segment length (lengths with no segment are left out).
    pub segments: Vec<KittiSegment>,
}

impl KittiMetric {
    /// The metric as a table: one line per segment length and one for all.
    pub fn table(&self, reference: &str, estimate: &str) -> String {
        let mut out = format!(
            "KITTI odometry metric ({} segments)\nreference: {reference} · estimate: {estimate}\n\n{:>10}  {:>6}  {:>10}  {:>14}\n",
            self.n, "length m", "n", "t_err %", "r_err deg/100m"
        );
        for s in &self.segments {
            out += &format!(
                "{:>10.0}  {:>6}  {:>10.4}  {:>14.4}\n",
                s.length_m, s.n, s.t_err_pct, s.r_err_deg_per_100m
            );
        }
        out += &format!(
            "{:>10}  {:>6}  {:>10.4}  {:>14.4}\n",
            "all", self.n, self.t_err_pct, self.r_err_deg_per_100m
        );
        out
    }
}

/// Computes the KITTI metric of `est` against `gt` (same number of poses, frame-aligned).
pub fn kitti_metric(gt: &Trajectory, est: &Trajectory) -> Result<KittiMetric> {
    if gt.len() != est.len() {
        return Err(Error::Metric(format!(
            "the KITTI metric needs one estimated pose per ground-truth pose (ground truth {}, estimate {})",
            gt.len(),
            est.len()
        )));
    }
    let dist = gt.distances();
    let mut per_len: Vec<(usize, f64, f64)> = vec![(0, 0.0, 0.0); KITTI_SEGMENT_LENGTHS_M.len()];
    for first in (0..gt.len()).step_by(STEP_FRAMES) {
        for (k, &len) in KITTI_SEGMENT_LENGTHS_M.iter().enumerate() {
            let Some(last) = (first..dist.len()).find(|&i| dist[i] > dist[first] + len) else {
                continue;
            };
            let delta_gt = gt.poses[first].relative_to(&gt.poses[last]);
            let delta_est = est.poses[first].relative_to(&est.poses[last]);
            let err = delta_est.relative_to(&delta_gt);
            let r = &err.rotation;
            let d = 0.5 * (r[(0, 0)] + r[(1, 1)] + r[(2, 2)] - 1.0);
            let r_err = d.clamp(-1.0, 1.0).acos();
            let t_err = err.translation.norm();
            per_len[k].0 += 1;
            per_len[k].1 += t_err / len;
            per_len[k].2 += r_err / len;
        }
    }
    let n: usize = per_len.iter().map(|s| s.0).sum();
    if n == 0 {
        return Err(Error::Metric(format!(
            "the ground truth travels {:.1} m: shorter than the shortest KITTI segment (100 m)",
            dist.last().copied().unwrap_or(0.0)
        )));
    }
    let t_sum: f64 = per_len.iter().map(|s| s.1).sum();
    let r_sum: f64 = per_len.iter().map(|s| s.2).sum();
    let segments = KITTI_SEGMENT_LENGTHS_M
        .iter()
        .zip(&per_len)
        .filter(|(_, s)| s.0 > 0)
        .map(|(&length_m, &(k, t, r))| KittiSegment {
            length_m,
            n: k,
            t_err_pct: t / k as f64 * 100.0,
            r_err_deg_per_100m: (r / k as f64).to_degrees() * 100.0,
        })
        .collect();
    let r_deg_per_m = (r_sum / n as f64).to_degrees();
    Ok(KittiMetric {
        metric: "kitti",
        n,
        t_err_pct: t_sum / n as f64 * 100.0,
        r_err_deg_per_100m: r_deg_per_m * 100.0,
        r_err_deg_per_m: r_deg_per_m,
        segments,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose;
    use nalgebra::Vector3;

    fn straight(n: usize, step: f64) -> Trajectory {
        Trajectory::from_poses(
            "s",
            (0..n)
                .map(|i| {
                    Pose::new(
                        nalgebra::Matrix3::identity(),
                        Vector3::new(0.0, 0.0, step * i as f64),
                    )
                })
                .collect(),
        )
    }

    #[test]
    fn scale_error_gives_its_percentage() {
        let gt = straight(300, 1.0);
        let est = straight(300, 1.02);
        let m = kitti_metric(&gt, &est).unwrap();
        // As in the devkit, a segment ends at the first frame *beyond* the length (101 m, 201 m)
        // and its error is divided by the nominal length.
        assert!((m.segments[0].t_err_pct - 2.02).abs() < 1e-9, "{m:?}");
        assert!((m.segments[1].t_err_pct - 2.01).abs() < 1e-9, "{m:?}");
        assert!(
            (m.t_err_pct - (20.0 * 2.02 + 10.0 * 2.01) / 30.0).abs() < 1e-9,
            "{m:?}"
        );
        assert!(m.r_err_deg_per_100m.abs() < 1e-12);
        // Segments: 100 m and 200 m only (the path is 299 m long).
        assert_eq!(m.segments.len(), 2);
        assert_eq!(m.segments[0].n, 20); // start frames 0..190 reach > 100 m
    }

    #[test]
    fn too_short_is_an_error() {
        assert!(kitti_metric(&straight(50, 1.0), &straight(50, 1.0)).is_err());
        assert!(kitti_metric(&straight(50, 1.0), &straight(49, 1.0)).is_err());
    }
}
