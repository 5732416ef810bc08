//! Training: random windows of the train split, Adam, validation each epoch, checkpoints that
//! make `--resume` lose at most one epoch and reproduce the uninterrupted run.

use crate::batch::batch;
use crate::config::AftConfig;
use crate::data::{
    Augment, fit_norm, fit_residual_norm, fit_target_norm, load_split, random_windows,
    tiling_windows,
};
use crate::error::{NnError, Result};
use crate::features::{Calibration, CameraSet, FeatureNorm, Window};
use crate::mdn::train::Materialise;
use crate::model::Aft;
use crate::run::{EpochRow, RunDir, RunState};
use aftvo_core::dataset::{Dataset, Split};
use aftvo_core::rng::Rng;
use burn::module::Module;
use burn::optim::{GradientsAccumulator, GradientsParams, ModuleOptimizer};
use burn::tensor::Device;
use rayon::prelude::*;
use std::path::Path;
use std::time::Instant;

/// Tag of the dropout masks' random stream (derived from the seed and the epoch).
const DROPOUT_STREAM: u64 = 0x0d20_9000_0000_0000;

/// What training reports while it runs.
pub enum Progress<'a> {
    /// An epoch starts with this many batches.
    EpochStart {
        /// 1-based epoch.
        epoch: usize,
        /// Batches in it.
        batches: usize,
    },
    /// A batch finished.
    Batch {
        /// Its loss.
        loss: f64,
        /// Windows per second so far in this epoch.
        windows_per_s: f64,
    },
    /// An epoch finished (checkpoints written).
    EpochEnd(&'a EpochRow),
}

/// Adam with the configuration's betas and epsilon ([`crate::adam::FusedAdam`]: burn's
/// arithmetic in one pass per parameter on the CPU).
pub fn adam(cfg: &AftConfig) -> ModuleOptimizer {
    crate::adam::FusedAdam::new(cfg.train.beta1, cfg.train.beta2, cfg.train.epsilon).init()
}

/// One optimisation step on the windows `chunk`: the paper's loss (+ the drift term), backward,
/// Adam, with dropout drawn from `rng` ([`Aft::forward_train`]). With `train.micro_batches` > 1
/// the batch is split and each micro-batch's forward and backward pass runs as a task of rayon's pool
/// (with its own seed, drawn from `rng` in order: the same result for any scheduling), each loss
/// weighted by its share of the batch's steps (windows for the drift term) so that the summed
/// gradients are the whole batch's. Returns the updated model and the batch's loss.
///
/// Several `devices` (autodiff devices; the model and the optimizer live on the first) are
/// burn-train's `MultiDevice` strategy with the optimizer on the main device: the batch is
/// split into at least one micro-batch per device, micro-batch `i` runs on `devices[i % n]` on
/// a fork of the parameters there, and its gradients are moved to the first device
/// (`GradientsParams::to_device`) and summed before the one Adam step.
#[allow(clippy::too_many_arguments)]
pub fn step(
    model: Aft,
    optim: &mut ModuleOptimizer,
    chunk: &[Window],
    cfg: &AftConfig,
    n_cameras: usize,
    devices: &[Device],
    rng: &mut Rng,
) -> (Aft, f64) {
    let main = devices.first().expect("training needs a device");
    let parts = cfg
        .train
        .micro_batches
        .max(devices.len())
        .clamp(1, chunk.len().max(1));
    let total_steps: usize = chunk.iter().map(Window::steps).sum();
    let per = chunk.len().div_ceil(parts);
    // One micro-batch: its share-weighted objective, its gradients, its loss.
    let run = |m: &Aft, part: &[Window], seed: u64, device: &Device| -> (GradientsParams, f64) {
        let mut rng = Rng::new(seed);
        let b = batch(part, cfg, n_cameras, device);
        let pred = m.forward_train(&b, &mut rng);
        let steps: usize = b.steps.iter().sum();
        let mut loss = m
            .loss(pred.clone(), &b, cfg.train.omega)
            .mul_scalar(steps as f64 / total_steps.max(1) as f64);
        if cfg.train.drift_weight > 0.0 {
            loss = loss
                + m.drift_loss(pred, &b, cfg.train.omega).mul_scalar(
                    cfg.train.drift_weight * part.len() as f64 / chunk.len().max(1) as f64,
                );
        }
        let value = loss.clone().into_scalar::<f32>() as f64;
        let grads = GradientsParams::from_grads(loss.backward(), m);
        if device == main {
            (grads, value)
        } else {
            (grads.to_device(main, m), value)
        }
    };
    let work: Vec<(&[Window], u64)> = chunk
        .chunks(per.max(1))
        .map(|p| (p, rng.next_u64()))
        .collect();
    let (grads, value) = if work.len() == 1 {
        run(&model, work[0].0, work[0].1, main)
    } else {
        // Each micro-batch works on its own fork of the parameters (fresh autodiff leaves with
        // the same parameter ids), so the passes build and walk separate graphs. burn initialises
        // parameters lazily and a fork of an uninitialised one draws its own values: make them
        // real first.
        model.visit(&mut Materialise);
        let on = |i: usize| &devices[i % devices.len()];
        let forks: Vec<Aft> = (0..work.len()).map(|i| model.clone().fork(on(i))).collect();
        // On rayon's pool (the one burn's kernels use): nested parallel kernels are stolen by
        // the idle worker instead of oversubscribing the cores (measured: 67–81 windows/s
        // against 40–60 with a thread per micro-batch, small configuration on 2 cores).
        let results: Vec<(GradientsParams, f64)> = work
            .par_iter()
            .zip(forks.into_par_iter())
            .enumerate()
            .map(|(i, (&(part, seed), m))| run(&m, part, seed, on(i)))
            .collect();
        let mut acc = GradientsAccumulator::<Aft>::new();
        let mut value = 0.0;
        for (g, v) in results {
            acc.accumulate(&model, g);
            value += v;
        }
        (acc.grads(), value)
    };
    (optim.step(cfg.train.lr, model, grads), value)
}

/// Mean training objective (the paper's loss + the drift term) over `windows`, without
/// dropout or gradients.
pub fn evaluate(
    model: &Aft,
    windows: &[Window],
    cfg: &AftConfig,
    n_cameras: usize,
    device: &Device,
) -> f64 {
    let mut sum = 0.0;
    let mut steps = 0.0;
    for chunk in windows.chunks(cfg.train.batch_size.max(1)) {
        let b = batch(chunk, cfg, n_cameras, device);
        let n: usize = b.steps.iter().sum();
        let pred = model.forward(&b);
        let mut loss = model
            .loss(pred.clone(), &b, cfg.train.omega)
            .into_scalar::<f32>() as f64;
        if cfg.train.drift_weight > 0.0 {
            loss += cfg.train.drift_weight
                * model
                    .drift_loss(pred, &b, cfg.train.omega)
                    .into_scalar::<f32>() as f64;
        }
        sum += loss * n as f64;
        steps += n as f64;
    }
    if steps > 0.0 { sum / steps } else { f64::NAN }
}

/// Trains (or resumes) a run on the dataset at `data`.
pub fn train(
    data: &Path,
    cfg: &AftConfig,
    run: &RunDir,
    resume: bool,
    device: &Device,
    progress: &mut dyn FnMut(Progress<'_>),
) -> Result<RunState> {
    train_on(
        data,
        cfg,
        run,
        resume,
        std::slice::from_ref(device),
        progress,
    )
}

/// [`train`] on several devices (`aftvo train aft --devices`): each batch's micro-batches
/// spread over them ([`step`]); the model, the optimizer, the validation and the checkpoints
/// on the first.
pub fn train_on(
    data: &Path,
    cfg: &AftConfig,
    run: &RunDir,
    resume: bool,
    devices: &[Device],
    progress: &mut dyn FnMut(Progress<'_>),
) -> Result<RunState> {
    cfg.validate()
        .map_err(|reason| NnError::Config { path: None, reason })?;
    let device = devices.first().ok_or_else(|| NnError::Config {
        path: None,
        reason: "training needs at least one device".into(),
    })?;
    let ds = Dataset::open(data)?;
    let train_devices: Vec<Device> = devices.iter().map(|d| d.clone().autodiff()).collect();
    let train_device = &train_devices[0];
    let (cfg, mut state) = match (resume, run.state()?) {
        (true, Some(state)) => (run.config()?.with_epochs(cfg.train.epochs), state),
        (true, None) => {
            return Err(NnError::NothingToResume {
                dir: run.dir.clone(),
            });
        }
        (false, Some(_)) => {
            return Err(NnError::RunExists {
                dir: run.dir.clone(),
            });
        }
        (false, None) => {
            let cameras = CameraSet::of(&ds, &cfg.train.cameras)?;
            let n = cameras.cameras.len();
            let identity = Calibration::identity(n);
            let calibration = if cfg.train.calibrate {
                let raw = load_split(&ds, Split::Train, &cameras, &identity, cfg)?;
                Calibration::fit(raw.iter().map(|s| (&s.features, &s.gt)), n)
            } else {
                identity
            };
            let seqs = load_split(&ds, Split::Train, &cameras, &calibration, cfg)?;
            let norm = fit_norm(&seqs, cfg.feature_dim());
            let target_norm = fit_target_norm(&seqs);
            // The residuals of a sample of training windows (their own random stream).
            let sample = random_windows(
                &seqs,
                512,
                cfg.train.window_s,
                &norm,
                Augment::default(),
                &mut Rng::derive(cfg.train.seed, u64::MAX),
            );
            let residual_norm = fit_residual_norm(&sample);
            (
                cfg.clone(),
                RunState {
                    cameras,
                    norm,
                    target_norm,
                    calibration,
                    residual_norm,
                    data: data.display().to_string(),
                    history: Vec::new(),
                    best_val: f64::INFINITY,
                    causal_poses: None,
                },
            )
        }
    };
    run.write_config(&cfg)?;
    let n_cameras = state.cameras.cameras.len();
    let cal = &state.calibration;
    let train_seqs = load_split(&ds, Split::Train, &state.cameras, cal, &cfg)?;
    let val_seqs = load_split(&ds, Split::Val, &state.cameras, cal, &cfg)?;
    if train_seqs.is_empty() {
        return Err(aftvo_core::Error::EmptySplit {
            dir: data.to_path_buf(),
            split: Split::Train,
        }
        .into());
    }
    let norm: FeatureNorm = state.norm.clone();
    let val_windows = tiling_windows(
        if val_seqs.is_empty() {
            &train_seqs
        } else {
            &val_seqs
        },
        cfg.train.window_s,
        &norm,
    );

    train_device.seed(cfg.train.seed);
    let mut model = cfg
        .init(n_cameras, train_device)
        .with_target_norm(&state.target_norm.mean, &state.target_norm.std)
        .with_residual_norm(&state.residual_norm.mean, &state.residual_norm.std);
    let mut optim = adam(&cfg);
    if !state.history.is_empty() {
        (model, optim) = run.load_last(model, optim, state.history.len())?;
    }
    if state.history.is_empty() && model.has_prior() && state.best_val.is_infinite() {
        // With a prior the untrained model is that prior: the best checkpoint starts as it, so
        // training can only keep or improve the validation loss of the classical fusion.
        let valid_model = model.valid();
        let val0 = evaluate(&valid_model, &val_windows, &cfg, n_cameras, device);
        if val0.is_finite() {
            state.best_val = val0;
            RunDir::save_safetensors(&valid_model, &run.best_path())?;
            run.write_state(&state)?;
        }
    }
    let start_epoch = state.history.len() + 1;
    for epoch in start_epoch..=cfg.train.epochs {
        // Everything random in an epoch derives from (seed, epoch): a resumed run repeats it.
        for d in &train_devices {
            d.seed(
                cfg.train
                    .seed
                    .wrapping_mul(1_000_003)
                    .wrapping_add(epoch as u64),
            );
        }
        let mut rng = Rng::derive(cfg.train.seed, epoch as u64);
        let mut drop_rng = Rng::derive(cfg.train.seed ^ DROPOUT_STREAM, epoch as u64);
        let windows = random_windows(
            &train_seqs,
            cfg.train.windows_per_epoch,
            cfg.train.window_s,
            &norm,
            Augment::of(&cfg),
            &mut rng,
        );
        if windows.is_empty() {
            return Err(NnError::Config {
                path: None,
                reason: format!(
                    "train.window_s = {} s: no training window fits in the train split (its sequences are shorter, or hold no measurement of the cameras)",
                    cfg.train.window_s
                ),
            });
        }
        let batches: Vec<&[Window]> = windows.chunks(cfg.train.batch_size.max(1)).collect();
        progress(Progress::EpochStart {
            epoch,
            batches: batches.len(),
        });
        let t0 = Instant::now();
        let mut loss_sum = 0.0;
        let mut done = 0usize;
        for chunk in &batches {
            let value;
            (model, value) = step(
                model,
                &mut optim,
                chunk,
                &cfg,
                n_cameras,
                &train_devices,
                &mut drop_rng,
            );
            if !value.is_finite() {
                return Err(NnError::Diverged { epoch, loss: value });
            }
            loss_sum += value * chunk.len() as f64;
            done += chunk.len();
            progress(Progress::Batch {
                loss: value,
                windows_per_s: done as f64 / t0.elapsed().as_secs_f64().max(1e-9),
            });
        }
        let seconds = t0.elapsed().as_secs_f64();
        let valid_model = model.valid();
        let val_loss = evaluate(&valid_model, &val_windows, &cfg, n_cameras, device);
        let row = EpochRow {
            epoch,
            train_loss: loss_sum / done.max(1) as f64,
            val_loss,
            seconds,
            windows_per_s: done as f64 / seconds.max(1e-9),
        };
        if val_loss < state.best_val || !state.best_val.is_finite() {
            state.best_val = val_loss;
            RunDir::save_safetensors(&valid_model, &run.best_path())?;
        }
        run.save_last(&model, &optim, epoch)?;
        state.history.push(row);
        run.write_state(&state)?;
        run.prune_checkpoints(epoch)?;
        progress(Progress::EpochEnd(
            state.history.last().expect("just pushed"),
        ));
    }
    if start_epoch <= cfg.train.epochs || state.causal_poses.is_none() {
        // How causal fusion reads the windows, chosen on the validation split with the best
        // checkpoint (a run whose choice was cut off makes it when resumed).
        // Without a validation split there is nothing to choose on: the steps.
        state.causal_poses = if ds.index.sequences.iter().any(|e| e.split == Split::Val) {
            let fusion = crate::fuse::Fusion::load(run, device)?;
            let val = ds.load_split(Split::Val, &[])?;
            crate::fuse::choose_causal_output(&fusion, &val, cfg.train.window_s)?
        } else {
            None
        };
        run.write_state(&state)?;
    }
    Ok(state)
}

impl AftConfig {
    /// The same configuration with another number of epochs.
    pub fn with_epochs(mut self, epochs: usize) -> Self {
        self.train.epochs = epochs;
        self
    }
}

/// Re-exported for callers that train by hand.
pub fn model_params(model: &Aft) -> usize {
    model.num_params()
}
