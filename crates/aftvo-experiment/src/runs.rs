//! Training runs: named configurations, training with progress, and reuse of finished runs
//! (or resumption of unfinished ones) so that a rerun of an experiment trains nothing twice.

use crate::error::Result;
use crate::plot::{Figure, Series, render};
use crate::progress::{ProgressBar, bar};
use aftvo_nn::Device;
use aftvo_nn::config::AftConfig;
use aftvo_nn::run::{EpochRow, RunDir, RunState};
use aftvo_nn::train::{Progress, model_params, train_on};
use serde::Serialize;
use std::path::Path;

/// `small`, `paper`, or the AFT configuration in a TOML file (missing keys take the paper's values).
pub fn named_config(name: &str) -> Result<AftConfig> {
    Ok(match name {
        "small" => AftConfig::small(),
        "paper" => AftConfig::paper(),
        path => {
            let text = std::fs::read_to_string(path).map_err(|e| aftvo_core::Error::io(path, e))?;
            let (cfg, defaults) = AftConfig::from_toml_with_defaults(&text).map_err(|reason| {
                aftvo_nn::NnError::Config {
                    path: Some(path.into()),
                    reason,
                }
            })?;
            if !defaults.is_empty() {
                eprintln!(
                    "note: {path} does not set {} keys; they take the defaults (the paper-size model with the smoother prior): {}",
                    defaults.len(),
                    defaults.join(", ")
                );
            }
            cfg
        }
    })
}

fn plot_losses(run: &RunDir, rows: &[EpochRow]) -> Result<()> {
    let curve = |label: &str, f: fn(&EpochRow) -> f64| Series {
        label: label.into(),
        points: rows.iter().map(|r| (r.epoch as f64, f(r))).collect(),
    };
    let curves = [
        curve("train", |r| r.train_loss),
        curve("validation", |r| r.val_loss),
    ];
    render(
        &run.dir.join("loss.png"),
        &Figure::Curves {
            title: "AFT loss",
            x_desc: "epoch",
            y_desc: "loss (trans² + Ω·rot²)",
            curves: &curves,
        },
    )
}

/// Trains (or resumes) a run with a progress bar per epoch and a line per finished epoch on
/// stderr; writes `loss.png` at the end.
pub fn train_with_progress(
    data: &Path,
    cfg: &AftConfig,
    run: &RunDir,
    resume: bool,
    devices: &[Device],
) -> Result<RunState> {
    let mut current: Option<ProgressBar> = None;
    let state = train_on(data, cfg, run, resume, devices, &mut |p| match p {
        Progress::EpochStart { epoch, batches } => {
            let b = bar(batches, &format!("epoch {epoch}/{}", cfg.train.epochs));
            current = Some(b);
        }
        Progress::Batch {
            loss,
            windows_per_s,
        } => {
            if let Some(b) = &current {
                b.set_message(format!(
                    " batches · loss {loss:.4} · {windows_per_s:.1} windows/s"
                ));
                b.inc(1);
            }
        }
        Progress::EpochEnd(row) => {
            if let Some(b) = current.take() {
                b.finish_and_clear();
            }
            eprintln!(
                "epoch {:>3}: train {:.5}  val {:.5}  {:.1} s  {:.1} windows/s",
                row.epoch, row.train_loss, row.val_loss, row.seconds, row.windows_per_s
            );
        }
    })?;
    plot_losses(run, &state.history)?;
    Ok(state)
}

/// What a report says about one trained variant.
#[derive(Debug, Clone, Serialize)]
pub struct TrainedRun {
    /// The run's name (its folder under `runs/`).
    pub name: String,
    /// Cameras it was trained with (`all` or `A+B`).
    pub cameras: String,
    /// `discretiser`, `equidistant` or `none`.
    pub time_encoding: String,
    /// Whether the Source Encoding was on.
    pub source_encoding: bool,
    /// Epochs done.
    pub epochs: usize,
    /// Training seed.
    pub seed: u64,
    /// Training time summed over its epochs, s.
    pub train_seconds: f64,
    /// Best validation loss.
    pub best_val: f64,
    /// Throughput of its last epoch.
    pub windows_per_s: f64,
    /// Parameters of the model.
    pub params: usize,
}

/// Trains the variant `name` of a configuration on `data` into `runs_dir/name`, or reuses it
/// when it has finished `cfg.train.epochs` epochs, or resumes it when it has not.
pub fn ensure_run(
    runs_dir: &Path,
    name: &str,
    data: &Path,
    cfg: &AftConfig,
    dev: &Device,
) -> Result<(RunDir, TrainedRun)> {
    let run = RunDir::new(runs_dir.join(name));
    let state = match run.state()? {
        Some(s) if s.history.len() >= cfg.train.epochs => {
            eprintln!(
                "· {name}: reusing the finished run in {}",
                run.dir.display()
            );
            s
        }
        other => {
            eprintln!(
                "· training AFT {name} ({} epochs × {} windows){}",
                cfg.train.epochs,
                cfg.train.windows_per_epoch,
                if other.is_some() { ", resuming" } else { "" }
            );
            train_with_progress(data, cfg, &run, other.is_some(), std::slice::from_ref(dev))?
        }
    };
    let (model, _, _) = run.load_best(dev)?;
    let summary = TrainedRun {
        name: name.into(),
        cameras: if cfg.train.cameras.is_empty() {
            "all".into()
        } else {
            cfg.train.cameras.join("+")
        },
        time_encoding: format!("{:?}", cfg.model.time_encoding).to_lowercase(),
        source_encoding: cfg.model.source_encoding,
        epochs: state.history.len(),
        seed: cfg.train.seed,
        train_seconds: state.history.iter().map(|r| r.seconds).sum(),
        best_val: state.best_val,
        windows_per_s: state
            .history
            .last()
            .map(|r| r.windows_per_s)
            .unwrap_or(f64::NAN),
        params: model_params(&model),
    };
    Ok((run, summary))
}
