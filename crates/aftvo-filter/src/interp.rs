//! Interpolation fusion, the synchronising approach the paper contrasts with (Kaygusuz et al.):
//! every camera's dead-reckoned body trajectory is interpolated to the common query times, and the
//! cameras' relative motions between consecutive queries are averaged per dimension with
//! inverse-variance weights. It needs each camera's frames on both sides of a query, so it
//! "looks into the future" and cannot run causally.

use crate::{FilterError, Result};
use aftvo_core::Trajectory;
use aftvo_core::geometry::Pose;
use aftvo_core::measurement::{Measurement, dead_reckon};
use nalgebra::Vector6;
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
/// identity at the first query; an interval no camera covers continues the nearest covered one.
pub fn interpolation_fusion(
    measurements: &[Measurement],
    extrinsics: &HashMap<String, Pose>,
    queries_us: &[i64],
) -> Result<Trajectory> {
    if queries_us.is_empty() {
        return Ok(Trajectory::from_stamped("interp", Vec::new(), Vec::new()));
    }
    let mut by_camera: BTreeMap<&str, Vec<&Measurement>> = BTreeMap::new();
    for m in measurements {
        if !extrinsics.contains_key(&m.camera) {
            return Err(FilterError::unknown_camera(&m.camera, extrinsics));
        }
        by_camera.entry(m.camera.as_str()).or_default().push(m);
    }
    let tracks: Vec<CameraTrack> = by_camera
        .iter()
        .filter_map(|(camera, ms)| {
            let t_bc = extrinsics[*camera];
            let dr = dead_reckon(measurements, camera, &t_bc)?;
            let mut segments: Vec<(i64, i64, Vector6<f64>)> = ms
                .iter()
                .map(|m| (m.t_prev, m.t, m.body_covariance(&t_bc).diagonal()))
                .collect();
            segments.sort_by_key(|s| s.1);
            Some(CameraTrack { dr, segments })
        })
        .collect();
    // Each interval's fused motion rate, or None where no camera covers it.
    let rates: Vec<Option<Vector6<f64>>> = queries_us
        .windows(2)
        .map(|w| {
            let (a, b) = (w[0], w[1]);
            let mut num = Vector6::zeros();
            let mut den = Vector6::zeros();
            for (mu, var) in tracks.iter().filter_map(|t| t.motion(a, b)) {
                let wgt = var.map(|v| 1.0 / v);
                num += wgt.component_mul(&mu);
                den += wgt;
            }
            let dt = (b - a) as f64 / 1e6;
            den.iter()
                .all(|&d| d > 0.0)
                .then(|| num.component_div(&den) / dt)
        })
        .collect();
    // Offline, an uncovered interval (before the cameras' first frames, after their last, in a
    // gap of every camera) continues the nearest covered one: the previous, else the next.
    let mut filled = rates.clone();
    let mut last = None;
    for r in filled.iter_mut() {
        match r {
            Some(v) => last = Some(*v),
            None => *r = last,
        }
    }
    let mut next = None;
    for (r, orig) in filled.iter_mut().zip(&rates).rev() {
        if orig.is_some() {
            next = *orig;
        } else if r.is_none() {
            *r = next;
        }
    }
    let mut poses = Vec::with_capacity(queries_us.len());
    let mut current = Pose::identity();
    poses.push(current);
    for (w, rate) in queries_us.windows(2).zip(&filled) {
        let dt = (w[1] - w[0]) as f64 / 1e6;
        let rel = rate.map(|r| r * dt).unwrap_or_else(Vector6::zeros);
        current = current.compose(&Pose::from_vec6(&rel));
        poses.push(current);
    }
    let stamps = queries_us.iter().map(|&q| q as f64 / 1e6).collect();
    Ok(Trajectory::from_stamped("interp", stamps, poses))
}

#[cfg(test)]
mod tests {
    use super::*;
    use aftvo_core::measurement::Component;

    /// A camera at the body origin moving 1 m per 0.1 s along x, frames from `from_us` on.
    fn camera(name: &str, from_us: i64, frames: i64, sigma: f64) -> Vec<Measurement> {
        (0..frames)
            .map(|k| Measurement {
                camera: name.into(),
                t_prev: from_us + k * 100_000,
                t: from_us + (k + 1) * 100_000,
                mixture: vec![Component {
                    w: 1.0,
                    mu: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    sigma: [sigma; 6],
                }],
                truth: None,
            })
            .collect()
    }

    #[test]
    fn weights_by_inverse_variance_and_fills_uncovered_intervals() {
        let ex: HashMap<String, Pose> = [("A", Pose::identity()), ("B", Pose::identity())]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect();
        // B reports 2 m per frame with 3× A's sigma: the fused step is (1/1 + 2/9) / (1 + 1/9).
        let mut ms = camera("A", 50_000, 10, 0.01);
        ms.extend(camera("B", 50_000, 10, 0.03).into_iter().map(|mut m| {
            m.mixture[0].mu[0] = 2.0;
            m
        }));
        let queries: Vec<i64> = (0..12).map(|k| k * 100_000).collect();
        let t = interpolation_fusion(&ms, &ex, &queries).unwrap();
        assert_eq!(t.len(), 12);
        let step = (1.0 + 2.0 / 9.0) / (1.0 + 1.0 / 9.0);
        let x: Vec<f64> = t.poses.iter().map(|p| p.translation.x).collect();
        // [0, 0.1 s] precedes every frame: it continues the next covered interval's motion.
        for k in 1..12 {
            assert!((x[k] - x[k - 1] - step).abs() < 1e-9, "{k}: {x:?}");
        }
        assert!(interpolation_fusion(&ms, &HashMap::new(), &queries).is_err());
        assert!(interpolation_fusion(&ms, &ex, &[]).unwrap().is_empty());
    }
}
