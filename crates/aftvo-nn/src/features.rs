//! From Measurements to model inputs, without tensors: token features, the Discretiser, windows
//! of a sequence and their targets. The batcher ([`crate::batch`]) only pads and stacks these.

use crate::config::{AftConfig, InputFrame, Prior, TimeEncoding};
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

    /// Identity normalisation of a 6-vector.
    pub fn identity6() -> Self {
        FeatureNorm::identity(6)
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

/// How much to trust each camera: per camera and body-frame dimension, the factor by which its
/// reported variances are multiplied, fitted on the training split ([`Calibration::fit`]).
/// Sources that report equal sigmas but differ in quality (two VO programs, say) get different
/// factors, so the inverse-variance prior and the token features tell them apart.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Calibration {
    /// Variance factor per camera (Source-Encoding order) and dimension `[tx … rz]`.
    pub variance_scale: Vec<[f64; 6]>,
    /// Spectral densities `(linear m²/s³, angular rad²/s³)` of the body twist's random walk,
    /// from the ground truth's twist increments (the smoother prior's process noise); `None`
    /// takes the EKF's defaults.
    #[serde(default)]
    pub process_noise: Option<(f64, f64)>,
}

/// The median of χ²(1): a calibrated Gaussian's median squared standardised error.
const CHI2_1_MEDIAN: f64 = 0.454_936_423_119_572_8;

impl Calibration {
    /// Every camera trusted as it reports.
    pub fn identity(n_cameras: usize) -> Self {
        Calibration {
            variance_scale: vec![[1.0; 6]; n_cameras],
            process_noise: None,
        }
    }

    /// The smoother prior's configuration: the EKF's twist model with these process noises,
    /// the reported (calibrated) variances, and `gate` (`model.prior_gate`; 0: every measurement
    /// enters the prior — the network sees every token either way).
    pub fn smoother_config(&self, gate: f64) -> aftvo_filter::ekf::EkfConfig {
        let mut cfg = aftvo_filter::ekf::EkfConfig {
            gate,
            ..Default::default()
        };
        if let Some((l, a)) = self.process_noise {
            cfg.q_linear = l;
            cfg.q_angular = a;
        }
        cfg
    }

    /// Fits the factors on `(features, ground truth)` pairs: for each measurement the body-frame
    /// error of its mean against the ground truth's motion over `[t_prev, t]`, standardised by
    /// its reported variance; the factor is the median of the squared standardised errors over
    /// the median of χ²(1) (robust to outliers and failures, 1 for a calibrated source),
    /// clamped to `[1e-3, 1e4]`. Cameras with fewer than 20 measurements keep 1.
    pub fn fit<'a>(
        seqs: impl IntoIterator<Item = (&'a SequenceFeatures, &'a Trajectory)>,
        n_cameras: usize,
    ) -> Self {
        let mut ratios: Vec<[Vec<f64>; 6]> = (0..n_cameras).map(|_| Default::default()).collect();
        // Twist increments of the ground truth: Δξ² / Δt per dimension group.
        let (mut q_lin, mut q_ang, mut q_n) = (0.0f64, 0.0f64, 0usize);
        for (f, gt) in seqs {
            if let Some(stamps) = gt.stamps_us() {
                let twists: Vec<(i64, nalgebra::Vector6<f64>)> = gt
                    .poses
                    .windows(2)
                    .zip(stamps.windows(2))
                    .filter(|(_, t)| t[1] > t[0])
                    .map(|(p, t)| {
                        let dt = (t[1] - t[0]) as f64 / 1e6;
                        let xi = aftvo_core::geometry::se3_log(&p[0].relative_to(&p[1])) / dt;
                        ((t[0] + t[1]) / 2, xi)
                    })
                    .collect();
                for w in twists.windows(2) {
                    let dt = (w[1].0 - w[0].0) as f64 / 1e6;
                    let d = w[1].1 - w[0].1;
                    q_lin += (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) / (3.0 * dt);
                    q_ang += (d[3] * d[3] + d[4] * d[4] + d[5] * d[5]) / (3.0 * dt);
                    q_n += 1;
                }
            }
            for i in 0..f.t_us.len() {
                let (Some(a), Some(b)) = (
                    gt.pose_at(f.t_prev_us[i] as f64 / 1e6),
                    gt.pose_at(f.t_us[i] as f64 / 1e6),
                ) else {
                    continue;
                };
                let truth = a.relative_to(&b).to_vec6();
                for d in 0..6 {
                    let var = f.body_var[i][d];
                    if var > 0.0 {
                        ratios[f.camera[i]][d].push((f.body_mean[i][d] - truth[d]).powi(2) / var);
                    }
                }
            }
        }
        Calibration {
            variance_scale: ratios
                .into_iter()
                .map(|mut per_dim| {
                    std::array::from_fn(|d| {
                        let r = &mut per_dim[d];
                        if r.len() < 20 {
                            return 1.0;
                        }
                        r.sort_by(f64::total_cmp);
                        (r[r.len() / 2] / CHI2_1_MEDIAN).clamp(1e-3, 1e4)
                    })
                })
                .collect(),
            process_noise: (q_n > 10).then(|| {
                (
                    (q_lin / q_n as f64).max(1e-8),
                    (q_ang / q_n as f64).max(1e-10),
                )
            }),
        }
    }

    /// The factors of camera `c` (1 for a camera it does not know).
    pub fn of(&self, c: usize) -> [f64; 6] {
        self.variance_scale.get(c).copied().unwrap_or([1.0; 6])
    }
}

/// The feature row of one measurement: `[weights (X), means (6X), ln sigmas (6X)]`, components
/// sorted by weight (descending) and padded with weight 0.
/// `scale` multiplies the body-frame variances (a [`Calibration`]'s factors; ones for none).
pub fn token_features(
    m: &Measurement,
    x: usize,
    frame: InputFrame,
    t_bc: &Pose,
    scale: &[f64; 6],
) -> Vec<f32> {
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
                let sigma = g.sigma();
                (
                    std::array::from_fn(|k| g.mean[k]),
                    std::array::from_fn(|k| sigma[k] * scale[k].sqrt()),
                )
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
    /// The inverse-variance prior of each of the U steps: `[mean (6, raw), ln sigma (6,
    /// standardised like the tokens' ln sigmas)]` ([`SequenceFeatures::prior`]).
    pub prior: Vec<[f32; 12]>,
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
    /// Body-frame mean motion of each measurement (the mixture's moments, conjugated).
    pub body_mean: Vec<[f64; 6]>,
    /// Its SE(3) logarithm (the constant twist × duration that explains it).
    pub body_log: Vec<[f64; 6]>,
    /// Its body-frame variances (the adjoint rule's diagonal × the calibration's factors).
    pub body_var: Vec<[f64; 6]>,
    /// Which prior the windows get.
    pub prior_kind: Prior,
    /// The smoother prior's model.
    pub smoother: aftvo_filter::ekf::EkfConfig,
}

impl SequenceFeatures {
    /// Features of every measurement of a camera in `cameras` (others are dropped), with the
    /// variances scaled by `cal`.
    pub fn new(
        measurements: &[Measurement],
        cameras: &CameraSet,
        cal: &Calibration,
        cfg: &AftConfig,
    ) -> Self {
        let mut out = SequenceFeatures {
            t_us: Vec::new(),
            t_prev_us: Vec::new(),
            camera: Vec::new(),
            features: Vec::new(),
            body_mean: Vec::new(),
            body_log: Vec::new(),
            body_var: Vec::new(),
            prior_kind: cfg.model.prior,
            smoother: cal.smoother_config(cfg.model.prior_gate),
        };
        let poses: Vec<Pose> = cameras.cameras.iter().map(|c| c.pose()).collect();
        for m in measurements {
            let Some(c) = cameras.index(&m.camera) else {
                continue;
            };
            let scale = cal.of(c);
            out.t_us.push(m.t);
            out.t_prev_us.push(m.t_prev);
            out.camera.push(c);
            out.features.push(token_features(
                m,
                cfg.model.components,
                cfg.model.input_frame,
                &poses[c],
                &scale,
            ));
            let g = m.to_body(&poses[c]);
            out.body_mean.push(std::array::from_fn(|k| g.mean[k]));
            let log = aftvo_core::geometry::se3_log(&Pose::from_vec6(&g.mean));
            out.body_log.push(std::array::from_fn(|k| log[k]));
            out.body_var
                .push(std::array::from_fn(|k| g.cov[(k, k)].max(1e-18) * scale[k]));
        }
        out
    }

    /// The inverse-variance fusion of measurements `tokens` (indices) over each query interval
    /// `[q_s, q_s+1]`, the model's starting estimate of each step: per camera, every measurement
    /// contributes the fraction of its motion's SE(3) logarithm that falls inside the interval (variance × the
    /// fraction squared, as interpolation fusion); a camera covering only part of the interval
    /// (≥ 20 %) is extrapolated at its rate; the cameras are then averaged per dimension with
    /// inverse-variance weights. An interval no camera covers repeats the previous step's mean
    /// with 3× its sigma (zero motion, sigma 1, at the start). Returns `(mean, sigma)` per step.
    pub fn prior(&self, tokens: &[usize], queries: &[i64]) -> Vec<([f64; 6], [f64; 6])> {
        if self.prior_kind == Prior::Smoother && !tokens.is_empty() {
            return self.smoothed(tokens, queries);
        }
        let n_cam = self.camera.iter().copied().max().map_or(0, |c| c + 1);
        let mut out: Vec<([f64; 6], [f64; 6])> = Vec::with_capacity(queries.len());
        for q in queries.windows(2) {
            let (a, b) = (q[0], q[1]);
            let len = (b - a).max(1) as f64;
            // Per camera: covered duration, motion, variance.
            let mut acc = vec![(0.0f64, [0.0f64; 6], [0.0f64; 6]); n_cam];
            for &i in tokens {
                let (s0, s1) = (self.t_prev_us[i], self.t_us[i]);
                let overlap = (s1.min(b) - s0.max(a)).max(0) as f64;
                if overlap <= 0.0 || s1 <= s0 {
                    continue;
                }
                let frac = overlap / (s1 - s0) as f64;
                let e = &mut acc[self.camera[i]];
                e.0 += overlap;
                for d in 0..6 {
                    e.1[d] += frac * self.body_log[i][d];
                    e.2[d] += frac * frac * self.body_var[i][d];
                }
            }
            let mut num = [0.0f64; 6];
            let mut den = [0.0f64; 6];
            for (covered, mean, var) in &acc {
                let c = (covered / len).min(1.0);
                if c < 0.2 {
                    continue;
                }
                for d in 0..6 {
                    let v = var[d] / (c * c);
                    num[d] += mean[d] / c / v;
                    den[d] += 1.0 / v;
                }
            }
            let step = if den.iter().all(|&x| x > 0.0) {
                // The fused motion is a logarithm (constant-twist pieces add exactly).
                let log = nalgebra::Vector6::from_fn(|d, _| num[d] / den[d]);
                let v = aftvo_core::geometry::se3_exp(&log).to_vec6();
                (
                    std::array::from_fn(|d| v[d]),
                    std::array::from_fn(|d| den[d].recip().sqrt()),
                )
            } else {
                match out.last() {
                    Some((m, s)) => (*m, s.map(|x| 3.0 * x)),
                    None => ([0.0; 6], [1.0; 6]),
                }
            };
            out.push(step);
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
        self.window_without(start_us, end_us, queries, targets, norm, None)
    }

    /// The smoother prior: the RTS smoother ([`aftvo_filter::smoother`]) over the tokens'
    /// twists (the SE(3) logarithm of the mean motion / its duration, stamped mid-interval), integrated over each query
    /// interval; the sigma is the smoothed twist's at the interval's middle × its duration.
    pub fn smoothed(&self, tokens: &[usize], queries: &[i64]) -> Vec<([f64; 6], [f64; 6])> {
        use aftvo_filter::smoother::{integrate, smooth, twist_cov_at};
        let obs: Vec<aftvo_filter::ekf::TwistObservation> = tokens
            .iter()
            .filter(|&&i| self.t_us[i] > self.t_prev_us[i])
            .map(|&i| {
                let dt = (self.t_us[i] - self.t_prev_us[i]) as f64 / 1e6;
                aftvo_filter::ekf::TwistObservation {
                    t_us: self.t_prev_us[i] + (self.t_us[i] - self.t_prev_us[i]) / 2,
                    z: nalgebra::Vector6::from(self.body_log[i]) / dt,
                    r: nalgebra::Matrix6::from_diagonal(&nalgebra::Vector6::from(self.body_var[i]))
                        / (dt * dt),
                    camera: String::new(),
                }
            })
            .collect();
        let knots = smooth(&obs, &self.smoother);
        queries
            .windows(2)
            .map(|q| {
                let (a, b) = (q[0], q[1]);
                let dt = (b - a) as f64 / 1e6;
                let v = integrate(&knots, a, b).to_vec6();
                let cov = twist_cov_at(&knots, a + (b - a) / 2)
                    .unwrap_or_else(nalgebra::Matrix6::identity);
                (
                    std::array::from_fn(|d| v[d]),
                    std::array::from_fn(|d| cov[(d, d)].max(0.0).sqrt() * dt),
                )
            })
            .collect()
    }

    /// [`SequenceFeatures::window`] without the tokens of camera `drop` (source dropout).
    pub fn window_without(
        &self,
        start_us: i64,
        end_us: i64,
        queries: Vec<i64>,
        targets: Option<Vec<[f32; 6]>>,
        norm: &FeatureNorm,
        drop: Option<usize>,
    ) -> Window {
        let lo = self.t_us.partition_point(|&t| t < start_us);
        let hi = self.t_us.partition_point(|&t| t <= end_us);
        let tokens: Vec<usize> = (lo..hi)
            .filter(|&i| self.t_prev_us[i] >= start_us && Some(self.camera[i]) != drop)
            .collect();
        // The prior's ln sigmas are standardised like the first component's ln sigmas.
        let x = self.features.first().map_or(0, |f| f.len() / 13);
        let prior = self
            .prior(&tokens, &queries)
            .into_iter()
            .map(|(mean, sigma)| {
                std::array::from_fn(|k| {
                    if k < 6 {
                        mean[k] as f32
                    } else {
                        let j = 7 * x + (k - 6);
                        let (m, s) = (
                            norm.mean.get(j).copied().unwrap_or(0.0),
                            norm.std.get(j).copied().unwrap_or(1.0),
                        );
                        ((sigma[k - 6].max(1e-12).ln() as f32) - m) / s
                    }
                })
            })
            .collect();
        let mut w = Window {
            features: Vec::new(),
            token_t_us: Vec::new(),
            token_camera: Vec::new(),
            query_t_us: queries,
            targets,
            prior,
        };
        for i in tokens {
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
            prior: Vec::new(),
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
        let f = token_features(&m, 3, InputFrame::Body, &cam.pose(), &[1.0; 6]);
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
        let raw = token_features(&m, 3, InputFrame::Camera, &cam.pose(), &[1.0; 6]);
        assert!((raw[5] - 1.0).abs() < 1e-6);
    }
}
