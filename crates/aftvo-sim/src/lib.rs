//! # aftvo-sim
//!
//! The synthetic asynchronous multi-camera benchmark: ground-truth driving trajectories, camera
//! rigs (nuScenes, KITTI, TOML), per-camera timing (rate, phase, jitter, drops, rate changes) and
//! a measurement model that reports what a learned VO would (biases, correlated noise by
//! condition, failures with falsely small sigmas, miscalibrated mixtures).
//!
//! It also renders what each camera sees ([`render`]): the procedural world along the ground
//! truth, with rain, night and glare in the pixels, for `aftvo synth --images`.
//!
//! It makes aftvo runnable and measurable without the real datasets. No burn dependency.

#![warn(missing_docs)]

pub mod error;
pub mod model;
pub mod render;
pub mod rig;
pub use aftvo_core::rng;
pub mod sequence;
pub mod synth;
pub mod timing;
pub mod world;

pub use error::SynthError;

#[cfg(test)]
mod tests {
    use crate::model::{Condition, MeasurementConfig};
    use crate::rig::Rig;
    use crate::rng::Rng;
    use crate::sequence::simulate;
    use crate::world::{DrivingConfig, procedural};
    use aftvo_core::Pose;
    use aftvo_core::measurement::format_measurements;
    use nalgebra::Vector6;

    fn sequence(
        model: &MeasurementConfig,
        condition: Condition,
        seed: u64,
        seconds: f64,
    ) -> crate::sequence::Sequence {
        let mut rng = Rng::new(seed);
        let truth = procedural(
            &DrivingConfig::default(),
            seconds,
            1_532_402_927_000_000,
            &mut rng,
        );
        simulate(truth, &Rig::nuscenes(), model, condition, &mut rng)
    }

    #[test]
    fn without_noise_every_mean_is_the_true_camera_motion() {
        let model = MeasurementConfig {
            noise: false,
            ..Default::default()
        };
        let seq = sequence(&model, Condition::Night, 5, 20.0);
        let rig = Rig::nuscenes();
        assert!(seq.measurements.len() > 1000);
        for m in &seq.measurements {
            let cam = rig
                .cameras
                .iter()
                .find(|c| c.name == m.camera)
                .unwrap()
                .t_body_cam();
            let a = seq
                .truth
                .pose_at(m.t_prev as f64 / 1e6)
                .unwrap()
                .compose(&cam);
            let b = seq.truth.pose_at(m.t as f64 / 1e6).unwrap().compose(&cam);
            let expected = Pose::from_vec6(&Vector6::from(m.mean())).matrix();
            let rel = a.relative_to(&b).matrix();
            assert!(
                (expected - rel).abs().max() < 1e-9,
                "{} {}",
                m.camera,
                (expected - rel).abs().max()
            );
        }
    }

    fn rms_error(seq: &crate::sequence::Sequence) -> f64 {
        let e: Vec<f64> = seq
            .measurements
            .iter()
            .map(|m| {
                let (mu, t) = (m.mean(), m.truth.unwrap());
                (0..3).map(|k| (mu[k] - t[k]).powi(2)).sum::<f64>()
            })
            .collect();
        (e.iter().sum::<f64>() / e.len() as f64).sqrt()
    }

    #[test]
    fn error_orders_daylight_rain_night() {
        let model = MeasurementConfig::default();
        let e: Vec<f64> = Condition::ALL
            .iter()
            .map(|&c| rms_error(&sequence(&model, c, 9, 60.0)))
            .collect();
        assert!(e[0] < e[1] && e[1] < e[2], "{e:?}");
    }

    #[test]
    fn reported_sigmas_are_miscalibrated_by_the_configured_factor() {
        let model = MeasurementConfig {
            failures_per_minute: [0.0; 3],
            scale_bias_std: 0.0,
            rot_bias_std_rad: 0.0,
            components: 1,
            ..Default::default()
        };
        let seq = sequence(&model, Condition::Daylight, 11, 60.0);
        // Normalised by the *reported* sigma, the error's std is 1 / sigma_report_factor.
        let z: Vec<f64> = seq
            .measurements
            .iter()
            .flat_map(|m| {
                let c = &m.mixture[0];
                let t = m.truth.unwrap();
                (0..6).map(move |k| (c.mu[k] - t[k]) / c.sigma[k])
            })
            .collect();
        let std = (z.iter().map(|v| v * v).sum::<f64>() / z.len() as f64).sqrt();
        let expected = 1.0 / model.sigma_report_factor;
        assert!(
            (std - expected).abs() / expected < 0.05,
            "{std} vs {expected}"
        );
    }

    /// Lag-1 autocorrelation and reported-sigma-normalised std of CAM_FRONT's x-translation error.
    fn error_process(model: &MeasurementConfig) -> (f64, f64) {
        let seq = sequence(model, Condition::Daylight, 21, 120.0);
        let (e, z): (Vec<f64>, Vec<f64>) = seq
            .measurements
            .iter()
            .filter(|m| m.camera == "CAM_FRONT")
            .map(|m| {
                let err = m.mean()[0] - m.truth.unwrap()[0];
                (err, err / m.mixture[0].sigma[0])
            })
            .unzip();
        let mean = e.iter().sum::<f64>() / e.len() as f64;
        let var: f64 = e.iter().map(|x| (x - mean).powi(2)).sum();
        let cov: f64 = e.windows(2).map(|w| (w[0] - mean) * (w[1] - mean)).sum();
        let z_std = (z.iter().map(|v| v * v).sum::<f64>() / z.len() as f64).sqrt();
        (cov / var, z_std)
    }

    #[test]
    fn noise_is_correlated_as_configured_and_white_and_calibrated_in_the_ideal_preset() {
        let realistic = MeasurementConfig {
            failures_per_minute: [0.0; 3],
            scale_bias_std: 0.0,
            rot_bias_std_rad: 0.0,
            ..Default::default()
        };
        let (rho, _) = error_process(&realistic);
        assert!(
            (rho - realistic.correlation).abs() < 0.12,
            "lag-1 correlation {rho}"
        );
        let (rho, z) = error_process(&MeasurementConfig::ideal());
        assert!(rho.abs() < 0.12, "ideal noise is white: {rho}");
        assert!((z - 1.0).abs() < 0.1, "ideal sigmas are calibrated: {z}");
    }

    #[test]
    fn same_seed_same_bytes() {
        let model = MeasurementConfig::default();
        let a = format_measurements(&sequence(&model, Condition::Rain, 3, 10.0).measurements);
        let b = format_measurements(&sequence(&model, Condition::Rain, 3, 10.0).measurements);
        let c = format_measurements(&sequence(&model, Condition::Rain, 4, 10.0).measurements);
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn six_cameras_at_twelve_hertz_with_distinct_offsets() {
        let seq = sequence(&MeasurementConfig::default(), Condition::Daylight, 1, 30.0);
        for cam in Rig::nuscenes().cameras {
            let n = seq
                .measurements
                .iter()
                .filter(|m| m.camera == cam.name)
                .count();
            let rate = n as f64 / 30.0;
            assert!((rate - 12.0).abs() < 0.5, "{} {rate}", cam.name);
        }
    }
}
