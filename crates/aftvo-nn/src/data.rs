//! Training and validation data of a dataset directory: per-sequence features, window sampling.

use crate::config::AftConfig;
use crate::features::{
    Calibration, CameraSet, FeatureNorm, SequenceFeatures, Window, gt_queries, relative_targets,
};
use aftvo_core::Trajectory;
use aftvo_core::dataset::{Dataset, Split};
use aftvo_core::rng::Rng;

/// One sequence ready for windowing.
pub struct SequenceInput {
    /// Sequence name.
    pub name: String,
    /// Its measurements' features.
    pub features: SequenceFeatures,
    /// Its ground truth.
    pub gt: Trajectory,
}

impl SequenceInput {
    /// Time span covered by both ground truth and measurements, µs.
    pub fn span_us(&self) -> Option<(i64, i64)> {
        let stamps = self.gt.stamps_us()?;
        let lo = stamps.first()?.max(self.features.t_prev_us.first()?);
        let hi = stamps.last()?.min(self.features.t_us.last()?);
        (hi > lo).then_some((*lo, *hi))
    }

    /// The window `[start, start + window]` with ground-truth queries and targets, without the
    /// tokens of camera `drop`; `causal` ends it at its last query (no measurement after it, as
    /// causal fusion sees its last step).
    pub fn gt_window(
        &self,
        start_us: i64,
        window_us: i64,
        norm: &FeatureNorm,
        drop: Option<usize>,
        causal: bool,
    ) -> Option<Window> {
        let end = start_us + window_us;
        let (q, poses) = gt_queries(&self.gt, start_us, end);
        if q.len() < 2 {
            return None;
        }
        let end = if causal { q[q.len() - 1] } else { end };
        let w = self.features.window_without(
            start_us,
            end,
            q,
            Some(relative_targets(&poses)),
            norm,
            drop,
        );
        (!w.features.is_empty()).then_some(w)
    }
}

/// Loads every sequence of a split, variances scaled by `cal`.
pub fn load_split(
    ds: &Dataset,
    split: Split,
    cameras: &CameraSet,
    cal: &Calibration,
    cfg: &AftConfig,
) -> aftvo_core::Result<Vec<SequenceInput>> {
    ds.entries(Some(split))
        .map(|e| {
            let s = ds.load(e)?;
            Ok(SequenceInput {
                name: e.name.clone(),
                features: SequenceFeatures::new(&s.measurements, cameras, cal, cfg),
                gt: s.gt,
            })
        })
        .collect()
}

/// How training windows are varied.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Augment {
    /// Probability that a window loses every token of one random camera.
    pub source_dropout: f64,
    /// Probability that a window ends at its last query (see [`SequenceInput::gt_window`]).
    pub causal_windows: f64,
}

impl Augment {
    /// The augmentation of a configuration.
    pub fn of(cfg: &AftConfig) -> Self {
        Augment {
            source_dropout: cfg.train.source_dropout,
            causal_windows: cfg.train.causal_windows,
        }
    }
}

/// Random training windows: a sequence chosen by its length, a start uniform in its span,
/// varied by `aug` (no random draw for a probability of 0, so runs without it are unchanged).
pub fn random_windows(
    seqs: &[SequenceInput],
    n: usize,
    window_s: f64,
    norm: &FeatureNorm,
    aug: Augment,
    rng: &mut Rng,
) -> Vec<Window> {
    let source_dropout = aug.source_dropout;
    let window_us = (window_s * 1e6) as i64;
    let spans: Vec<(usize, i64, i64)> = seqs
        .iter()
        .enumerate()
        .filter_map(|(i, s)| {
            s.span_us()
                .filter(|(a, b)| b - a > window_us)
                .map(|(a, b)| (i, a, b - window_us))
        })
        .collect();
    let total: f64 = spans.iter().map(|(_, a, b)| (b - a) as f64).sum();
    let mut out = Vec::with_capacity(n);
    let mut attempts = 0;
    while out.len() < n && attempts < 20 * n && total > 0.0 {
        attempts += 1;
        let mut u = rng.uniform() * total;
        let mut pick = spans[spans.len() - 1];
        for s in &spans {
            let len = (s.2 - s.1) as f64;
            if u < len {
                pick = *s;
                break;
            }
            u -= len;
        }
        let start = pick.1 + (rng.uniform() * (pick.2 - pick.1) as f64) as i64;
        let seq = &seqs[pick.0];
        let drop = (source_dropout > 0.0 && rng.uniform() < source_dropout)
            .then(|| {
                let n_cam = seq.features.camera.iter().max().map_or(0, |c| c + 1);
                ((rng.uniform() * n_cam as f64) as usize).min(n_cam.saturating_sub(1))
            })
            .filter(|_| seq.features.camera.iter().any(|&c| c > 0));
        let causal = aug.causal_windows > 0.0 && rng.uniform() < aug.causal_windows;
        if let Some(w) = seq.gt_window(start, window_us, norm, drop, causal) {
            out.push(w);
        }
    }
    out
}

/// Deterministic, non-overlapping windows covering each sequence (validation).
pub fn tiling_windows(seqs: &[SequenceInput], window_s: f64, norm: &FeatureNorm) -> Vec<Window> {
    let window_us = (window_s * 1e6) as i64;
    let mut out = Vec::new();
    for s in seqs {
        let Some((a, b)) = s.span_us() else { continue };
        let mut start = a;
        while start + window_us <= b {
            if let Some(w) = s.gt_window(start, window_us, norm, None, false) {
                out.push(w);
            }
            start += window_us;
        }
    }
    out
}

/// Fits the feature normalisation on the training sequences.
pub fn fit_norm(seqs: &[SequenceInput], dim: usize) -> FeatureNorm {
    let rows: Vec<Vec<f32>> = seqs
        .iter()
        .flat_map(|s| s.features.features.iter().cloned())
        .collect();
    FeatureNorm::fit(&rows, dim)
}

/// Fits the target standardisation on the ground-truth relative poses of the training
/// sequences at their own stamps.
pub fn fit_target_norm(seqs: &[SequenceInput]) -> FeatureNorm {
    let rows: Vec<Vec<f32>> = seqs
        .iter()
        .flat_map(|s| {
            relative_targets(&s.gt.poses)
                .into_iter()
                .map(|t| t.to_vec())
        })
        .collect();
    FeatureNorm::fit(&rows, 6)
}

/// Fits the residual standardisation (`target − prior mean`) on `windows`.
pub fn fit_residual_norm(windows: &[Window]) -> FeatureNorm {
    let rows: Vec<Vec<f32>> = windows
        .iter()
        .flat_map(|w| {
            let targets = w.targets.as_deref().unwrap_or_default();
            targets
                .iter()
                .zip(&w.prior)
                .map(|(t, p)| (0..6).map(|k| t[k] - p[k]).collect())
                .collect::<Vec<_>>()
        })
        .collect();
    FeatureNorm::fit(&rows, 6)
}
