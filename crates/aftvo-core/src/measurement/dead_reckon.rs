//! Dead reckoning of one camera's measurements in the body frame.

use super::Measurement;
use crate::Trajectory;
use crate::geometry::Pose;

/// Dead reckoning of one camera: its measurements' mixture means, moved into the body frame
/// (`T_bc · M · T_bc⁻¹`) and composed from the identity at its first frame. Stamps are the
/// camera's frame times; a gap (a `t_prev` that is not the previous `t`) is bridged as if the
/// motion had continued (the dead-reckoned pose is carried across it).
pub fn dead_reckon(
    measurements: &[Measurement],
    camera: &str,
    t_body_cam: &Pose,
) -> Option<Trajectory> {
    let ms: Vec<&Measurement> = measurements.iter().filter(|m| m.camera == camera).collect();
    let first = ms.first()?;
    let mut stamps = vec![first.t_prev as f64 / 1e6];
    let mut poses = vec![Pose::identity()];
    for m in ms {
        let body = m.body_motion(t_body_cam);
        let last = poses[poses.len() - 1];
        if (m.t as f64 / 1e6) > stamps[stamps.len() - 1] {
            stamps.push(m.t as f64 / 1e6);
            poses.push(last.compose(&body));
        }
    }
    Some(Trajectory::from_stamped(camera, stamps, poses))
}

#[cfg(test)]
mod dead_reckon_tests {
    use super::*;
    use crate::geometry::so3_exp;
    use crate::measurement::Component;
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
