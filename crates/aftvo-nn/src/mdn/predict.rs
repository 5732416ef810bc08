//! MDN-VO inference: each camera stream's frame pairs → Measurements (the mixture in the
//! camera's frame, physical units), with the LSTM state carried along the stream; a streaming
//! form that takes one frame at a time; and the held-out evaluation (errors against the zero- and
//! mean-motion baselines, sigma against error, NLL against a single Gaussian).

use super::config::MdnConfig;
use super::data::{Stream, pair_pixels, pixels_tensor, stream_pair_pixels};
use super::host::{HostMdn, HostMixture, HostState};
use super::model::{CameraCode, LstmStates, MdnVo, MixtureOut, nll};
use crate::error::{NnError, Result};
use crate::reference::floats;
use aftvo_core::dataset::Condition;
use aftvo_core::geometry::Pose;
use aftvo_core::measurement::{Component, Measurement};
use burn::tensor::{Device, Tensor, TensorData};
use nalgebra::Vector6;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Frame pairs per encoder batch at inference, a batch per thread. Two threads' chunks of 32
/// pairs at 160 × 90 (11 MB of input, as much again padded, 7 MB out of conv1 each) overflow
/// the 32 MB L3 cache together: in a fast hour (2026-12-22) chunks of 8 predicted 1.5–1.6× the
/// pairs per second of chunks of 32 at 160 × 90 and 1.3× at 80 × 45 (docs/performance.md).
pub const CHUNK: usize = 8;

/// One predicted pair.
#[derive(Debug, Clone)]
pub struct PairPrediction {
    /// Index of the pair in its stream.
    pub pair: usize,
    /// The Measurement (no `truth`).
    pub measurement: Measurement,
    /// NLL of the true motion (standardised units), when the stream has it.
    pub nll: Option<f64>,
}

/// A camera's target standardisation `(mean, std)` on the host.
pub type Norm = ([f32; 6], [f32; 6]);

/// Every row of the model's target standardisation on the host (index: [`MdnVo::norm_row`]).
fn host_norms(model: &MdnVo) -> Result<Vec<Norm>> {
    let (mean, std) = (
        floats(model.target_mean.clone())?,
        floats(model.target_std.clone())?,
    );
    let row = |v: &[f32], r: usize| std::array::from_fn(|d| v[r * 6 + d]);
    Ok((0..mean.len() / 6)
        .map(|r| (row(&mean, r), row(&std, r)))
        .collect())
}

/// The standardisation of the camera `code` on the host.
fn camera_norm(model: &MdnVo, code: CameraCode) -> Result<Norm> {
    Ok(host_norms(model)?[model.norm_row(code)])
}

/// The standardisation `model` applies to `camera`'s targets (an error naming the trained
/// cameras if it was not trained on it).
pub fn stream_norm(model: &MdnVo, camera: &str) -> Result<Norm> {
    camera_norm(model, model.camera_code(camera, false)?)
}

/// Mixtures `[1, L, …]` → Measurements in physical units (`norm`: the camera's
/// standardisation).
fn to_measurements(
    model: &MdnVo,
    norm: &Norm,
    mix: &MixtureOut,
    camera: &str,
    times: &[(i64, i64)],
) -> Result<Vec<Measurement>> {
    let x = model.components();
    let (mean, std) = norm;
    let lw = floats(mix.log_w.clone())?;
    let mu = floats(mix.mu.clone())?;
    let sg = floats(mix.sigma.clone())?;
    Ok(times
        .iter()
        .enumerate()
        .map(|(i, &(t_prev, t))| {
            let mixture = (0..x)
                .map(|k| {
                    let o = (i * x + k) * 6;
                    Component {
                        w: (lw[i * x + k] as f64).exp(),
                        mu: std::array::from_fn(|d| (mean[d] + std[d] * mu[o + d]) as f64),
                        sigma: std::array::from_fn(|d| ((std[d] * sg[o + d]) as f64).max(1e-12)),
                    }
                })
                .collect::<Vec<_>>();
            // Renormalise the weights exactly (f32 exp of a log-softmax sums to 1 ± 1e-7).
            let total: f64 = mixture.iter().map(|c| c.w).sum();
            let mixture = mixture
                .into_iter()
                .map(|mut c| {
                    c.w /= total;
                    c
                })
                .collect();
            Measurement {
                camera: camera.to_string(),
                t_prev,
                t,
                mixture,
                truth: None,
            }
        })
        .collect())
}

/// The mixtures `[1, L, …]` of a segment's features `[L, F]`: the LSTM carried along (context
/// 0; on the host where `host` computes it), or each pair from a zero state over its last
/// `context` pairs — exactly the carried outputs for the first `context` pairs, then a batch of
/// sliding windows.
pub fn recurrent_with_context(
    model: &MdnVo,
    host: Option<&HostMdn>,
    f: Tensor<2>,
    code: CameraCode,
    context: usize,
) -> Result<MixtureOut> {
    let [l, d] = f.dims();
    if context == 0 || l <= context {
        if let Some(rec) = host.and_then(|h| h.recurrent.as_ref()) {
            let device = f.device();
            let (mix, _) = rec.forward(&floats(f)?, l, code, None);
            return Ok(mixture_tensors(mix, l, model.components(), &device));
        }
        return Ok(model.recurrent(f.reshape([1, l, d]), &[code], None).0);
    }
    let k = context;
    let n = l - k + 1;
    let windows: Vec<Tensor<3>> = (0..n)
        .map(|s| f.clone().slice([s..s + k, 0..d]).reshape([1, k, d]))
        .collect();
    let (win, _) = model.recurrent(Tensor::cat(windows, 0), &vec![code; n], None);
    let x = model.components();
    let last = MixtureOut {
        log_w: win.log_w.slice([0..n, k - 1..k, 0..x]).reshape([1, n, x]),
        mu: win.mu.slice([0..n, k - 1..k, 0..x, 0..6]).swap_dims(0, 1),
        sigma: win
            .sigma
            .slice([0..n, k - 1..k, 0..x, 0..6])
            .swap_dims(0, 1),
    };
    if k == 1 {
        return Ok(last);
    }
    // The first k − 1 pairs have fewer than k before them: their windows start at the segment's
    // start, which is the carried state over just those pairs.
    let (head, _) = model.recurrent(
        f.slice([0..k - 1, 0..d]).reshape([1, k - 1, d]),
        &[code],
        None,
    );
    Ok(MixtureOut {
        log_w: Tensor::cat(vec![head.log_w, last.log_w], 1),
        mu: Tensor::cat(vec![head.mu, last.mu], 1),
        sigma: Tensor::cat(vec![head.sigma, last.sigma], 1),
    })
}

/// The host's mixtures of one sequence of `l` pairs as [`MixtureOut`]'s tensors `[1, l, …]`.
fn mixture_tensors(mix: HostMixture, l: usize, x: usize, device: &Device) -> MixtureOut {
    MixtureOut {
        log_w: Tensor::from_data(TensorData::new(mix.log_w, [1, l, x]), device),
        mu: Tensor::from_data(TensorData::new(mix.mu, [1, l, x, 6]), device),
        sigma: Tensor::from_data(TensorData::new(mix.sigma, [1, l, x, 6]), device),
    }
}

/// The CNN features `[n, d]` of the pairs `range`, in chunks of [`CHUNK`] pairs (`pixels(start,
/// len)` stacks a chunk's frames, `[len, 6, H, W]` flattened) that run in parallel on rayon's
/// pool: a pair's feature does not depend on its neighbours, and burn's kernels keep about one
/// core busy on a chunk. With `host` (burn's CPU backend, [`HostMdn::for_device`]) the host
/// computes them, a chunk per thread; otherwise burn on `device`.
pub fn chunk_features(
    model: &MdnVo,
    host: Option<&HostMdn>,
    range: std::ops::Range<usize>,
    pixels: impl Fn(usize, usize) -> Vec<f32> + Sync,
    cfg: &MdnConfig,
    device: &Device,
) -> Tensor<2> {
    use rayon::prelude::*;
    let chunks: Vec<(usize, usize)> = range
        .clone()
        .step_by(CHUNK)
        .map(|s| (s, CHUNK.min(range.end - s)))
        .collect();
    match host {
        Some(host) => {
            let feats: Vec<Vec<f32>> = chunks
                .into_par_iter()
                .map(|(s, len)| host.features(&pixels(s, len), len))
                .collect();
            let d = host.feature_dim();
            let n = range.len();
            Tensor::from_data(TensorData::new(feats.concat(), [n, d]), device)
        }
        None => {
            let feats: Vec<Tensor<2>> = chunks
                .into_par_iter()
                .map(|(s, len)| model.features(pixels_tensor(pixels(s, len), cfg, device)))
                .collect();
            Tensor::cat(feats, 0)
        }
    }
}

/// Predicts every valid pair of a stream: segments between invalid pairs (intervals over a
/// minute) start from a zero LSTM state, which is carried within a segment.
pub fn predict_stream(
    model: &MdnVo,
    stream: &Stream,
    cfg: &MdnConfig,
    device: &Device,
) -> Result<Vec<PairPrediction>> {
    let host = HostMdn::for_device(model, cfg, device)?;
    predict_stream_with(model, host.as_ref(), stream, cfg, device)
}

/// [`predict_stream`] with the host's copy of the encoder made once for many streams
/// ([`HostMdn::for_device`]; None: burn computes the features).
pub fn predict_stream_with(
    model: &MdnVo,
    host: Option<&HostMdn>,
    stream: &Stream,
    cfg: &MdnConfig,
    device: &Device,
) -> Result<Vec<PairPrediction>> {
    let mut out = Vec::new();
    let code = model.camera_code(&stream.camera, false)?;
    let norm = camera_norm(model, code)?;
    let n = stream.pairs();
    let mut i = 0;
    while i < n {
        if !stream.pair_ok(i) {
            i += 1;
            continue;
        }
        let mut end = i;
        while end < n && stream.pair_ok(end) {
            end += 1;
        }
        // Segment i..end: features in chunks, then the LSTM over the whole segment.
        let f = chunk_features(
            model,
            host,
            i..end,
            |s, len| stream_pair_pixels(stream, s, len, cfg),
            cfg,
            device,
        );
        let mix = recurrent_with_context(model, host, f, code, cfg.model.context)?;
        let l = end - i;
        let times: Vec<(i64, i64)> = (i..end)
            .map(|p| (stream.t_us[p], stream.t_us[p + 1]))
            .collect();
        let ms = to_measurements(model, &norm, &mix, &stream.camera, &times)?;
        let nlls: Vec<Option<f64>> = if stream.targets[i..end].iter().any(|t| t.is_some()) {
            let y: Vec<f32> = stream.targets[i..end]
                .iter()
                .flat_map(|t| t.unwrap_or([0.0; 6]))
                .collect();
            let y = Tensor::from_data(TensorData::new(y, [1, l, 6]), device);
            let v = floats(nll(&mix, model.standardise(y, &[code])))?;
            (i..end)
                .zip(v)
                .map(|(p, v)| stream.targets[p].map(|_| v as f64))
                .collect()
        } else {
            vec![None; l]
        };
        for ((p, m), nll) in (i..end).zip(ms).zip(nlls) {
            out.push(PairPrediction {
                pair: p,
                measurement: m,
                nll,
            });
        }
        i = end;
    }
    Ok(out)
}

/// Streaming MDN-VO for one camera: frames one at a time (already at the network's input
/// size), a Measurement per frame after the first, the LSTM state carried along.
pub struct MdnStream<'a> {
    model: &'a MdnVo,
    cfg: &'a MdnConfig,
    host: Option<HostMdn>,
    device: Device,
    camera: String,
    code: CameraCode,
    norm: Norm,
    prev: Option<(i64, Vec<u8>)>,
    state: Option<LstmStates>,
    /// The state where the host computes the LSTM.
    host_state: Option<Vec<HostState>>,
    recent: VecDeque<Tensor<2>>,
}

impl<'a> MdnStream<'a> {
    /// A stream of `camera`'s frames.
    pub fn new(
        model: &'a MdnVo,
        cfg: &'a MdnConfig,
        camera: &str,
        device: &Device,
    ) -> Result<Self> {
        let code = model.camera_code(camera, false)?;
        Ok(MdnStream {
            model,
            cfg,
            host: HostMdn::for_device(model, cfg, device)?,
            device: device.clone(),
            camera: camera.to_string(),
            code,
            norm: camera_norm(model, code)?,
            prev: None,
            state: None,
            host_state: None,
            recent: VecDeque::new(),
        })
    }

    /// The same stream computed by burn's forward pass even on its CPU backend, where
    /// [`MdnStream::new`] computes on the host (`aftvo bench mdn`'s comparison).
    pub fn on_burn(mut self) -> Self {
        self.host = None;
        self
    }

    /// The next frame (`rgb` at the input size); the Measurement from the previous frame to
    /// this one, if there was one within a minute (otherwise the state starts again).
    pub fn push(&mut self, t_us: i64, rgb: Vec<u8>) -> Result<Option<Measurement>> {
        let [w, h] = self.cfg.model.input;
        if rgb.len() != (w * h * 3) as usize {
            return Err(NnError::Config {
                path: None,
                reason: format!(
                    "frame at {t_us} µs has {} bytes, expected {w}×{h}×3",
                    rgb.len()
                ),
            });
        }
        let out = match self.prev.take() {
            Some((t0, a)) if t_us > t0 && t_us - t0 <= aftvo_core::measurement::MAX_INTERVAL_US => {
                let px = pair_pixels(&a, &rgb, self.cfg);
                let k = self.cfg.model.context;
                let host_rec = self.host.as_ref().and_then(|h| h.recurrent.as_ref());
                let mix = match (&self.host, host_rec) {
                    // Everything on the host.
                    (Some(host), Some(rec)) if k == 0 => {
                        let feat = host.features(&px, 1);
                        let (mix, state) = rec.forward(&feat, 1, self.code, self.host_state.take());
                        self.host_state = Some(state);
                        mixture_tensors(mix, 1, self.model.components(), &self.device)
                    }
                    _ => {
                        let f = match &self.host {
                            Some(host) => Tensor::from_data(
                                TensorData::new(host.features(&px, 1), [1, host.feature_dim()]),
                                &self.device,
                            ),
                            None => self
                                .model
                                .features(pixels_tensor(px, self.cfg, &self.device)),
                        };
                        let [_, d] = f.dims();
                        if k == 0 {
                            let (mix, state) = self.model.recurrent(
                                f.reshape([1, 1, d]),
                                &[self.code],
                                self.state.take(),
                            );
                            self.state = Some(state);
                            mix
                        } else {
                            self.recent.push_back(f);
                            if self.recent.len() > k {
                                self.recent.pop_front();
                            }
                            let l = self.recent.len();
                            let (mix, _) = self.model.recurrent(
                                Tensor::cat(self.recent.iter().cloned().collect(), 0)
                                    .reshape([1, l, d]),
                                &[self.code],
                                None,
                            );
                            let x = self.model.components();
                            MixtureOut {
                                log_w: mix.log_w.slice([0..1, l - 1..l, 0..x]),
                                mu: mix.mu.slice([0..1, l - 1..l, 0..x, 0..6]),
                                sigma: mix.sigma.slice([0..1, l - 1..l, 0..x, 0..6]),
                            }
                        }
                    }
                };
                to_measurements(self.model, &self.norm, &mix, &self.camera, &[(t0, t_us)])?.pop()
            }
            _ => {
                self.state = None;
                self.host_state = None;
                self.recent.clear();
                None
            }
        };
        self.prev = Some((t_us, rgb));
        Ok(out)
    }
}

/// Spearman's rank correlation (average ranks for ties); NaN for fewer than 3 points.
pub fn spearman(a: &[f64], b: &[f64]) -> f64 {
    fn ranks(v: &[f64]) -> Vec<f64> {
        let mut idx: Vec<usize> = (0..v.len()).collect();
        idx.sort_by(|&i, &j| v[i].total_cmp(&v[j]));
        let mut r = vec![0.0; v.len()];
        let mut i = 0;
        while i < idx.len() {
            let mut j = i;
            while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
                j += 1;
            }
            let avg = (i + j) as f64 / 2.0;
            for &k in &idx[i..=j] {
                r[k] = avg;
            }
            i = j + 1;
        }
        r
    }
    if a.len() < 3 || a.len() != b.len() {
        return f64::NAN;
    }
    let (ra, rb) = (ranks(a), ranks(b));
    let n = a.len() as f64;
    let ma = ra.iter().sum::<f64>() / n;
    let mb = rb.iter().sum::<f64>() / n;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in ra.iter().zip(&rb) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma).powi(2);
        sbb += (y - mb).powi(2);
    }
    sab / (saa * sbb).sqrt()
}

/// Translation error (m) and rotation error (rad) of an estimated relative motion.
pub fn motion_error(est: &[f64; 6], truth: &[f32; 6]) -> (f64, f64) {
    let e = Pose::from_vec6(&Vector6::from_iterator(est.iter().copied()));
    let t = Pose::from_vec6(&Vector6::from_iterator(truth.iter().map(|&v| v as f64)));
    let d = t.relative_to(&e);
    (d.translation.norm(), d.angle())
}

/// Errors of one method on one camera: RMSE of the per-pair translation and rotation errors.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ErrorRow {
    /// Camera.
    pub camera: String,
    /// Pairs with ground truth.
    pub pairs: usize,
    /// MDN-VO (mixture mean): translation RMSE, m.
    pub mdn_t: f64,
    /// MDN-VO: rotation RMSE, rad.
    pub mdn_r: f64,
    /// Zero motion: translation RMSE, m.
    pub zero_t: f64,
    /// Zero motion: rotation RMSE, rad.
    pub zero_r: f64,
    /// The training set's mean motion of this camera: translation RMSE, m.
    pub mean_t: f64,
    /// Mean motion: rotation RMSE, rad.
    pub mean_r: f64,
}

/// How the reported uncertainty relates to the error, per condition.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SigmaRow {
    /// Condition.
    pub condition: Condition,
    /// Pairs.
    pub pairs: usize,
    /// Mean predicted translation sigma (√ of the moment-matched variances' sum), m.
    pub mean_sigma_t: f64,
    /// Translation RMSE, m.
    pub rmse_t: f64,
    /// Spearman rank correlation of predicted translation sigma and translation error.
    pub spearman_t: f64,
    /// Mean NLL per pair (standardised units) of MDN-VO.
    pub nll: f64,
    /// Mean NLL per pair of one Gaussian with the training targets' mean and std.
    pub nll_gaussian: f64,
}

/// The held-out evaluation of a run.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct MdnEval {
    /// Per camera.
    pub cameras: Vec<ErrorRow>,
    /// Per condition.
    pub conditions: Vec<SigmaRow>,
    /// All pairs: mean NLL of MDN-VO.
    pub nll: f64,
    /// All pairs: mean NLL of the single training Gaussian.
    pub nll_gaussian: f64,
    /// All pairs: Spearman of translation sigma vs error.
    pub spearman_t: f64,
}

/// Evaluates predictions against the streams' targets; `mean_motion` is the training mean
/// motion per camera (name → 6-vector); `norms` has one entry per stream: the standardisation
/// of the network that predicted it ([`stream_norm`]), which is also the single Gaussian of the
/// NLL baseline (per camera with a camera code, as the network's own NLL).
pub fn evaluate(
    streams: &[Stream],
    predictions: &[Vec<PairPrediction>],
    mean_motion: &[(String, [f64; 6])],
    norms: &[Norm],
) -> Result<MdnEval> {
    if norms.len() != streams.len() {
        return Err(NnError::Config {
            path: None,
            reason: format!(
                "evaluate: {} standardisations for {} streams",
                norms.len(),
                streams.len()
            ),
        });
    }
    struct Acc {
        n: usize,
        sq: [f64; 6],
    }
    let mut cams: Vec<(String, Acc)> = Vec::new();
    // Per pair: (predicted σ_t, translation error, NLL, one Gaussian's NLL).
    type PairRow = (f64, f64, f64, f64);
    let mut conds: Vec<(Condition, Vec<PairRow>)> = Vec::new();
    let mut all = Vec::new();
    for ((s, preds), &(target_mean, target_std)) in streams.iter().zip(predictions).zip(norms) {
        let mean6 = mean_motion
            .iter()
            .find(|(c, _)| c == &s.camera)
            .map(|(_, m)| *m)
            .unwrap_or([0.0; 6]);
        let idx = match cams.iter().position(|(c, _)| c == &s.camera) {
            Some(i) => i,
            None => {
                cams.push((s.camera.clone(), Acc { n: 0, sq: [0.0; 6] }));
                cams.len() - 1
            }
        };
        let ci = match conds.iter().position(|(c, _)| *c == s.condition) {
            Some(i) => i,
            None => {
                conds.push((s.condition, Vec::new()));
                conds.len() - 1
            }
        };
        for p in preds {
            let Some(truth) = s.targets[p.pair] else {
                continue;
            };
            let m = &p.measurement;
            let (et, er) = motion_error(&m.mean(), &truth);
            let (zt, zr) = motion_error(&[0.0; 6], &truth);
            let (mt, mr) = motion_error(&mean6, &truth);
            let acc = &mut cams[idx].1;
            acc.n += 1;
            for (k, e) in [et, er, zt, zr, mt, mr].iter().enumerate() {
                acc.sq[k] += e * e;
            }
            let var = m.variance();
            let sigma_t = (var[0] + var[1] + var[2]).sqrt();
            let y: Vec<f64> = (0..6)
                .map(|d| (truth[d] - target_mean[d]) as f64 / target_std[d] as f64)
                .collect();
            let gauss = 0.5 * y.iter().map(|v| v * v).sum::<f64>()
                + 3.0 * (2.0 * std::f64::consts::PI).ln();
            let row = (sigma_t, et, p.nll.unwrap_or(f64::NAN), gauss);
            conds[ci].1.push(row);
            all.push(row);
        }
    }
    let rmse = |sq: f64, n: usize| (sq / n.max(1) as f64).sqrt();
    let summary = |rows: &[PairRow]| {
        let n = rows.len().max(1) as f64;
        let sig: Vec<f64> = rows.iter().map(|r| r.0).collect();
        let err: Vec<f64> = rows.iter().map(|r| r.1).collect();
        (
            sig.iter().sum::<f64>() / n,
            (err.iter().map(|e| e * e).sum::<f64>() / n).sqrt(),
            spearman(&sig, &err),
            rows.iter().map(|r| r.2).sum::<f64>() / n,
            rows.iter().map(|r| r.3).sum::<f64>() / n,
        )
    };
    let mut conditions: Vec<SigmaRow> = conds
        .iter()
        .map(|(c, rows)| {
            let (ms, rt, sp, nl, ng) = summary(rows);
            SigmaRow {
                condition: *c,
                pairs: rows.len(),
                mean_sigma_t: ms,
                rmse_t: rt,
                spearman_t: sp,
                nll: nl,
                nll_gaussian: ng,
            }
        })
        .collect();
    conditions.sort_by_key(|r| r.condition);
    let (_, _, sp, nl, ng) = summary(&all);
    Ok(MdnEval {
        cameras: cams
            .into_iter()
            .map(|(camera, a)| ErrorRow {
                camera,
                pairs: a.n,
                mdn_t: rmse(a.sq[0], a.n),
                mdn_r: rmse(a.sq[1], a.n),
                zero_t: rmse(a.sq[2], a.n),
                zero_r: rmse(a.sq[3], a.n),
                mean_t: rmse(a.sq[4], a.n),
                mean_r: rmse(a.sq[5], a.n),
            })
            .collect(),
        conditions,
        nll: nl,
        nll_gaussian: ng,
        spearman_t: sp,
    })
}

impl MdnEval {
    /// The evaluation as Markdown tables.
    pub fn markdown(&self) -> String {
        let mut s = String::from(
            "| camera | pairs | MDN-VO t (m) | zero t | mean t | MDN-VO r (mrad) | zero r | mean r |\n|---|---|---|---|---|---|---|---|\n",
        );
        for r in &self.cameras {
            s.push_str(&format!(
                "| {} | {} | {:.4} | {:.4} | {:.4} | {:.3} | {:.3} | {:.3} |\n",
                r.camera,
                r.pairs,
                r.mdn_t,
                r.zero_t,
                r.mean_t,
                r.mdn_r * 1e3,
                r.zero_r * 1e3,
                r.mean_r * 1e3
            ));
        }
        s.push_str("\n| condition | pairs | mean σ_t (m) | RMSE t (m) | Spearman σ vs error | NLL | NLL of one Gaussian |\n|---|---|---|---|---|---|---|\n");
        for r in &self.conditions {
            s.push_str(&format!(
                "| {} | {} | {:.4} | {:.4} | {:.3} | {:.3} | {:.3} |\n",
                r.condition.name(),
                r.pairs,
                r.mean_sigma_t,
                r.rmse_t,
                r.spearman_t,
                r.nll,
                r.nll_gaussian
            ));
        }
        s.push_str(&format!(
            "| all | | | | {:.3} | {:.3} | {:.3} |\n",
            self.spearman_t, self.nll, self.nll_gaussian
        ));
        s
    }
}
