//! Camera rigs: extrinsics `T_body_cam` and each camera's timing, with nuScenes and KITTI presets
//! and rigs from TOML.

use crate::error::SynthError;
use aftvo_core::Pose;
use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// A change of a camera's frame rate at a time from the start of the sequence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RateChange {
    /// When, seconds from the start.
    pub at_s: f64,
    /// The new rate, Hz.
    pub rate_hz: f64,
}

/// A time during which a camera delivers no frame (it stopped: a cable, a reboot, a driver).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Outage {
    /// When it starts, seconds from the start of the sequence.
    pub at_s: f64,
    /// How long it lasts, s.
    pub seconds: f64,
}

/// One camera of a rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Name, e.g. `CAM_FRONT`.
    pub name: String,
    /// Position of the optical centre in the body frame, m.
    pub position_m: [f64; 3],
    /// Direction of the optical axis: yaw from body x towards body y (left), degrees.
    pub yaw_deg: f64,
    /// Downward tilt of the optical axis, degrees.
    #[serde(default)]
    pub pitch_deg: f64,
    /// Nominal frame rate, Hz.
    pub rate_hz: f64,
    /// Time of the first frame after the sequence start, ms (staggers the cameras).
    #[serde(default)]
    pub phase_ms: f64,
    /// Standard deviation of each frame's time jitter, ms.
    #[serde(default)]
    pub jitter_ms: f64,
    /// Probability that a frame is dropped.
    #[serde(default)]
    pub drop_probability: f64,
    /// Probability that a frame starts a burst of `burst_frames` dropped frames (it and the
    /// ones after it).
    #[serde(default)]
    pub burst_probability: f64,
    /// Frames a burst drops.
    #[serde(default)]
    pub burst_frames: usize,
    /// Rate changes during the sequence.
    #[serde(default)]
    pub rate_changes: Vec<RateChange>,
    /// Times without any frame.
    #[serde(default)]
    pub outages: Vec<Outage>,
    /// Multiplier of this camera's VO noise (views with less texture are noisier).
    #[serde(default = "one")]
    pub noise_factor: f64,
    /// Horizontal field of view of its rendered images, degrees.
    #[serde(default = "seventy")]
    pub hfov_deg: f64,
}

fn seventy() -> f64 {
    70.0
}

fn one() -> f64 {
    1.0
}

impl CameraConfig {
    /// `T_body_cam` (camera x right, y down, z forward).
    pub fn t_body_cam(&self) -> Pose {
        let (y, p) = (self.yaw_deg.to_radians(), self.pitch_deg.to_radians());
        let z = Vector3::new(y.cos() * p.cos(), y.sin() * p.cos(), -p.sin());
        let x = Vector3::new(y.sin(), -y.cos(), 0.0);
        let yv = z.cross(&x);
        let r = Matrix3::from_columns(&[x, yv, z]);
        Pose::from_rotation(
            &Rotation3::from_matrix_unchecked(r),
            Vector3::from(self.position_m),
        )
    }
}

/// A set of cameras rigidly mounted on the vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rig {
    /// The cameras, in id order.
    #[serde(rename = "camera")]
    pub cameras: Vec<CameraConfig>,
}

fn cam(name: &str, pos: [f64; 3], yaw: f64, phase_ms: f64, noise: f64) -> CameraConfig {
    CameraConfig {
        name: name.into(),
        position_m: pos,
        yaw_deg: yaw,
        pitch_deg: 0.0,
        rate_hz: 12.0,
        phase_ms,
        jitter_ms: 1.0,
        drop_probability: 0.01,
        burst_probability: 0.0,
        burst_frames: 0,
        rate_changes: Vec::new(),
        outages: Vec::new(),
        noise_factor: noise,
        hfov_deg: 70.0,
    }
}

impl Rig {
    /// nuScenes' six cameras (approximate extrinsics of its calibration, 12 Hz). They fire when
    /// the 20 Hz lidar sweep crosses their view, so their phases are staggered inside 50 ms.
    pub fn nuscenes() -> Rig {
        let step = 50.0 / 6.0;
        Rig {
            cameras: vec![
                cam("CAM_FRONT", [1.70, 0.00, 1.51], 0.0, 0.0, 1.0),
                cam("CAM_FRONT_RIGHT", [1.55, -0.49, 1.50], -55.0, step, 1.2),
                cam(
                    "CAM_BACK_RIGHT",
                    [1.05, -0.48, 1.56],
                    -110.0,
                    2.0 * step,
                    1.3,
                ),
                CameraConfig {
                    hfov_deg: 110.0,
                    ..cam("CAM_BACK", [0.05, 0.00, 1.57], 180.0, 3.0 * step, 1.1)
                },
                cam("CAM_BACK_LEFT", [1.05, 0.49, 1.56], 110.0, 4.0 * step, 1.3),
                cam("CAM_FRONT_LEFT", [1.52, 0.49, 1.51], 55.0, 5.0 * step, 1.2),
            ],
        }
    }

    /// nuScenes' six cameras with irregular timing: rates of 12, 10 and 7.5 Hz, 5 ms of jitter,
    /// 3 % of frames dropped and bursts of 6 dropped frames, CAM_BACK falling from 12 to 6 Hz at
    /// 15 s, CAM_FRONT_LEFT stopped from 8 to 12 s — where a token's order no longer carries its
    /// timing.
    pub fn nuscenes_irregular() -> Rig {
        let mut rig = Rig::nuscenes();
        let rates = [12.0, 10.0, 7.5, 12.0, 10.0, 7.5];
        for (c, rate) in rig.cameras.iter_mut().zip(rates) {
            c.rate_hz = rate;
            c.jitter_ms = 5.0;
            c.drop_probability = 0.03;
            c.burst_probability = 0.005;
            c.burst_frames = 6;
        }
        rig.cameras[3].rate_changes = vec![RateChange {
            at_s: 15.0,
            rate_hz: 6.0,
        }];
        rig.cameras[5].outages = vec![Outage {
            at_s: 8.0,
            seconds: 4.0,
        }];
        rig
    }

    /// KITTI's stereo pair: two forward cameras 0.54 m apart, 10 Hz, synchronous.
    pub fn kitti() -> Rig {
        let mut left = cam("CAM_LEFT", [1.68, 0.27, 1.65], 0.0, 0.0, 1.0);
        let mut right = cam("CAM_RIGHT", [1.68, -0.27, 1.65], 0.0, 0.0, 1.0);
        for c in [&mut left, &mut right] {
            c.rate_hz = 10.0;
            c.jitter_ms = 0.0;
            c.drop_probability = 0.0;
            c.hfov_deg = 81.0;
        }
        Rig {
            cameras: vec![left, right],
        }
    }

    /// The cameras as a dataset's `meta.json` lists them (ids in rig order).
    pub fn camera_metas(&self) -> Vec<aftvo_core::dataset::CameraMeta> {
        self.cameras
            .iter()
            .enumerate()
            .map(|(i, c)| {
                aftvo_core::dataset::CameraMeta::new(&c.name, i as u16, &c.t_body_cam(), c.rate_hz)
            })
            .collect()
    }

    /// Parses a rig from TOML (`[[camera]]` tables with the fields of [`CameraConfig`]).
    pub fn from_toml(text: &str) -> Result<Rig, SynthError> {
        let rig: Rig = toml::from_str(text).map_err(|e| SynthError::Toml(e.to_string()))?;
        rig.validate()?;
        Ok(rig)
    }

    /// Checks that the rig can be simulated (cameras, positive rates, drop probabilities < 1).
    pub fn validate(&self) -> Result<(), SynthError> {
        let rig = self;
        let invalid = |camera: Option<&str>, reason: &str| SynthError::InvalidRig {
            camera: camera.map(str::to_string),
            reason: reason.to_string(),
        };
        if rig.cameras.is_empty() {
            return Err(invalid(None, "the rig has no [[camera]]"));
        }
        for c in &rig.cameras {
            let positive = |r: f64| r.is_finite() && r > 0.0;
            if !positive(c.rate_hz) || c.rate_changes.iter().any(|r| !positive(r.rate_hz)) {
                return Err(invalid(Some(&c.name), "rates must be > 0 Hz"));
            }
            if !(0.0..1.0).contains(&c.drop_probability) {
                return Err(invalid(Some(&c.name), "drop_probability must be in [0, 1)"));
            }
            if !(0.0..1.0).contains(&c.burst_probability) || c.burst_frames > 10_000 {
                return Err(invalid(
                    Some(&c.name),
                    "burst_probability must be in [0, 1) and burst_frames at most 10000",
                ));
            }
            if c.outages.iter().any(|o| {
                !(o.at_s.is_finite() && o.seconds.is_finite() && o.seconds >= 0.0)
                    || o.at_s.abs() > 1e6
                    || o.seconds > 1e6
            }) {
                return Err(invalid(
                    Some(&c.name),
                    "outages need a finite at_s and seconds ≥ 0 (at most 1e6)",
                ));
            }
            aftvo_core::validate::name("camera.name", &c.name)?;
            if rig.cameras.iter().filter(|o| o.name == c.name).count() > 1 {
                return Err(invalid(Some(&c.name), "two cameras have this name"));
            }
            let finite = |v: f64| v.is_finite() && v.abs() <= 1e4;
            if !(c.position_m.iter().all(|v| finite(*v))
                && finite(c.yaw_deg)
                && finite(c.pitch_deg)
                && c.rate_changes.iter().all(|r| finite(r.at_s)))
            {
                return Err(invalid(
                    Some(&c.name),
                    "position_m, yaw_deg, pitch_deg and rate_changes.at_s must be finite (|v| ≤ 1e4)",
                ));
            }
            if c.rate_hz > 1000.0 || c.rate_changes.iter().any(|r| r.rate_hz > 1000.0) {
                return Err(invalid(Some(&c.name), "rates must be ≤ 1000 Hz"));
            }
            if !((0.0..=1e4).contains(&c.phase_ms) && (0.0..=1e3).contains(&c.jitter_ms)) {
                return Err(invalid(
                    Some(&c.name),
                    "phase_ms must be in [0, 10000] and jitter_ms in [0, 1000]",
                ));
            }
            if !(c.noise_factor.is_finite() && (0.01..=1e3).contains(&c.noise_factor)) {
                return Err(invalid(
                    Some(&c.name),
                    "noise_factor must be in [0.01, 1000]",
                ));
            }
            if !(c.hfov_deg.is_finite() && (10.0..=170.0).contains(&c.hfov_deg)) {
                return Err(invalid(Some(&c.name), "hfov_deg must be in [10, 170]"));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn extrinsics_point_the_optical_axis_along_yaw() {
        let rig = Rig::nuscenes();
        let back = rig.cameras[3].t_body_cam();
        let axis = back.rotation * Vector3::new(0.0, 0.0, 1.0);
        assert!((axis - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12);
        let down = back.rotation * Vector3::new(0.0, 1.0, 0.0);
        assert!((down - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        assert!((back.rotation.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn toml_round_trip_and_errors() {
        let rig = Rig::nuscenes();
        let text = toml::to_string(&rig).unwrap();
        assert_eq!(Rig::from_toml(&text).unwrap(), rig);
        assert!(
            Rig::from_toml("[[camera]]\nname='a'\nposition_m=[0,0,0]\nyaw_deg=0\nrate_hz=0\n")
                .is_err()
        );
        assert!(Rig::from_toml("[[camera]]\nname='a'\nbogus=1\n").is_err());
    }
}
