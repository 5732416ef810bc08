//! A run directory: configuration, camera set, feature normalisation, checkpoints, metrics.
//!
//! ```text
//! RUN/config.toml        the AftConfig (every hyper-parameter)
//! RUN/run.json           cameras (names, T_body_cam), feature normalisation, dataset, epochs done
//! RUN/best.safetensors   the weights with the lowest validation loss
//! RUN/last-EEEE.bpk      the weights after finished epoch EEEE (burnpack: keeps parameter ids)
//! RUN/optimizer-EEEE.bpk Adam's state after epoch EEEE
//! ```
//!
//! Crash safety: every file is written to a temporary name and renamed; the checkpoint of
//! epoch E is complete before `run.json` says E epochs are done, and the older checkpoints go
//! only after that, so a run killed at any instant resumes from a consistent epoch.
//!
//! ```text
//! RUN/metrics.csv        epoch, train_loss, val_loss, seconds, windows_per_s
//! ```

use crate::config::AftConfig;
use crate::features::{Calibration, CameraSet, FeatureNorm};
use crate::model::Aft;
use aftvo_core::formats::write_atomic;
use burn::module::Module;
use burn::tensor::Device;
use burn_store::{BurnpackStore, ModuleSnapshot, SafetensorsStore};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub use crate::error::{NnError, Result};

/// One row of `metrics.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRow {
    /// 1-based epoch.
    pub epoch: usize,
    /// Mean training loss.
    pub train_loss: f64,
    /// Validation loss (teacher forced, no dropout).
    pub val_loss: f64,
    /// Wall time of the epoch, s.
    pub seconds: f64,
    /// Training windows per second.
    pub windows_per_s: f64,
}

/// `run.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunState {
    /// Cameras in Source-Encoding order.
    pub cameras: CameraSet,
    /// Feature normalisation fitted on the training split.
    pub norm: FeatureNorm,
    /// Target (relative pose) standardisation fitted on the training split.
    pub target_norm: FeatureNorm,
    /// Per-camera variance factors fitted on the training split (empty: none).
    #[serde(default)]
    pub calibration: Calibration,
    /// Standardisation of the residuals `target − prior` (with a prior).
    #[serde(default = "FeatureNorm::identity6")]
    pub residual_norm: FeatureNorm,
    /// Dataset the run was trained on.
    pub data: String,
    /// Finished epochs, with their metrics.
    pub history: Vec<EpochRow>,
    /// Best validation loss so far.
    pub best_val: f64,
    /// What causal fusion's poses are ([`crate::fuse::PoseOutput`]), chosen on the validation
    /// split when training ends ([`crate::fuse::choose_causal_output`]); `None` (and runs from
    /// before the choice existed): the composed steps.
    #[serde(default)]
    pub causal_poses: Option<crate::fuse::OutputChoice>,
}

/// Reads a run's JSON state file (None if it does not exist yet).
pub(crate) fn read_state<T: serde::de::DeserializeOwned>(p: &Path) -> Result<Option<T>> {
    if !p.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(p).map_err(|e| aftvo_core::Error::io(p, e))?;
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| NnError::RunState {
            path: p.to_path_buf(),
            reason: e.to_string(),
        })
}

/// Writes a run's JSON state file atomically.
pub(crate) fn write_state<T: Serialize>(p: &Path, state: &T) -> Result<()> {
    let json = serde_json::to_string_pretty(state).map_err(|e| NnError::RunState {
        path: p.to_path_buf(),
        reason: e.to_string(),
    })?;
    Ok(write_atomic(p, json.as_bytes())?)
}

/// Paths of a run directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    /// The folder.
    pub dir: PathBuf,
}

fn store_err(path: &Path, e: impl std::fmt::Debug) -> NnError {
    NnError::Store {
        path: path.to_path_buf(),
        message: format!("{e:?}"),
    }
}

impl RunDir {
    /// A run directory (not created).
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        RunDir { dir: dir.into() }
    }

    /// `config.toml`.
    pub fn config_path(&self) -> PathBuf {
        self.dir.join("config.toml")
    }

    /// `best.safetensors`.
    pub fn best_path(&self) -> PathBuf {
        self.dir.join("best.safetensors")
    }

    /// `metrics.csv`.
    pub fn metrics_path(&self) -> PathBuf {
        self.dir.join("metrics.csv")
    }

    /// Reads `config.toml`.
    pub fn config(&self) -> Result<AftConfig> {
        let p = self.config_path();
        let text = std::fs::read_to_string(&p).map_err(|e| aftvo_core::Error::io(&p, e))?;
        let (mut cfg, defaulted) =
            AftConfig::from_toml_with_defaults(&text).map_err(|reason| NnError::Config {
                path: Some(p.clone()),
                reason,
            })?;
        // A run written before `model.prior_gate` existed was trained with an ungated prior
        // (its config.toml lists every key, so the key's absence says so).
        if defaulted.iter().any(|k| k.starts_with("model.prior_gate ")) {
            cfg.model.prior_gate = 0.0;
        }
        Ok(cfg)
    }

    /// Writes `config.toml`.
    pub fn write_config(&self, cfg: &AftConfig) -> Result<()> {
        std::fs::create_dir_all(&self.dir).map_err(|e| aftvo_core::Error::io(&self.dir, e))?;
        Ok(write_atomic(&self.config_path(), cfg.to_toml().as_bytes())?)
    }

    /// Reads `run.json` (None if the run has not finished an epoch or been set up).
    pub fn state(&self) -> Result<Option<RunState>> {
        read_state(&self.dir.join("run.json"))
    }

    /// Writes `run.json` and `metrics.csv` (atomically, after the checkpoints).
    pub fn write_state(&self, state: &RunState) -> Result<()> {
        write_state(&self.dir.join("run.json"), state)?;
        let mut csv = String::from("epoch,train_loss,val_loss,seconds,windows_per_s\n");
        for r in &state.history {
            csv.push_str(&format!(
                "{},{},{},{:.3},{:.2}\n",
                r.epoch, r.train_loss, r.val_loss, r.seconds, r.windows_per_s
            ));
        }
        Ok(write_atomic(&self.metrics_path(), csv.as_bytes())?)
    }

    /// Saves weights as safetensors (via a temporary file, then rename).
    pub fn save_safetensors<M: Module>(model: &M, path: &Path) -> Result<()> {
        let tmp = path.with_extension("safetensors.tmp");
        let mut store = SafetensorsStore::from_file(&tmp).overwrite(true);
        model
            .save_into(&mut store)
            .map_err(|e| store_err(path, e))?;
        std::fs::rename(&tmp, path).map_err(|e| aftvo_core::Error::io(path, e))?;
        Ok(())
    }

    /// Loads safetensors weights into a model of the right shape.
    pub fn load_safetensors<M: Module>(mut model: M, path: &Path) -> Result<M> {
        let mut store = SafetensorsStore::from_file(path);
        model
            .load_from(&mut store)
            .map_err(|e| store_err(path, e))?;
        Ok(model)
    }

    /// The resumable checkpoint of `epoch`: weights, optimizer state.
    pub fn checkpoint_paths(&self, epoch: usize) -> (PathBuf, PathBuf) {
        (
            self.dir.join(format!("last-{epoch:04}.bpk")),
            self.dir.join(format!("optimizer-{epoch:04}.bpk")),
        )
    }

    /// Saves the resumable checkpoint of `epoch` (weights with parameter ids, optimizer state),
    /// each through a temporary file; [`RunDir::prune_checkpoints`] removes older ones once
    /// `run.json` names this epoch.
    pub fn save_last<M: Module>(
        &self,
        model: &M,
        optim: &burn::optim::ModuleOptimizer,
        epoch: usize,
    ) -> Result<()> {
        let (last, opt) = self.checkpoint_paths(epoch);
        let tmp = self.dir.join("last.tmp.bpk");
        let mut store = BurnpackStore::from_file(&tmp)
            .overwrite(true)
            .auto_extension(false);
        model
            .save_into(&mut store)
            .map_err(|e| store_err(&last, e))?;
        std::fs::rename(&tmp, &last).map_err(|e| aftvo_core::Error::io(&last, e))?;
        let tmp = self.dir.join("optimizer.tmp.bpk");
        optim.save(&tmp).map_err(|e| store_err(&opt, e))?;
        std::fs::rename(&tmp, &opt).map_err(|e| aftvo_core::Error::io(&opt, e))?;
        Ok(())
    }

    /// Removes the checkpoints of every epoch but `keep` (and leftover temporary files).
    pub fn prune_checkpoints(&self, keep: usize) -> Result<()> {
        let (a, b) = self.checkpoint_paths(keep);
        let entries =
            std::fs::read_dir(&self.dir).map_err(|e| aftvo_core::Error::io(&self.dir, e))?;
        for e in entries.flatten() {
            let p = e.path();
            let name = e.file_name().to_string_lossy().into_owned();
            let old_checkpoint = (name.starts_with("last-") || name.starts_with("optimizer-"))
                && name.ends_with(".bpk")
                && p != a
                && p != b;
            // Temporary files of a write that a crash interrupted.
            let temporary = name.ends_with(".tmp.bpk")
                || name.ends_with(".safetensors.tmp")
                || (name.starts_with('.') && name.contains(".tmp"));
            let stale = old_checkpoint || temporary;
            if stale {
                std::fs::remove_file(&p).map_err(|e| aftvo_core::Error::io(&p, e))?;
            }
        }
        Ok(())
    }

    /// Loads the resumable checkpoint of `epoch` into `model` and `optim`.
    pub fn load_last<M: Module>(
        &self,
        mut model: M,
        optim: burn::optim::ModuleOptimizer,
        epoch: usize,
    ) -> Result<(M, burn::optim::ModuleOptimizer)> {
        let (last, opt) = self.checkpoint_paths(epoch);
        for p in [&last, &opt] {
            if !p.exists() {
                return Err(NnError::Store {
                    path: p.clone(),
                    message: format!(
                        "run.json says {epoch} epochs are done but their checkpoint is missing; start the run again"
                    ),
                });
            }
        }
        let mut store = BurnpackStore::from_file(&last).auto_extension(false);
        model
            .load_from(&mut store)
            .map_err(|e| store_err(&last, e))?;
        let optim = optim.load(&opt).map_err(|e| store_err(&opt, e))?;
        Ok((model, optim))
    }

    /// The best model of a finished run, ready for inference.
    pub fn load_best(&self, device: &Device) -> Result<(Aft, AftConfig, RunState)> {
        let cfg = self.config()?;
        let state = self.state()?.ok_or_else(|| NnError::Unfinished {
            dir: self.dir.clone(),
        })?;
        let model = cfg
            .init(state.cameras.cameras.len(), device)
            .with_target_norm(&state.target_norm.mean, &state.target_norm.std)
            .with_residual_norm(&state.residual_norm.mean, &state.residual_norm.std);
        let model = Self::load_safetensors(model, &self.best_path())?;
        Ok((model.no_grad(), cfg, state))
    }
}
