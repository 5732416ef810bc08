//! MDN-VO with fixed weights, fixed inputs and burn's outputs, for
//! `scripts/mdn_torch_crosscheck.py` (`aftvo export-reference --mdn`): the same network in
//! PyTorch must give the same mixtures and NLL.

use super::config::MdnConfig;
use super::model::{CameraCode, MdnVo, flow_loss, nll};
use crate::RunDir;
use crate::error::Result;
use crate::reference::{floats, write_reference};
use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use std::path::Path;

/// Writes `out/weights.safetensors` and `out/reference.json`: 2 clips of 3 pairs at
/// `cfg.model.input`, random targets, a non-trivial target standardisation, and burn's
/// features, mixtures (log-weights, means, sigmas) and per-pair NLL (no dropout); and
/// `out/gradients.safetensors`: the gradient of the mean NLL with respect to every parameter
/// (same keys as the weights) in training mode (batch norm on the batch's statistics), so the
/// backward pass is checked as well as the forward one.
pub fn export_reference(cfg: &MdnConfig, seed: u64, out: &Path) -> Result<()> {
    let mut cfg = cfg.clone();
    // Dropout is on in training mode; the gradient check needs it off.
    cfg.model.dropout = 0.0;
    let cfg = &cfg;
    let dev = Device::flex();
    dev.seed(seed);
    // Per-camera standardisation rows (camera-agnostic networks have one).
    let mut mean = vec![[0.02f32, -0.01, 0.8, 0.001, -0.002, 0.0005]];
    let mut std = vec![[0.05f32, 0.03, 0.3, 0.002, 0.01, 0.003]];
    if cfg.model.camera_code > 0 {
        mean.push([-0.5, 0.01, 0.3, -0.001, 0.004, 0.0002]);
        std.push([0.3, 0.02, 0.2, 0.003, 0.02, 0.002]);
    }
    let cameras = ["CAM_A".to_string(), "CAM_B".to_string()];
    let model = MdnVo::new(cfg, &dev)
        .with_target_norm(&mean, &std)
        .with_cameras(&cameras)?;
    // Clip 0 from the second camera, clip 1 from the first, mirrored: every part of the code.
    let codes = [
        CameraCode {
            slot: 1,
            mirrored: false,
        },
        CameraCode {
            slot: 0,
            mirrored: true,
        },
    ];
    let (b, l) = (2usize, 3usize);
    let [w, h] = cfg.model.input;
    let (w, h) = (w as usize, h as usize);
    let mut rng = aftvo_core::rng::Rng::new(seed);
    let px: Vec<f32> = (0..b * l * 6 * h * w)
        .map(|_| rng.uniform() as f32 - 0.45)
        .collect();
    let y: Vec<f32> = (0..b * l)
        .flat_map(|_| {
            (0..6)
                .map(|d| mean[0][d] + std[0][d] * rng.normal() as f32)
                .collect::<Vec<_>>()
        })
        .collect();
    let pairs = Tensor::from_data(TensorData::new(px.clone(), [b * l, 6, h, w]), &dev);
    let targets = Tensor::from_data(TensorData::new(y.clone(), [b, l, 6]), &dev);
    let (features, flow) = model.features_and_flow(pairs.clone());
    let mix = model.forward(pairs, &codes, l, None);
    let nlls = nll(&mix, model.standardise(targets, &codes));
    // With a flow head: a random flow target and a mask with some cells off; the training
    // loss adds the flow loss, so its gradient is checked too.
    let [fw, fh] = cfg.flow_cells();
    let flow_target: Vec<f32> = (0..b * l * 2 * fh * fw)
        .map(|_| rng.normal() as f32)
        .collect();
    let flow_mask: Vec<f32> = (0..b * l * fh * fw)
        .map(|_| if rng.uniform() < 0.8 { 1.0 } else { 0.0 })
        .collect();
    let flow_tensors = |d: &Device| {
        (
            Tensor::<4>::from_data(TensorData::new(flow_target.clone(), [b * l, 2, fh, fw]), d),
            Tensor::<4>::from_data(TensorData::new(flow_mask.clone(), [b * l, 1, fh, fw]), d),
        )
    };
    std::fs::create_dir_all(out).map_err(|e| aftvo_core::Error::io(out, e))?;
    RunDir::save_safetensors(&model, &out.join("weights.safetensors"))?;
    // The backward pass: the same weights on the autodiff device, training mode.
    let ad = dev.clone().autodiff();
    let trained = RunDir::load_safetensors(
        MdnVo::new(cfg, &ad)
            .with_target_norm(&mean, &std)
            .with_cameras(&cameras)?,
        &out.join("weights.safetensors"),
    )?;
    let pairs_ad = Tensor::from_data(TensorData::new(px.clone(), [b * l, 6, h, w]), &ad);
    let (mix_ad, flow_ad) = trained.forward_with_flow(pairs_ad, &codes, l, None);
    let mut loss = nll(
        &mix_ad,
        trained.standardise(
            Tensor::from_data(TensorData::new(y.clone(), [b, l, 6]), &ad),
            &codes,
        ),
    )
    .mean();
    if let Some(pred) = flow_ad {
        let (target, mask) = flow_tensors(&ad);
        loss = loss + flow_loss(pred, target, mask);
    }
    // The training loss: the mean NLL (+ the flow loss with a flow head).
    let train_nll = loss.clone().into_scalar::<f32>();
    let grads = loss.backward();
    let gradients = trained.map(&mut GradOf { grads: &grads }).valid();
    RunDir::save_safetensors(&gradients, &out.join("gradients.safetensors"))?;
    let doc = serde_json::json!({
        "model": cfg.model,
        "channels": super::config::FLOWNETS_LAYERS.iter().enumerate().map(|(j, &(n, i, o, k, s))| {
            let (in1, in2) = cfg.conv12_inputs();
            let cin = [in1, in2].get(j).copied().unwrap_or_else(|| cfg.channels(i));
            serde_json::json!({"name": n, "in": cin, "out": cfg.channels(o), "k": k, "s": s})
        }).collect::<Vec<_>>(),
        "flow": match flow { Some(f) => serde_json::Value::from(floats(f)?), None => serde_json::Value::Null },
        "flow_target": flow_target,
        "flow_mask": flow_mask,
        "flow_cells": [fh, fw],
        "target_mean": mean,
        "target_std": std,
        "codes": codes.iter().map(|c| serde_json::json!({"slot": c.slot, "mirrored": c.mirrored})).collect::<Vec<_>>(),
        "shape": {"batch": b, "len": l, "height": h, "width": w},
        "pairs": px,
        "targets": y,
        "features": floats(features)?,
        "log_w": floats(mix.log_w)?,
        "mu": floats(mix.mu)?,
        "sigma": floats(mix.sigma)?,
        "nll": floats(nlls)?,
        "train_loss": train_nll,
    });
    write_reference(out, &doc)
}

/// Replaces every float parameter by its gradient (zeros for those without one: batch norm's
/// running statistics, the fixed standardisation).
struct GradOf<'a> {
    grads: &'a burn::tensor::Gradients,
}

impl burn::module::ModuleMapper for GradOf<'_> {
    fn map_float<const D: usize>(
        &mut self,
        param: burn::module::Param<Tensor<D>>,
    ) -> burn::module::Param<Tensor<D>> {
        let grads = self.grads;
        param.map(|t| t.grad(grads).unwrap_or_else(|| t.zeros_like()))
    }
}

/// Throughput of MDN-VO on random frames of the configuration's input size.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Throughput {
    /// Training: frame pairs per second (batch of `batch_size` clips × `clip_len` pairs, Adam).
    pub train_pairs_per_s: f64,
    /// Prediction: frame pairs per second (encoder in chunks of [`super::predict::CHUNK`]
    /// pairs, LSTM over the stream), as `predict_stream` computes it (on the host where the
    /// device is burn's CPU backend).
    pub predict_pairs_per_s: f64,
    /// The same prediction by burn's own forward pass, where the host computes it (None
    /// elsewhere).
    pub predict_burn_pairs_per_s: Option<f64>,
    /// Milliseconds to copy the model's weights for the host ([`super::host::HostMdn::new`]),
    /// once per predicted stream (None: the host does not compute).
    pub host_copy_ms: Option<f64>,
    /// The host encoder's convolutions on 32 pairs, one thread, by both methods
    /// (empty where the host does not compute the encoder).
    pub host_layers: Vec<super::host::LayerTime>,
    /// The host's training passes per convolution, one micro-batch's pairs on one thread.
    pub train_layers: Vec<super::host_train::TrainLayerTime>,
    /// Pairs of [`Throughput::train_layers`].
    pub train_layer_pairs: usize,
    /// Each frame's time from its arrival to its Measurement, streaming one camera frame by
    /// frame (`MdnStream`, the LSTM state carried), as `aftvo` computes it on this device.
    pub stream_frame: FrameLatency,
    /// The same by burn's forward pass, where the host computes the stream (None elsewhere).
    pub stream_frame_burn: Option<FrameLatency>,
    /// Training steps timed.
    pub train_steps: usize,
    /// Pairs predicted.
    pub predict_pairs: usize,
}

/// Pairs of [`throughput`]'s per-layer times ([`super::host::HostMdn::layer_times`]): 32, as the
/// figures in docs/performance.md.
const LAYER_PAIRS: usize = 32;

/// Frames streamed by [`throughput`]'s latency measurement.
const STREAM_FRAMES: usize = 100;

/// Per-frame latency of a streamed camera, ms.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FrameLatency {
    /// Median over the frames after the first.
    pub p50_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
    /// The longest.
    pub max_ms: f64,
    /// Frames timed.
    pub frames: usize,
}

/// Streams `frames` random frames of the configuration's input size through `model` one at a
/// time (20 Hz) and times each push after the first.
fn frame_latency(
    model: &MdnVo,
    cfg: &MdnConfig,
    frames: usize,
    burn: bool,
    device: &Device,
) -> Result<FrameLatency> {
    let model = model.clone().with_cameras(&["CAM".to_string()])?;
    let mut stream = super::predict::MdnStream::new(&model, cfg, "CAM", device)?;
    if burn {
        stream = stream.on_burn();
    }
    let [w, h] = cfg.model.input;
    let mut rng = aftvo_core::rng::Rng::new(5);
    let mut times = Vec::with_capacity(frames);
    for i in 0..=frames {
        let rgb: Vec<u8> = (0..(w * h * 3) as usize)
            .map(|_| (rng.uniform() * 255.0) as u8)
            .collect();
        let t0 = std::time::Instant::now();
        let m = stream.push(i as i64 * 50_000, rgb)?;
        let dt = t0.elapsed().as_secs_f64() * 1e3;
        if i > 0 {
            debug_assert!(m.is_some());
            times.push(dt);
        }
    }
    let n = times.len();
    Ok(FrameLatency {
        p50_ms: crate::bench::percentile(&mut times, 0.5),
        p99_ms: crate::bench::percentile(&mut times, 0.99),
        max_ms: times.iter().copied().fold(0.0, f64::max),
        frames: n,
    })
}

/// Times `steps` training steps (after one warm-up) and the prediction of `pairs` pairs.
pub fn throughput(
    cfg: &MdnConfig,
    steps: usize,
    pairs: usize,
    device: &Device,
) -> Result<Throughput> {
    let ad = device.clone().autodiff();
    ad.seed(1);
    let mut model = MdnVo::new(cfg, &ad);
    let mut optim = super::train::adam(&cfg.train);
    let (b, l) = (cfg.train.batch_size, cfg.train.clip_len);
    let [w, h] = cfg.model.input;
    let (w, h) = (w as usize, h as usize);
    let mut rng = aftvo_core::rng::Rng::new(3);
    let mut random =
        |n: usize| -> Vec<f32> { (0..n).map(|_| rng.uniform() as f32 - 0.45).collect() };
    let x = random(b * l * 6 * h * w);
    let y = random(b * l * 6);
    let mut drop_rng = aftvo_core::rng::Rng::new(4);
    // The training loop's step (`train_step`) on the batch split as `train.micro_batches` says.
    let mut step = |model: MdnVo| {
        let batches = super::train::micro_batch_ranges(b, cfg.train.micro_batches)
            .into_iter()
            .map(|r| {
                let nb = r.len();
                let px = &x[r.start * l * 6 * h * w..r.end * l * 6 * h * w];
                let t = &y[r.start * l * 6..r.end * l * 6];
                super::train::MicroBatch {
                    pairs: Tensor::from_data(TensorData::new(px.to_vec(), [nb * l, 6, h, w]), &ad),
                    targets: Tensor::from_data(TensorData::new(t.to_vec(), [nb, l, 6]), &ad),
                    codes: vec![CameraCode::default(); nb],
                    flow: None,
                }
            })
            .collect();
        super::train::train_step(
            model,
            &mut optim,
            batches,
            l,
            &cfg.train,
            cfg.train.lr,
            &mut drop_rng,
            std::slice::from_ref(&ad),
        )
        .0
    };
    model = step(model);
    let t0 = std::time::Instant::now();
    for _ in 0..steps {
        model = step(model);
    }
    let train = (steps * b * l) as f64 / t0.elapsed().as_secs_f64();
    // A micro-batch's pairs (the largest part of the batch) through the host's training
    // passes, on one thread, as each of the side-by-side micro-batches mostly runs.
    let train_layer_pairs = super::train::micro_batch_ranges(b, cfg.train.micro_batches)
        .iter()
        .map(|r| r.len())
        .max()
        .unwrap_or(b)
        * l;
    let train_layers = match super::host_train::TrainNet::for_device(&model, &ad)? {
        Some(net) if cfg.train.host_encoder => {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()
                .map_err(|e| crate::error::NnError::Device(format!("a one-thread pool: {e}")))?;
            pool.install(|| {
                net.layer_times(
                    &x[..train_layer_pairs * 6 * h * w],
                    train_layer_pairs,
                    (h, w),
                    3,
                )
            })
        }
        _ => Vec::new(),
    };
    let inf = model.valid();
    let frames = random(6 * h * w * LAYER_PAIRS.max(super::predict::CHUNK));
    // As `predict_stream`: chunks of the stream's pairs in parallel, then the LSTM; the host's
    // copy of the weights (made once per stream there) is timed apart.
    let t0 = std::time::Instant::now();
    let host = super::host::HostMdn::for_device(&inf, cfg, device)?;
    let host_copy_ms = host.as_ref().map(|_| t0.elapsed().as_secs_f64() * 1e3);
    let predict_with = |host: Option<&super::host::HostMdn>| -> Result<f64> {
        let t0 = std::time::Instant::now();
        let f = super::predict::chunk_features(
            &inf,
            host,
            0..pairs,
            |_, n| frames[..n * 6 * h * w].to_vec(),
            cfg,
            device,
        );
        let mix = super::predict::recurrent_with_context(
            &inf,
            host,
            f,
            CameraCode::default(),
            cfg.model.context,
        )?;
        let _ = floats(mix.log_w)?;
        Ok(pairs as f64 / t0.elapsed().as_secs_f64())
    };
    let predict = predict_with(host.as_ref())?;
    let predict_burn = host.as_ref().map(|_| predict_with(None)).transpose()?;
    let host_layers = host
        .as_ref()
        .map(|h| h.layer_times(&frames, LAYER_PAIRS, 5))
        .unwrap_or_default();
    let stream_frame = frame_latency(&inf, cfg, STREAM_FRAMES, false, device)?;
    let stream_frame_burn = host
        .as_ref()
        .map(|_| frame_latency(&inf, cfg, STREAM_FRAMES, true, device))
        .transpose()?;
    Ok(Throughput {
        stream_frame,
        stream_frame_burn,
        train_pairs_per_s: train,
        predict_pairs_per_s: predict,
        predict_burn_pairs_per_s: predict_burn,
        host_copy_ms,
        host_layers,
        train_layers,
        train_layer_pairs,
        train_steps: steps,
        predict_pairs: pairs,
    })
}
