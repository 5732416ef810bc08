//! From Measurements to model inputs, without tensors: token features, the Discretiser, windows
//! of a sequence and their targets. The batcher ([`crate::batch`]) only pads and stacks these.

use crate::config::{AftConfig, InputFrame, TimeEncoding};
use aftvo_core::Trajectory;
use aftvo_core::dataset::CameraMeta;
use aftvo_core::geometry::Pose;
use aftvo_core::measurement::Measurement;
use serde::{Deserialize, Serialize};

/// The cameras a run knows, in Source-Encoding order, with their extrinsics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraSet {
    /// Camera entries (names, ids, `T_body_cam`).
    pub cameras: Vec<CameraMeta>,
}

impl CameraSet {
    /// The cameras of a dataset, restricted to `subset` when it is not empty.
    pub fn of(ds: &aftvo_core::dataset::Dataset, subset: &[String]) -> aftvo_core::Result<Self> {
        Ok(CameraSet {
            cameras: ds.cameras(subset)?,
        })
    }

    /// Index of a camera by name.
    pub fn index(&self, name: &str) -> Option<usize> {
        self.cameras.iter().position(|c| c.name == name)
    }
}

/// Per-feature standardisation computed on the training split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureNorm {
    /// Means.
    pub mean: Vec<f32>,
    /// Standard deviations (≥ 1e-6).
    pub std: Vec<f32>,
}

impl FeatureNorm {
    /// Identity normalisation of `dim` features.
    pub fn identity(dim: usize) -> Self {
        FeatureNorm {
            mean: vec![0.0; dim],
            std: vec![1.0; dim],
        }
    }

    /// Mean and std of every feature over `rows`.
    pub fn fit(rows: &[Vec<f32>], dim: usize) -> Self {
        if rows.is_empty() {
            return FeatureNorm::identity(dim);
        }
        let n = rows.len() as f64;
        let mut mean = vec![0.0f64; dim];
        for r in rows {
            for (m, v) in mean.iter_mut().zip(r) {
                *m += *v as f64 / n;
            }
        }
        let mut var = vec![0.0f64; dim];
        for r in rows {
            for ((s, v), m) in var.iter_mut().zip(r).zip(&mean) {
                *s += (*v as f64 - m).powi(2) / n;
            }
        }
        FeatureNorm {
            mean: mean.iter().map(|v| *v as f32).collect(),
            std: var.iter().map(|v| (v.sqrt() as f32).max(1e-6)).collect(),
        }
    }

    /// Standardises a row in place.
    pub fn apply(&self, row: &mut [f32]) {
        for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
            *v = (*v - m) / s;
        }
    }
}

/// The feature row of one measurement: `[weights (X), means (6X), ln sigmas (6X)]`, components
/// sorted by weight (descending) and padded with weight 0.
pub fn token_features(m: &Measurement, x: usize, frame: InputFrame, t_bc: &Pose) -> Vec<f32> {
    let mut comps: Vec<&aftvo_core::measurement::Component> = m.mixture.iter().collect();
    comps.sort_by(|a, b| b.w.total_cmp(&a.w));
    let mut w = vec![0.0f32; x];
    let mut mu = vec![0.0f32; 6 * x];
    let mut ls = vec![0.0f32; 6 * x];
    let fallback = comps.first().map(|c| c.sigma).unwrap_or([1.0; 6]);
    for k in 0..x {
        let (weight, mean, sigma) = match comps.get(k) {
            Some(c) => (c.w, c.mu, c.sigma),
            None => (0.0, [0.0; 6], fallback),
        };
        let (mean, sigma) = match frame {
            InputFrame::Body => {
                let c = aftvo_core::measurement::Component {
                    w: weight,
                    mu: mean,
                    sigma,
                };
                let g = c.to_body(t_bc);
                (std::array::from_fn(|k| g.mean[k]), g.sigma())
            }
            InputFrame::Camera => (mean, sigma),
        };
        w[k] = weight as f32;
        for d in 0..6 {
            mu[6 * k + d] = mean[d] as f32;
            ls[6 * k + d] = sigma[d].max(1e-12).ln() as f32;
        }
    }
    let mut out = w;
    out.extend(mu);
    out.extend(ls);
    out
}

/// The Discretiser: `floor((t − t_min) / Z)`, clamped to `[0, max_positions)`.
pub fn discretise(t_us: i64, t_min_us: i64, bin_ms: f64, max_positions: usize) -> usize {
    let d = ((t_us - t_min_us) as f64 / (bin_ms * 1e3)).floor();
    (d.max(0.0) as usize).min(max_positions.saturating_sub(1))
}

/// One window: the tokens and queries of the model's input, and the targets when known.
#[derive(Debug, Clone, PartialEq)]
pub struct Window {
    /// Feature row of each token (standardised).
    pub features: Vec<Vec<f32>>,
    /// Time of each token (the measurement's `t`), µs.
    pub token_t_us: Vec<i64>,
    /// Camera index of each token.
    pub token_camera: Vec<usize>,
    /// Query times `t_0 … t_U`, µs; the decoder outputs the U relative poses between them.
    pub query_t_us: Vec<i64>,
    /// The U true relative body poses between consecutive queries (training, evaluation).
    pub targets: Option<Vec<[f32; 6]>>,
}

impl Window {
    /// The shared `t_min` of encoder tokens and decoder queries: the earliest of them, so no
    /// bin is negative.
    pub fn t_min_us(&self) -> i64 {
        let a = self.token_t_us.iter().copied().min().unwrap_or(i64::MAX);
        let b = self.query_t_us.iter().copied().min().unwrap_or(i64::MAX);
        a.min(b)
    }

    /// Position index of every token for the configured time encoding.
    pub fn token_positions(&self, cfg: &AftConfig) -> Vec<usize> {
        let m = &cfg.model;
        match m.time_encoding {
            TimeEncoding::Discretiser => {
                let t0 = self.t_min_us();
                self.token_t_us
                    .iter()
                    .map(|&t| discretise(t, t0, m.bin_ms, m.max_positions))
                    .collect()
            }
            TimeEncoding::Equidistant => {
                let mut count = std::collections::HashMap::new();
                self.token_camera
                    .iter()
                    .map(|c| {
                        let e = count.entry(*c).or_insert(0usize);
                        *e += 1;
                        (*e - 1).min(m.max_positions - 1)
                    })
                    .collect()
            }
            TimeEncoding::None => vec![0; self.token_t_us.len()],
        }
    }

    /// Position index of each of the U decoder steps (query `t_1 … t_U`).
    pub fn query_positions(&self, cfg: &AftConfig) -> Vec<usize> {
        let m = &cfg.model;
        match m.time_encoding {
            TimeEncoding::Discretiser => {
                let t0 = self.t_min_us();
                self.query_t_us[1..]
                    .iter()
                    .map(|&t| discretise(t, t0, m.bin_ms, m.max_positions))
                    .collect()
            }
            TimeEncoding::Equidistant => (0..self.query_t_us.len() - 1)
                .map(|u| u.min(m.max_positions - 1))
                .collect(),
            TimeEncoding::None => vec![0; self.query_t_us.len() - 1],
        }
    }

    /// Number of decoder steps U.
    pub fn steps(&self) -> usize {
        self.query_t_us.len().saturating_sub(1)
    }
}

/// Turns a sequence into windows: precomputes every measurement's features once.
pub struct SequenceFeatures {
    /// Measurement times `t`, µs (sorted).
    pub t_us: Vec<i64>,
    /// Measurement `t_prev`, µs.
    pub t_prev_us: Vec<i64>,
    /// Camera index.
    pub camera: Vec<usize>,
    /// Unnormalised features.
    pub features: Vec<Vec<f32>>,
}

impl SequenceFeatures {
    /// Features of every measurement of a camera in `cameras` (others are dropped).
    pub fn new(measurements: &[Measurement], cameras: &CameraSet, cfg: &AftConfig) -> Self {
        let mut out = SequenceFeatures {
            t_us: Vec::new(),
            t_prev_us: Vec::new(),
            camera: Vec::new(),
            features: Vec::new(),
        };
        let poses: Vec<Pose> = cameras.cameras.iter().map(|c| c.pose()).collect();
        for m in measurements {
            let Some(c) = cameras.index(&m.camera) else {
                continue;
            };
            out.t_us.push(m.t);
            out.t_prev_us.push(m.t_prev);
            out.camera.push(c);
            out.features.push(token_features(
                m,
                cfg.model.components,
                cfg.model.input_frame,
                &poses[c],
            ));
        }
        out
    }

    /// The window `[start, end]` (µs): tokens whose interval lies inside it, queries as given.
    pub fn window(
        &self,
        start_us: i64,
        end_us: i64,
        queries: Vec<i64>,
        targets: Option<Vec<[f32; 6]>>,
        norm: &FeatureNorm,
    ) -> Window {
        let lo = self.t_us.partition_point(|&t| t < start_us);
        let hi = self.t_us.partition_point(|&t| t <= end_us);
        let mut w = Window {
            features: Vec::new(),
            token_t_us: Vec::new(),
            token_camera: Vec::new(),
            query_t_us: queries,
            targets,
        };
        for i in lo..hi {
            if self.t_prev_us[i] < start_us {
                continue;
            }
            let mut f = self.features[i].clone();
            norm.apply(&mut f);
            w.features.push(f);
            w.token_t_us.push(self.t_us[i]);
            w.token_camera.push(self.camera[i]);
        }
        w
    }
}

/// Relative body poses between consecutive stamps of a trajectory, as 6-vectors.
pub fn relative_targets(poses: &[Pose]) -> Vec<[f32; 6]> {
    poses
        .windows(2)
        .map(|p| {
            let v = p[0].relative_to(&p[1]).to_vec6();
            std::array::from_fn(|k| v[k] as f32)
        })
        .collect()
}

/// The ground-truth queries (stamps, µs) and poses of a trajectory inside `[start, end]`.
pub fn gt_queries(gt: &Trajectory, start_us: i64, end_us: i64) -> (Vec<i64>, Vec<Pose>) {
    let stamps = gt.stamps_us().unwrap_or_default();
    let mut t = Vec::new();
    let mut p = Vec::new();
    for (i, &s) in stamps.iter().enumerate() {
        if s >= start_us && s <= end_us {
            t.push(s);
            p.push(gt.poses[i]);
        }
    }
    (t, p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use aftvo_core::measurement::Component;

    #[test]
    fn discretiser_floors_with_shared_t_min_and_bin_width() {
        assert_eq!(discretise(1_000_000, 1_000_000, 20.0, 100), 0);
        assert_eq!(discretise(1_019_999, 1_000_000, 20.0, 100), 0);
        assert_eq!(discretise(1_020_000, 1_000_000, 20.0, 100), 1);
        assert_eq!(discretise(1_059_000, 1_000_000, 20.0, 100), 2);
        assert_eq!(discretise(1_059_000, 1_000_000, 10.0, 100), 5);
        assert_eq!(discretise(9_000_000, 1_000_000, 20.0, 100), 99, "clamped");
        let w = Window {
            features: vec![vec![0.0]; 3],
            token_t_us: vec![1_050_000, 1_010_000, 1_100_000],
            token_camera: vec![0, 1, 0],
            query_t_us: vec![1_005_000, 1_045_000, 1_105_000],
            targets: None,
        };
        let cfg = AftConfig::default();
        // t_min is the earliest of tokens and queries (1.005 s), shared by both.
        assert_eq!(w.t_min_us(), 1_005_000);
        assert_eq!(w.token_positions(&cfg), vec![2, 0, 4]);
        assert_eq!(w.query_positions(&cfg), vec![2, 5]);
        let mut eq = cfg.clone();
        eq.model.time_encoding = TimeEncoding::Equidistant;
        assert_eq!(w.token_positions(&eq), vec![0, 0, 1]);
        assert_eq!(w.query_positions(&eq), vec![0, 1]);
    }

    #[test]
    fn features_are_sorted_padded_and_moved_to_the_body_frame() {
        let m = Measurement {
            camera: "C".into(),
            t_prev: 0,
            t: 1,
            mixture: vec![
                Component {
                    w: 0.3,
                    mu: [0.0, 0.0, 2.0, 0.0, 0.0, 0.0],
                    sigma: [0.5; 6],
                },
                Component {
                    w: 0.7,
                    mu: [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
                    sigma: [0.1; 6],
                },
            ],
            truth: None,
        };
        // A forward camera: camera z is body x.
        let cam = aftvo_core::dataset::CameraMeta::new(
            "C",
            0,
            &Pose::new(
                nalgebra::Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0),
                nalgebra::Vector3::new(1.5, 0.0, 1.0),
            ),
            12.0,
        );
        let f = token_features(&m, 3, InputFrame::Body, &cam.pose());
        assert_eq!(f.len(), 39);
        assert_eq!(&f[..3], &[0.7, 0.3, 0.0]);
        assert!(
            (f[3] - 1.0).abs() < 1e-6,
            "camera z motion is body x motion: {:?}",
            &f[3..9]
        );
        assert!((f[3 + 6] - 2.0).abs() < 1e-6);
        // The lever arm t = (1.5, 0, 1) turns rotation sigma into translation sigma (full
        // adjoint): var_x = 0.1² · (1 + |t|² − t_x²) = 2 · 0.1²; rotation keeps 0.1.
        assert!(
            (f[21] - (0.1f32 * 2f32.sqrt()).ln()).abs() < 1e-5,
            "{}",
            f[21]
        );
        assert!((f[24] - 0.1f32.ln()).abs() < 1e-6);
        assert!(
            (f[33] - f[21]).abs() < 1e-6,
            "padding copies the main sigma"
        );
        let raw = token_features(&m, 3, InputFrame::Camera, &cam.pose());
        assert!((raw[5] - 1.0).abs() < 1e-6);
    }
}
