//! One simulated sequence: ground truth, each camera's frames, and their measurements.

use crate::model::{CameraNoise, Condition, MeasurementConfig, measure};
use crate::rig::Rig;
use crate::rng::Rng;
use crate::timing::frame_times;
use aftvo_core::Trajectory;
use aftvo_core::measurement::{Measurement, sort_measurements};

/// A generated sequence.
pub struct Sequence {
    /// Dense body ground truth (`T_world_body`, stamps in seconds).
    pub truth: Trajectory,
    /// Every camera's measurements, sorted by time.
    pub measurements: Vec<Measurement>,
    /// Every camera's frames (rig order): what the renderer draws.
    pub cameras: Vec<CameraFrames>,
}

/// One camera's frames in a sequence and the measurement model's failure bursts.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFrames {
    /// Camera name.
    pub name: String,
    /// Frame times, µs (after drops, with jitter and rate changes).
    pub times: Vec<i64>,
    /// Failure bursts `(start, end)`, µs.
    pub failures: Vec<(i64, i64)>,
}

/// Simulates the rig on a ground-truth trajectory: frames per camera, then one measurement per
/// consecutive pair of frames of a camera (relative motion in that camera's frame).
pub fn simulate(
    truth: Trajectory,
    rig: &Rig,
    model: &MeasurementConfig,
    condition: Condition,
    rng: &mut Rng,
) -> Sequence {
    let stamps = truth.stamps_s.clone().unwrap_or_default();
    let (t0, t1) = (
        stamps.first().copied().unwrap_or(0.0),
        stamps.last().copied().unwrap_or(0.0),
    );
    let t0_us = (t0 * 1e6).round() as i64;
    let seconds = t1 - t0;
    let mut measurements = Vec::new();
    let mut cameras = Vec::new();
    for (ci, cam) in rig.cameras.iter().enumerate() {
        let mut crng = Rng::derive(rng.next_u64(), ci as u64);
        let times: Vec<i64> = frame_times(cam, t0_us, seconds, &mut crng)
            .into_iter()
            .filter(|&t| (t as f64 / 1e6) <= t1)
            .collect();
        let t_body_cam = cam.t_body_cam();
        let mut noise = CameraNoise::new(model, &mut crng);
        let pose_cam = |t_us: i64| {
            truth
                .pose_at(t_us as f64 / 1e6)
                .map(|p| p.compose(&t_body_cam))
        };
        for w in times.windows(2) {
            // A camera silent for more than a minute (a stop, drops) has lost track: no
            // measurement spans the gap (the Measurement format's longest interval).
            if w[1] - w[0] > aftvo_core::measurement::MAX_INTERVAL_US {
                continue;
            }
            let (Some(a), Some(b)) = (pose_cam(w[0]), pose_cam(w[1])) else {
                continue;
            };
            let rel = a.relative_to(&b).to_vec6();
            let dt = (w[1] - w[0]) as f64 / 1e6;
            let speed = (b.translation - a.translation).norm() / dt;
            let truth6 = [rel[0], rel[1], rel[2], rel[3], rel[4], rel[5]];
            measurements.push(measure(
                model,
                &mut noise,
                &mut crng,
                &cam.name,
                cam.noise_factor,
                condition,
                speed,
                w[0],
                w[1],
                truth6,
            ));
        }
        cameras.push(CameraFrames {
            name: cam.name.clone(),
            times,
            failures: noise.failures,
        });
    }
    sort_measurements(&mut measurements);
    Sequence {
        truth,
        measurements,
        cameras,
    }
}
