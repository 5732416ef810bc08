//! Measurements from any VO system's absolute trajectory (ORB-SLAM, S-PTAM, …).

use super::{Component, Measurement};
use crate::error::{Error, Result};

/// How to turn an absolute trajectory (any VO/SLAM output) into measurements.
#[derive(Debug, Clone, PartialEq)]
pub struct FromTrajectory {
    /// Camera name of the measurements.
    pub camera: String,
    /// Use every N-th pose (subsampling makes several sources asynchronous).
    pub every: usize,
    /// Start at pose index `phase` (0 ≤ phase < every).
    pub phase: usize,
    /// Reported translation sigma, m.
    pub sigma_trans_m: f64,
    /// Reported rotation sigma, rad.
    pub sigma_rot_rad: f64,
    /// Keep only poses at or after this time, s.
    pub from_s: Option<f64>,
    /// Keep only poses at or before this time, s.
    pub to_s: Option<f64>,
}

/// One measurement per consecutive pair of the selected poses: the relative motion
/// `T_i⁻¹ T_j` in the trajectory's own (camera) frame, one Gaussian with the given sigmas.
pub fn measurements_from_trajectory(
    traj: &crate::Trajectory,
    o: &FromTrajectory,
) -> Result<Vec<Measurement>> {
    let Some(stamps) = &traj.stamps_s else {
        return Err(Error::NoTimestamps {
            trajectory: traj.name.clone(),
            needed_for: "give a times file (--times) so its poses can be placed in time".into(),
        });
    };
    if o.every == 0 || o.phase >= o.every {
        return Err(Error::invalid(
            "every/phase",
            format!(
                "every must be ≥ 1 and phase in 0..every (got every {} phase {})",
                o.every, o.phase
            ),
        ));
    }
    crate::validate::positive("sigma_trans", o.sigma_trans_m, 1e3)?;
    crate::validate::positive("sigma_rot", o.sigma_rot_rad, std::f64::consts::PI)?;
    crate::validate::name("camera", &o.camera)?;
    for (name, v) in [("from", o.from_s), ("to", o.to_s)] {
        if let Some(v) = v {
            crate::validate::finite(name, &[v])?;
        }
    }
    let keep: Vec<usize> = (0..traj.len())
        .filter(|i| *i >= o.phase && (*i - o.phase).is_multiple_of(o.every))
        .filter(|&i| {
            o.from_s.is_none_or(|f| stamps[i] >= f) && o.to_s.is_none_or(|t| stamps[i] <= t)
        })
        .collect();
    let mut out = Vec::new();
    for w in keep.windows(2) {
        let (i, j) = (w[0], w[1]);
        let (t_prev, t) = (
            (stamps[i] * 1e6).round() as i64,
            (stamps[j] * 1e6).round() as i64,
        );
        if t <= t_prev {
            continue;
        }
        let v = traj.poses[i].relative_to(&traj.poses[j]).to_vec6();
        let s = [
            o.sigma_trans_m,
            o.sigma_trans_m,
            o.sigma_trans_m,
            o.sigma_rot_rad,
            o.sigma_rot_rad,
            o.sigma_rot_rad,
        ];
        let m = Measurement {
            camera: o.camera.clone(),
            t_prev,
            t,
            mixture: vec![Component {
                w: 1.0,
                mu: std::array::from_fn(|k| v[k]),
                sigma: s,
            }],
            truth: None,
        };
        // What this writes, aftvo reads: poses a minute apart or absurd stamps are refused
        // here, naming the pose, instead of in a later command.
        if let Err(reason) = m.validate() {
            return Err(Error::invalid(
                "traj",
                format!(
                    "{}: poses {} and {} (t = {} s, {} s) give no usable measurement: {reason}",
                    traj.name,
                    i + 1,
                    j + 1,
                    stamps[i],
                    stamps[j]
                ),
            ));
        }
        out.push(m);
    }
    if out.is_empty() {
        return Err(Error::invalid(
            "every/phase/from/to",
            format!(
                "no measurement could be made from {} with these options (fewer than two poses selected)",
                traj.name
            ),
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod from_trajectory_tests {
    use super::*;
    use crate::geometry::{Pose, so3_exp};
    use nalgebra::{Vector3, Vector6};

    #[test]
    fn composing_the_measurements_recovers_the_subsampled_trajectory() {
        let poses: Vec<Pose> = (0..30)
            .map(|i| {
                Pose::new(
                    so3_exp(&Vector3::new(0.0, 0.01 * i as f64, 0.0)),
                    Vector3::new(0.0, 0.0, i as f64),
                )
            })
            .collect();
        let stamps = (0..30).map(|i| 100.0 + i as f64 * 0.1).collect();
        let traj = crate::Trajectory::from_stamped("vo", stamps, poses.clone());
        let o = FromTrajectory {
            camera: "CAM_LEFT".into(),
            every: 3,
            phase: 1,
            sigma_trans_m: 0.05,
            sigma_rot_rad: 0.005,
            from_s: None,
            to_s: Some(102.0),
        };
        let ms = measurements_from_trajectory(&traj, &o).unwrap();
        // Poses 1, 4, …, 19 (t ≤ 102.0) → 6 measurements.
        assert_eq!(ms.len(), 6);
        assert_eq!(ms[0].t_prev, 100_100_000);
        let mut p = poses[1];
        for m in &ms {
            p = p.compose(&Pose::from_vec6(&Vector6::from(m.mean())));
        }
        assert!((p.matrix() - poses[19].matrix()).abs().max() < 1e-9);
        let mut bad = o.clone();
        bad.phase = 3;
        assert!(measurements_from_trajectory(&traj, &bad).is_err());
        let unstamped = crate::Trajectory::from_poses("p", poses);
        assert!(measurements_from_trajectory(&unstamped, &o).is_err());
    }
}
