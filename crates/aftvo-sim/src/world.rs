//! Ground-truth body trajectories in continuous time: a procedural driving generator and the
//! replay of a real trajectory file. Both are sampled densely and read at any time by SE(3)
//! interpolation ([`Trajectory::pose_at`]).

use crate::rng::Rng;
use aftvo_core::Pose;
use aftvo_core::Trajectory;
use nalgebra::{Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// Limits of the procedural driving generator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DrivingConfig {
    /// Cruise speeds are drawn from [min, max], m/s.
    pub cruise_speed_mps: [f64; 2],
    /// Largest acceleration, m/s².
    pub max_accel_mps2: f64,
    /// Largest braking deceleration, m/s².
    pub max_decel_mps2: f64,
    /// Speed in intersection turns, m/s.
    pub turn_speed_mps: f64,
    /// Radius of intersection turns, m.
    pub turn_radius_m: f64,
    /// Radii of gentle arcs are drawn from [min, max], m.
    pub arc_radius_m: [f64; 2],
    /// Probability that a manoeuvre is a stop (stop-and-go).
    pub stop_probability: f64,
    /// Road grade amplitude (rise per metre) that gives pitch and height changes.
    pub grade_amplitude: f64,
    /// Roll amplitude, rad.
    pub roll_amplitude_rad: f64,
    /// Sampling rate of the dense trajectory, Hz.
    pub sample_rate_hz: f64,
}

impl Default for DrivingConfig {
    fn default() -> Self {
        DrivingConfig {
            cruise_speed_mps: [6.0, 15.0],
            max_accel_mps2: 2.0,
            max_decel_mps2: 3.0,
            turn_speed_mps: 4.0,
            turn_radius_m: 10.0,
            arc_radius_m: [40.0, 150.0],
            stop_probability: 0.15,
            grade_amplitude: 0.03,
            roll_amplitude_rad: 0.01,
            sample_rate_hz: 200.0,
        }
    }
}

#[derive(Clone, Copy)]
enum Manoeuvre {
    Straight {
        speed: f64,
        duration: f64,
    },
    Arc {
        speed: f64,
        curvature: f64,
        duration: f64,
    },
    Turn {
        curvature: f64,
    },
    Stop {
        wait: f64,
    },
}

/// Generates a driving trajectory of `seconds`, starting at `t0_us`, body frame x forward, z up.
pub fn procedural(cfg: &DrivingConfig, seconds: f64, t0_us: i64, rng: &mut Rng) -> Trajectory {
    let dt = 1.0 / cfg.sample_rate_hz;
    let n = (seconds * cfg.sample_rate_hz).ceil() as usize + 1;
    let (mut x, mut y, mut z, mut yaw) = (
        0.0f64,
        0.0f64,
        0.0f64,
        rng.range(-std::f64::consts::PI, std::f64::consts::PI),
    );
    let mut v = rng.range(cfg.cruise_speed_mps[0], cfg.cruise_speed_mps[1]) * 0.5;
    let grade_phase = rng.range(0.0, std::f64::consts::TAU);
    let roll_phase = rng.range(0.0, std::f64::consts::TAU);
    let mut stamps = Vec::with_capacity(n);
    let mut poses = Vec::with_capacity(n);
    let mut plan = next_manoeuvre(cfg, rng);
    let mut elapsed_in = 0.0;
    let mut turned = 0.0;
    let mut stopped_for = 0.0;
    let mut s_path = 0.0;
    for k in 0..n {
        let t = k as f64 * dt;
        let grade = cfg.grade_amplitude * (s_path / 150.0 + grade_phase).sin();
        let pitch = -grade.atan();
        let roll = cfg.roll_amplitude_rad * (t * 0.7 + roll_phase).sin();
        let r = Rotation3::from_euler_angles(roll, pitch, yaw);
        stamps.push((t0_us as f64 + t * 1e6) / 1e6);
        poses.push(Pose::from_rotation(&r, Vector3::new(x, y, z)));
        // Controller: target speed and curvature of the current manoeuvre.
        let (target_v, curvature, done) = match plan {
            Manoeuvre::Straight { speed, duration } => (speed, 0.0, elapsed_in >= duration),
            Manoeuvre::Arc {
                speed,
                curvature,
                duration,
            } => (speed, curvature, elapsed_in >= duration),
            Manoeuvre::Turn { curvature } => {
                let ready = v <= cfg.turn_speed_mps + 0.1;
                (
                    cfg.turn_speed_mps,
                    if ready { curvature } else { 0.0 },
                    turned >= std::f64::consts::FRAC_PI_2,
                )
            }
            Manoeuvre::Stop { wait } => {
                if v < 0.05 {
                    stopped_for += dt;
                }
                (0.0, 0.0, stopped_for >= wait)
            }
        };
        let dv = (target_v - v).clamp(-cfg.max_decel_mps2 * dt, cfg.max_accel_mps2 * dt);
        v = (v + dv).max(0.0);
        let ds = v * dt;
        yaw += curvature * ds;
        if let Manoeuvre::Turn { .. } = plan {
            turned += (curvature * ds).abs();
        }
        x += ds * yaw.cos() * pitch.cos();
        y += ds * yaw.sin() * pitch.cos();
        z += ds * grade;
        s_path += ds;
        elapsed_in += dt;
        if done {
            plan = next_manoeuvre(cfg, rng);
            elapsed_in = 0.0;
            turned = 0.0;
            stopped_for = 0.0;
        }
    }
    Trajectory::from_stamped("procedural", stamps, poses)
}

fn next_manoeuvre(cfg: &DrivingConfig, rng: &mut Rng) -> Manoeuvre {
    let speed = rng.range(cfg.cruise_speed_mps[0], cfg.cruise_speed_mps[1]);
    let sign = if rng.chance(0.5) { 1.0 } else { -1.0 };
    let u = rng.uniform();
    if u < cfg.stop_probability {
        Manoeuvre::Stop {
            wait: rng.range(1.0, 4.0),
        }
    } else if u < cfg.stop_probability + 0.25 {
        Manoeuvre::Turn {
            curvature: sign / cfg.turn_radius_m,
        }
    } else if u < cfg.stop_probability + 0.55 {
        let radius = rng.range(cfg.arc_radius_m[0], cfg.arc_radius_m[1]);
        Manoeuvre::Arc {
            speed,
            curvature: sign / radius,
            duration: rng.range(2.0, 6.0),
        }
    } else {
        Manoeuvre::Straight {
            speed,
            duration: rng.range(2.0, 8.0),
        }
    }
}

/// `T_cam0_body` of KITTI: camera x right, y down, z forward; body x forward, y left, z up.
pub fn kitti_cam_to_body() -> Pose {
    // Columns of R_body_cam are the camera axes in the body frame.
    let r_body_cam = nalgebra::Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
    Pose::new(r_body_cam, Vector3::zeros()).inverse()
}

/// Turns a replayed camera-frame trajectory (KITTI's `T_world_cam0`) into body poses
/// `T_world_body = T_world_cam0 · T_cam0_body`, re-expressed so the world is z-up.
pub fn camera_to_body(traj: &Trajectory) -> Trajectory {
    let cam_body = kitti_cam_to_body();
    let body_cam = cam_body.inverse();
    let mut out = traj.clone();
    for p in &mut out.poses {
        // world' = body frame at the start: T = T_body_cam · T_world_cam0 · T_cam0_body.
        *p = body_cam.compose(&p.compose(&cam_body));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn procedural_respects_limits_and_is_smooth() {
        let cfg = DrivingConfig::default();
        let t = procedural(&cfg, 60.0, 0, &mut Rng::new(3));
        let dt = 1.0 / cfg.sample_rate_hz;
        let speeds: Vec<f64> = t
            .poses
            .windows(2)
            .map(|w| (w[1].translation - w[0].translation).norm() / dt)
            .collect();
        let vmax = speeds.iter().cloned().fold(0.0, f64::max);
        assert!(vmax <= cfg.cruise_speed_mps[1] + 0.1, "{vmax}");
        for w in speeds.windows(2) {
            assert!(
                (w[1] - w[0]).abs() / dt <= cfg.max_decel_mps2 + 0.5,
                "acceleration limit"
            );
        }
        assert!(t.path_length() > 100.0);
        let z = t
            .poses
            .iter()
            .map(|p| p.translation.z.abs())
            .fold(0.0, f64::max);
        assert!(z > 0.01, "road grade changes height");
    }

    #[test]
    fn kitti_camera_forward_is_body_forward() {
        let p = kitti_cam_to_body().inverse(); // T_body_cam
        let fwd = p.rotation * Vector3::new(0.0, 0.0, 1.0);
        assert!((fwd - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
    }
}
