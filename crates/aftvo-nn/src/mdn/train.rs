//! MDN-VO training: random clips of the train split's camera streams, Adam, the NLL; the
//! validation split's streams are predicted as at inference (state carried along each stream)
//! after every epoch; checkpoints as the AFT's, so `--resume` loses at most one epoch.
//!
//! ```text
//! RUN/mdn.toml            the MdnConfig
//! RUN/mdn.json            cameras, target standardisation, mean motion per camera, history
//! RUN/best.safetensors    the weights with the lowest validation NLL
//! RUN/last-EEEE.bpk, RUN/optimizer-EEEE.bpk   the resumable checkpoint
//! RUN/metrics.csv         epoch, train_nll, val_nll, seconds, pairs_per_s
//! ```

use super::config::MdnConfig;
use super::data::{
    Stream, attach_flow, clip_batch, clip_flow_batch, clip_starts, load_streams, random_clips,
    target_norm,
};
use super::host::HostMdn;
use super::host_train::TrainNet;
use super::model::CameraCode;
use super::model::{MdnVo, flow_loss, mean_sq_error, nll};
use super::predict::predict_stream_with;
use crate::error::{NnError, Result};
use crate::reference::floats;
use crate::run::RunDir;
use aftvo_core::dataset::{Dataset, Split};
use aftvo_core::formats::write_atomic;
use aftvo_core::rng::Rng;
use burn::module::{Module, ModuleMapper, Param, RunningState};
use burn::optim::{GradientsAccumulator, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// One epoch's figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MdnEpoch {
    /// 1-based epoch.
    pub epoch: usize,
    /// Mean training NLL per pair (standardised units).
    pub train_nll: f64,
    /// Mean validation NLL per pair, streams predicted as at inference; `None` for the epochs
    /// `train.validate_every` skips.
    #[serde(default)]
    pub val_nll: Option<f64>,
    /// Wall time of the epoch's training, s.
    pub seconds: f64,
    /// Training frame pairs per second.
    pub pairs_per_s: f64,
    /// Mean training flow loss per batch (`train.flow_weight` > 0; units of 4 px, squared).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_flow: Option<f64>,
}

/// `RUN/mdn.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MdnState {
    /// Cameras trained on.
    pub cameras: Vec<String>,
    /// Mean of the training targets: a row per camera of `cameras` (with a camera code), one
    /// row over every camera (camera-agnostic).
    pub target_mean: Vec<[f32; 6]>,
    /// Std of the training targets, rows as `target_mean`'s.
    pub target_std: Vec<[f32; 6]>,
    /// Each camera's mean training motion (the mean-motion baseline).
    pub mean_motion: Vec<(String, [f64; 6])>,
    /// Dataset trained on.
    pub data: String,
    /// Weights the encoder started from (`--init`), if any.
    pub init: Option<String>,
    /// Finished epochs.
    pub history: Vec<MdnEpoch>,
    /// Best validation NLL so far.
    pub best_val: f64,
}

/// An MDN-VO run directory.
#[derive(Debug, Clone)]
pub struct MdnRun {
    /// Paths shared with the AFT's runs (checkpoints, best weights).
    pub run: RunDir,
}

impl MdnRun {
    /// A run directory (not created).
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        MdnRun {
            run: RunDir::new(dir),
        }
    }

    /// `mdn.toml`.
    pub fn config_path(&self) -> PathBuf {
        self.run.dir.join("mdn.toml")
    }

    fn state_path(&self) -> PathBuf {
        self.run.dir.join("mdn.json")
    }

    /// Reads `mdn.toml`.
    pub fn config(&self) -> Result<MdnConfig> {
        let p = self.config_path();
        let text = std::fs::read_to_string(&p).map_err(|e| aftvo_core::Error::io(&p, e))?;
        MdnConfig::from_toml(&text).map_err(|reason| NnError::Config {
            path: Some(p.clone()),
            reason,
        })
    }

    /// Reads `mdn.json` (None before setup).
    pub fn state(&self) -> Result<Option<MdnState>> {
        crate::run::read_state(&self.state_path())
    }

    fn write(&self, cfg: &MdnConfig, state: &MdnState) -> Result<()> {
        let dir = &self.run.dir;
        std::fs::create_dir_all(dir).map_err(|e| aftvo_core::Error::io(dir, e))?;
        write_atomic(&self.config_path(), cfg.to_toml().as_bytes())?;
        crate::run::write_state(&self.state_path(), state)?;
        let flow = cfg.learns_flow();
        let mut csv = String::from("epoch,train_nll,val_nll,seconds,pairs_per_s");
        csv.push_str(if flow { ",train_flow\n" } else { "\n" });
        for r in &state.history {
            csv.push_str(&format!(
                "{},{},{},{:.3},{:.2}",
                r.epoch,
                r.train_nll,
                r.val_nll.map(|v| v.to_string()).unwrap_or_default(),
                r.seconds,
                r.pairs_per_s
            ));
            if flow {
                csv.push_str(&format!(",{}", r.train_flow.unwrap_or(f64::NAN)));
            }
            csv.push('\n');
        }
        Ok(write_atomic(&self.run.metrics_path(), csv.as_bytes())?)
    }

    /// The best model, ready for inference.
    pub fn load_best(&self, device: &Device) -> Result<(MdnVo, MdnConfig, MdnState)> {
        let cfg = self.config()?;
        let state = self.state()?.ok_or_else(|| NnError::Unfinished {
            dir: self.run.dir.clone(),
        })?;
        let model = MdnVo::new(&cfg, device)
            .with_target_norm(&state.target_mean, &state.target_std)
            .with_cameras(&state.cameras)?;
        let model = RunDir::load_safetensors(model, &self.run.best_path())?;
        Ok((model, cfg, state))
    }
}

/// What training reports while it runs.
pub enum MdnProgress<'a> {
    /// Frames are being read (streams so far, of all).
    Loading {
        /// The split.
        split: Split,
        /// Streams.
        streams: usize,
        /// Frames.
        frames: usize,
    },
    /// An epoch starts with this many batches.
    EpochStart {
        /// 1-based epoch.
        epoch: usize,
        /// Batches.
        batches: usize,
    },
    /// A batch finished.
    Batch {
        /// Its NLL.
        nll: f64,
        /// Pairs per second so far in the epoch.
        pairs_per_s: f64,
    },
    /// An epoch finished (checkpoints written).
    EpochEnd(&'a MdnEpoch),
}

/// The learning rate of step `step` (0-based) of `steps`: `lr` decayed along a cosine to
/// `lr × lr_decay` at the last step (constant when `lr_decay` is 1).
pub fn scheduled_lr(t: &super::config::MdnTrainConfig, step: usize, steps: usize) -> f64 {
    let progress = if steps > 1 {
        (step.min(steps - 1)) as f64 / (steps - 1) as f64
    } else {
        0.0
    };
    let cosine = 0.5 * (1.0 + (std::f64::consts::PI * progress).cos());
    t.lr * (t.lr_decay + (1.0 - t.lr_decay) * cosine)
}

/// Initialises every lazy parameter of a module (burn draws a parameter's initial value at its
/// first use).
pub struct Materialise;

impl burn::module::ModuleVisitor for Materialise {
    fn visit_float<const D: usize>(
        &mut self,
        param: &burn::module::Param<burn::tensor::Tensor<D>>,
    ) {
        let _ = param.val();
    }
}

/// One micro-batch of a training step: whole clips of `l` frame pairs.
pub struct MicroBatch {
    /// Stacked pairs `[B·L, 6, H, W]` (on the autodiff device).
    pub pairs: Tensor<4>,
    /// Physical targets `[B, L, 6]`.
    pub targets: Tensor<3>,
    /// Each clip's camera.
    pub codes: Vec<CameraCode>,
    /// With flow supervision: the flow target and its mask ([`clip_flow_batch`]).
    pub flow: Option<(Tensor<4>, Tensor<4>)>,
}

impl MicroBatch {
    /// The clips `clips` of `streams` (with their flow targets when `flow`).
    pub fn of_clips(
        model: &MdnVo,
        streams: &[Stream],
        clips: &[super::data::Clip],
        cfg: &MdnConfig,
        flow: bool,
        device: &Device,
    ) -> Result<Self> {
        let (pairs, targets) = clip_batch(streams, clips, cfg, device);
        let codes = clips
            .iter()
            .map(|c| model.camera_code(&streams[c.stream].camera, c.flip))
            .collect::<Result<Vec<_>>>()?;
        let flow = flow.then(|| clip_flow_batch(streams, clips, cfg, device));
        Ok(MicroBatch {
            pairs,
            targets,
            codes,
            flow,
        })
    }
}

/// The clips of a batch of `n` split into `parts` micro-batches (at most `n`): consecutive
/// ranges of `⌈n / parts⌉` clips, the last one shorter.
pub fn micro_batch_ranges(n: usize, parts: usize) -> Vec<std::ops::Range<usize>> {
    let per = n.div_ceil(parts.clamp(1, n.max(1))).max(1);
    (0..n).step_by(per).map(|s| s..(s + per).min(n)).collect()
}

/// A training step's figures.
#[derive(Debug, Clone, Copy)]
pub struct StepLoss {
    /// The batch's mean NLL per pair (standardised units).
    pub nll: f64,
    /// The batch's flow loss (with flow supervision).
    pub flow: Option<f64>,
}

/// The device of micro-batch `i` on `devices` (the parts go round the devices in turn).
pub fn part_device(devices: &[Device], i: usize) -> &Device {
    &devices[i % devices.len()]
}

/// Sets a module's float tensors (here: one running statistic) to a value on a device.
struct SetTo<'a>(TensorData, &'a Device);

impl ModuleMapper for SetTo<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, _, _) = param.consume();
        Param::initialized(id, Tensor::from_data(self.0.clone(), self.1))
    }
}

/// Adam with the configuration's betas and burn's epsilon (1e-5), fused on the CPU
/// ([`crate::adam::FusedAdam`]).
pub fn adam(cfg: &super::config::MdnTrainConfig) -> ModuleOptimizer {
    crate::adam::FusedAdam::new(cfg.beta1 as f32, cfg.beta2 as f32, 1e-5).init()
}

/// One optimisation step of MDN-VO on a batch split into `parts` (whole clips of `l` pairs
/// each): NLL + `mean_weight` × the mean's squared error (+ `flow_weight` × the flow loss),
/// backward, Adam at `lr`, dropout masks from `dropout`.
///
/// One part is the batch as it is. With several, each part's forward and backward pass runs as
/// a task of rayon's pool (the one burn's kernels use) on its own fork of the parameters, with
/// its own dropout seed drawn from `dropout` in order (the same result for any scheduling),
/// each term weighted by the part's share of the batch (pairs; for the flow loss, covered
/// cells), and the gradients summed before one Adam step: the whole batch's step, except that
/// batch norm normalises each part by its own statistics (as PyTorch's
/// `DistributedDataParallel` without `SyncBatchNorm`) and its running statistics become the
/// parts' average (for equal parts, the whole batch's running mean; tested).
///
/// Several `devices` (autodiff devices; the model and the optimizer live on the first) are
/// burn-train's `MultiDevice` strategy, as the AFT's [`crate::train::step`]: part `i` (built on
/// `devices[i % n]`, see [`part_device`]) runs on a fork of the parameters there, and its
/// gradients and running statistics are moved to the first device before they are summed.
#[allow(clippy::too_many_arguments)]
pub fn train_step(
    model: MdnVo,
    optim: &mut ModuleOptimizer,
    parts: Vec<MicroBatch>,
    l: usize,
    cfg: &super::config::MdnTrainConfig,
    lr: f64,
    dropout: &mut Rng,
    devices: &[Device],
) -> (MdnVo, StepLoss) {
    let main = devices.first().expect("training needs a device");
    // The encoder's forward and backward passes on the host where the step runs on `flex`
    // (this step's weights, shared by every part on it).
    let host = if cfg.host_encoder {
        TrainNet::for_device(&model, main).expect("the encoder's weights are f32")
    } else {
        None
    };
    // One part: its objective (weighted by its share), gradients, NLL and flow loss (weighted),
    // and, where the host ran its encoder, the batch norms' running statistics after it.
    let run = |m: &MdnVo,
               p: MicroBatch,
               (share, flow_share): (f64, f64),
               rng: &mut Rng,
               device: &Device|
     -> (GradientsParams, f64, Option<f64>, Option<Stats>) {
        let net = host
            .as_ref()
            .filter(|_| *device == Device::flex().autodiff());
        let (mix, flow, host_pass) = match net {
            Some(net) => {
                let [n, _, h, w] = p.pairs.dims();
                let px = floats(p.pairs).expect("f32 pairs");
                let (f, cache) = net.forward(&px, n, h, w);
                let d = f.len() / n.max(1);
                let feat =
                    Tensor::<2>::from_data(TensorData::new(f, [n, d]), device).require_grad();
                let x = feat.clone().reshape([p.codes.len(), l, d]);
                let mix = m.recurrent_dropout(x, &p.codes, None, Some(rng)).0;
                (mix, None, Some((net, feat, cache)))
            }
            None => {
                let (mix, flow) = m.forward_with_flow(p.pairs, &p.codes, l, Some(rng));
                (mix, flow, None)
            }
        };
        let y = m.standardise(p.targets, &p.codes);
        let nll_mean = nll(&mix, y.clone()).mean();
        let value = nll_mean.clone().into_scalar::<f32>() as f64;
        let mut loss = if cfg.mean_weight > 0.0 {
            nll_mean + mean_sq_error(&mix, y).mean().mul_scalar(cfg.mean_weight)
        } else {
            nll_mean
        }
        .mul_scalar(share);
        let mut flow_value = None;
        if let (Some((target, mask)), Some(pred)) = (p.flow, flow) {
            let f = flow_loss(pred, target, mask);
            flow_value = Some(f.clone().into_scalar::<f32>() as f64 * flow_share);
            loss = loss + f.mul_scalar(cfg.flow_weight * flow_share);
        }
        let mut grads = loss.backward();
        let mut stats = None;
        let host_grads = host_pass.map(|(net, feat, cache)| {
            let df = feat
                .grad_remove(&mut grads)
                .expect("the features' gradient");
            let inner = df.device();
            let df = floats(df).expect("f32 gradient");
            stats = Some(running_stats(m, &cache.stats, main));
            (net.backward(cache, &df), inner)
        });
        let mut grads = GradientsParams::from_grads(grads, m);
        if let Some((g, inner)) = host_grads {
            for (id, v, shape) in g.tensors {
                match shape.len() {
                    1 => grads
                        .register::<1>(id, Tensor::from_data(TensorData::new(v, shape), &inner)),
                    _ => grads
                        .register::<4>(id, Tensor::from_data(TensorData::new(v, shape), &inner)),
                }
            }
        }
        let grads = if device == main {
            grads
        } else {
            grads.to_device(main, m)
        };
        (grads, value * share, flow_value, stats)
    };
    if parts.len() == 1 {
        let p = parts.into_iter().next().expect("one part");
        let (grads, nll, flow, stats) = run(&model, p, (1.0, 1.0), dropout, main);
        let mut model = optim.step(lr, model, grads);
        if let Some(stats) = stats {
            set_running_stats(&mut model, stats, 1.0, main);
        }
        return (model, StepLoss { nll, flow });
    }
    // Each part's share of the batch: of its pairs, and of the flow loss's covered cells.
    let total_pairs: usize = parts.iter().map(|p| p.codes.len() * l).sum();
    let cells: Vec<f64> = parts
        .iter()
        .map(|p| {
            p.flow
                .as_ref()
                .map_or(0.0, |(_, m)| m.clone().sum().into_scalar::<f32>() as f64)
        })
        .collect();
    let total_cells: f64 = cells.iter().sum();
    let shares: Vec<(f64, f64)> = parts
        .iter()
        .zip(&cells)
        .map(|(p, &c)| {
            let share = (p.codes.len() * l) as f64 / total_pairs.max(1) as f64;
            let flow_share = if total_cells > 0.0 {
                c / total_cells
            } else {
                share
            };
            (share, flow_share)
        })
        .collect();
    model.visit(&mut Materialise);
    let work: Vec<(MicroBatch, (f64, f64), u64, MdnVo)> = parts
        .into_iter()
        .zip(shares)
        .enumerate()
        .map(|(i, (p, s))| {
            let mut fork = model.clone().fork(part_device(devices, i));
            // Running statistics of its own: burn's `RunningState` is shared by clones and
            // averages updates per thread, which would make the result depend on which worker
            // ran which part.
            for b in fork.encoder.blocks_mut() {
                if let Some(bn) = &mut b.bn {
                    bn.running_mean = RunningState::new(bn.running_mean.value());
                    bn.running_var = RunningState::new(bn.running_var.value());
                }
            }
            (p, s, dropout.next_u64(), fork)
        })
        .collect();
    let results: Vec<(GradientsParams, f64, Option<f64>, Stats)> = work
        .into_par_iter()
        .enumerate()
        .map(|(i, (p, s, seed, fork))| {
            let device = part_device(devices, i);
            let (g, v, f, host_stats) = run(&fork, p, s, &mut Rng::new(seed), device);
            // Read on the thread that updated them (`value_sync` folds in this thread's update).
            let stats = host_stats.unwrap_or_else(|| {
                fork.encoder
                    .blocks()
                    .iter()
                    .map(|b| {
                        b.bn.as_ref().map(|bn| {
                            (
                                bn.running_mean.value_sync().to_device(main),
                                bn.running_var.value_sync().to_device(main),
                            )
                        })
                    })
                    .collect()
            });
            (g, v, f, stats)
        })
        .collect();
    let n = results.len() as f32;
    let mut acc = GradientsAccumulator::<MdnVo>::new();
    let (mut nll, mut flow) = (0.0, None);
    let mut sums: Option<Stats> = None;
    for (g, v, f, stats) in results {
        acc.accumulate(&model, g);
        nll += v;
        if let Some(f) = f {
            flow = Some(flow.unwrap_or(0.0) + f);
        }
        sums = Some(match sums {
            None => stats,
            Some(sums) => sums
                .into_iter()
                .zip(stats)
                .map(|(a, b)| a.zip(b).map(|((m, v), (m2, v2))| (m + m2, v + v2)))
                .collect(),
        });
    }
    let mut model = optim.step(lr, model, acc.grads());
    // On the main device: the forks' running statistics were clones of the model's, which burn
    // shares between clones, so forking one to another device moved the model's too.
    set_running_stats(&mut model, sums.unwrap_or_default(), n, main);
    (model, StepLoss { nll, flow })
}

/// Each convolution's batch-norm running mean and variance (None without batch norm).
type Stats = Vec<Option<(Tensor<1>, Tensor<1>)>>;

/// The running statistics burn's `BatchNorm` would hold after a training pass of `model` whose
/// batches had the statistics `batch` (the host's encoder: mean and biased variance per
/// channel): `(1 − momentum) · running + momentum · batch`, on `main`.
fn running_stats(model: &MdnVo, batch: &[Option<(Vec<f32>, Vec<f32>)>], main: &Device) -> Stats {
    model
        .encoder
        .blocks()
        .iter()
        .zip(batch)
        .map(|(b, s)| match (&b.bn, s) {
            (Some(bn), Some((mean, var))) => {
                let m = bn.momentum;
                let c = mean.len();
                let update = |running: Tensor<1>, v: &[f32]| {
                    running.to_device(main).mul_scalar(1.0 - m).add(
                        Tensor::<1>::from_data(TensorData::new(v.to_vec(), [c]), main)
                            .mul_scalar(m),
                    )
                };
                Some((
                    update(bn.running_mean.value(), mean),
                    update(bn.running_var.value(), var),
                ))
            }
            _ => None,
        })
        .collect()
}

/// Sets every batch norm's running statistics of `model` to `sums / n`.
fn set_running_stats(model: &mut MdnVo, sums: Stats, n: f32, main: &Device) {
    let avg = |x: Tensor<1>| SetTo(x.div_scalar(n).into_data(), main);
    for (b, sum) in model.encoder.blocks_mut().into_iter().zip(sums) {
        if let (Some(bn), Some((m, v))) = (&mut b.bn, sum) {
            bn.running_mean = bn.running_mean.clone().map(&mut avg(m));
            bn.running_var = bn.running_var.clone().map(&mut avg(v));
        }
    }
}

/// Mean NLL per pair of the streams, predicted as at inference.
pub fn stream_nll(
    model: &MdnVo,
    streams: &[Stream],
    cfg: &MdnConfig,
    device: &Device,
) -> Result<f64> {
    use rayon::prelude::*;
    // The streams in parallel (each one's chunks are too): a few short streams alone leave a
    // core idle.
    let host = HostMdn::for_device(model, cfg, device)?;
    let per_stream = streams
        .par_iter()
        .map(|s| predict_stream_with(model, host.as_ref(), s, cfg, device))
        .collect::<Result<Vec<_>>>()?;
    let (mut sum, mut n) = (0.0, 0usize);
    for v in per_stream.iter().flatten().filter_map(|p| p.nll) {
        sum += v;
        n += 1;
    }
    Ok(if n > 0 { sum / n as f64 } else { f64::NAN })
}

fn mean_motion(streams: &[Stream]) -> Vec<(String, [f64; 6])> {
    let mut out: Vec<(String, [f64; 6], usize)> = Vec::new();
    for s in streams {
        let i = match out.iter().position(|(c, _, _)| c == &s.camera) {
            Some(i) => i,
            None => {
                out.push((s.camera.clone(), [0.0; 6], 0));
                out.len() - 1
            }
        };
        for t in s.targets.iter().flatten() {
            for (acc, v) in out[i].1.iter_mut().zip(t) {
                *acc += *v as f64;
            }
            out[i].2 += 1;
        }
    }
    out.into_iter()
        .map(|(c, s, n)| (c, s.map(|v| v / n.max(1) as f64)))
        .collect()
}

/// Trains (or resumes) MDN-VO on the dataset at `data`; `init` loads a PyTorch FlowNetS
/// checkpoint into the encoder of a new run.
pub fn train_mdn(
    data: &Path,
    cfg: &MdnConfig,
    run: &MdnRun,
    resume: bool,
    init: Option<&Path>,
    device: &Device,
    progress: &mut dyn FnMut(MdnProgress<'_>),
) -> Result<MdnState> {
    train_mdn_on(
        data,
        cfg,
        run,
        resume,
        init,
        std::slice::from_ref(device),
        progress,
    )
}

/// [`train_mdn`] on several devices (`aftvo train mdn --devices`): each batch is split into at
/// least one micro-batch of whole clips per device, built on its device ([`part_device`]), their
/// gradients and batch-norm running statistics summed on the first, which holds the model,
/// Adam, validation and checkpoints ([`train_step`]). One device is [`train_mdn`].
pub fn train_mdn_on(
    data: &Path,
    cfg: &MdnConfig,
    run: &MdnRun,
    resume: bool,
    init: Option<&Path>,
    devices: &[Device],
    progress: &mut dyn FnMut(MdnProgress<'_>),
) -> Result<MdnState> {
    let device = devices.first().ok_or_else(|| NnError::Config {
        path: None,
        reason: "training needs at least one device".into(),
    })?;
    cfg.validate()
        .map_err(|reason| NnError::Config { path: None, reason })?;
    let ds = Dataset::open(data)?;
    let existing = run.state()?;
    let cfg = match (resume, &existing) {
        (true, Some(_)) => {
            let mut c = run.config()?;
            c.train.epochs = cfg.train.epochs;
            c
        }
        (true, None) => {
            return Err(NnError::NothingToResume {
                dir: run.run.dir.clone(),
            });
        }
        (false, Some(_)) => {
            return Err(NnError::RunExists {
                dir: run.run.dir.clone(),
            });
        }
        (false, None) => cfg.clone(),
    };
    let cameras = existing
        .as_ref()
        .map(|s| s.cameras.clone())
        .unwrap_or_else(|| cfg.train.cameras.clone());
    let mut train = load_streams(&ds, Some(Split::Train), &cameras, &cfg, true)?;
    let with_flow = cfg.learns_flow();
    if with_flow {
        attach_flow(&ds, &mut train, &cfg)?;
    }
    progress(MdnProgress::Loading {
        split: Split::Train,
        streams: train.len(),
        frames: train.iter().map(|s| s.t_us.len()).sum(),
    });
    let val = load_streams(&ds, Some(Split::Val), &cameras, &cfg, true)?;
    progress(MdnProgress::Loading {
        split: Split::Val,
        streams: val.len(),
        frames: val.iter().map(|s| s.t_us.len()).sum(),
    });
    let starts = clip_starts(&train, cfg.train.clip_len);
    if starts.is_empty() {
        return Err(NnError::Config {
            path: None,
            reason: format!(
                "train.clip_len = {}: no clip of that many consecutive frame pairs with ground truth in the train split of {} (are there frame indexes and a ground truth?)",
                cfg.train.clip_len,
                data.display()
            ),
        });
    }
    let mut state = match existing {
        Some(s) => s,
        None => {
            // The cameras in the order their streams come (the rig's, per sequence).
            let mut seen: Vec<String> = Vec::new();
            for s in &train {
                if !seen.contains(&s.camera) {
                    seen.push(s.camera.clone());
                }
            }
            let per_camera: &[String] = if cfg.model.camera_code > 0 {
                &seen
            } else {
                &[]
            };
            let (mean, std) = target_norm(&train, per_camera);
            MdnState {
                cameras: seen,
                target_mean: mean,
                target_std: std,
                mean_motion: mean_motion(&train),
                data: data.display().to_string(),
                init: init.map(|p| p.display().to_string()),
                history: Vec::new(),
                best_val: f64::INFINITY,
            }
        }
    };
    let val_streams = if val.is_empty() { &train } else { &val };
    let train_devices: Vec<Device> = devices.iter().map(|d| d.clone().autodiff()).collect();
    let train_device = &train_devices[0];
    let mut model = {
        // The backend's random generator is one for the process: seeding it and drawing the
        // initial weights (burn draws them lazily, at a parameter's first use: all of them
        // here) is one step, whatever other training runs beside this one.
        static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());
        let _one = INIT.lock().unwrap_or_else(|p| p.into_inner());
        train_device.seed(cfg.train.seed);
        let model = MdnVo::new(&cfg, train_device);
        model.visit(&mut Materialise);
        model
    }
    .with_target_norm(&state.target_mean, &state.target_std)
    .with_cameras(&state.cameras)?;
    if state.history.is_empty()
        && let Some(p) = init
    {
        if cfg.model.correlation > 0 {
            return Err(NnError::Config {
                path: None,
                reason: format!(
                    "--init {}: a FlowNetS checkpoint's conv1 reads 6 stacked channels, this network's (model.correlation = {}) reads each frame's 3",
                    p.display(),
                    cfg.model.correlation
                ),
            });
        }
        model.encoder = super::import::load_flownets(model.encoder, p)?;
    }
    let mut optim = adam(&cfg.train);
    if !state.history.is_empty() {
        (model, optim) = run.run.load_last(model, optim, state.history.len())?;
    }
    run.write(&cfg, &state)?;
    let l = cfg.train.clip_len;
    for epoch in state.history.len() + 1..=cfg.train.epochs {
        let mut rng = Rng::derive(cfg.train.seed, epoch as u64);
        let mut dropout = Rng::derive(cfg.train.seed.wrapping_mul(1_000_003), epoch as u64);
        let clips = random_clips(
            &starts,
            cfg.train.clips_per_epoch,
            l,
            cfg.train.photometric,
            cfg.train.flip,
            &mut rng,
        );
        let batches: Vec<_> = clips.chunks(cfg.train.batch_size).collect();
        progress(MdnProgress::EpochStart {
            epoch,
            batches: batches.len(),
        });
        let t0 = Instant::now();
        let (mut sum, mut pairs, mut flow_sum) = (0.0, 0usize, 0.0);
        let per_epoch = batches.len();
        for (i, chunk) in batches.into_iter().enumerate() {
            let parts = micro_batch_ranges(
                chunk.len(),
                cfg.train.micro_batches.max(train_devices.len()),
            )
            .into_iter()
            .enumerate()
            .map(|(k, r)| {
                let on = part_device(&train_devices, k);
                MicroBatch::of_clips(&model, &train, &chunk[r], &cfg, with_flow, on)
            })
            .collect::<Result<Vec<_>>>()?;
            let step = (epoch - 1) * per_epoch + i;
            let lr = scheduled_lr(&cfg.train, step, cfg.train.epochs * per_epoch);
            let (next, losses) = train_step(
                model,
                &mut optim,
                parts,
                l,
                &cfg.train,
                lr,
                &mut dropout,
                &train_devices,
            );
            model = next;
            let value = losses.nll;
            if !value.is_finite() {
                return Err(NnError::Diverged { epoch, loss: value });
            }
            flow_sum += losses.flow.unwrap_or(0.0);
            sum += value * (chunk.len() * l) as f64;
            pairs += chunk.len() * l;
            progress(MdnProgress::Batch {
                nll: value,
                pairs_per_s: pairs as f64 / t0.elapsed().as_secs_f64().max(1e-9),
            });
        }
        let seconds = t0.elapsed().as_secs_f64();
        let validate = epoch % cfg.train.validate_every == 0 || epoch == cfg.train.epochs;
        let val_nll = if validate {
            let valid = model.valid();
            let val_nll = stream_nll(&valid, val_streams, &cfg, device)?;
            if val_nll < state.best_val || !state.best_val.is_finite() {
                state.best_val = val_nll;
                RunDir::save_safetensors(&valid, &run.run.best_path())?;
            }
            Some(val_nll)
        } else {
            None
        };
        let row = MdnEpoch {
            epoch,
            train_nll: sum / pairs.max(1) as f64,
            val_nll,
            seconds,
            pairs_per_s: pairs as f64 / seconds.max(1e-9),
            train_flow: with_flow.then(|| flow_sum / per_epoch.max(1) as f64),
        };
        run.run.save_last(&model, &optim, epoch)?;
        state.history.push(row);
        run.write(&cfg, &state)?;
        run.run.prune_checkpoints(epoch)?;
        progress(MdnProgress::EpochEnd(state.history.last().expect("pushed")));
    }
    Ok(state)
}
