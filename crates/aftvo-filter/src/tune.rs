//! Grid search of the EKF's process noise (and, optionally, its stamping and gate) on a set of
//! sequences, by the pooled RPE (translation, delta 1 query) at the ground-truth stamps — the
//! metric the experiments report, so the EKF is tuned for what it is judged on.

use crate::Result;
use crate::ekf::{EkfConfig, Stamp, run_ekf};
use aftvo_core::Pose;
use aftvo_core::Trajectory;
use aftvo_core::eval::{EvalOptions, evaluate_rpe};
use aftvo_core::measurement::Measurement;
use aftvo_core::metrics::RpeOptions;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// One sequence to tune on.
#[derive(Debug, Clone)]
pub struct TuneSequence {
    /// Its measurements.
    pub measurements: Vec<Measurement>,
    /// `T_body_cam` per camera.
    pub extrinsics: HashMap<String, Pose>,
    /// Its ground truth (stamped; its stamps are the queries).
    pub gt: Trajectory,
}

impl From<&aftvo_core::dataset::SequenceData> for TuneSequence {
    fn from(s: &aftvo_core::dataset::SequenceData) -> Self {
        TuneSequence {
            measurements: s.measurements.clone(),
            extrinsics: s.meta.extrinsics(),
            gt: s.gt.clone(),
        }
    }
}

/// The values tried (every combination).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    /// `q_linear` values, m²/s³.
    pub q_linear: Vec<f64>,
    /// `q_angular` values, rad²/s³.
    pub q_angular: Vec<f64>,
    /// Stampings.
    pub stamp: Vec<Stamp>,
    /// Gates (0 = off).
    pub gate: Vec<f64>,
}

impl Default for Grid {
    /// 7 × 7 process noises (decades around a car's accelerations), mid stamping, gate off and
    /// at χ²₆(0.999) = 22.5: 98 filters.
    fn default() -> Self {
        Grid {
            q_linear: vec![0.01, 0.1, 1.0, 10.0, 100.0, 1e3, 1e4],
            q_angular: vec![1e-5, 1e-4, 1e-3, 1e-2, 0.1, 1.0, 10.0],
            stamp: vec![Stamp::Mid],
            gate: vec![0.0, 22.5],
        }
    }
}

impl Grid {
    /// Every configuration of the grid (other fields from `base`).
    pub fn configs(&self, base: &EkfConfig) -> Vec<EkfConfig> {
        let mut out = Vec::new();
        for &q_linear in &self.q_linear {
            for &q_angular in &self.q_angular {
                for &stamp in &self.stamp {
                    for &gate in &self.gate {
                        out.push(EkfConfig {
                            q_linear,
                            q_angular,
                            stamp,
                            gate,
                            ..*base
                        });
                    }
                }
            }
        }
        out
    }
}

/// One configuration's score.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GridPoint {
    /// The configuration.
    pub config: EkfConfig,
    /// Pooled RPE translation RMSE over the sequences, m.
    pub rmse: f64,
    /// RPE pairs.
    pub pairs: usize,
}

/// Sum of squared RPE translation errors (delta 1 frame, evo's definition, no alignment) and
/// their count.
pub fn rpe_sse(gt: &Trajectory, est: &Trajectory) -> Result<(f64, usize)> {
    let (_, r) = evaluate_rpe(gt, est, &EvalOptions::default(), &RpeOptions::default())?;
    Ok((r.stats.sse, r.stats.n))
}

/// Scores one configuration on the sequences.
pub fn score(seqs: &[TuneSequence], cfg: &EkfConfig) -> Result<GridPoint> {
    let mut sse = 0.0;
    let mut n = 0;
    for s in seqs {
        let queries = s.gt.stamps_us().unwrap_or_default();
        let (est, _) = run_ekf(&s.measurements, &s.extrinsics, &queries, cfg)?;
        let (e, k) = rpe_sse(&s.gt, &est)?;
        sse += e;
        n += k;
    }
    Ok(GridPoint {
        config: *cfg,
        rmse: if n > 0 {
            (sse / n as f64).sqrt()
        } else {
            f64::NAN
        },
        pairs: n,
    })
}

/// Scores every configuration of the grid (in parallel); the best first.
pub fn grid_search(
    seqs: &[TuneSequence],
    grid: &Grid,
    base: &EkfConfig,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<GridPoint>> {
    let mut points = grid
        .configs(base)
        .par_iter()
        .map(|c| {
            let p = score(seqs, c);
            progress();
            p
        })
        .collect::<Result<Vec<_>>>()?;
    points.sort_by(|a, b| a.rmse.total_cmp(&b.rmse));
    Ok(points)
}
