//! The single-camera baseline: one camera's measurements taken into the body frame,
//! dead-reckoned, and read at the query times.

use aftvo_core::Trajectory;
use aftvo_core::geometry::Pose;
use aftvo_core::measurement::{Measurement, dead_reckon};

/// Dead-reckons `camera` (with extrinsics `t_body_cam`) and reads it at the query times (SE(3)
/// interpolation between its frames); queries outside its frames are left out, and the first
/// pose read is the identity. `None` when the camera has no measurement.
pub fn single_camera(
    measurements: &[Measurement],
    camera: &str,
    t_body_cam: &Pose,
    queries_us: &[i64],
) -> Option<Trajectory> {
    let dr = dead_reckon(measurements, camera, t_body_cam)?;
    let (t, p): (Vec<f64>, Vec<Pose>) = queries_us
        .iter()
        .map(|&q| q as f64 / 1e6)
        .filter_map(|t| dr.pose_at(t).map(|p| (t, p)))
        .unzip();
    let mut out = Trajectory::from_stamped(camera, t, p);
    out.rebase_to_first();
    Some(out)
}
