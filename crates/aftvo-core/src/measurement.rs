//! The Measurement: the contract between a per-camera VO stage and fusion — one camera's relative
//! motion between its frames at `t_prev` and `t`, in that camera's frame, as a Gaussian mixture
//! over the 6-DoF vector `[tx, ty, tz, rx, ry, rz]`.
//!
//! On disk: JSON Lines, one measurement per line, sorted by `t` (integer microseconds):
//! `{"camera":"CAM_FRONT","t_prev":…,"t":…,"mixture":[{"w":0.7,"mu":[6],"sigma":[6]},…],"truth":[6]}`
//! (`truth` is optional: the simulator writes it, real sources do not).

use crate::error::{Error, LineProblem, ParseError, Result};
use serde::{Deserialize, Serialize};
use std::fmt::Write;
use std::path::Path;

/// One Gaussian component with diagonal covariance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Component {
    /// Mixture weight (the weights of a measurement sum to 1).
    pub w: f64,
    /// Mean 6-DoF vector.
    pub mu: [f64; 6],
    /// Standard deviations (> 0).
    pub sigma: [f64; 6],
}

/// One camera's relative-motion estimate between two of its frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Measurement {
    /// Camera name (e.g. `CAM_FRONT`).
    pub camera: String,
    /// Time of the earlier frame, µs.
    pub t_prev: i64,
    /// Time of the later frame, µs.
    pub t: i64,
    /// The mixture over `[tx, ty, tz, rx, ry, rz]`.
    pub mixture: Vec<Component>,
    /// The true relative motion, when known (simulation).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth: Option<[f64; 6]>,
}

impl Measurement {
    /// The mixture's mean `Σ w·μ`.
    pub fn mean(&self) -> [f64; 6] {
        let mut m = [0.0; 6];
        for c in &self.mixture {
            for (k, v) in m.iter_mut().enumerate() {
                *v += c.w * c.mu[k];
            }
        }
        m
    }

    /// The mixture's per-dimension variance `Σ w (σ² + μ²) − mean²` (moment matching).
    pub fn variance(&self) -> [f64; 6] {
        let mean = self.mean();
        let mut v = [0.0; 6];
        for c in &self.mixture {
            for (k, x) in v.iter_mut().enumerate() {
                *x += c.w * (c.sigma[k] * c.sigma[k] + c.mu[k] * c.mu[k]);
            }
        }
        for (k, x) in v.iter_mut().enumerate() {
            *x -= mean[k] * mean[k];
            *x = x.max(0.0);
        }
        v
    }

    fn validate(&self) -> std::result::Result<(), String> {
        if self.camera.is_empty() {
            return Err("camera name is empty".into());
        }
        if self.t <= self.t_prev {
            return Err(format!(
                "t ({}) must be after t_prev ({})",
                self.t, self.t_prev
            ));
        }
        if self.mixture.is_empty() {
            return Err("mixture has no components; expected at least one".into());
        }
        let mut sum = 0.0;
        for (i, c) in self.mixture.iter().enumerate() {
            if !(c.w.is_finite() && c.w >= 0.0) {
                return Err(format!(
                    "component {i}: weight {} must be a finite number ≥ 0",
                    c.w
                ));
            }
            if c.mu.iter().any(|v| !v.is_finite()) {
                return Err(format!("component {i}: mu has a non-finite value"));
            }
            if c.sigma.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(format!(
                    "component {i}: every sigma must be a finite number > 0"
                ));
            }
            sum += c.w;
        }
        if (sum - 1.0).abs() > 1e-6 {
            return Err(format!("mixture weights sum to {sum}, expected 1"));
        }
        if let Some(t) = &self.truth
            && t.iter().any(|v| !v.is_finite())
        {
            return Err("truth has a non-finite value".into());
        }
        Ok(())
    }
}

/// Parses a measurements file (JSON Lines); checks each record and that `t` never decreases.
pub fn parse_measurements(
    text: &str,
    path: &Path,
) -> std::result::Result<Vec<Measurement>, ParseError> {
    let mut out: Vec<Measurement> = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() {
            continue;
        }
        let err = |problem| ParseError {
            path: path.to_path_buf(),
            line: i + 1,
            problem,
        };
        let m: Measurement = serde_json::from_str(line).map_err(|e| {
            err(LineProblem::Json(format!(
                "{e}; expected {{\"camera\":NAME,\"t_prev\":µs,\"t\":µs,\"mixture\":[{{\"w\",\"mu\":[6],\"sigma\":[6]}}],\"truth\"?:[6]}}"
            )))
        })?;
        m.validate().map_err(|s| err(LineProblem::Other(s)))?;
        if let Some(prev) = out.last()
            && m.t < prev.t
        {
            return Err(err(LineProblem::NonIncreasingTime {
                previous: prev.t as f64,
                this: m.t as f64,
            }));
        }
        out.push(m);
    }
    Ok(out)
}

/// Reads a measurements file.
pub fn read_measurements(path: &Path) -> Result<Vec<Measurement>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    Ok(parse_measurements(&text, path)?)
}

/// Formats measurements as JSON Lines (callers sort them by `t`).
pub fn format_measurements(ms: &[Measurement]) -> String {
    let mut out = String::with_capacity(ms.len() * 256);
    for m in ms {
        // Serialising plain numbers and strings cannot fail.
        let _ = writeln!(out, "{}", serde_json::to_string(m).unwrap_or_default());
    }
    out
}

/// Writes measurements to a file atomically.
pub fn write_measurements(path: &Path, ms: &[Measurement]) -> Result<()> {
    crate::formats::write_atomic(path, format_measurements(ms).as_bytes())
}

/// Sorts by `t`, then camera name (a stable, reproducible order for merged streams).
pub fn sort_measurements(ms: &mut [Measurement]) {
    ms.sort_by(|a, b| a.t.cmp(&b.t).then_with(|| a.camera.cmp(&b.camera)));
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(t: i64) -> Measurement {
        Measurement {
            camera: "CAM_FRONT".into(),
            t_prev: t - 83_000,
            t,
            mixture: vec![
                Component {
                    w: 0.75,
                    mu: [1.0, 0.0, 0.0, 0.0, 0.01, 0.0],
                    sigma: [0.1; 6],
                },
                Component {
                    w: 0.25,
                    mu: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    sigma: [0.2; 6],
                },
            ],
            truth: Some([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        }
    }

    #[test]
    fn round_trip_and_moments() {
        let ms = vec![m(100_000), m(200_000)];
        let text = format_measurements(&ms);
        assert_eq!(parse_measurements(&text, Path::new("m.jsonl")).unwrap(), ms);
        assert_eq!(ms[0].mean()[0], 0.75);
        let var = ms[0].variance()[0];
        assert!((var - (0.75 * (0.01 + 1.0) + 0.25 * 0.04 - 0.5625)).abs() < 1e-12);
        let mut no_truth = m(1);
        no_truth.truth = None;
        assert!(!format_measurements(&[no_truth]).contains("truth"));
    }

    #[test]
    fn errors_name_the_line() {
        let p = Path::new("m.jsonl");
        let good = format_measurements(&[m(100_000)]);
        let e = parse_measurements(&format!("{good}{{\"camera\":\"X\"}}\n"), p).unwrap_err();
        assert_eq!(e.line, 2);
        let mut bad = m(100_000);
        bad.mixture[0].w = 0.5;
        let e = parse_measurements(&format_measurements(&[bad]), p).unwrap_err();
        assert!(e.to_string().contains("sum to"), "{e}");
        let mut bad = m(100_000);
        bad.mixture[1].sigma[2] = 0.0;
        assert!(parse_measurements(&format_measurements(&[bad]), p).is_err());
        let mut bad = m(100_000);
        bad.t_prev = bad.t;
        assert!(parse_measurements(&format_measurements(&[bad]), p).is_err());
        let e = parse_measurements(&format_measurements(&[m(200_000), m(100_000)]), p).unwrap_err();
        assert!(matches!(e.problem, LineProblem::NonIncreasingTime { .. }));
    }
}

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
        return Err(Error::Trajectory(format!(
            "{} has no timestamps; give a times file (--times) so its poses can be placed in time",
            traj.name
        )));
    };
    if o.every == 0 || o.phase >= o.every {
        return Err(Error::Trajectory(format!(
            "--every must be ≥ 1 and --phase in 0..every (got every {} phase {})",
            o.every, o.phase
        )));
    }
    if !(o.sigma_trans_m > 0.0 && o.sigma_rot_rad > 0.0) {
        return Err(Error::Trajectory("sigmas must be > 0".into()));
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
        out.push(Measurement {
            camera: o.camera.clone(),
            t_prev,
            t,
            mixture: vec![Component {
                w: 1.0,
                mu: std::array::from_fn(|k| v[k]),
                sigma: s,
            }],
            truth: None,
        });
    }
    if out.is_empty() {
        return Err(Error::Trajectory(format!(
            "no measurement could be made from {} with these options (fewer than two poses selected)",
            traj.name
        )));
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

/// Dead reckoning of one camera: its measurements' mixture means, moved into the body frame
/// (`T_bc · M · T_bc⁻¹`) and composed from the identity at its first frame. Stamps are the
/// camera's frame times; a gap (a `t_prev` that is not the previous `t`) is bridged as if the
/// motion had continued (the dead-reckoned pose is carried across it).
pub fn dead_reckon(
    measurements: &[Measurement],
    camera: &str,
    t_body_cam: &crate::geometry::Pose,
) -> Option<crate::Trajectory> {
    use crate::geometry::Pose;
    let ms: Vec<&Measurement> = measurements.iter().filter(|m| m.camera == camera).collect();
    let first = ms.first()?;
    let mut stamps = vec![first.t_prev as f64 / 1e6];
    let mut poses = vec![Pose::identity()];
    let inv = t_body_cam.inverse();
    for m in ms {
        let rel = Pose::from_vec6(&nalgebra::Vector6::from(m.mean()));
        let body = t_body_cam.compose(&rel).compose(&inv);
        let last = poses[poses.len() - 1];
        if (m.t as f64 / 1e6) > stamps[stamps.len() - 1] {
            stamps.push(m.t as f64 / 1e6);
            poses.push(last.compose(&body));
        }
    }
    Some(crate::Trajectory::from_stamped(camera, stamps, poses))
}

#[cfg(test)]
mod dead_reckon_tests {
    use super::*;
    use crate::geometry::{Pose, so3_exp};
    use nalgebra::Vector3;

    #[test]
    fn exact_measurements_reproduce_the_body_motion() {
        // The body moves 1 m forward and yaws 0.1 rad per step; the camera looks left.
        let t_bc = Pose::new(
            so3_exp(&Vector3::new(0.0, 0.0, 1.2)),
            Vector3::new(1.0, 0.5, 1.5),
        );
        let step = Pose::new(
            so3_exp(&Vector3::new(0.0, 0.0, 0.1)),
            Vector3::new(1.0, 0.0, 0.0),
        );
        let cam_rel = t_bc.inverse().compose(&step).compose(&t_bc).to_vec6();
        let ms: Vec<Measurement> = (0..5)
            .map(|k| Measurement {
                camera: "L".into(),
                t_prev: k * 100_000,
                t: (k + 1) * 100_000,
                mixture: vec![Component {
                    w: 1.0,
                    mu: std::array::from_fn(|i| cam_rel[i]),
                    sigma: [0.1; 6],
                }],
                truth: None,
            })
            .collect();
        let t = dead_reckon(&ms, "L", &t_bc).unwrap();
        assert_eq!(t.len(), 6);
        let mut expected = Pose::identity();
        for _ in 0..5 {
            expected = expected.compose(&step);
        }
        assert!((t.poses[5].matrix() - expected.matrix()).abs().max() < 1e-12);
        assert!(dead_reckon(&ms, "R", &t_bc).is_none());
    }
}
