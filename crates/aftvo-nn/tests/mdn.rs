//! MDN-VO: the PyTorch FlowNetS import (against the encoder's output in PyTorch), the NLL
//! (stable log-sum-exp, the closed form of one Gaussian), inference (streaming = batch, context
//! windows = carried state where they coincide), and training end to end on rendered images
//! (runs, resumes to the same losses, writes Measurements a fusion can read).

use aftvo_core::dataset::{Dataset, Split};
use aftvo_nn::mdn::MdnConfig;
use aftvo_nn::mdn::data::load_streams;
use aftvo_nn::mdn::import::load_flownets;
use aftvo_nn::mdn::model::{FlowNetS, MixtureOut, logsumexp3, mean_sq_error, mixture_mean, nll};
use aftvo_nn::mdn::predict::{MdnStream, predict_stream, spearman};
use aftvo_nn::mdn::train::{MdnRun, train_mdn};
use aftvo_sim::render::ImageOptions;
use aftvo_sim::synth::{Preset, SynthOptions, generate};
use burn::tensor::{Device, Tensor, TensorData};
use std::path::{Path, PathBuf};

/// Held by every test that draws from the flex device's random numbers (a network's initial
/// weights among them): the device's generator is the process's, shared by the tests' threads,
/// and a draw between another test's `seed` and its network's first use changed that network
/// (seen once in CI: `micro_batches_take_the_whole_batchs_step` 0.31 off).
static RNG_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn lock() -> std::sync::MutexGuard<'static, ()> {
    RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data")
}

fn floats<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn fixture_cfg(bn: bool) -> MdnConfig {
    let mut c = MdnConfig::small();
    c.model.width = 1.0 / 32.0;
    c.model.batch_norm = bn;
    c
}

/// The fixed input of `scripts/flownets_fixture.py`.
fn fixture_input(dev: &Device) -> Tensor<4> {
    let (h, w) = (40usize, 56usize);
    let v: Vec<f32> = (0..6 * h * w)
        .map(|i| ((i as f32) * 0.37).sin() * 0.5)
        .collect();
    Tensor::from_data(TensorData::new(v, [1, 6, h, w]), dev)
}

#[test]
fn pytorch_flownets_checkpoints_load_and_match_pytorch_outputs() {
    let _g = lock();
    let doc: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(data_dir().join("flownets_tiny.json")).unwrap(),
    )
    .unwrap();
    let dev = Device::flex();
    for (name, bn) in [
        ("flownets_tiny.pth.tar", false),
        ("flownets_bn_tiny.pth.tar", true),
    ] {
        let cfg = fixture_cfg(bn);
        let enc = load_flownets(FlowNetS::new(&cfg, &dev), &data_dir().join(name))
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let out = floats(enc.forward(fixture_input(&dev)));
        let expected: Vec<f32> = doc[name]["output"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() as f32)
            .collect();
        assert_eq!(out.len(), expected.len(), "{name}");
        let worst = out
            .iter()
            .zip(&expected)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst <= 1e-4, "{name}: max |burn − torch| = {worst}");
        // A random encoder is far from it: the comparison can fail.
        let fresh = floats(FlowNetS::new(&cfg, &dev).forward(fixture_input(&dev)));
        assert!(
            fresh
                .iter()
                .zip(&expected)
                .any(|(a, b)| (a - b).abs() > 1e-3)
        );
    }
}

#[test]
fn a_mismatched_checkpoint_is_an_error_that_names_the_key() {
    let _g = lock();
    let dev = Device::flex();
    // Width ×1/16 against a ×1/32 checkpoint: shapes differ.
    let mut wide = fixture_cfg(false);
    wide.model.width = 1.0 / 16.0;
    let e = load_flownets(
        FlowNetS::new(&wide, &dev),
        &data_dir().join("flownets_tiny.pth.tar"),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("conv") && e.contains("flownets_tiny.pth.tar"),
        "{e}"
    );
    // A batch-norm encoder from a checkpoint without batch norm: its keys are missing.
    let e = load_flownets(
        FlowNetS::new(&fixture_cfg(true), &dev),
        &data_dir().join("flownets_tiny.pth.tar"),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("missing conv") && e.contains(".1."), "{e}");
    let e = load_flownets(
        FlowNetS::new(&fixture_cfg(false), &dev),
        Path::new("/nonexistent.pth"),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("no such file"), "{e}");
}

#[test]
fn logsumexp_is_stable_and_nll_is_the_gaussian_closed_form() {
    let dev = Device::flex();
    let a = Tensor::<3>::from_data(
        TensorData::new(vec![1000.0f32, 999.0, -1000.0], [1, 1, 3]),
        &dev,
    );
    let v = floats(logsumexp3(a))[0];
    let expected = 1000.0 + (1.0f64 + (-1.0f64).exp()).ln();
    assert!((v as f64 - expected).abs() < 1e-3, "{v} vs {expected}");
    let a = Tensor::<3>::from_data(TensorData::new(vec![-1e4f32, -1e4 - 2.0], [1, 1, 2]), &dev);
    let v = floats(logsumexp3(a))[0] as f64;
    assert!(
        (v - (-1e4 + (1.0f64 + (-2.0f64).exp()).ln())).abs() < 1e-2,
        "{v}"
    );

    // One component: NLL = Σ ln σ + ½ Σ z² + 3 ln 2π.
    let mu = [0.1f32, -0.2, 0.3, 0.0, 0.5, -1.0];
    let sigma = [0.5f32, 1.0, 2.0, 0.1, 0.3, 1.5];
    let y = [0.0f32, 0.1, -0.4, 0.05, 0.2, -1.2];
    let mix = MixtureOut {
        log_w: Tensor::zeros([1, 1, 1], &dev),
        mu: Tensor::from_data(TensorData::new(mu.to_vec(), [1, 1, 1, 6]), &dev),
        sigma: Tensor::from_data(TensorData::new(sigma.to_vec(), [1, 1, 1, 6]), &dev),
    };
    let got = floats(nll(
        &mix,
        Tensor::from_data(TensorData::new(y.to_vec(), [1, 1, 6]), &dev),
    ))[0] as f64;
    let want: f64 = (0..6)
        .map(|d| {
            let z = (y[d] - mu[d]) as f64 / sigma[d] as f64;
            (sigma[d] as f64).ln() + 0.5 * z * z
        })
        .sum::<f64>()
        + 3.0 * (2.0 * std::f64::consts::PI).ln();
    assert!((got - want).abs() < 1e-4, "{got} vs {want}");
    // Two identical components with weights ½: the same likelihood.
    let two = MixtureOut {
        log_w: Tensor::from_data(TensorData::new(vec![0.5f32.ln(); 2], [1, 1, 2]), &dev),
        mu: Tensor::from_data(TensorData::new([mu, mu].concat(), [1, 1, 2, 6]), &dev),
        sigma: Tensor::from_data(TensorData::new([sigma, sigma].concat(), [1, 1, 2, 6]), &dev),
    };
    let got2 = floats(nll(
        &two,
        Tensor::from_data(TensorData::new(y.to_vec(), [1, 1, 6]), &dev),
    ))[0] as f64;
    assert!((got2 - want).abs() < 1e-4, "{got2} vs {want}");
    // Far outliers stay finite (the log-sum-exp takes the largest term out).
    let far = floats(nll(
        &mix,
        Tensor::from_data(TensorData::new(vec![1e3f32; 6], [1, 1, 6]), &dev),
    ))[0];
    assert!(far.is_finite() && far > 1e5, "{far}");
}

#[test]
fn the_mixture_mean_and_its_squared_error() {
    let dev = Device::flex();
    // Two components with weights 0.25 and 0.75, two pairs.
    let a = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0];
    let b = [-1.0f32, 0.0, 1.0, 0.0, -2.0, 2.0];
    let mix = MixtureOut {
        log_w: Tensor::from_data(
            TensorData::new(
                vec![0.25f32.ln(), 0.75f32.ln(), 0.75f32.ln(), 0.25f32.ln()],
                [1, 2, 2],
            ),
            &dev,
        ),
        mu: Tensor::from_data(TensorData::new([a, b, a, b].concat(), [1, 2, 2, 6]), &dev),
        sigma: Tensor::ones([1, 2, 2, 6], &dev),
    };
    let m = floats(mixture_mean(&mix));
    for d in 0..6 {
        assert!((m[d] - (0.25 * a[d] + 0.75 * b[d])).abs() < 1e-5, "{m:?}");
        assert!(
            (m[6 + d] - (0.75 * a[d] + 0.25 * b[d])).abs() < 1e-5,
            "{m:?}"
        );
    }
    let y = [
        0.5f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    ];
    let e = floats(mean_sq_error(
        &mix,
        Tensor::from_data(TensorData::new(y.to_vec(), [1, 2, 6]), &dev),
    ));
    for p in 0..2 {
        let want: f32 = (0..6).map(|d| (m[6 * p + d] - y[6 * p + d]).powi(2)).sum();
        assert!((e[p] - want).abs() < 1e-4 * (1.0 + want), "{e:?} vs {want}");
    }
}

#[test]
fn spearman_ranks() {
    assert!((spearman(&[1.0, 2.0, 3.0, 4.0], &[10.0, 20.0, 25.0, 100.0]) - 1.0).abs() < 1e-12);
    assert!((spearman(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]) + 1.0).abs() < 1e-12);
    assert!(spearman(&[1.0, 2.0], &[1.0, 2.0]).is_nan());
}

/// A rendered dataset of 3 sequences × 3 s at 64 × 36 (train, val, test).
fn rendered(dir: &Path) {
    render_set(dir, false);
}

/// Three 3 s sequences rendered at 64 × 36 (with each frame's depth when `depth`).
fn render_set(dir: &Path, depth: bool) {
    let mut o = SynthOptions::new(Preset::Nuscenes, 3, 3.0, 5);
    o.split = [0.34, 0.33, 0.33];
    o.images = Some(ImageOptions {
        width: 64,
        height: 36,
    });
    o.depth = depth;
    generate(&o, dir, &|| ()).unwrap();
}

fn tiny_cfg() -> MdnConfig {
    let mut c = MdnConfig::small();
    c.model.width = 1.0 / 16.0;
    c.model.input = [64, 36];
    c.model.lstm_hidden = 16;
    c.model.components = 2;
    c.model.dropout = 0.0;
    c.train.epochs = 2;
    c.train.batch_size = 4;
    c.train.clip_len = 3;
    c.train.clips_per_epoch = 8;
    c.train.cameras = vec!["CAM_FRONT".into(), "CAM_BACK".into()];
    c
}

#[test]
fn training_runs_resumes_identically_and_predicts_measurements() {
    let _g = lock();
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    rendered(&data);
    let dev = Device::flex();
    let mut cfg = tiny_cfg();
    // Validation after every second epoch and after the last: here the second only.
    cfg.train.validate_every = 2;
    let full = MdnRun::new(tmp.path().join("full"));
    let a = train_mdn(&data, &cfg, &full, false, None, &dev, &mut |_| ()).unwrap();
    assert_eq!(a.history.len(), 2);
    assert!(a.history.iter().all(|r| r.train_nll.is_finite()));
    assert_eq!(a.history[0].val_nll, None);
    assert!(a.history[1].val_nll.is_some_and(f64::is_finite));
    assert_eq!(a.best_val, a.history[1].val_nll.unwrap());
    let csv = std::fs::read_to_string(full.run.metrics_path()).unwrap();
    assert_eq!(
        csv.lines().nth(1).unwrap().split(',').nth(2),
        Some(""),
        "{csv}"
    );
    assert_eq!(a.cameras, vec!["CAM_FRONT".to_string(), "CAM_BACK".into()]);
    // A second run in the same folder is refused; one epoch then --resume gives the same losses.
    assert!(train_mdn(&data, &cfg, &full, false, None, &dev, &mut |_| ()).is_err());
    let part = MdnRun::new(tmp.path().join("part"));
    let mut one = cfg.clone();
    one.train.epochs = 1;
    train_mdn(&data, &one, &part, false, None, &dev, &mut |_| ()).unwrap();
    let b = train_mdn(&data, &cfg, &part, true, None, &dev, &mut |_| ()).unwrap();
    for (x, y) in a.history.iter().zip(&b.history) {
        let rel = |p: f64, q: f64| (p - q).abs() / p.abs().max(1e-9);
        assert!(rel(x.train_nll, y.train_nll) < 1e-5, "{x:?} vs {y:?}");
        // The shorter run validated its last epoch, the 1st, which the full run skips.
        if let (Some(p), Some(q)) = (x.val_nll, y.val_nll) {
            assert!(rel(p, q) < 1e-5, "{x:?} vs {y:?}");
        }
    }

    // Prediction: every valid pair of each stream, Measurements that pass the format's checks.
    let (model, cfg, state) = full.load_best(&dev).unwrap();
    let ds = Dataset::open(&data).unwrap();
    let streams = load_streams(&ds, Some(Split::Test), &state.cameras, &cfg, true).unwrap();
    assert_eq!(streams.len(), 2);
    // A camera the run did not train on is refused by name.
    let other = load_streams(
        &ds,
        Some(Split::Test),
        &["CAM_FRONT_LEFT".into()],
        &cfg,
        true,
    )
    .unwrap();
    let e = predict_stream(&model, &other[0], &cfg, &dev)
        .unwrap_err()
        .to_string();
    assert!(e.contains("CAM_FRONT_LEFT"), "{e}");
    for s in &streams {
        let preds = predict_stream(&model, s, &cfg, &dev).unwrap();
        assert_eq!(preds.len(), s.pairs());
        for p in &preds {
            let m = &p.measurement;
            assert_eq!(m.camera, s.camera);
            assert!(m.truth.is_none());
            let text = aftvo_core::measurement::format_measurements(std::slice::from_ref(m));
            let back = aftvo_core::measurement::parse_measurements(&text, Path::new("x")).unwrap();
            assert_eq!(back.len(), 1);
            assert!(p.nll.unwrap().is_finite());
        }
        // Streaming, one frame at a time, gives the batch's measurements.
        let mut st = MdnStream::new(&model, &cfg, &s.camera, &dev).unwrap();
        let mut streamed = Vec::new();
        for (t, px) in s.t_us.iter().zip(&s.pixels) {
            streamed.extend(st.push(*t, px.clone()).unwrap());
        }
        assert_eq!(streamed.len(), preds.len());
        for (x, p) in streamed.iter().zip(&preds) {
            assert_eq!((x.t_prev, x.t), (p.measurement.t_prev, p.measurement.t));
            for (c, d) in x.mixture.iter().zip(&p.measurement.mixture) {
                for k in 0..6 {
                    assert!((c.mu[k] - d.mu[k]).abs() <= 1e-4 * (1.0 + d.mu[k].abs()));
                    assert!((c.sigma[k] - d.sigma[k]).abs() <= 1e-4 * (1.0 + d.sigma[k]));
                }
            }
        }
        // A context window as long as the stream is the carried state; a shorter one differs
        // after its length and agrees before.
        let mut ctx = cfg.clone();
        ctx.model.context = 4;
        let windowed = predict_stream(&model, s, &ctx, &dev).unwrap();
        let mut st = MdnStream::new(&model, &ctx, &s.camera, &dev).unwrap();
        let mut streamed = Vec::new();
        for (t, px) in s.t_us.iter().zip(&s.pixels) {
            streamed.extend(st.push(*t, px.clone()).unwrap());
        }
        for (i, (w, p)) in windowed.iter().zip(&preds).enumerate() {
            let same =
                (w.measurement.mixture[0].mu[2] - p.measurement.mixture[0].mu[2]).abs() < 1e-5;
            if i < 4 {
                assert!(same, "pair {i}");
            }
            let x = &streamed[i];
            assert!((x.mixture[0].mu[2] - w.measurement.mixture[0].mu[2]).abs() < 1e-4);
        }
        assert!(windowed.iter().zip(&preds).skip(4).any(|(w, p)| {
            (w.measurement.mixture[0].mu[2] - p.measurement.mixture[0].mu[2]).abs() > 1e-6
        }));
    }
}

#[test]
fn the_model_fits_the_motion_of_its_training_frames() {
    // On one camera's rendered frames a tiny MDN-VO must beat one Gaussian with the training
    // targets' spread on its own training data: the pixels carry the motion.
    let _g = lock();
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    rendered(&data);
    let dev = Device::flex();
    let mut cfg = tiny_cfg();
    cfg.train.cameras = vec!["CAM_FRONT".into()];
    cfg.train.epochs = 12;
    cfg.train.clips_per_epoch = 16;
    cfg.train.lr = 2e-3;
    cfg.train.photometric = 0.0;
    cfg.train.flip = 0.0;
    let run = MdnRun::new(tmp.path().join("run"));
    let s = train_mdn(&data, &cfg, &run, false, None, &dev, &mut |_| ()).unwrap();
    let gaussian = 3.0 + 3.0 * (2.0 * std::f64::consts::PI).ln();
    let last = s.history.last().unwrap().train_nll;
    assert!(
        last < gaussian - 1.0,
        "training NLL {last:.3} vs one Gaussian's {gaussian:.3}: {:?}",
        s.history
    );
}

#[test]
fn the_camera_code_tells_cameras_apart_and_unknown_cameras_are_named() {
    let _g = lock();
    use aftvo_nn::mdn::model::{CameraCode, MdnVo};
    let dev = Device::flex();
    dev.seed(3);
    let mut cfg = tiny_cfg();
    cfg.model.input = [64, 64];
    let cams = vec!["CAM_FRONT".to_string(), "CAM_BACK".to_string()];
    let model = MdnVo::new(&cfg, &dev).with_cameras(&cams).unwrap();
    let pairs = || {
        let v: Vec<f32> = (0..2 * 6 * 64 * 64)
            .map(|i| ((i as f32) * 0.11).sin() * 0.4)
            .collect();
        Tensor::from_data(TensorData::new(v, [2, 6, 64, 64]), &dev)
    };
    let code = |c: &str, m: bool| model.camera_code(c, m).unwrap();
    assert_eq!(
        code("CAM_BACK", true),
        CameraCode {
            slot: 1,
            mirrored: true
        }
    );
    // The same pixels from two cameras (or mirrored) give different mixtures.
    let mu = |codes: &[CameraCode]| floats(model.forward(pairs(), codes, 1, None).mu);
    let front = mu(&[code("CAM_FRONT", false), code("CAM_FRONT", false)]);
    let mixed = mu(&[code("CAM_FRONT", false), code("CAM_BACK", false)]);
    let mirrored = mu(&[code("CAM_FRONT", false), code("CAM_FRONT", true)]);
    let half = front.len() / 2;
    assert_eq!(front[..half], mixed[..half]);
    assert!(
        front[half..]
            .iter()
            .zip(&mixed[half..])
            .any(|(a, b)| (a - b).abs() > 1e-4)
    );
    assert!(
        front[half..]
            .iter()
            .zip(&mirrored[half..])
            .any(|(a, b)| (a - b).abs() > 1e-4)
    );
    // A camera the network was not trained on is an error naming the ones it knows.
    let e = model
        .camera_code("CAM_FRONT_LEFT", false)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("CAM_FRONT_LEFT") && e.contains("CAM_FRONT, CAM_BACK"),
        "{e}"
    );
    // More cameras than slots is refused; a camera-agnostic network takes any camera.
    cfg.model.camera_code = 1;
    let e = MdnVo::new(&cfg, &dev)
        .with_cameras(&cams)
        .unwrap_err()
        .to_string();
    assert!(e.contains("model.camera_code"), "{e}");
    cfg.model.camera_code = 0;
    let agnostic = MdnVo::new(&cfg, &dev);
    assert!(agnostic.camera_code("ANY", false).is_ok());
}

#[test]
fn mirrored_motion_is_the_reflected_pose() {
    use aftvo_core::geometry::Pose;
    use nalgebra::{Matrix3, Vector3, Vector6};
    let m = Pose::new(
        Matrix3::from_diagonal(&Vector3::new(-1.0, 1.0, 1.0)),
        Vector3::zeros(),
    );
    let mut rng = aftvo_core::rng::Rng::new(4);
    for _ in 0..50 {
        let v: [f32; 6] =
            std::array::from_fn(|k| (if k < 3 { 1.0 } else { 0.2 }) * rng.normal() as f32);
        let p = Pose::from_vec6(&Vector6::from_iterator(v.iter().map(|&x| x as f64)));
        // M·P·M (M is its own inverse; the product of two reflections is a rotation).
        let q = m.compose(&p).compose(&m);
        let want = q.to_vec6();
        let got = aftvo_nn::mdn::data::mirror_motion(v);
        for k in 0..6 {
            assert!(
                (want[k] - got[k] as f64).abs() < 1e-5,
                "{v:?}: {want:?} vs {got:?}"
            );
        }
    }
}

#[test]
fn the_correlation_is_the_channel_mean_of_the_shifted_products() {
    use aftvo_nn::mdn::model::correlation;
    let dev = Device::flex();
    let (n, c, h, w, d) = (2usize, 3usize, 4usize, 5usize, 2usize);
    let a: Vec<f32> = (0..n * c * h * w)
        .map(|i| ((i as f32) * 0.71).sin())
        .collect();
    let b: Vec<f32> = (0..n * c * h * w)
        .map(|i| ((i as f32) * 0.37).cos())
        .collect();
    let ta = Tensor::<4>::from_data(TensorData::new(a.clone(), [n, c, h, w]), &dev);
    let tb = Tensor::<4>::from_data(TensorData::new(b.clone(), [n, c, h, w]), &dev);
    let out = correlation(ta, tb, d);
    let k = 2 * d + 1;
    assert_eq!(out.dims(), [n, k * k, h, w]);
    let out = floats(out);
    let at = |v: &[f32], i: usize, ch: usize, y: usize, x: usize| v[((i * c + ch) * h + y) * w + x];
    for i in 0..n {
        for dy in 0..k {
            for dx in 0..k {
                for y in 0..h {
                    for x in 0..w {
                        let (yy, xx) = (
                            y as i64 + dy as i64 - d as i64,
                            x as i64 + dx as i64 - d as i64,
                        );
                        let want = if yy < 0 || xx < 0 || yy >= h as i64 || xx >= w as i64 {
                            0.0
                        } else {
                            (0..c)
                                .map(|ch| {
                                    at(&a, i, ch, y, x) * at(&b, i, ch, yy as usize, xx as usize)
                                })
                                .sum::<f32>()
                                / c as f32
                        };
                        let got = out[((i * k * k + dy * k + dx) * h + y) * w + x];
                        assert!(
                            (got - want).abs() < 1e-6,
                            "({i}, {dy}, {dx}, {y}, {x}): {got} vs {want}"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn the_flow_of_the_rendered_depth_moves_each_pixel_where_the_next_frame_shows_it() {
    use aftvo_data::depth::{depth_path, pixel_flow, read_depth};
    let _g = lock();
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    render_set(&data, true);
    let ds = Dataset::open(&data).unwrap();
    let mut cfg = tiny_cfg();
    cfg.model.flow_head = true;
    let mut streams =
        load_streams(&ds, Some(Split::Train), &["CAM_FRONT".into()], &cfg, true).unwrap();
    let s = &streams[0];
    let k = ds
        .meta(&s.sequence)
        .unwrap()
        .camera("CAM_FRONT")
        .unwrap()
        .intrinsics
        .unwrap();
    let (w, h) = (k.width as usize, k.height as usize);
    let gray = |px: &[u8], u: usize, v: usize| {
        let o = 3 * (v * w + u);
        (px[o] as f64 + px[o + 1] as f64 + px[o + 2] as f64) / (3.0 * 255.0)
    };
    // Bilinear sample of a frame's gray level at (x, y), inside the image.
    let sample = |px: &[u8], x: f32, y: f32| {
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (ax, ay) = ((x - x0 as f32) as f64, (y - y0 as f32) as f64);
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        gray(px, x0, y0) * (1.0 - ax) * (1.0 - ay)
            + gray(px, x1, y0) * ax * (1.0 - ay)
            + gray(px, x0, y1) * (1.0 - ax) * ay
            + gray(px, x1, y1) * ax * ay
    };
    // Over the stream: the squared difference of each pixel to the next frame where its flow
    // says it went, against the same pixel of the next frame (no motion) and against where the
    // reversed flow points.
    let (mut warped, mut still, mut reversed, mut n) = (0.0, 0.0, 0.0, 0usize);
    for i in 0..s.pairs() {
        let Some(t) = s.targets[i] else { continue };
        let depth = read_depth(
            &depth_path(&ds.dir, &s.sequence, &s.camera, &s.images[i]),
            k.width,
            k.height,
            "test",
        )
        .unwrap();
        let flow = pixel_flow(&depth, &k, &t.map(f64::from));
        for v in 0..h {
            for u in 0..w {
                let Some(f) = flow[v * w + u] else { continue };
                let inside = |x: f32, y: f32| {
                    x >= 0.0 && y >= 0.0 && x <= (w - 1) as f32 && y <= (h - 1) as f32
                };
                let (x, y) = (u as f32 + f[0], v as f32 + f[1]);
                let (xr, yr) = (u as f32 - f[0], v as f32 - f[1]);
                if !inside(x, y) || !inside(xr, yr) {
                    continue;
                }
                let a = gray(&s.pixels[i], u, v);
                warped += (a - sample(&s.pixels[i + 1], x, y)).powi(2);
                reversed += (a - sample(&s.pixels[i + 1], xr, yr)).powi(2);
                still += (a - gray(&s.pixels[i + 1], u, v)).powi(2);
                n += 1;
            }
        }
    }
    assert!(n > 1000, "{n} pixels compared");
    assert!(
        warped < 0.9 * still && warped < 0.8 * reversed,
        "squared difference along the flow {:.3e} vs without motion {:.3e}, reversed {:.3e}",
        warped / n as f64,
        still / n as f64,
        reversed / n as f64
    );
    // The cells the network is trained on: one flow per conv3_1 cell of every pair with a target.
    aftvo_nn::mdn::data::attach_flow(&ds, &mut streams, &cfg).unwrap();
    let [fw, fh] = cfg.flow_cells();
    let s = &streams[0];
    assert_eq!(s.flows.len(), s.pairs());
    let f = s.flows.iter().flatten().next().unwrap();
    assert_eq!((f.cols, f.rows, f.flow.len()), (fw, fh, fw * fh));
    // Forward motion: the bottom row of cells flows downwards.
    let bottom: f32 = f.flow[(fh - 1) * fw..].iter().map(|v| v[1]).sum();
    assert!(bottom > 0.0, "{:?}", f.flow);
}

#[test]
fn the_flow_head_trains_on_the_rendered_flow_and_needs_the_depth() {
    let _g = lock();
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    render_set(&data, true);
    let dev = Device::flex();
    let mut cfg = tiny_cfg();
    cfg.train.cameras = vec!["CAM_FRONT".into()];
    cfg.model.correlation = 2;
    cfg.model.flow_head = true;
    cfg.model.flow_feed = true;
    cfg.train.flow_weight = 10.0;
    cfg.train.epochs = 8;
    cfg.train.clips_per_epoch = 16;
    cfg.train.lr = 2e-3;
    let run = MdnRun::new(tmp.path().join("run"));
    let s = train_mdn(&data, &cfg, &run, false, None, &dev, &mut |_| ()).unwrap();
    let flow: Vec<f64> = s.history.iter().map(|r| r.train_flow.unwrap()).collect();
    assert!(flow.iter().all(|f| f.is_finite()), "{flow:?}");
    assert!(
        flow[flow.len() - 2..].iter().sum::<f64>() < 0.8 * flow[..2].iter().sum::<f64>(),
        "the flow loss falls: {flow:?}"
    );
    let csv = std::fs::read_to_string(run.run.metrics_path()).unwrap();
    assert!(
        csv.starts_with("epoch,train_nll,val_nll,seconds,pairs_per_s,train_flow\n"),
        "{csv}"
    );
    // The network predicts: its features hold the flow head's cells.
    let (model, cfg2, state) = run.load_best(&dev).unwrap();
    let ds = Dataset::open(&data).unwrap();
    let test = load_streams(&ds, Some(Split::Test), &state.cameras, &cfg2, true).unwrap();
    let preds = predict_stream(&model, &test[0], &cfg2, &dev).unwrap();
    assert_eq!(preds.len(), test[0].pairs());
    // FlowNetS weights do not fit a correlation network's conv1.
    let e = train_mdn(
        &data,
        &cfg,
        &MdnRun::new(tmp.path().join("init")),
        false,
        Some(&data_dir().join("flownets_bn_tiny.pth.tar")),
        &dev,
        &mut |_| (),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("model.correlation"), "{e}");
    // Without depth files: an error that says how to make them.
    let plain = tmp.path().join("plain");
    rendered(&plain);
    let e = train_mdn(
        &plain,
        &cfg,
        &MdnRun::new(tmp.path().join("nodepth")),
        false,
        None,
        &dev,
        &mut |_| (),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("--depth"), "{e}");
}

/// Random inputs of `b` clips of `l` pairs for `cfg`: pairs, targets, flow targets and a mask
/// that covers a different number of cells in every clip.
fn random_batch(
    cfg: &MdnConfig,
    b: usize,
    l: usize,
    seed: u64,
) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut rng = aftvo_core::rng::Rng::new(seed);
    let [w, h] = cfg.model.input;
    let [fw, fh] = cfg.flow_cells();
    let mut r = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.uniform() as f32 - 0.5).collect() };
    let px = r(b * l * 6 * (w * h) as usize);
    let y = r(b * l * 6);
    let flow = r(b * l * 2 * fw * fh);
    let mask = (0..b * l * 2 * fw * fh)
        .map(|i| {
            let clip = i / (l * 2 * fw * fh);
            if (i * 7 + clip * 3).is_multiple_of(clip + 2) {
                1.0
            } else {
                0.0
            }
        })
        .collect();
    (px, y, flow, mask)
}

/// The batch of [`random_batch`] split into `parts` micro-batches, part `k` on
/// `part_device(devices, k)`.
fn micro_batches(
    cfg: &MdnConfig,
    data: &(Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>),
    b: usize,
    l: usize,
    parts: usize,
    devices: &[Device],
) -> Vec<aftvo_nn::mdn::train::MicroBatch> {
    let [w, h] = cfg.model.input;
    let (w, h) = (w as usize, h as usize);
    let [fw, fh] = cfg.flow_cells();
    aftvo_nn::mdn::train::micro_batch_ranges(b, parts)
        .into_iter()
        .enumerate()
        .map(|(k, r)| {
            let dev = aftvo_nn::mdn::train::part_device(devices, k);
            let (c0, n) = (r.start, r.len());
            let cut = |v: &[f32], k: usize| v[c0 * k..(c0 + n) * k].to_vec();
            let flow = (
                Tensor::from_data(
                    TensorData::new(cut(&data.2, l * 2 * fw * fh), [n * l, 2, fh, fw]),
                    dev,
                ),
                Tensor::from_data(
                    TensorData::new(cut(&data.3, l * 2 * fw * fh), [n * l, 2, fh, fw]),
                    dev,
                ),
            );
            aftvo_nn::mdn::train::MicroBatch {
                pairs: Tensor::from_data(
                    TensorData::new(cut(&data.0, l * 6 * h * w), [n * l, 6, h, w]),
                    dev,
                ),
                targets: Tensor::from_data(TensorData::new(cut(&data.1, l * 6), [n, l, 6]), dev),
                codes: vec![aftvo_nn::mdn::model::CameraCode::default(); n],
                flow: Some(flow),
            }
        })
        .collect()
}

/// What one training step did to a network.
struct Stepped {
    /// The network's outputs (the encoder's features, the flow head's cells) before the step.
    before: Vec<f32>,
    /// The same after it.
    after: Vec<f32>,
    /// conv1's running mean after it (with batch norm).
    running_mean: Option<Vec<f32>>,
    /// The step's NLL and flow loss.
    losses: Vec<f32>,
}

/// One training step (a fresh Adam at 1e-3, dropout stream 1) of a network drawn with seed 5 on
/// flex and moved to `devices[0]`, on the batch of [`random_batch`] (4 clips of 3 pairs, seed 9)
/// in `parts` micro-batches over `devices`.
fn one_step(cfg: &MdnConfig, parts: usize, devices: &[Device]) -> Stepped {
    use aftvo_nn::mdn::model::MdnVo;
    use aftvo_nn::mdn::train::{Materialise, train_step};
    use burn::module::Module;
    use burn::optim::AdamConfig;
    let (b, l) = (4, 3);
    let ad = Device::flex().autodiff();
    ad.seed(5);
    let model = MdnVo::new(cfg, &ad);
    // burn draws a parameter at its first use, and a fork of an undrawn one draws its own.
    model.visit(&mut Materialise);
    let model = model.fork(&devices[0]);
    let data = random_batch(cfg, b, l, 9);
    // The inference network's outputs on the first clip, on the device it lives on.
    let outputs = |m: &MdnVo| {
        let v = m.valid();
        let dev = &v.devices()[0];
        let probe = Tensor::from_data(
            TensorData::new(data.0[..l * 6 * 64 * 36].to_vec(), [l, 6, 36, 64]),
            dev,
        );
        let (f, flow) = v.features_and_flow(probe);
        let mut out = floats(f);
        out.extend(floats(flow.unwrap()));
        let bn = v
            .encoder
            .conv1
            .bn
            .as_ref()
            .map(|bn| floats(bn.running_mean.value()));
        (out, bn)
    };
    let (before, _) = outputs(&model);
    let mut optim = AdamConfig::new().init();
    let mut rng = aftvo_core::rng::Rng::new(1);
    let batches = micro_batches(cfg, &data, b, l, parts, devices);
    let (model, loss) = train_step(
        model, &mut optim, batches, l, &cfg.train, 1e-3, &mut rng, devices,
    );
    assert!(
        loss.nll.is_finite() && loss.flow.unwrap().is_finite(),
        "{loss:?}"
    );
    assert!(
        model.devices().iter().all(|d| d == &devices[0]),
        "the stepped network left the main device: {:?} against {:?}",
        model.devices(),
        devices[0]
    );
    let (after, running_mean) = outputs(&model);
    Stepped {
        before,
        after,
        running_mean,
        losses: vec![loss.nll as f32, loss.flow.unwrap() as f32],
    }
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max)
}

/// The flow configuration of [`tiny_cfg`] (correlation, flow head fed forward, flow loss).
fn tiny_flow_cfg(batch_norm: bool) -> MdnConfig {
    let mut cfg = tiny_cfg();
    cfg.model.batch_norm = batch_norm;
    cfg.model.correlation = 2;
    cfg.model.flow_head = true;
    cfg.model.flow_feed = true;
    cfg.train.flow_weight = 10.0;
    cfg
}

#[test]
fn micro_batches_take_the_whole_batchs_step() {
    let _g = lock();
    let ad = [Device::flex().autodiff()];
    let after = |cfg: &MdnConfig, parts: usize| {
        let s = one_step(cfg, parts, &ad);
        (s.before, s.after, s.running_mean, s.losses)
    };
    let mut cfg = tiny_flow_cfg(false);
    let (before, whole, _, loss1) = after(&cfg, 1);
    let moved = max_diff(&before, &whole);
    assert!(moved > 1e-3, "the step moves the outputs: {moved}");
    for parts in [2, 3] {
        let (_, split, _, loss) = after(&cfg, parts);
        let d = max_diff(&whole, &split);
        assert!(
            d < 2e-3 * moved,
            "{parts} parts: outputs {d} off (the step moved them {moved})"
        );
        assert!(
            max_diff(&loss1, &loss) < 1e-5,
            "{parts} parts: losses {loss:?} against {loss1:?}"
        );
    }
    // With batch norm: each part is normalised by its own statistics, conv1's running mean
    // (its inputs do not depend on any normalisation) is the whole batch's, and the result does
    // not depend on which worker ran which part.
    cfg.model.batch_norm = true;
    let (_, _, bn1, _) = after(&cfg, 1);
    let (_, a, bn2, _) = after(&cfg, 2);
    let (_, again, bn2b, _) = after(&cfg, 2);
    let (bn1, bn2) = (bn1.unwrap(), bn2.unwrap());
    assert!(
        bn1.iter().any(|v| v.abs() > 1e-4),
        "the running mean moved: {bn1:?}"
    );
    assert!(
        max_diff(&bn1, &bn2) < 1e-6,
        "conv1's running mean: {bn2:?} against {bn1:?}"
    );
    assert_eq!(a, again, "micro-batches are deterministic");
    assert_eq!(bn2b.unwrap(), bn2);
}

#[test]
#[allow(deprecated)] // burn 0.22 deprecates its ndarray backend: here only a second CPU device
fn training_on_two_devices_steps_as_one_device() {
    let _g = lock();
    let flex = Device::flex().autodiff();
    let ndarray = Device::ndarray().autodiff();
    for batch_norm in [false, true] {
        let cfg = tiny_flow_cfg(batch_norm);
        // One device with the batch in two micro-batches: the split two devices make.
        let one = one_step(&cfg, 2, std::slice::from_ref(&flex));
        let moved = max_diff(&one.before, &one.after);
        assert!(moved > 1e-3, "the step moves the outputs: {moved}");
        for devices in [
            [flex.clone(), ndarray.clone()],
            [ndarray.clone(), flex.clone()],
        ] {
            let two = one_step(&cfg, 2, &devices);
            let start = max_diff(&one.before, &two.before);
            assert!(start < 1e-5, "the same network on both backends: {start}");
            let d = max_diff(&one.after, &two.after);
            assert!(
                d < 2e-3 * moved,
                "batch norm {batch_norm}: two devices' step is {d} off one device's (it moved the outputs {moved})"
            );
            assert!(
                max_diff(&one.losses, &two.losses) < 1e-4,
                "losses {:?} against {:?}",
                two.losses,
                one.losses
            );
            if batch_norm {
                let (a, b) = (one.running_mean.as_ref(), two.running_mean.as_ref());
                let (a, b) = (a.unwrap(), b.unwrap());
                assert!(a.iter().any(|v| v.abs() > 1e-4), "the running mean moved");
                assert!(
                    max_diff(a, b) < 1e-6,
                    "conv1's running mean on two devices: {b:?} against {a:?}"
                );
            }
        }
    }
}

/// A network whose batch norms have running statistics, scales and shifts away from their
/// initial 0, 1, 1, 0 (so that folding them into the weights is tested).
fn with_random_batch_norms(mut model: aftvo_nn::mdn::MdnVo, seed: u64) -> aftvo_nn::mdn::MdnVo {
    use burn::module::{Param, RunningState};
    let mut rng = aftvo_core::rng::Rng::new(seed);
    let dev = model.head.weight.device();
    let mut random = |n: usize, lo: f64, hi: f64| -> Tensor<1> {
        let v: Vec<f32> = (0..n)
            .map(|_| (lo + (hi - lo) * rng.uniform()) as f32)
            .collect();
        Tensor::from_data(TensorData::new(v, [n]), &dev)
    };
    for block in model.encoder.blocks_mut() {
        if let Some(bn) = &mut block.bn {
            let [c] = bn.gamma.val().dims();
            bn.gamma = Param::from_tensor(random(c, 0.5, 1.5));
            bn.beta = Param::from_tensor(random(c, -0.2, 0.2));
            bn.running_mean = RunningState::new(random(c, -0.1, 0.1));
            bn.running_var = RunningState::new(random(c, 0.05, 0.3));
        }
    }
    model
}

#[test]
fn the_host_encoder_computes_burns_features() {
    use aftvo_nn::mdn::MdnVo;
    use aftvo_nn::mdn::host::HostMdn;
    let dev = Device::flex();
    let _g = lock();
    let mut cases = Vec::new();
    // The CPU configuration (batch norm, the 1 × 1 reduction flattened), and one without batch
    // norm, pooled, at a size no stride divides.
    cases.push(MdnConfig::per_camera());
    let mut pooled = MdnConfig::small();
    pooled.model.width = 1.0 / 16.0;
    pooled.model.batch_norm = false;
    pooled.model.reduce = 0;
    pooled.model.input = [57, 31];
    cases.push(pooled);
    for (i, cfg) in cases.iter().enumerate() {
        dev.seed(10 + i as u64);
        let model = with_random_batch_norms(MdnVo::new(cfg, &dev), 20 + i as u64);
        let host = HostMdn::new(&model, cfg).unwrap().expect("a host encoder");
        let [w, h] = cfg.model.input;
        let n = 3;
        let px: Vec<f32> = (0..n * 6 * (w * h) as usize)
            .map(|i| ((i as f32) * 0.013).sin() * 0.5)
            .collect();
        let burn = floats(model.features(Tensor::from_data(
            TensorData::new(px.clone(), [n, 6, h as usize, w as usize]),
            &dev,
        )));
        let ours = host.features(&px, n);
        // Again, on the buffers the first call left (their stale values must all be written).
        assert_eq!(host.features(&px, n), ours, "case {i}");
        assert_eq!(ours.len(), burn.len(), "case {i}");
        assert_eq!(ours.len(), n * host.feature_dim(), "case {i}");
        let scale = burn.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let worst = max_diff(&ours, &burn);
        eprintln!("case {i}: max |host − burn| = {worst:.3e}, features up to {scale:.3}");
        assert!(
            scale > 1e-3 && worst <= 2e-5 * scale.max(1.0),
            "case {i}: max |host − burn| = {worst} (features up to {scale})"
        );
        // Other running statistics give other features: the host reads them.
        if cfg.model.batch_norm {
            let other = with_random_batch_norms(model.clone(), 99);
            let moved = HostMdn::new(&other, cfg).unwrap().unwrap().features(&px, n);
            assert!(
                max_diff(&moved, &burn) > 100.0 * worst.max(1e-6),
                "case {i}"
            );
        }
    }
    // FlowNetC's correlation is left to burn.
    let mut corr = MdnConfig::per_camera();
    corr.model.correlation = 2;
    assert!(
        HostMdn::new(&MdnVo::new(&corr, &dev), &corr)
            .unwrap()
            .is_none()
    );
}

#[test]
fn the_host_lstm_and_head_compute_burns_mixtures() {
    use aftvo_nn::mdn::MdnVo;
    use aftvo_nn::mdn::host::HostMdn;
    use aftvo_nn::mdn::model::CameraCode;
    let dev = Device::flex();
    let _g = lock();
    dev.seed(31);
    let cfg = MdnConfig::per_camera();
    let model = MdnVo::new(&cfg, &dev)
        .with_cameras(&[
            "CAM_A".to_string(),
            "CAM_B".to_string(),
            "CAM_C".to_string(),
        ])
        .unwrap();
    let host = HostMdn::new(&model, &cfg).unwrap().expect("a host copy");
    let rec = host
        .recurrent
        .as_ref()
        .expect("the host computes this LSTM");
    let (l, d) = (9, cfg.feature_dim());
    let f: Vec<f32> = (0..l * d)
        .map(|i| ((i as f32) * 0.071).sin() * 2.0)
        .collect();
    let feats = |r: std::ops::Range<usize>| {
        Tensor::<3>::from_data(
            TensorData::new(f[r.start * d..r.end * d].to_vec(), [1, r.len(), d]),
            &dev,
        )
    };
    for code in [
        CameraCode {
            slot: 2,
            mirrored: false,
        },
        CameraCode {
            slot: 0,
            mirrored: true,
        },
    ] {
        // The whole sequence, and the same carried over two parts (the state passed on).
        let (burn_mix, _) = model.recurrent(feats(0..l), &[code], None);
        let (whole, _) = rec.forward(&f, l, code, None);
        let (first, state) = rec.forward(&f[..4 * d], 4, code, None);
        let (rest, _) = rec.forward(&f[4 * d..], l - 4, code, Some(state));
        for (name, burn, ours, parts) in [
            (
                "log_w",
                floats(burn_mix.log_w.clone()),
                &whole.log_w,
                [&first.log_w, &rest.log_w],
            ),
            (
                "mu",
                floats(burn_mix.mu.clone()),
                &whole.mu,
                [&first.mu, &rest.mu],
            ),
            (
                "sigma",
                floats(burn_mix.sigma.clone()),
                &whole.sigma,
                [&first.sigma, &rest.sigma],
            ),
        ] {
            let worst = max_diff(ours, &burn);
            eprintln!("{code:?} {name}: max |host − burn| = {worst:.2e}");
            assert!(worst <= 1e-5, "{code:?} {name}: {worst}");
            let carried: Vec<f32> = parts.iter().flat_map(|p| p.iter().copied()).collect();
            assert!(
                max_diff(&carried, ours) <= 1e-6,
                "{code:?} {name}: carried state"
            );
        }
        // Another camera's code gives other mixtures: the host reads it.
        let other = CameraCode {
            slot: 1,
            mirrored: false,
        };
        assert!(max_diff(&rec.forward(&f, l, other, None).0.mu, &whole.mu) > 1e-4);
    }
}

#[test]
fn the_host_encoder_trains_as_burns_features_and_gradients() {
    use aftvo_nn::mdn::MdnVo;
    use aftvo_nn::mdn::host_train::TrainNet;
    let _g = lock();
    let ad = Device::flex().autodiff();
    let mut plain = MdnConfig::per_camera();
    plain.model.batch_norm = false;
    plain.model.input = [57, 31];
    for (case, cfg) in [MdnConfig::per_camera(), plain].iter().enumerate() {
        ad.seed(40 + case as u64);
        let model = with_random_batch_norms(MdnVo::new(cfg, &ad), 50 + case as u64);
        let net = TrainNet::new(&model)
            .unwrap()
            .expect("a trainable host encoder");
        let [w, h] = cfg.model.input;
        let (w, h, n) = (w as usize, h as usize, 5);
        let px: Vec<f32> = (0..n * 6 * h * w)
            .map(|i| ((i as f32) * 0.029).sin() * 0.5)
            .collect();
        let pairs = Tensor::<4>::from_data(TensorData::new(px.clone(), [n, 6, h, w]), &ad);
        let f = model.features(pairs);
        let [_, d] = f.dims();
        // A loss whose gradient on the features is a fixed pattern.
        let r: Vec<f32> = (0..n * d).map(|i| ((i as f32) * 0.37).cos()).collect();
        let rt = Tensor::<2>::from_data(TensorData::new(r.clone(), [n, d]), &ad);
        let grads = (f.clone() * rt).sum().backward();
        let (ours, cache) = net.forward(&px, n, h, w);
        let burn_f = floats(f);
        let scale = burn_f.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let worst = max_diff(&ours, &burn_f);
        eprintln!("case {case}: features max |host − burn| = {worst:.2e} of {scale:.2}");
        assert!(
            worst <= 2e-5 * scale.max(1.0),
            "case {case}: features {worst}"
        );
        let g = net.backward(cache, &r);
        // Every parameter of the encoder and the reduction has its gradient, as burn's.
        let mut expected = Vec::new();
        for b in model.encoder.blocks() {
            expected.push((
                b.conv.weight.id,
                floats(b.conv.weight.grad(&grads).unwrap()),
            ));
            if let Some(bias) = &b.conv.bias {
                expected.push((bias.id, floats(bias.grad(&grads).unwrap())));
            }
            if let Some(bn) = &b.bn {
                expected.push((bn.gamma.id, floats(bn.gamma.grad(&grads).unwrap())));
                expected.push((bn.beta.id, floats(bn.beta.grad(&grads).unwrap())));
            }
        }
        let red = model.reduce.as_ref().unwrap();
        expected.push((red.weight.id, floats(red.weight.grad(&grads).unwrap())));
        expected.push((
            red.bias.as_ref().unwrap().id,
            floats(red.bias.as_ref().unwrap().grad(&grads).unwrap()),
        ));
        assert_eq!(g.tensors.len(), expected.len(), "case {case}");
        let mut rel = 0.0f32;
        for (id, want) in &expected {
            let (_, got, shape) = g
                .tensors
                .iter()
                .find(|(i, _, _)| i == id)
                .expect("a gradient");
            assert_eq!(shape.iter().product::<usize>(), want.len());
            let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            let worst = max_diff(got, want);
            rel = rel.max(worst / scale);
            assert!(
                scale > 0.0 && worst <= 1e-4 * scale,
                "case {case}: gradient {id:?} max |host − burn| = {worst} of {scale}"
            );
        }
        eprintln!(
            "case {case}: {} gradients, max |host − burn| / max |burn| = {rel:.2e}",
            expected.len()
        );
    }
}

#[test]
fn a_training_step_on_the_host_encoder_is_burns_step() {
    use aftvo_nn::mdn::MdnVo;
    use aftvo_nn::mdn::model::CameraCode;
    use aftvo_nn::mdn::train::{MicroBatch, train_step};
    let _g = lock();
    let ad = Device::flex().autodiff();
    let mut cfg = MdnConfig::per_camera();
    cfg.model.input = [48, 27];
    let [w, h] = cfg.model.input;
    let (w, h, b, l) = (w as usize, h as usize, 4, 3);
    let px: Vec<f32> = (0..b * l * 6 * h * w)
        .map(|i| ((i as f32) * 0.011).sin() * 0.5)
        .collect();
    let y: Vec<f32> = (0..b * l * 6).map(|i| ((i as f32) * 0.3).cos()).collect();
    let batch = || {
        (0..2)
            .map(|part| {
                let (c0, c1) = (part * b / 2, (part + 1) * b / 2);
                MicroBatch {
                    pairs: Tensor::from_data(
                        TensorData::new(
                            px[c0 * l * 6 * h * w..c1 * l * 6 * h * w].to_vec(),
                            [(c1 - c0) * l, 6, h, w],
                        ),
                        &ad,
                    ),
                    targets: Tensor::from_data(
                        TensorData::new(y[c0 * l * 6..c1 * l * 6].to_vec(), [c1 - c0, l, 6]),
                        &ad,
                    ),
                    codes: vec![CameraCode::default(); c1 - c0],
                    flow: None,
                }
            })
            .collect::<Vec<_>>()
    };
    let run = |host: bool| {
        let mut train = cfg.train.clone();
        train.host_encoder = host;
        ad.seed(7);
        let mut model = MdnVo::new(&cfg, &ad);
        let mut optim = burn::optim::AdamConfig::new().init();
        let mut rng = aftvo_core::rng::Rng::new(3);
        let mut losses = Vec::new();
        for _ in 0..3 {
            let (m, loss) = train_step(
                model,
                &mut optim,
                batch(),
                l,
                &train,
                1e-3,
                &mut rng,
                std::slice::from_ref(&ad),
            );
            model = m;
            losses.push(loss.nll);
        }
        let bn = model.encoder.conv3.bn.as_ref().unwrap();
        (
            losses,
            floats(bn.running_mean.value()),
            floats(bn.running_var.value()),
        )
    };
    let out = [run(true), run(false)];
    // The host's result does not depend on the thread count (its parts are fixed).
    for threads in [1, 3] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let again = pool.install(|| run(true));
        assert_eq!(again.0, out[0].0, "losses on {threads} threads");
        assert_eq!(again.1, out[0].1, "running mean on {threads} threads");
        assert_eq!(again.2, out[0].2, "running variance on {threads} threads");
    }
    let (host, burn) = (&out[0], &out[1]);
    eprintln!("losses host {:?} burn {:?}", host.0, burn.0);
    for (a, b) in host.0.iter().zip(&burn.0) {
        assert!(
            (a - b).abs() <= 1e-3 * b.abs().max(1.0),
            "NLL {a} against {b}"
        );
    }
    // The losses move over the steps (the parameters are updated on both paths).
    assert!((host.0[2] - host.0[0]).abs() > 1e-3, "{:?}", host.0);
    let (dm, dv) = (max_diff(&host.1, &burn.1), max_diff(&host.2, &burn.2));
    eprintln!("conv3 running mean / var: max |host − burn| = {dm:.2e} / {dv:.2e}");
    assert!(dm <= 1e-4 && dv <= 1e-4, "running statistics {dm} {dv}");
    assert!(host.1.iter().any(|v| v.abs() > 1e-3), "running mean moved");
}
