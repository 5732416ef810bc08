//! Learning whom to trust: a real VO trajectory and a second, worse source of the same drive, both
//! reporting the same sigmas (as `aftvo measurements from-trajectory` makes them), as a dataset
//! whose first part trains the fusion and whose rest tests it.
//!
//! - Source A is the real VO output (ORB-SLAM2 on KITTI 00 in `../shared`), every pose.
//! - Source B is made from the ground truth: poses read `offset_s` later than A's (interpolated,
//!   so the sources are asynchronous), every relative motion perturbed by independent Gaussian
//!   noise `noise_factor` × A's own per-frame error (its RMS against the ground truth over the
//!   training part, translation and rotation separately) — a worse VO whose errors do not
//!   share A's.
//! - Both report `sigma_trans_m` / `sigma_rot_rad`, so the inverse-variance average of the
//!   reported sigmas weights them equally; only the training data can tell that A is better.
//! - Splits by frame index: train `[0, val_from)`, val `[val_from, test_from)`, test the rest.

use crate::error::Result;
use aftvo_core::Trajectory;
use aftvo_core::dataset::{Condition, SequenceEntry, Split};
use aftvo_core::dataset::{assemble_sequence, identity_cameras};
use aftvo_core::geometry::Pose;
use aftvo_core::measurement::{
    Component, FromTrajectory, Measurement, measurements_from_trajectory,
};
use aftvo_core::rng::Rng;
use nalgebra::Vector6;
use std::path::Path;

/// The scenario's settings.
#[derive(Debug, Clone)]
pub struct TwoSources {
    /// Source A's name.
    pub name_a: String,
    /// Source B's name.
    pub name_b: String,
    /// B's per-frame noise as a multiple of A's per-frame error.
    pub noise_factor: f64,
    /// B's poses are this much later than A's, s.
    pub offset_s: f64,
    /// The sigmas both sources report.
    pub sigma_trans_m: f64,
    /// (rotation, rad)
    pub sigma_rot_rad: f64,
    /// First frame of the validation part.
    pub val_from: usize,
    /// First frame of the test part.
    pub test_from: usize,
    /// Seed of B's noise.
    pub seed: u64,
}

impl Default for TwoSources {
    fn default() -> Self {
        TwoSources {
            name_a: "ORB-SLAM2".into(),
            name_b: "VO-B".into(),
            noise_factor: 2.0,
            offset_s: 0.05,
            sigma_trans_m: 0.05,
            sigma_rot_rad: 0.005,
            val_from: 2600,
            test_from: 3000,
            seed: 1,
        }
    }
}

/// RMS per-frame error of `vo` against `gt` over frames `0..n` (translation m, rotation rad).
fn per_frame_error(gt: &Trajectory, vo: &Trajectory, n: usize) -> (f64, f64) {
    let (mut t, mut r, mut k) = (0.0, 0.0, 0usize);
    for i in 1..n.min(gt.len()).min(vo.len()) {
        let e = gt.poses[i - 1]
            .relative_to(&gt.poses[i])
            .inverse()
            .compose(&vo.poses[i - 1].relative_to(&vo.poses[i]));
        t += e.translation.norm_squared();
        r += e.angle().powi(2);
        k += 1;
    }
    let k = k.max(1) as f64;
    ((t / k / 3.0).sqrt(), (r / k / 3.0).sqrt())
}

/// Source B's measurements (see the module doc).
fn source_b(gt: &Trajectory, o: &TwoSources, sigma: (f64, f64)) -> Vec<Measurement> {
    let stamps = gt.stamps_s.clone().unwrap_or_default();
    let mut rng = Rng::new(o.seed);
    let poses: Vec<(f64, Pose)> = stamps
        .iter()
        .filter_map(|&t| gt.pose_at(t + o.offset_s).map(|p| (t + o.offset_s, p)))
        .collect();
    poses
        .windows(2)
        .map(|w| {
            let rel = w[0].1.relative_to(&w[1].1);
            let noise = Vector6::from_fn(|d, _| {
                rng.normal() * o.noise_factor * if d < 3 { sigma.0 } else { sigma.1 }
            });
            let mu = rel.compose(&Pose::from_vec6(&noise)).to_vec6();
            Measurement {
                camera: o.name_b.clone(),
                t_prev: (w[0].0 * 1e6).round() as i64,
                t: (w[1].0 * 1e6).round() as i64,
                mixture: vec![Component {
                    w: 1.0,
                    mu: std::array::from_fn(|d| mu[d]),
                    sigma: [
                        o.sigma_trans_m,
                        o.sigma_trans_m,
                        o.sigma_trans_m,
                        o.sigma_rot_rad,
                        o.sigma_rot_rad,
                        o.sigma_rot_rad,
                    ],
                }],
                truth: None,
            }
        })
        .collect()
}

/// What [`build`] made.
#[derive(Debug, Clone, Copy)]
pub struct Built {
    /// A's RMS per-frame error on the training part (translation m, rotation rad).
    pub a_error: (f64, f64),
}

/// Writes the scenario's dataset (sequences `train`, `val`, `test`) to `out` from a ground
/// truth and a VO trajectory of the same stamps.
pub fn build(gt: &Trajectory, vo: &Trajectory, o: &TwoSources, out: &Path) -> Result<Built> {
    let stamps = gt
        .stamps_s
        .clone()
        .ok_or_else(|| aftvo_core::Error::NoTimestamps {
            trajectory: gt.name.clone(),
            needed_for: "the two-source scenario".into(),
        })?;
    if vo.len() != gt.len() || o.val_from >= o.test_from || o.test_from + 10 >= gt.len() {
        return Err(aftvo_core::Error::invalid(
            "two-source scenario",
            format!(
                "needs a VO trajectory with the ground truth's {} poses and 0 < val_from < test_from < {} \
                 (got {} poses, {} and {})",
                gt.len(),
                gt.len() - 10,
                vo.len(),
                o.val_from,
                o.test_from
            ),
        )
        .into());
    }
    aftvo_core::validate::in_range("noise_factor", o.noise_factor, 0.0, 100.0)?;
    aftvo_core::validate::in_range("offset", o.offset_s, -10.0, 10.0)?;
    let mut vo = vo.clone();
    vo.stamps_s = Some(stamps.clone());
    let a_error = per_frame_error(gt, &vo, o.val_from);
    let a = measurements_from_trajectory(
        &vo,
        &FromTrajectory {
            camera: o.name_a.clone(),
            every: 1,
            phase: 0,
            sigma_trans_m: o.sigma_trans_m,
            sigma_rot_rad: o.sigma_rot_rad,
            from_s: None,
            to_s: None,
        },
    )?;
    let b = source_b(gt, o, a_error);
    let mut all = a;
    all.extend(b);
    let cameras = identity_cameras(&all);
    let parts = [
        ("train", Split::Train, 0, o.val_from),
        ("val", Split::Val, o.val_from, o.test_from),
        ("test", Split::Test, o.test_from, gt.len()),
    ];
    for (name, split, from, to) in parts {
        let (t0, t1) = (stamps[from], stamps[to - 1]);
        let part =
            Trajectory::from_stamped(name, stamps[from..to].to_vec(), gt.poses[from..to].to_vec());
        let (lo, hi) = ((t0 * 1e6).round() as i64, (t1 * 1e6).round() as i64);
        let ms: Vec<Measurement> = all
            .iter()
            .filter(|m| m.t_prev >= lo && m.t <= hi)
            .cloned()
            .collect();
        assemble_sequence(
            out,
            SequenceEntry {
                name: name.into(),
                split,
                condition: Condition::Daylight,
            },
            cameras.clone(),
            &part,
            ms,
        )?;
    }
    Ok(Built { a_error })
}
