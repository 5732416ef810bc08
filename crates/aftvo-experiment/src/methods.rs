//! The methods that turn a sequence's measurements into a body trajectory at its query times
//! (the ground-truth stamps): one camera dead-reckoned, the EKF, interpolation fusion and the
//! AFT. A new method (MDN-VO on images, say) is one more [`Estimator`] variant.

use crate::error::{Context, Result};
use crate::progress::bar;
use aftvo_core::Trajectory;
use aftvo_core::dataset::SequenceData;
use aftvo_filter::ekf::{EkfConfig, run_ekf};
use aftvo_filter::interp::interpolation_fusion;
use aftvo_filter::single::single_camera;
use aftvo_filter::smoother::fixed_lag_smoother;
use aftvo_filter::tune::{Grid, GridPoint, TuneSequence, grid_search};
use aftvo_nn::fuse::{Fusion, Queries, StreamFuser, fuse_recorded};
use serde::{Serialize, Serializer};
use std::path::Path;

/// A method as the results name it.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Method {
    /// One camera's measurements dead-reckoned (the paper's MDN-VO row).
    SingleCamera,
    /// The asynchronous EKF.
    Ekf,
    /// Interpolation fusion.
    Interpolation,
    /// The AFT as `aftvo fuse` runs it (2 s windows every 1 s: up to 1 s of look-ahead).
    Aft,
    /// The AFT deciding every query from the measurements arrived by its time (look-ahead 0),
    /// its poses the steps corrected towards the latest estimate (`aftvo fuse --lag 0`).
    AftCausal,
    /// The same windows, each step's motion as decided composed without correction
    /// (`aftvo fuse --lag 0 --poses steps`).
    AftCausalSteps,
    /// The AFT deciding every query 1 s after its time (a window ending there).
    AftLag,
    /// The fixed-lag RTS smoother with the EKF's model, look-ahead 0.
    SmootherCausal,
    /// The fixed-lag RTS smoother, look-ahead 1 s (the AFT's longest).
    Smoother,
}

impl Method {
    /// The name in tables and files.
    pub fn name(self) -> &'static str {
        match self {
            Method::SingleCamera => "Single camera",
            Method::Ekf => "EKF",
            Method::Interpolation => "Interpolation",
            Method::Aft => "AFT-VO",
            Method::AftCausal => "AFT-VO, causal",
            Method::AftCausalSteps => "AFT-VO, causal steps",
            Method::AftLag => "AFT-VO, 1 s lag",
            Method::SmootherCausal => "RTS smoother, causal",
            Method::Smoother => "RTS smoother, 1 s lag",
        }
    }

    /// Seconds of measurements after a query that the method may use (at most): 0 for the causal
    /// ones, the AFT's stride for the AFT (its default: half of a 2 s window, so 0–1 s), the lag
    /// of the lagged ones; interpolation needs the next frame of every camera (about 0.1 s).
    pub fn look_ahead_s(self) -> f64 {
        match self {
            Method::SingleCamera
            | Method::Ekf
            | Method::AftCausal
            | Method::AftCausalSteps
            | Method::SmootherCausal => 0.0,
            Method::Interpolation => 0.1,
            Method::Aft | Method::AftLag | Method::Smoother => 1.0,
        }
    }
}

impl Serialize for Method {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

/// How to run a method on a sequence.
#[derive(Clone, Copy)]
pub enum Estimator<'a> {
    /// Dead-reckon this camera.
    Single {
        /// The camera.
        camera: &'a str,
    },
    /// The EKF with this configuration.
    Ekf(&'a EkfConfig),
    /// Interpolation fusion of every camera in the measurements.
    Interpolation,
    /// The fixed-lag RTS smoother with the EKF's model and `lag_s` of look-ahead.
    Smoother(&'a EkfConfig, f64),
    /// The AFT with sliding windows of `window_s` ending every `stride_s`.
    Aft {
        /// The loaded model.
        fusion: &'a Fusion,
        /// Window length, s.
        window_s: f64,
        /// Distance between window ends, s (the default fusion uses half a window).
        stride_s: f64,
    },
}

impl Estimator<'_> {
    fn label(&self) -> &'static str {
        match self {
            Estimator::Single { .. } => "single camera",
            Estimator::Ekf(_) => "EKF",
            Estimator::Interpolation => "interpolation",
            Estimator::Smoother(..) => "smoother",
            Estimator::Aft { .. } => "AFT",
        }
    }

    /// The trajectory of one sequence at its ground-truth stamps, starting at the identity;
    /// `None` for a single camera that the sequence has no measurement of.
    pub fn estimate(&self, s: &SequenceData) -> Result<Option<Trajectory>> {
        let queries = s.queries_us();
        let what = || format!("{} on {}", self.label(), s.entry.name);
        Ok(match *self {
            Estimator::Single { camera } => {
                let cam = s.meta.camera(camera)?;
                single_camera(&s.measurements, camera, &cam.pose(), &queries)
            }
            Estimator::Ekf(cfg) => Some(
                run_ekf(&s.measurements, &s.meta.extrinsics(), &queries, cfg)
                    .within(what)?
                    .0,
            ),
            Estimator::Interpolation => Some(
                interpolation_fusion(&s.measurements, &s.meta.extrinsics(), &queries)
                    .within(what)?,
            ),
            Estimator::Smoother(cfg, lag_s) => Some(
                fixed_lag_smoother(&s.measurements, &s.meta.extrinsics(), &queries, cfg, lag_s)
                    .within(what)?,
            ),
            Estimator::Aft {
                fusion,
                window_s,
                stride_s,
            } => Some(
                StreamFuser::new(fusion, window_s, Queries::Times(queries))
                    .map(|f| {
                        f.with_stride(stride_s)
                            .with_extrapolate(extrapolate_s(window_s))
                    })
                    .and_then(|f| fuse_recorded(f, &s.measurements))
                    .within(what)?,
            ),
        })
    }

    /// Every sequence's trajectory (an empty one where [`Estimator::estimate`] has none),
    /// written to `save_to/<sequence>.tum` when given; a progress bar labelled `what`.
    pub fn run_all(
        &self,
        seqs: &[SequenceData],
        save_to: Option<&Path>,
        what: &str,
    ) -> Result<Vec<Trajectory>> {
        if let Some(dir) = save_to {
            std::fs::create_dir_all(dir).map_err(|e| aftvo_core::Error::io(dir, e))?;
        }
        let b = bar(seqs.len(), what);
        let mut out = Vec::with_capacity(seqs.len());
        for s in seqs {
            let t = self
                .estimate(s)?
                .unwrap_or_else(|| Trajectory::from_stamped("", Vec::new(), Vec::new()));
            if let Some(dir) = save_to {
                s.write_estimate(dir, &t)?;
            }
            out.push(t);
            b.inc(1);
        }
        b.finish_and_clear();
        Ok(out)
    }
}

/// How far past its measurements' span the AFT of an experiment fuses queries, s: one window.
/// A camera subset can end before the sequence does (a burst of dropped frames at the end of the
/// irregular preset, seq_0081's CAM_FRONT 0.6 s early); the filters predict those queries with
/// their motion model, and the AFT is evaluated on the same queries (its window still holds the
/// last second of measurements). `aftvo fuse` keeps its stricter default of 0.5 s.
pub fn extrapolate_s(window_s: f64) -> f64 {
    window_s
}

/// The camera of the single-camera baseline: `CAM_FRONT` when the rig has it, else its first.
pub fn default_single_camera(cameras: &[String]) -> String {
    if cameras.iter().any(|c| c == "CAM_FRONT") {
        "CAM_FRONT".to_string()
    } else {
        cameras.first().cloned().unwrap_or_default()
    }
}

/// Grid-searches the EKF's process noise on `seqs`; writes `tuning.csv` and `ekf.toml` into
/// `out` and returns the best configuration with every point (best first).
pub fn tune_ekf(
    seqs: &[SequenceData],
    grid: &Grid,
    out: &Path,
) -> Result<(EkfConfig, Vec<GridPoint>)> {
    let tune: Vec<TuneSequence> = seqs.iter().map(TuneSequence::from).collect();
    let configs = grid.configs(&EkfConfig::default());
    let b = bar(configs.len(), "EKF grid search");
    let points = grid_search(&tune, grid, &EkfConfig::default(), &|| b.inc(1))?;
    b.finish_and_clear();
    let Some(best) = points.first().map(|p| p.config) else {
        return Err(crate::ExperimentError::InvalidOption {
            name: "grid",
            reason: "the EKF's grid is empty".into(),
        });
    };
    std::fs::create_dir_all(out).map_err(|e| aftvo_core::Error::io(out, e))?;
    let mut csv = String::from("q_linear,q_angular,stamp,gate,rpe_rmse_m,pairs\n");
    for p in &points {
        csv += &format!(
            "{},{},{},{},{:.6},{}\n",
            p.config.q_linear,
            p.config.q_angular,
            p.config.stamp.name(),
            p.config.gate,
            p.rmse,
            p.pairs
        );
    }
    aftvo_core::formats::write_atomic(&out.join("tuning.csv"), csv.as_bytes())?;
    let text = format!(
        "# EKF chosen by grid search ({} configurations) on {} sequences: RPE {:.5} m\n{}",
        points.len(),
        seqs.len(),
        points[0].rmse,
        best.to_toml()
    );
    aftvo_core::formats::write_atomic(&out.join("ekf.toml"), text.as_bytes())?;
    Ok((best, points))
}

/// Reads an EKF configuration file (`ekf.toml` of a grid search, or written by hand).
pub fn read_ekf_config(path: &Path) -> Result<EkfConfig> {
    let text = std::fs::read_to_string(path).map_err(|e| aftvo_core::Error::io(path, e))?;
    EkfConfig::from_toml(&text).within(|| path.display().to_string())
}
