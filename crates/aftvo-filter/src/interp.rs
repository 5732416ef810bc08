//! Interpolation fusion, the synchronising approach the paper contrasts with (Kaygusuz et al.):
//! every camera's dead-reckoned body trajectory is interpolated to the common query times, and the
//! cameras' relative motions between consecutive queries are averaged per dimension with
//! inverse-variance weights. It needs each camera's frames on both sides of a query, so it
//! "looks into the future" and cannot run causally.

use crate::{FilterError, Result};
use aftvo_core::Trajectory;
use aftvo_core::geometry::Pose;
use aftvo_core::measurement::{Measurement, dead_reckon};
use nalgebra::{Matrix6, Vector6};
use std::collections::{BTreeMap, HashMap};

struct CameraTrack {
    dr: Trajectory,
    /// `(t_prev, t, variance of the body-frame 6-vector)` per measurement.
    segments: Vec<(i64, i64, Vector6<f64>)>,
}

impl CameraTrack {
    /// The camera's relative motion over `[a, b]` and its per-dimension variance (each
    /// measurement's variance × the square of the fraction of it inside the interval).
    fn motion(&self, a: i64, b: i64) -> Option<(Vector6<f64>, Vector6<f64>)> {
        let pa = self.dr.pose_at(a as f64 / 1e6)?;
        let pb = self.dr.pose_at(b as f64 / 1e6)?;
        let first = self.segments.partition_point(|s| s.1 <= a);
        let mut var = Vector6::zeros();
        for &(s0, s1, v) in self.segments[first..].iter().take_while(|s| s.0 < b) {
            let overlap = (s1.min(b) - s0.max(a)).max(0) as f64 / (s1 - s0) as f64;
            var += v * (overlap * overlap);
        }
        if var.iter().any(|&x| x <= 0.0) {
            return None;
        }
        Some((pa.inverse().compose(&pb).to_vec6(), var))
    }
}

/// Fuses a recorded sequence at the query times (µs, increasing). The result starts at the
/// identity at the first query; an interval no camera covers continues the previous motion.
pub fn interpolation_fusion(
    measurements: &[Measurement],
    extrinsics: &HashMap<String, Pose>,
    queries_us: &[i64],
) -> Result<Trajectory> {
    let mut by_camera: BTreeMap<&str, Vec<&Measurement>> = BTreeMap::new();
    for m in measurements {
        if !extrinsics.contains_key(&m.camera) {
            return Err(FilterError::UnknownCamera(m.camera.clone()));
        }
        by_camera.entry(m.camera.as_str()).or_default().push(m);
    }
    let tracks: Vec<CameraTrack> = by_camera
        .iter()
        .filter_map(|(camera, ms)| {
            let t_bc = extrinsics[*camera];
            let j = crate::ekf::adjoint(&t_bc);
            let owned: Vec<Measurement> = ms.iter().map(|m| (*m).clone()).collect();
            let dr = dead_reckon(&owned, camera, &t_bc)?;
            let mut segments: Vec<(i64, i64, Vector6<f64>)> = ms
                .iter()
                .map(|m| {
                    let cov =
                        j * Matrix6::from_diagonal(&Vector6::from(m.variance())) * j.transpose();
                    (m.t_prev, m.t, cov.diagonal())
                })
                .collect();
            segments.sort_by_key(|s| s.1);
            Some(CameraTrack { dr, segments })
        })
        .collect();
    let mut poses = Vec::with_capacity(queries_us.len());
    let mut stamps = Vec::with_capacity(queries_us.len());
    let mut current = Pose::identity();
    let mut last_rate: Option<Vector6<f64>> = None;
    for (k, &q) in queries_us.iter().enumerate() {
        if k > 0 {
            let a = queries_us[k - 1];
            let dt = (q - a) as f64 / 1e6;
            let mut num = Vector6::zeros();
            let mut den = Vector6::zeros();
            for (mu, var) in tracks.iter().filter_map(|t| t.motion(a, q)) {
                let w = var.map(|v| 1.0 / v);
                num += w.component_mul(&mu);
                den += w;
            }
            let rel = if den.iter().all(|&d| d > 0.0) {
                let rel = num.component_div(&den);
                last_rate = Some(rel / dt);
                rel
            } else {
                last_rate.map(|r| r * dt).unwrap_or_else(Vector6::zeros)
            };
            current = current.compose(&Pose::from_vec6(&rel));
        }
        stamps.push(q as f64 / 1e6);
        poses.push(current);
    }
    Ok(Trajectory::from_stamped("interp", stamps, poses))
}
