//! Properties of the AFT that must hold whatever the weights: padding invariance, causality,
//! cached = uncached decoding, checkpoint round trips; and of training: resume reproduces the
//! uninterrupted run, a tiny model overfits a tiny dataset.

use aftvo_core::dataset::Condition;
use aftvo_nn::batch::{Batch, batch};
use aftvo_nn::config::AftConfig;
use aftvo_nn::features::Window;
use aftvo_nn::run::RunDir;
use aftvo_nn::train::{Progress, train};
use aftvo_sim::synth::{Preset, SynthOptions, generate};
use burn::tensor::{Device, Tensor, TensorData};
use std::path::Path;

/// burn's backend RNG is global to the process: tests that seed it must not interleave.
static RNG_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn lock() -> std::sync::MutexGuard<'static, ()> {
    RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

fn tiny() -> AftConfig {
    let mut c = AftConfig::small();
    c.model.d_model = 16;
    c.model.d_ff = 32;
    c.model.n_heads = 2;
    c.model.encoder_layers = 2;
    c.model.decoder_layers = 2;
    c.model.dropout = 0.0;
    c.model.max_positions = 256;
    // The paper's AFT: these tests check the transformer's machinery (with a prior, an untrained
    // model's output is the prior whatever the transformer does; `tests/prior.rs` covers it).
    c.model.prior = aftvo_nn::config::Prior::None;
    c.model.feedback = aftvo_nn::config::Feedback::Outputs;
    c
}

fn window(n_tokens: usize, n_queries: usize, seed: u64) -> Window {
    let mut rng = aftvo_core::rng::Rng::new(seed);
    let dim = tiny().feature_dim();
    Window {
        features: (0..n_tokens)
            .map(|_| (0..dim).map(|_| rng.normal() as f32).collect())
            .collect(),
        token_t_us: (0..n_tokens)
            .map(|i| 1_000_000 + i as i64 * 30_000)
            .collect(),
        token_camera: (0..n_tokens).map(|i| i % 3).collect(),
        query_t_us: (0..n_queries)
            .map(|i| 1_000_000 + i as i64 * 100_000)
            .collect(),
        targets: Some(
            (1..n_queries)
                .map(|_| std::array::from_fn(|_| rng.normal() as f32 * 0.1))
                .collect(),
        ),
        prior: (1..n_queries)
            .map(|_| std::array::from_fn(|_| rng.normal() as f32 * 0.1))
            .collect(),
    }
}

fn values(t: Tensor<3>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// Outputs of window 0 (its valid steps) of a batch.
fn first_window(out: Tensor<3>, steps: usize) -> Vec<f32> {
    let [_, _, d] = out.dims();
    values(out.slice([0..1, 0..steps, 0..d]))
}

#[test]
fn padded_tokens_and_steps_do_not_change_any_output() {
    let _guard = lock();
    let device = Device::flex();
    device.seed(1);
    let cfg = tiny();
    let model = cfg.init(3, &device);
    let short = window(6, 5, 1);
    let long = window(15, 12, 2);
    let alone = batch(std::slice::from_ref(&short), &cfg, 3, &device);
    let padded = batch(&[short.clone(), long], &cfg, 3, &device);
    let a = first_window(model.forward(&alone), 4);
    let b = first_window(model.forward(&padded), 4);
    assert!(
        max_diff(&a, &b) < 1e-5,
        "batching with a longer window changed outputs by {}",
        max_diff(&a, &b)
    );
    // Perturb the padded token features of window 0 wildly: nothing may change.
    let [bn, n, f] = padded.features.dims();
    let mut feats: Vec<f32> = padded
        .features
        .clone()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    for j in 6..n {
        for k in 0..f {
            feats[j * f + k] += 1000.0 * ((j * 31 + k) as f32).sin();
        }
    }
    let perturbed = Batch {
        features: Tensor::from_data(TensorData::new(feats, [bn, n, f]), &device),
        ..padded.clone()
    };
    let c = first_window(model.forward(&perturbed), 4);
    assert!(
        max_diff(&b, &c) < 1e-6,
        "padded tokens leaked: {}",
        max_diff(&b, &c)
    );
}

#[test]
fn a_future_decoder_input_does_not_change_earlier_outputs() {
    let _guard = lock();
    let device = Device::flex();
    device.seed(2);
    let cfg = tiny();
    let model = cfg.init(3, &device);
    let b = batch(&[window(10, 9, 3)], &cfg, 3, &device);
    let out = values(model.forward(&b));
    let mut din: Vec<f32> = b
        .decoder_in
        .clone()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    // Change the input of step 5 (= the target of step 4).
    for k in 0..6 {
        din[5 * 6 + k] += 3.0;
    }
    let changed = Batch {
        decoder_in: Tensor::from_data(TensorData::new(din, [1, 8, 6]), &device),
        ..b
    };
    let out2 = values(model.forward(&changed));
    assert!(
        max_diff(&out[..5 * 6], &out2[..5 * 6]) < 1e-6,
        "causality violated"
    );
    assert!(
        max_diff(&out[5 * 6..], &out2[5 * 6..]) > 1e-4,
        "the changed input had no effect at all"
    );
}

#[test]
fn cached_autoregressive_decoding_equals_uncached() {
    let _guard = lock();
    let device = Device::flex();
    device.seed(3);
    let cfg = tiny();
    let model = cfg.init(3, &device);
    let b = batch(&[window(12, 11, 4), window(8, 7, 5)], &cfg, 3, &device);
    let cached = values(model.decode(&b, true));
    let uncached = values(model.decode(&b, false));
    assert!(
        max_diff(&cached, &uncached) < 1e-5,
        "{}",
        max_diff(&cached, &uncached)
    );
    // Decoding from its own outputs equals teacher forcing with those outputs as inputs.
    let mut din = vec![0.0f32; 2 * 10 * 6];
    for w in 0..2 {
        for s in 1..10 {
            for k in 0..6 {
                din[(w * 10 + s) * 6 + k] = uncached[(w * 10 + s - 1) * 6 + k];
            }
        }
    }
    let forced = Batch {
        decoder_in: Tensor::from_data(TensorData::new(din, [2, 10, 6]), &device),
        ..b
    };
    let tf = values(model.forward(&forced));
    assert!(max_diff(&tf[..6 * 6], &uncached[..6 * 6]) < 1e-5);
}

#[test]
fn checkpoint_round_trip_gives_identical_outputs() {
    let _guard = lock();
    let device = Device::flex();
    device.seed(4);
    let cfg = tiny();
    let model = cfg.init(3, &device);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.safetensors");
    RunDir::save_safetensors(&model, &path).unwrap();
    device.seed(99);
    let fresh = cfg.init(3, &device);
    let b = batch(&[window(9, 6, 6)], &cfg, 3, &device);
    let before = values(fresh.forward(&b));
    let loaded = RunDir::load_safetensors(fresh, &path).unwrap();
    let a = values(model.forward(&b));
    let c = values(loaded.forward(&b));
    assert_eq!(a, c);
    assert!(
        max_diff(&a, &before) > 1e-4,
        "the fresh model was already identical"
    );
}

fn dataset(dir: &Path, sequences: usize, seconds: f64) {
    let opts = SynthOptions {
        conditions: vec![(Condition::Daylight, 1.0)],
        split: [0.6, 0.4, 0.0],
        ..SynthOptions::new(Preset::Nuscenes, sequences, seconds, 5)
    };
    generate(&opts, dir, &|| {}).unwrap();
}

#[test]
fn resume_after_an_interruption_reproduces_the_uninterrupted_run() {
    let _guard = lock();
    let data = tempfile::tempdir().unwrap();
    dataset(data.path(), 3, 12.0);
    let mut cfg = tiny();
    cfg.model.dropout = 0.1;
    cfg.train.windows_per_epoch = 24;
    cfg.train.batch_size = 8;
    cfg.train.epochs = 3;
    // Micro-batches on two threads, with dropout: reproducible whatever the scheduling.
    cfg.train.micro_batches = 2;
    let device = Device::flex();
    let full = tempfile::tempdir().unwrap();
    let whole = train(
        data.path(),
        &cfg,
        &RunDir::new(full.path()),
        false,
        &device,
        &mut |_| {},
    )
    .unwrap();
    let part = tempfile::tempdir().unwrap();
    let run = RunDir::new(part.path());
    train(
        data.path(),
        &cfg.clone().with_epochs(2),
        &run,
        false,
        &device,
        &mut |_| {},
    )
    .unwrap();
    // Starting again without --resume is refused; with it, training continues at epoch 3.
    assert!(train(data.path(), &cfg, &run, false, &device, &mut |_| {}).is_err());
    let resumed = train(data.path(), &cfg, &run, true, &device, &mut |_| {}).unwrap();
    assert_eq!(resumed.history.len(), 3);
    for (a, b) in whole.history.iter().zip(&resumed.history) {
        // Tolerance: 1e-5 relative (same thread count, same operations; float reductions only).
        for (x, y) in [(a.train_loss, b.train_loss), (a.val_loss, b.val_loss)] {
            assert!(
                (x - y).abs() <= 1e-5 * x.abs().max(1e-9),
                "epoch {}: {x} vs {y}",
                a.epoch
            );
        }
    }
    assert!(
        std::fs::read_to_string(run.metrics_path())
            .unwrap()
            .lines()
            .count()
            == 4
    );
    // Training ends by choosing the causal output on the validation split: the candidate with
    // the lowest per-step error, the same for the resumed run.
    let (a, b) = (
        whole.causal_poses.as_ref().expect("a choice"),
        resumed.causal_poses.as_ref().expect("a choice"),
    );
    assert_eq!(
        a.candidates.len(),
        1 + aftvo_nn::fuse::CORRECTION_CANDIDATES_S.len()
    );
    assert!(a.sequences >= 1, "{a:?}");
    let best = a
        .candidates
        .iter()
        .map(|c| c.1)
        .fold(f64::INFINITY, f64::min);
    let chosen = a
        .candidates
        .iter()
        .find(|c| c.0 == a.output().name())
        .unwrap();
    assert_eq!(chosen.1, best, "{a:?}");
    for (x, y) in a.candidates.iter().zip(&b.candidates) {
        assert!((x.1 - y.1).abs() <= 1e-3 * x.1, "{a:?} vs {b:?}");
    }
    assert_eq!(
        run.state().unwrap().unwrap().causal_poses.as_ref(),
        Some(b),
        "written to run.json"
    );
}

#[test]
fn a_tiny_model_overfits_a_tiny_dataset() {
    let _guard = lock();
    let data = tempfile::tempdir().unwrap();
    dataset(data.path(), 1, 6.0);
    let mut cfg = tiny();
    cfg.model.d_model = 32;
    cfg.model.d_ff = 64;
    cfg.train.windows_per_epoch = 16;
    cfg.train.batch_size = 8;
    cfg.train.epochs = 60;
    cfg.train.lr = 2e-3;
    let run_dir = tempfile::tempdir().unwrap();
    let mut first = None;
    let state = train(
        data.path(),
        &cfg,
        &RunDir::new(run_dir.path()),
        false,
        &Device::flex(),
        &mut |p| {
            if let Progress::EpochEnd(r) = p {
                first.get_or_insert(r.train_loss);
            }
        },
    )
    .unwrap();
    let first = first.unwrap();
    let last = state.history.last().unwrap().train_loss;
    // A dataset without a validation split: no choice of causal output, the steps.
    assert_eq!(state.causal_poses, None);
    assert!(
        last < first / 10.0,
        "training loss went from {first} to {last}"
    );
}

/// One simulated 8 s sequence and a tiny model with random weights (seeded) to fuse it.
fn random_fusion(seed: u64) -> (aftvo_core::dataset::SequenceData, aftvo_nn::fuse::Fusion) {
    let data = tempfile::tempdir().unwrap();
    dataset(data.path(), 1, 8.0);
    let ds = aftvo_core::dataset::Dataset::open(data.path()).unwrap();
    let seq = ds.load(&ds.index.sequences[0]).unwrap();
    let cfg = tiny();
    let device = Device::flex();
    device.seed(seed);
    let cameras = aftvo_nn::features::CameraSet::of(&ds, &[]).unwrap();
    let model = cfg.init(cameras.cameras.len(), &device);
    let fusion = aftvo_nn::fuse::Fusion {
        host: aftvo_nn::host::HostDecoder::for_device(&model, &device).unwrap(),
        model,
        norm: aftvo_nn::features::FeatureNorm::identity(cfg.feature_dim()),
        calibration: aftvo_nn::features::Calibration::default(),
        poses: aftvo_nn::fuse::PoseOutput::Steps,
        cfg,
        cameras,
        device,
    };
    (seq, fusion)
}

#[test]
fn streaming_decides_each_query_from_data_up_to_it_and_covers_every_query() {
    let _guard = lock();
    let (seq, fusion) = random_fusion(7);
    let queries: Vec<i64> = seq.gt.stamps_us().unwrap();
    let mut stream = aftvo_nn::fuse::StreamFuser::new(
        &fusion,
        2.0,
        aftvo_nn::fuse::Queries::Times(queries.clone()),
    )
    .unwrap();
    let mut emitted = Vec::new();
    let mut before_end = 0;
    for m in &seq.measurements {
        let t = m.t;
        for p in stream.push(m.clone()).unwrap() {
            // Causal: a pose is only emitted once data after its query time has arrived.
            assert!(
                p.t_us <= t,
                "pose at {} emitted on a measurement at {t}",
                p.t_us
            );
            before_end += 1;
            emitted.push(p);
        }
    }
    emitted.extend(stream.finish().unwrap());
    assert_eq!(emitted.iter().map(|p| p.t_us).collect::<Vec<_>>(), queries);
    assert!(
        before_end > queries.len() / 2,
        "streaming should decide most queries before the end ({before_end})"
    );
    let whole = aftvo_nn::fuse::fuse_sequence(
        &fusion,
        &seq.measurements,
        aftvo_nn::fuse::Queries::Times(queries.clone()),
        2.0,
    )
    .unwrap();
    assert_eq!(whole.len(), emitted.len());
    for (a, b) in whole.poses.iter().zip(&emitted) {
        assert!((a.matrix() - b.pose.matrix()).abs().max() < 1e-9);
    }
}

#[test]
fn a_warmed_up_fusion_streams_the_same_poses() {
    // `Fusion::warm_up` (what `aftvo fuse --stream` runs before its first measurement) decodes a
    // window of random tokens: on the host and in burn it must leave nothing behind that moves
    // a later pose.
    let _guard = lock();
    let stream = |fusion: &aftvo_nn::fuse::Fusion, seq: &aftvo_core::dataset::SequenceData| {
        let queries = aftvo_nn::fuse::Queries::Times(seq.gt.stamps_us().unwrap());
        let mut s = aftvo_nn::fuse::StreamFuser::new(fusion, 2.0, queries).unwrap();
        let mut poses = Vec::new();
        for m in &seq.measurements {
            poses.extend(s.push(m.clone()).unwrap());
        }
        poses.extend(s.finish().unwrap());
        poses
    };
    for host in [true, false] {
        let (seq, mut fusion) = random_fusion(7);
        if !host {
            fusion.host = None;
        }
        let cold = stream(&fusion, &seq);
        fusion.warm_up(2.0).unwrap();
        // A window length other than the stream's.
        fusion.warm_up(0.5).unwrap();
        let warm = stream(&fusion, &seq);
        assert!(!cold.is_empty());
        assert_eq!(cold.len(), warm.len(), "host {host}");
        for (a, b) in cold.iter().zip(&warm) {
            assert_eq!(a.t_us, b.t_us);
            assert_eq!(
                a.pose.matrix(),
                b.pose.matrix(),
                "host {host}: at {}",
                a.t_us
            );
        }
    }
}

#[test]
fn each_window_is_decoded_from_its_first_query_as_in_training() {
    // Regression: fusion used to start decoding a window at the last decided query (mid-window,
    // with a zero start token there), a state training never shows; fused RPE was 0.072 m where
    // whole windows gave 0.041 m.
    let _guard = lock();
    let (seq, fusion) = random_fusion(11);
    let (cfg, cameras, device) = (&fusion.cfg, &fusion.cameras, &fusion.device);
    let n_cameras = cameras.cameras.len();
    let queries: Vec<i64> = seq.gt.stamps_us().unwrap();
    let fused = aftvo_nn::fuse::fuse_sequence(
        &fusion,
        &seq.measurements,
        aftvo_nn::fuse::Queries::Times(queries.clone()),
        2.0,
    )
    .unwrap();
    assert_eq!(fused.len(), queries.len());
    // The second window: it ends 1 s after the first and decides the queries in between.
    let e1 = seq.measurements[0].t_prev + 2_000_000;
    let e2 = e1 + 1_000_000;
    let start = e2 - 2_000_000;
    let first = queries.partition_point(|&q| q < start);
    let last = queries.partition_point(|&q| q <= e2);
    let feats = aftvo_nn::features::SequenceFeatures::new(
        &seq.measurements,
        cameras,
        &fusion.calibration,
        cfg,
    );
    let w = feats.window(start, e2, queries[first..last].to_vec(), None, &fusion.norm);
    let b = batch(std::slice::from_ref(&w), cfg, n_cameras, device);
    let steps = values(fusion.model.decode(&b, true));
    let mut checked = 0;
    for (k, &q) in queries.iter().enumerate().take(last).skip(first + 1) {
        if q <= e1 {
            continue; // decided by the first window
        }
        let s = k - first - 1;
        let v = nalgebra::Vector6::from_iterator(steps[s * 6..s * 6 + 6].iter().map(|x| *x as f64));
        let expected = aftvo_core::Pose::from_vec6(&v);
        let got = fused.poses[k - 1].inverse().compose(&fused.poses[k]);
        assert!(
            (got.matrix() - expected.matrix()).abs().max() < 1e-5,
            "query {k}: fused step differs from the whole-window decoding"
        );
        checked += 1;
    }
    assert!(checked >= 8, "{checked}");
}

#[test]
fn one_fusion_read_through_several_outputs_gives_each_output_s_own_fusion() {
    use aftvo_nn::fuse::{
        PoseOutput, Queries, StreamFuser, fuse_recorded_all, fuse_sequence_lagged,
    };
    let _guard = lock();
    let (seq, fusion) = random_fusion(5);
    let queries: Vec<i64> = seq.gt.stamps_us().unwrap();
    let outputs = [
        PoseOutput::Steps,
        PoseOutput::Latest,
        PoseOutput::Corrected(0.5),
    ];
    for lag in [0.0, 0.3] {
        let fuser = StreamFuser::new(&fusion, 2.0, Queries::Times(queries.clone()))
            .unwrap()
            .with_lag(lag)
            .with_output(outputs[0])
            .with_shadows(&outputs[1..]);
        let all = fuse_recorded_all(fuser, &seq.measurements).unwrap();
        assert_eq!(all.len(), outputs.len());
        for (o, t) in outputs.iter().zip(&all) {
            let alone = fuse_sequence_lagged(
                &fusion,
                &seq.measurements,
                Queries::Times(queries.clone()),
                2.0,
                lag,
                Some(*o),
            )
            .unwrap();
            assert_eq!(t.poses, alone.poses, "{o:?}, lag {lag}");
            assert_eq!(t.len(), queries.len());
        }
        // Less than half a window of look-ahead: later windows revise decided steps, so the
        // outputs differ.
        let d = (all[0].poses.last().unwrap().matrix() - all[1].poses.last().unwrap().matrix())
            .abs()
            .max();
        assert!(d > 1e-6, "lag {lag}: {d}");
    }
}

#[test]
fn a_lagged_fusion_never_uses_measurements_later_than_its_lag() {
    let _guard = lock();
    let (seq, mut fusion) = random_fusion(11);
    // With the default prior, so the check covers the prior's inputs too.
    let mut cfg = fusion.cfg.clone();
    cfg.model.prior = aftvo_nn::config::Prior::Smoother;
    let device = fusion.device.clone();
    fusion.model = cfg.init(fusion.cameras.cameras.len(), &device);
    fusion.cfg = cfg;
    let queries: Vec<i64> = seq.gt.stamps_us().unwrap();
    let cut = queries[queries.len() / 2];
    let mut corrupted = seq.measurements.clone();
    for m in corrupted.iter_mut().filter(|m| m.t > cut) {
        m.mixture[0].mu[0] += 5.0;
    }
    for lag in [0.0, 0.5] {
        let fuse = |ms: &[aftvo_core::measurement::Measurement]| {
            aftvo_nn::fuse::fuse_sequence_lagged(
                &fusion,
                ms,
                aftvo_nn::fuse::Queries::Times(queries.clone()),
                2.0,
                lag,
                Some(aftvo_nn::fuse::PoseOutput::Corrected(0.5)),
            )
            .unwrap()
        };
        let (a, b) = (fuse(&seq.measurements), fuse(&corrupted));
        assert_eq!(a.len(), queries.len(), "every query is decided");
        let lag_us = (lag * 1e6) as i64;
        let mut same = 0;
        for (k, &q) in queries.iter().enumerate() {
            if q + lag_us <= cut {
                assert_eq!(
                    a.poses[k], b.poses[k],
                    "lag {lag}: query {k} saw the future"
                );
                same += 1;
            }
        }
        assert!(same > 5, "{same}");
        assert_ne!(
            a.poses.last(),
            b.poses.last(),
            "the corruption is visible later"
        );
    }
}

#[test]
fn the_drift_term_sees_a_constant_bias_that_the_per_step_loss_barely_sees() {
    let cfg = tiny();
    let device = Device::flex();
    let model = cfg.init(3, &device);
    let w = window(10, 11, 4);
    let b = batch(std::slice::from_ref(&w), &cfg, 3, &device);
    let steps = w.steps() as f32;
    let targets = b.targets.clone();
    // A constant bias of 0.01 m in x on every step.
    let bias = Tensor::<3>::from_data(
        TensorData::new(
            (0..w.steps())
                .flat_map(|_| [0.01f32, 0.0, 0.0, 0.0, 0.0, 0.0])
                .collect::<Vec<_>>(),
            [1, w.steps(), 6],
        ),
        &device,
    );
    let pred = targets.clone() + bias;
    let per_step = model.loss(pred.clone(), &b, 100.0).into_scalar::<f32>();
    let drift = model.drift_loss(pred, &b, 100.0).into_scalar::<f32>();
    assert!((per_step - 1e-4).abs() < 1e-8, "{per_step}");
    assert!(
        (drift - steps * 1e-4).abs() < 1e-6,
        "{drift} vs {}",
        steps * 1e-4
    );
    // Alternating errors cancel in the drift term.
    let alt = Tensor::<3>::from_data(
        TensorData::new(
            (0..w.steps())
                .flat_map(|k| {
                    [
                        if k % 2 == 0 { 0.01f32 } else { -0.01 },
                        0.0,
                        0.0,
                        0.0,
                        0.0,
                        0.0,
                    ]
                })
                .collect::<Vec<_>>(),
            [1, w.steps(), 6],
        ),
        &device,
    );
    let drift = model
        .drift_loss(targets + alt, &b, 100.0)
        .into_scalar::<f32>();
    assert!(drift < 1e-4 / steps + 1e-9, "{drift}");
}

/// The outputs of every valid step of every window of a batch.
fn valid_outputs(out: Tensor<3>, steps: &[usize]) -> Vec<f32> {
    let [_, _, d] = out.dims();
    steps
        .iter()
        .enumerate()
        .flat_map(|(i, &s)| values(out.clone().slice([i..i + 1, 0..s, 0..d])))
        .collect()
}

#[test]
fn the_training_forward_is_burns_forward_with_its_own_dropout() {
    let _guard = lock();
    let device = Device::flex();
    device.seed(4);
    let windows = [window(9, 6, 1), window(15, 12, 2), window(4, 3, 3)];
    let steps: Vec<usize> = windows.iter().map(Window::steps).collect();
    let mut rng = aftvo_core::rng::Rng::new(9);
    // The paper's decoder and the smoother prior's (the correction's last layer re-drawn, so
    // that the transformer's output reaches the head), without dropout: burn's passes exactly.
    for prior in [
        aftvo_nn::config::Prior::None,
        aftvo_nn::config::Prior::Smoother,
    ] {
        let mut cfg = tiny();
        cfg.model.prior = prior;
        let mut model = cfg.init(3, &device);
        model.output = burn::nn::LinearConfig::new(cfg.model.d_model, 6).init(&device);
        let b = batch(&windows, &cfg, 3, &device);
        let ours = valid_outputs(model.forward_train(&b, &mut rng), &steps);
        let burns = valid_outputs(model.forward(&b), &steps);
        assert!(
            max_diff(&ours, &burns) < 1e-5,
            "{prior:?}: training forward differs from burn's by {}",
            max_diff(&ours, &burns)
        );
    }
    // With dropout (on an autodiff device, as in training): the seed decides the masks.
    let ad = device.clone().autodiff();
    let mut cfg = tiny();
    cfg.model.dropout = 0.2;
    let model = cfg.init(3, &ad);
    let b = batch(&windows, &cfg, 3, &ad);
    let run = |seed| {
        valid_outputs(
            model.forward_train(&b, &mut aftvo_core::rng::Rng::new(seed)),
            &steps,
        )
    };
    let plain = valid_outputs(model.forward(&b), &steps);
    assert_eq!(run(5), run(5));
    assert!(max_diff(&run(5), &run(6)) > 1e-3);
    assert!(max_diff(&run(5), &plain) > 1e-3);
}

/// Two training steps of `model` on `windows` (a fresh Adam, dropout stream 1) on `devices`:
/// the stepped model and the two losses.
fn two_steps(
    mut model: aftvo_nn::Aft,
    windows: &[Window],
    cfg: &AftConfig,
    devices: &[Device],
) -> (aftvo_nn::Aft, Vec<f64>) {
    let mut optim = aftvo_nn::train::adam(cfg);
    let mut rng = aftvo_core::rng::Rng::new(1);
    let mut losses = Vec::new();
    for _ in 0..2 {
        let (m, loss) =
            aftvo_nn::train::step(model, &mut optim, windows, cfg, 3, devices, &mut rng);
        model = m;
        losses.push(loss);
    }
    (model, losses)
}

#[test]
#[allow(deprecated)] // burn 0.22 deprecates its ndarray backend: here only a second CPU device
fn training_on_two_devices_steps_as_one_device() {
    use burn::module::Module;
    let _guard = lock();
    let flex = Device::flex().autodiff();
    let ndarray = Device::ndarray().autodiff();
    let cfg = tiny();
    let windows: Vec<Window> = (0..6)
        .map(|i| window(6 + 2 * i, 4 + i, 30 + i as u64))
        .collect();
    let steps: Vec<usize> = windows.iter().map(Window::steps).collect();
    // The same initial weights on every run: drawn once on flex, moved to the main device.
    flex.seed(3);
    let init = cfg.init(3, &flex);
    let _ = init.forward(&batch(&windows, &cfg, 3, &flex));
    let stepped = |devices: &[Device]| {
        let main = &devices[0];
        let (model, losses) = two_steps(init.clone().fork(main), &windows, &cfg, devices);
        // The model stays on the main device (the gradients were moved there).
        assert!(
            model.devices().iter().all(|d| d == main),
            "the stepped model left the main device"
        );
        let probe = batch(&windows, &cfg, 3, main);
        (valid_outputs(model.forward(&probe), &steps), losses)
    };
    let (one, one_loss) = stepped(std::slice::from_ref(&flex));
    for devices in [
        vec![flex.clone(), ndarray.clone()],
        vec![ndarray.clone(), flex.clone()],
    ] {
        let (two, two_loss) = stepped(&devices);
        assert!(
            max_diff(&one, &two) < 1e-4,
            "two devices: the stepped model differs from one device's by {}",
            max_diff(&one, &two)
        );
        for (a, b) in one_loss.iter().zip(&two_loss) {
            assert!((a - b).abs() < 1e-4 * a.abs(), "loss {a} vs {b}");
        }
    }
}

#[test]
fn device_lists_parse_and_refuse_what_they_cannot_use() {
    let one = aftvo_nn::device::parse_devices("cpu").unwrap();
    assert_eq!(one, vec![Device::flex()]);
    for (list, says) in [
        ("cpu,gpu", "unknown device `gpu`"),
        ("cpu, flex", "names the device of `flex` twice"),
        ("cuda:x", "unknown device `cuda:x`"),
        ("", "unknown device ``"),
    ] {
        let err = aftvo_nn::device::parse_devices(list)
            .unwrap_err()
            .to_string();
        assert!(err.contains(says), "{list}: {err}");
    }
}

#[test]
fn micro_batches_on_threads_step_as_the_whole_batch() {
    let _guard = lock();
    let ad = Device::flex().autodiff();
    let mut cfg = tiny();
    // The weighting of both terms: windows of unequal step counts, the drift term on.
    cfg.train.drift_weight = 0.5;
    let windows: Vec<Window> = (0..7)
        .map(|i| window(5 + 3 * i, 3 + i, 10 + i as u64))
        .collect();
    let probe = batch(&windows, &cfg, 3, &ad);
    let steps: Vec<usize> = windows.iter().map(Window::steps).collect();
    let stepped = |parts: usize| {
        ad.seed(2);
        let mut cfg = cfg.clone();
        cfg.train.micro_batches = parts;
        let model = cfg.init(3, &ad);
        // burn initialises parameters lazily, in the order of first use: use them all once
        // in the same order in both runs.
        let _ = model.forward(&probe);
        let (model, losses) = two_steps(model, &windows, &cfg, std::slice::from_ref(&ad));
        (valid_outputs(model.forward(&probe), &steps), losses)
    };
    let (whole, whole_loss) = stepped(1);
    for parts in [2, 3, 7, 20] {
        let (split, loss) = stepped(parts);
        assert!(
            max_diff(&whole, &split) < 1e-5,
            "{parts} micro-batches: the stepped model differs by {}",
            max_diff(&whole, &split)
        );
        for (a, b) in whole_loss.iter().zip(&loss) {
            assert!((a - b).abs() < 1e-5 * a.abs(), "{parts}: loss {a} vs {b}");
        }
    }
}

#[test]
fn reduced_step_weights_need_the_host_decoder() {
    let _guard = lock();
    let (_, fusion) = random_fusion(3);
    let fusion = fusion
        .with_half_step_weights()
        .expect("flex decodes on the host");
    assert!(fusion.host.as_ref().is_some_and(|h| h.half_step_weights()));
    // Without a host decoder (another device, or a decoder the host does not compute) the
    // choice is refused by name, not ignored.
    let (_, mut burn_only) = random_fusion(3);
    burn_only.host = None;
    let err = burn_only
        .with_half_step_weights()
        .err()
        .expect("no host decoder")
        .to_string();
    assert!(err.contains("--device cpu"), "{err}");
    // The same for 8-bit integers; the model's own weights need no host decoder.
    let (_, fusion) = random_fusion(3);
    let fusion = fusion
        .with_step_weights(aftvo_nn::host::StepWeights::Int8)
        .expect("flex decodes on the host");
    assert_eq!(
        fusion.host.as_ref().map(|h| h.step_weights()),
        Some(aftvo_nn::host::StepWeights::Int8)
    );
    let (_, mut burn_only) = random_fusion(3);
    burn_only.host = None;
    let err = burn_only
        .with_step_weights(aftvo_nn::host::StepWeights::Int8)
        .err()
        .expect("no host decoder")
        .to_string();
    assert!(
        err.contains("8-bit") && err.contains("--device cpu"),
        "{err}"
    );
    let (_, mut burn_only) = random_fusion(3);
    burn_only.host = None;
    assert!(
        burn_only
            .with_step_weights(aftvo_nn::host::StepWeights::F32)
            .is_ok_and(|f| f.host.is_none())
    );
}
