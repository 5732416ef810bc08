//! The AFT's prior: the classical fusion the decoder starts from and corrects, the per-camera
//! calibration that tells sources apart, and an untrained model that is exactly its prior.

use aftvo_core::Trajectory;
use aftvo_core::dataset::CameraMeta;
use aftvo_core::geometry::{Pose, se3_exp};
use aftvo_core::measurement::{Component, Measurement};
use aftvo_core::rng::Rng;
use aftvo_nn::batch::batch;
use aftvo_nn::config::{AftConfig, Prior};
use aftvo_nn::features::{Calibration, CameraSet, FeatureNorm, SequenceFeatures};
use burn::tensor::Device;
use nalgebra::Vector6;

/// Constant body twist: 10 m/s forward, turning at 0.1 rad/s.
fn twist() -> Vector6<f64> {
    Vector6::new(10.0, 0.0, 0.0, 0.0, 0.0, 0.1)
}

fn pose_at(t_us: i64) -> Pose {
    se3_exp(&(twist() * (t_us as f64 / 1e6)))
}

/// Ground truth at 10 Hz over `seconds`.
fn gt(seconds: f64) -> Trajectory {
    let n = (seconds * 10.0) as i64;
    Trajectory::from_stamped(
        "gt",
        (0..=n).map(|k| k as f64 * 0.1).collect(),
        (0..=n).map(|k| pose_at(k * 100_000)).collect(),
    )
}

/// A camera at the body origin at `hz` from `phase_us`, its motions perturbed by `noise` × the
/// sigma it reports (0.02 m, 0.001 rad).
fn camera(
    name: &str,
    hz: f64,
    phase_us: i64,
    seconds: f64,
    noise: f64,
    seed: u64,
) -> Vec<Measurement> {
    let mut rng = Rng::new(seed);
    let period = (1e6 / hz) as i64;
    let sigma = [0.02, 0.02, 0.02, 0.001, 0.001, 0.001];
    let mut out = Vec::new();
    let mut t = phase_us;
    while t + period <= (seconds * 1e6) as i64 {
        let rel = pose_at(t).relative_to(&pose_at(t + period)).to_vec6();
        out.push(Measurement {
            camera: name.into(),
            t_prev: t,
            t: t + period,
            mixture: vec![Component {
                w: 1.0,
                mu: std::array::from_fn(|d| rel[d] + noise * sigma[d] * rng.normal()),
                sigma,
            }],
            truth: None,
        });
        t += period;
    }
    out
}

fn rig(names: &[&str]) -> CameraSet {
    CameraSet {
        cameras: names
            .iter()
            .enumerate()
            .map(|(i, n)| CameraMeta::new(n, i as u16, &Pose::identity(), 12.0))
            .collect(),
    }
}

fn sorted(mut ms: Vec<Measurement>) -> Vec<Measurement> {
    ms.sort_by_key(|m| m.t);
    ms
}

#[test]
fn calibration_finds_the_source_that_understates_its_noise() {
    let mut ms = camera("A", 12.0, 0, 60.0, 1.0, 1);
    ms.extend(camera("B", 12.0, 40_000, 60.0, 3.0, 2));
    let ms = sorted(ms);
    let cameras = rig(&["A", "B"]);
    let cfg = AftConfig::default();
    let raw = SequenceFeatures::new(&ms, &cameras, &Calibration::identity(2), &cfg);
    let g = gt(60.0);
    let cal = Calibration::fit([(&raw, &g)], 2);
    for d in 0..6 {
        let (a, b) = (cal.variance_scale[0][d], cal.variance_scale[1][d]);
        assert!(
            (a - 1.0).abs() < 0.3,
            "A reports its noise: factor {a} (dim {d})"
        );
        assert!(
            (b / 9.0 - 1.0).abs() < 0.3,
            "B's noise is 3× its sigma: factor {b} (dim {d})"
        );
    }
    // Constant twist: the fitted process noise is (nearly) zero.
    let (ql, qa) = cal.process_noise.expect("fitted");
    assert!(ql < 1e-3 && qa < 1e-5, "{ql} {qa}");
    // Calibrated features carry B's larger sigma (ln 3 more in every ln sigma).
    let f = SequenceFeatures::new(&ms, &cameras, &cal, &cfg);
    let (ia, ib) = (
        f.camera.iter().position(|&c| c == 0).unwrap(),
        f.camera.iter().position(|&c| c == 1).unwrap(),
    );
    let x = cfg.model.components;
    let ln_a = f.features[ia][7 * x];
    let ln_b = f.features[ib][7 * x];
    assert!(
        ((ln_b - ln_a) as f64 - 3f64.ln()).abs() < 0.2,
        "{ln_a} {ln_b}"
    );
}

#[test]
fn both_priors_recover_noiseless_motion_at_asynchronous_queries() {
    let mut ms = camera("A", 12.0, 0, 10.0, 0.0, 1);
    ms.extend(camera("B", 15.0, 25_000, 10.0, 0.0, 2));
    let ms = sorted(ms);
    let cameras = rig(&["A", "B"]);
    let queries: Vec<i64> = (0..18).map(|k| 2_030_000 + k * 100_000).collect();
    for prior in [Prior::Smoother, Prior::InverseVariance] {
        let mut cfg = AftConfig::default();
        cfg.model.prior = prior;
        let mut cal = Calibration::identity(2);
        cal.process_noise = Some((1.0, 0.01));
        let f = SequenceFeatures::new(&ms, &cameras, &cal, &cfg);
        let w = f.window(
            2_000_000,
            4_000_000,
            queries.clone(),
            None,
            &FeatureNorm::identity(cfg.feature_dim()),
        );
        assert_eq!(w.prior.len(), queries.len() - 1);
        for (s, p) in w.prior.iter().enumerate() {
            let truth = pose_at(queries[s])
                .relative_to(&pose_at(queries[s + 1]))
                .to_vec6();
            for d in 0..6 {
                assert!(
                    (p[d] as f64 - truth[d]).abs() < 2e-3 * truth[d].abs().max(1e-3) + 1e-6,
                    "{prior:?} step {s} dim {d}: {} vs {}",
                    p[d],
                    truth[d]
                );
            }
        }
    }
}

#[test]
fn an_untrained_model_is_its_prior_and_training_moves_it() {
    let mut ms = camera("A", 12.0, 0, 10.0, 1.0, 1);
    ms.extend(camera("B", 15.0, 25_000, 10.0, 1.0, 2));
    let ms = sorted(ms);
    let cameras = rig(&["A", "B"]);
    let mut cfg = AftConfig::default();
    cfg.model.d_model = 16;
    cfg.model.d_ff = 32;
    cfg.model.n_heads = 2;
    cfg.model.encoder_layers = 1;
    cfg.model.decoder_layers = 1;
    let f = SequenceFeatures::new(&ms, &cameras, &Calibration::identity(2), &cfg);
    let queries: Vec<i64> = (0..15).map(|k| 2_030_000 + k * 100_000).collect();
    let w = f.window(
        2_000_000,
        4_000_000,
        queries,
        None,
        &FeatureNorm::identity(cfg.feature_dim()),
    );
    let device = Device::flex();
    device.seed(3);
    let model = cfg.init(2, &device).with_target_norm(
        &[1.0, 0.0, 0.0, 0.0, 0.0, 0.01],
        &[0.2, 0.01, 0.01, 0.001, 0.001, 0.005],
    );
    let b = batch(std::slice::from_ref(&w), &cfg, 2, &device);
    let decoded: Vec<f32> = model.decode(&b, true).into_data().try_to_vec().unwrap();
    let forward: Vec<f32> = model.forward(&b).into_data().try_to_vec().unwrap();
    for (s, p) in w.prior.iter().enumerate() {
        for d in 0..6 {
            assert!((decoded[s * 6 + d] - p[d]).abs() < 1e-6, "step {s} dim {d}");
            assert!((forward[s * 6 + d] - p[d]).abs() < 1e-6, "step {s} dim {d}");
        }
    }
    // The paper's AFT has no prior: its untrained output is something else.
    let mut plain = cfg.clone();
    plain.model.prior = Prior::None;
    let m2 = plain.init(2, &device);
    assert!(m2.prior_embed.is_none() && model.prior_embed.is_some());
    let out: Vec<f32> = m2.decode(&b, true).into_data().try_to_vec().unwrap();
    assert!((0..6).any(|d| (out[d] - w.prior[0][d]).abs() > 1e-3));
}

#[test]
fn a_gated_smoother_prior_keeps_a_failing_camera_out() {
    // A and B report their motion; C, from 2.5 s to 3.5 s, reports half of it with its usual
    // small sigma (a failure burst, as the simulator's).
    let measurements = |fail: bool| {
        let mut ms = camera("A", 12.0, 0, 6.0, 1.0, 1);
        ms.extend(camera("B", 15.0, 25_000, 6.0, 1.0, 2));
        let mut c = camera("C", 10.0, 40_000, 6.0, 1.0, 3);
        if fail {
            for m in c
                .iter_mut()
                .filter(|m| m.t > 2_500_000 && m.t_prev < 3_500_000)
            {
                for d in 0..6 {
                    m.mixture[0].mu[d] *= 0.5;
                }
            }
        }
        ms.extend(c);
        sorted(ms)
    };
    let cameras = rig(&["A", "B", "C"]);
    let queries: Vec<i64> = (0..20).map(|k| 2_000_000 + k * 100_000).collect();
    // The worst step's horizontal error of the smoother prior over the window.
    let worst = |gate: f64, fail: bool| {
        let mut cfg = AftConfig::default();
        cfg.model.prior_gate = gate;
        let mut cal = Calibration::identity(3);
        cal.process_noise = Some((1.0, 0.01));
        let f = SequenceFeatures::new(&measurements(fail), &cameras, &cal, &cfg);
        let w = f.window(
            1_500_000,
            4_500_000,
            queries.clone(),
            None,
            &FeatureNorm::identity(cfg.feature_dim()),
        );
        w.prior
            .iter()
            .enumerate()
            .map(|(s, p)| {
                let truth = pose_at(queries[s])
                    .relative_to(&pose_at(queries[s + 1]))
                    .to_vec6();
                ((p[0] as f64 - truth[0]).powi(2) + (p[1] as f64 - truth[1]).powi(2)).sqrt()
            })
            .fold(0.0f64, f64::max)
    };
    let (clean, open, gated) = (worst(0.0, false), worst(0.0, true), worst(22.5, true));
    eprintln!(
        "worst prior step error: no failure {clean:.4} m; failure ungated {open:.4} m, gated {gated:.4} m"
    );
    assert!(open > 4.0 * clean, "the failure biases the ungated prior");
    assert!(gated < 1.5 * clean, "the gate keeps it out");
    // Consistent measurements pass the gate: without a failure it changes nothing.
    assert!((worst(22.5, false) - clean).abs() < 0.2 * clean);
    let mut bad = AftConfig::default();
    bad.model.prior_gate = -1.0;
    assert!(bad.validate().unwrap_err().contains("model.prior_gate"));
}
