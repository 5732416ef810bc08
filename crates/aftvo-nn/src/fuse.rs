//! Inference: causal sliding windows over a measurement stream, autoregressive decoding at the
//! query timestamps, composition into the body trajectory. The same [`StreamFuser`] serves a
//! whole recorded sequence and a live stream: a query's pose is decided from a window that ends at
//! or after it, as soon as a measurement later than that window's end has arrived.

use crate::batch::batch;
use crate::config::AftConfig;
use crate::features::{Calibration, CameraSet, FeatureNorm, SequenceFeatures};
use crate::model::Aft;
use aftvo_core::Trajectory;
use aftvo_core::geometry::Pose;
use aftvo_core::measurement::Measurement;
use burn::tensor::Device;
use nalgebra::Vector6;

/// A decided query: its time and the body pose composed from the start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusedPose {
    /// Query time, µs.
    pub t_us: i64,
    /// `T_world_body` with the first query at the identity.
    pub pose: Pose,
}

/// Highest query rate, Hz (one query per ms; the timestamps are integer µs).
pub const MAX_QUERY_HZ: f64 = 1000.0;
/// Longest look-ahead, s.
pub const MAX_LAG_S: f64 = 60.0;
/// Default extrapolation limit, s: queries at most this far outside the measurements' span are
/// fused (a rig's first frames come a phase after the ground truth starts); farther ones are
/// refused offline and skipped with a warning in a stream.
pub const DEFAULT_EXTRAPOLATE_S: f64 = 0.5;

/// Checks a window length (s) for a model: > 0, at most [`crate::config::MAX_WINDOW_S`], and
/// within the model's Discretiser table.
pub fn check_window(window_s: f64, cfg: &AftConfig) -> crate::Result<()> {
    aftvo_core::validate::positive("window_seconds", window_s, crate::config::MAX_WINDOW_S)?;
    if cfg.model.time_encoding == crate::config::TimeEncoding::Discretiser {
        let bins = (window_s * 1000.0 / cfg.model.bin_ms).ceil();
        if bins > cfg.model.max_positions as f64 {
            return Err(aftvo_core::Error::invalid(
                "window_seconds",
                format!(
                    "{window_s} s is {bins} bins of {} ms, more than the model's {} positions",
                    cfg.model.bin_ms, cfg.model.max_positions
                ),
            )
            .into());
        }
    }
    Ok(())
}

/// Where query timestamps come from.
#[derive(Debug, Clone)]
pub enum Queries {
    /// These timestamps (µs, increasing).
    Times(Vec<i64>),
    /// A fixed rate from the first measurement on.
    Rate(f64),
}

impl Queries {
    /// Query times from a spec: `gt` (the ground truth's stamps; 10 Hz without one), a rate such
    /// as `10hz`, or a TUM file whose stamps are used.
    pub fn parse(spec: &str, gt: Option<&Trajectory>) -> crate::Result<Queries> {
        if spec == "gt" {
            return Ok(match gt {
                Some(gt) => Queries::Times(gt.stamps_us().unwrap_or_default()),
                None => Queries::Rate(10.0),
            });
        }
        if let Some(r) = spec.strip_suffix("hz").or_else(|| spec.strip_suffix("Hz")) {
            let hz: f64 = r.parse().map_err(|_| {
                aftvo_core::Error::invalid("queries", format!("{spec}: not a rate like 10hz"))
            })?;
            if !(hz.is_finite() && hz > 0.0 && hz <= MAX_QUERY_HZ) {
                return Err(aftvo_core::Error::invalid(
                    "queries",
                    format!("{spec}: expected a rate in (0, {MAX_QUERY_HZ}] Hz"),
                )
                .into());
            }
            return Ok(Queries::Rate(hz));
        }
        let t = aftvo_core::formats::read_trajectory(
            std::path::Path::new(spec),
            Some(aftvo_core::formats::Format::Tum),
            None,
        )?;
        Ok(Queries::Times(t.stamps_us().unwrap_or_default()))
    }
}

/// A trained model with what it needs to read measurements.
#[derive(Clone)]
pub struct Fusion {
    /// The model (inference mode).
    pub model: Aft,
    /// Its configuration.
    pub cfg: AftConfig,
    /// Its cameras.
    pub cameras: CameraSet,
    /// Its feature normalisation.
    pub norm: FeatureNorm,
    /// Its per-camera variance factors.
    pub calibration: Calibration,
    /// What its poses are where a decided step can still be revised (less than half a window
    /// of look-ahead, as causal fusion): the run's choice ([`choose_causal_output`]).
    pub poses: PoseOutput,
    /// Where it runs.
    pub device: Device,
    /// The model's decoder copied for the CPU ([`crate::host`]) where it runs on `flex`;
    /// `None` decodes with burn's decoder.
    pub host: Option<crate::host::HostDecoder>,
}

impl Fusion {
    /// The host decoder's steps read half-precision weights
    /// ([`crate::host::HostDecoder::with_half_step_weights`]); an error where burn decodes
    /// (another device than `cpu`, or a decoder the host does not compute).
    pub fn with_half_step_weights(self) -> crate::Result<Fusion> {
        self.with_step_weights(crate::host::StepWeights::Half)
    }

    /// The host decoder's steps read `weights`
    /// ([`crate::host::HostDecoder::with_step_weights`]); an error where burn decodes
    /// (another device than `cpu`, or a decoder the host does not compute) and `weights` is
    /// not the model's own.
    pub fn with_step_weights(mut self, weights: crate::host::StepWeights) -> crate::Result<Fusion> {
        if weights == crate::host::StepWeights::F32 {
            return Ok(self);
        }
        let host = self.host.take().ok_or_else(|| {
            let what = match weights {
                crate::host::StepWeights::Half => "half-precision",
                crate::host::StepWeights::Int16 => "16-bit integer",
                _ => "8-bit integer",
            };
            crate::NnError::Device(format!(
                "{what} step weights are the host decoder's: they need --device cpu \
                 and a post-norm ReLU decoder (every configuration aftvo ships)"
            ))
        })?;
        self.host = Some(host.with_step_weights(weights));
        Ok(self)
    }

    /// The host decoder's autoregressive steps decoded as a fixed point to `tol`
    /// ([`crate::host::HostDecoder::with_fixed_point`]); nothing changes where burn decodes.
    pub fn with_fixed_point(mut self, tol: f32) -> Fusion {
        self.host = self.host.map(|h| h.with_fixed_point(Some(tol)));
        self
    }

    /// Decodes one window of random tokens (138 tokens and 20 steps spread over `window_s`, the
    /// run's cameras) and discards its poses. A process's first window pays for its first
    /// allocations and the thread pool's start: 110–200 ms at paper size, against 40–45 ms for
    /// the windows after it (`aftvo bench aft`, 2026-12-22). A stream calls this before its
    /// first measurement, so that its first pose is on time.
    pub fn warm_up(&self, window_s: f64) -> crate::Result<()> {
        let (tokens, steps) = (crate::bench::TOKENS, crate::bench::STEPS);
        let span_us = (window_s * 1e6).max(1.0);
        let mut rng = aftvo_core::rng::Rng::new(0);
        let mut w = crate::reference::random_window(
            self.cfg.feature_dim(),
            (tokens, steps + 1),
            ((span_us / tokens as f64) as i64, 0.0),
            self.cameras.cameras.len().max(1),
            &mut rng,
        );
        let step_us = (span_us / steps as f64) as i64;
        w.query_t_us = (0..=steps as i64)
            .map(|i| 1_000_000 + i * step_us)
            .collect();
        w.targets = None;
        let b = batch(
            std::slice::from_ref(&w),
            &self.cfg,
            self.cameras.cameras.len(),
            &self.device,
        );
        self.decode_batch(&b)?;
        Ok(())
    }

    /// The relative poses of every window of `b` (6 per step), decoded on the host where it
    /// runs the model's decoder, else by burn with its cache.
    fn decode_batch(&self, b: &crate::batch::Batch) -> crate::Result<Vec<f32>> {
        self.decode_batch_guessed(b, None)
    }

    /// [`Fusion::decode_batch`] with a guess of the steps' poses (`[B][U][6]`, not a number
    /// where there is none), which the host's fixed point starts from
    /// ([`crate::host::HostDecoder::decode_guessed`]); elsewhere it is not read.
    fn decode_batch_guessed(
        &self,
        b: &crate::batch::Batch,
        guess: Option<&[f32]>,
    ) -> crate::Result<Vec<f32>> {
        match &self.host {
            Some(host) => Ok(host.decode_guessed(&self.model, b, guess)?),
            None => Ok(crate::reference::floats(self.model.decode(b, true))?),
        }
    }

    /// Whether the host decodes the steps as a fixed point (which a guess of the poses helps).
    fn guesses(&self) -> bool {
        self.host
            .as_ref()
            .is_some_and(|h| h.fixed_point().is_some())
    }

    /// Loads the best checkpoint of a run.
    pub fn load(run: &crate::run::RunDir, device: &Device) -> crate::run::Result<Fusion> {
        let (model, cfg, state) = run.load_best(device)?;
        let host = crate::host::HostDecoder::for_device(&model, device)?;
        Ok(Fusion {
            host,
            model,
            cfg,
            cameras: state.cameras,
            norm: state.norm,
            calibration: state.calibration,
            poses: state
                .causal_poses
                .as_ref()
                .map_or(PoseOutput::Steps, OutputChoice::output),
            device: device.clone(),
        })
    }
}

/// Which cameras of an input a run knows.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CameraReport {
    /// Cameras the run was not trained with, with their measurement counts (not fused).
    pub unknown: Vec<(String, usize)>,
    /// The run's cameras with no measurement in the input.
    pub missing: Vec<String>,
}

impl CameraReport {
    /// One warning sentence per problem, naming the input.
    pub fn warnings(&self, what: &str) -> Vec<String> {
        let mut out = Vec::new();
        if !self.unknown.is_empty() {
            let n: usize = self.unknown.iter().map(|u| u.1).sum();
            let names: Vec<String> = self
                .unknown
                .iter()
                .map(|(c, k)| format!("{c} ({k})"))
                .collect();
            out.push(format!(
                "{what}: {n} measurements of {} cameras the run was not trained with are not fused: {}",
                self.unknown.len(),
                names.join(", ")
            ));
        }
        if !self.missing.is_empty() {
            out.push(format!(
                "{what}: no measurement of the run's camera(s) {}; fusing the others",
                self.missing.join(", ")
            ));
        }
        out
    }
}

impl Fusion {
    /// The run's camera names, in Source-Encoding order.
    pub fn camera_names(&self) -> Vec<String> {
        self.cameras
            .cameras
            .iter()
            .map(|c| c.name.clone())
            .collect()
    }

    /// Which cameras of `measurements` the run knows: an error when none is (`what` names the
    /// input), otherwise the unknown and the missing ones.
    pub fn check_cameras(
        &self,
        measurements: &[Measurement],
        what: &str,
    ) -> crate::Result<CameraReport> {
        let known = self.camera_names();
        let mut counts: std::collections::BTreeMap<&str, usize> = Default::default();
        for m in measurements {
            *counts.entry(m.camera.as_str()).or_default() += 1;
        }
        if !counts.is_empty() && !counts.keys().any(|c| known.iter().any(|k| k == c)) {
            return Err(aftvo_core::Error::UnknownCamera {
                camera: counts
                    .keys()
                    .next()
                    .map(|c| c.to_string())
                    .unwrap_or_default(),
                known,
                context: format!("{what}: none of its cameras is one the run was trained with"),
            }
            .into());
        }
        Ok(CameraReport {
            unknown: counts
                .iter()
                .filter(|(c, _)| !known.iter().any(|k| k == *c))
                .map(|(c, n)| (c.to_string(), *n))
                .collect(),
            missing: known
                .iter()
                .filter(|k| !counts.contains_key(k.as_str()))
                .cloned()
                .collect(),
        })
    }

    /// Whether the run knows `camera`.
    pub fn knows(&self, camera: &str) -> bool {
        self.cameras.cameras.iter().any(|c| c.name == camera)
    }
}

/// Queries the fuser skipped because they lie outside the measurements' span.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Coverage {
    /// Queries earlier than the first measurement's `t_prev` − limit.
    pub before: usize,
    /// Queries later than the last measurement's `t` + limit.
    pub after: usize,
    /// First measurement's `t_prev`, µs.
    pub span_start_us: i64,
    /// Last measurement's `t`, µs.
    pub span_end_us: i64,
    /// The limit, s.
    pub limit_s: f64,
}

impl Coverage {
    /// Whether every query was inside the span (± the limit).
    pub fn complete(&self) -> bool {
        self.before == 0 && self.after == 0
    }

    /// The error of an incomplete coverage (`what` names the input).
    pub fn error(&self, what: &str) -> crate::NnError {
        crate::NnError::Uncovered {
            what: what.to_string(),
            before: self.before,
            after: self.after,
            span_start_s: self.span_start_us as f64 / 1e6,
            span_end_s: self.span_end_us as f64 / 1e6,
            limit_s: self.limit_s,
        }
    }
}

/// What a fused pose is. Each window estimates the motion over every step (query to query) it
/// holds; a query is decided by one window, but later windows still hold its recent steps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PoseOutput {
    /// Each step's motion as the deciding window estimated it, composed: what an odometry
    /// consumer integrating increments sees. A step's error is never corrected, so with little
    /// look-ahead (`--lag 0`) the trajectory drifts as a dead-reckoned one.
    Steps,
    /// The latest estimate of the pose at each query, as a filter's state: the steps that have
    /// settled (half a window before a window's end, so seen with half a window of look-ahead,
    /// as by the default fusion), composed, and the deciding window's estimate of the steps
    /// since. The whole trajectory is that of the settled steps; consecutive poses carry each
    /// window's corrections of the recent past, so per step it is noisier.
    Latest,
    /// The steps, corrected towards [`PoseOutput::Latest`] with this time constant (s): at each
    /// step the pose moves the fraction `1 − exp(−dt/τ)` of the way (on SE(3)) from the
    /// composed step to the latest estimate — a complementary filter, the steps' smoothness with
    /// the settled steps' trajectory. Where every decided step has settled (a look-ahead of half
    /// a window or more, the default stride), all three are the same trajectory.
    Corrected(f64),
}

/// Default time constant of `aftvo fuse --poses corrected`, s.
pub const DEFAULT_CORRECTION_S: f64 = 0.5;

/// Time constants a run tries for [`PoseOutput::Corrected`] on its validation split
/// ([`choose_causal_output`]), s.
pub const CORRECTION_CANDIDATES_S: [f64; 4] = [0.25, 0.5, 1.0, 2.0];

impl PoseOutput {
    /// Its name in tables and messages.
    pub fn name(self) -> String {
        match self {
            PoseOutput::Steps => "steps".into(),
            PoseOutput::Latest => "latest".into(),
            PoseOutput::Corrected(tau) => format!("corrected (τ {tau} s)"),
        }
    }
}

/// A run's choice of causal output (`run.json: causal_poses`): the candidate with the lowest
/// per-step error of causal fusion on the validation split.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OutputChoice {
    /// The chosen time constant of [`PoseOutput::Corrected`], s; `None`: [`PoseOutput::Steps`].
    pub correction_s: Option<f64>,
    /// Every candidate's pooled per-step translation RPE on the validation split, m.
    pub candidates: Vec<(String, f64)>,
    /// Validation sequences it was measured on.
    pub sequences: usize,
}

impl OutputChoice {
    /// The chosen output.
    pub fn output(&self) -> PoseOutput {
        self.correction_s
            .map_or(PoseOutput::Steps, PoseOutput::Corrected)
    }

    /// One sentence: the choice and every candidate's figure.
    pub fn describe(&self) -> String {
        let all: Vec<String> = self
            .candidates
            .iter()
            .map(|(name, rpe)| format!("{name} {rpe:.4} m"))
            .collect();
        format!(
            "causal poses: {} (per-step RPE of causal fusion on {} validation sequences: {})",
            self.output().name(),
            self.sequences,
            all.join(", ")
        )
    }
}

/// Chooses a run's causal output: fuses every sequence causally (`--lag 0`, windows of
/// `window_s`) once, reading the windows' estimates through every candidate — the composed
/// steps and [`PoseOutput::Corrected`] with each of [`CORRECTION_CANDIDATES_S`] — and keeps the
/// one with the lowest pooled per-step translation RPE against the ground truth (evo's, one
/// query apart). `None` without sequences.
pub fn choose_causal_output(
    fusion: &Fusion,
    seqs: &[aftvo_core::dataset::SequenceData],
    window_s: f64,
) -> crate::Result<Option<OutputChoice>> {
    let mut candidates = vec![PoseOutput::Steps];
    candidates.extend(CORRECTION_CANDIDATES_S.map(PoseOutput::Corrected));
    let mut sse = vec![0.0; candidates.len()];
    let mut n = 0usize;
    let mut used = 0usize;
    for s in seqs {
        let queries = s.queries_us();
        if queries.len() < 2 {
            continue;
        }
        let fuser = StreamFuser::new(fusion, window_s, Queries::Times(queries))?
            .causal()
            .with_output(candidates[0])
            .with_shadows(&candidates[1..]);
        let trajs = fuse_recorded_all(fuser, &s.measurements)?;
        for (k, t) in trajs.iter().enumerate() {
            let (_, r) = aftvo_core::eval::evaluate_rpe(
                &s.gt,
                t,
                &aftvo_core::eval::EvalOptions::default(),
                &aftvo_core::metrics::RpeOptions::default(),
            )?;
            sse[k] += r.stats.sse;
            if k == 0 {
                n += r.stats.n;
            }
        }
        used += 1;
    }
    if n == 0 {
        return Ok(None);
    }
    let rpe: Vec<f64> = sse.iter().map(|e| (e / n as f64).sqrt()).collect();
    let best = (0..rpe.len())
        .min_by(|&a, &b| rpe[a].total_cmp(&rpe[b]))
        .unwrap_or(0);
    Ok(Some(OutputChoice {
        correction_s: match candidates[best] {
            PoseOutput::Corrected(tau) => Some(tau),
            _ => None,
        },
        candidates: candidates
            .iter()
            .zip(&rpe)
            .map(|(c, r)| (c.name(), *r))
            .collect(),
        sequences: used,
    }))
}

/// The poses of a fuser's decided queries ([`PoseOutput`]): the latest estimate of every step
/// still in the query list, the pose at the list's first query, and the last emitted pose.
#[derive(Debug, Clone)]
struct PoseTrack {
    output: PoseOutput,
    /// `steps[i]`: the latest estimate of the motion from query `i − 1` to `i` of the list
    /// (index 0 unused); `None` until a window has held it.
    steps: Vec<Option<Pose>>,
    /// The pose at the list's first query (settled steps composed).
    anchor: Pose,
    /// The last emitted pose.
    current: Pose,
}

impl PoseTrack {
    fn new(output: PoseOutput) -> Self {
        PoseTrack {
            output,
            steps: Vec::new(),
            anchor: Pose::identity(),
            current: Pose::identity(),
        }
    }

    /// A window's estimate of the motion into query `idx` (at `t_us`): kept for an undecided
    /// query (`idx ≥ decided`), and for a decided one whose step has not settled (`t_us >
    /// settle_us`) unless the output is [`PoseOutput::Steps`].
    fn record(&mut self, idx: usize, t_us: i64, step: Pose, decided: usize, settle_us: i64) {
        if self.steps.len() <= idx {
            self.steps.resize(idx + 1, None);
        }
        let revise = self.output != PoseOutput::Steps && t_us > settle_us;
        if idx >= decided || revise || self.steps[idx].is_none() {
            self.steps[idx] = Some(step);
        }
    }

    /// The pose of query `idx` (decided now; `dt_s` after the previous one).
    fn decide(&mut self, idx: usize, dt_s: f64) -> Pose {
        let step = |i: usize| {
            self.steps
                .get(i)
                .copied()
                .flatten()
                .unwrap_or_else(Pose::identity)
        };
        let stepped = self.current.compose(&step(idx));
        let latest = || (1..=idx).fold(self.anchor, |p, i| p.compose(&step(i)));
        self.current = match self.output {
            PoseOutput::Steps => stepped,
            PoseOutput::Latest => latest(),
            PoseOutput::Corrected(tau_s) => {
                let alpha = 1.0 - (-dt_s.max(0.0) / tau_s.max(1e-9)).exp();
                let towards = aftvo_core::geometry::se3_log(&stepped.relative_to(&latest()));
                stepped.compose(&aftvo_core::geometry::se3_exp(&(towards * alpha)))
            }
        };
        self.current
    }

    /// The list's first `n` queries leave it: their steps are final.
    fn drain(&mut self, n: usize) {
        let n = n.min(self.steps.len());
        for s in self.steps.iter().take(n + 1).skip(1).flatten() {
            self.anchor = self.anchor.compose(s);
        }
        self.steps.drain(..n);
    }
}

/// Streaming fusion with a trained model.
///
/// Memory stays bounded over any stream length: measurements older than every window that can
/// still run are dropped, and decided queries leave the query list.
pub struct StreamFuser<'a> {
    fusion: &'a Fusion,
    window_us: i64,
    stride_us: i64,
    queries: Queries,
    measurements: Vec<Measurement>,
    /// End of the next window to run.
    next_end_us: Option<i64>,
    /// Queries already decided (index into the query list) and their poses.
    decided: usize,
    track: PoseTrack,
    /// Other outputs of the same windows, with the poses they decided
    /// ([`StreamFuser::with_shadows`]).
    shadows: Vec<(PoseTrack, Vec<FusedPose>)>,
    query_list: Vec<i64>,
    started: bool,
    /// Windows end at each query time + this lag (µs) instead of every stride.
    lag_us: Option<i64>,
    /// Queries farther than this outside the measurements' span are skipped, µs.
    extrapolate_us: i64,
    coverage: Coverage,
    /// The first measurement's `t` (before it, a window may be empty: nothing has arrived).
    first_t_us: Option<i64>,
    pushes: usize,
    /// The last window's relative pose of each step, by the time of the query it ends at: the
    /// next window's guess of the same steps where the steps are decoded as a fixed point
    /// ([`Fusion::decode_batch_guessed`]).
    last_steps: std::collections::BTreeMap<i64, [f32; 6]>,
}

impl<'a> StreamFuser<'a> {
    /// A fuser with windows of `window_s` seconds advancing by half a window; the window is
    /// range-checked against the model ([`check_window`]).
    pub fn new(fusion: &'a Fusion, window_s: f64, queries: Queries) -> crate::Result<Self> {
        check_window(window_s, &fusion.cfg)?;
        let window_us = (window_s * 1e6).round() as i64;
        let query_list = match &queries {
            Queries::Times(t) => t.clone(),
            Queries::Rate(_) => Vec::new(),
        };
        Ok(StreamFuser {
            fusion,
            window_us,
            stride_us: (window_us / 2).max(1),
            queries,
            measurements: Vec::new(),
            next_end_us: None,
            decided: 0,
            track: PoseTrack::new(fusion.poses),
            shadows: Vec::new(),
            query_list,
            started: false,
            lag_us: None,
            extrapolate_us: (DEFAULT_EXTRAPOLATE_S * 1e6) as i64,
            coverage: Coverage {
                limit_s: DEFAULT_EXTRAPOLATE_S,
                ..Coverage::default()
            },
            first_t_us: None,
            pushes: 0,
            last_steps: Default::default(),
        })
    }

    /// Causal fusion: a window ends at every query time and decides it from the measurements
    /// that arrived by then (look-ahead 0; one decoding per query).
    pub fn causal(self) -> Self {
        self.with_lag(0.0)
    }

    /// Fixed look-ahead: a window ends `lag_s` after every query and decides it (so every query
    /// has seen exactly `lag_s` of later measurements; one decoding per query). The lag is
    /// clamped to [0, [`MAX_LAG_S`]] (the CLI refuses values outside it).
    pub fn with_lag(mut self, lag_s: f64) -> Self {
        let lag = if lag_s.is_finite() {
            lag_s.clamp(0.0, MAX_LAG_S)
        } else {
            0.0
        };
        self.lag_us = Some((lag * 1e6).round() as i64);
        self
    }

    /// What each fused pose is (default: the run's choice, [`Fusion::poses`]).
    pub fn with_output(mut self, output: PoseOutput) -> Self {
        self.track = PoseTrack::new(output);
        self
    }

    /// Reads the same windows through these outputs as well; their poses come from
    /// [`fuse_recorded_all`] (one inference for several outputs).
    pub fn with_shadows(mut self, outputs: &[PoseOutput]) -> Self {
        self.shadows = outputs
            .iter()
            .map(|&o| (PoseTrack::new(o), Vec::new()))
            .collect();
        self
    }

    /// Queries more than `limit_s` before the first measurement's start or after the last one's
    /// end are not fused ([`StreamFuser::coverage`] counts them; default
    /// [`DEFAULT_EXTRAPOLATE_S`]).
    pub fn with_extrapolate(mut self, limit_s: f64) -> Self {
        let limit = if limit_s.is_finite() {
            limit_s.clamp(0.0, 3600.0)
        } else {
            0.0
        };
        self.extrapolate_us = (limit * 1e6).round() as i64;
        self.coverage.limit_s = limit;
        self
    }

    /// The queries skipped so far as outside the measurements' span.
    pub fn coverage(&self) -> Coverage {
        self.coverage
    }

    /// The next query not decided yet.
    fn next_query(&self) -> Option<i64> {
        let i = if self.started { self.decided } else { 0 };
        self.query_list.get(i).copied()
    }

    fn extend_rate_queries(&mut self, up_to_us: i64) {
        if let Queries::Rate(hz) = self.queries {
            let step = ((1e6 / hz).round() as i64).max(1);
            let first = self.first_t_prev();
            if self.query_list.is_empty() && !self.started {
                self.query_list.push(first);
            }
            while let Some(&last) = self.query_list.last() {
                if last + step > up_to_us {
                    break;
                }
                self.query_list.push(last + step);
            }
        }
    }

    fn first_t_prev(&self) -> i64 {
        self.coverage.span_start_us
    }

    /// Adds a measurement (in time order) and returns the poses that became decided.
    pub fn push(&mut self, m: Measurement) -> crate::Result<Vec<FusedPose>> {
        let t = m.t;
        if self.first_t_us.is_none() {
            self.first_t_us = Some(t);
            self.coverage.span_start_us = m.t_prev;
            self.coverage.span_end_us = t;
            // Queries too early to be covered by any measurement are not fused.
            let from = m.t_prev - self.extrapolate_us;
            let early = self.query_list.partition_point(|&q| q < from);
            self.coverage.before = early;
            self.query_list.drain(..early);
        }
        self.coverage.span_end_us = self.coverage.span_end_us.max(t);
        if self.next_end_us.is_none() {
            self.next_end_us = Some(m.t_prev + self.window_us);
        }
        self.measurements.push(m);
        let mut out = Vec::new();
        if let Some(lag) = self.lag_us {
            // Every measurement with t ≤ q + lag is in once a later one arrives (time order).
            self.extend_rate_queries(t - lag);
            while let Some(q) = self.next_query().filter(|&q| q + lag < t) {
                out.extend(self.run_window(q + lag, q)?);
            }
        } else {
            while let Some(end) = self.next_end_us {
                if t <= end {
                    break;
                }
                out.extend(self.run_window(end, end)?);
                self.next_end_us = Some(end + self.stride_us);
            }
        }
        self.pushes += 1;
        if self.pushes.is_multiple_of(1024) {
            // Every window still to run ends at or after t − lag: what it can read starts at
            // least two windows before that.
            let keep_from = t - self.lag_us.unwrap_or(0) - 3 * self.window_us;
            self.measurements.retain(|m| m.t >= keep_from);
        }
        Ok(out)
    }

    /// Windows end every `stride_s` (default half a window; at most the window).
    pub fn with_stride(mut self, stride_s: f64) -> Self {
        let stride = if stride_s.is_finite() { stride_s } else { 0.0 };
        self.stride_us = ((stride * 1e6).round() as i64).clamp(1, self.window_us.max(1));
        self
    }

    /// Ends the stream: decides every remaining query up to the last measurement (+ the
    /// extrapolation limit); later ones are counted in [`StreamFuser::coverage`].
    pub fn finish(&mut self) -> crate::Result<Vec<FusedPose>> {
        let Some(last_t) = self.measurements.last().map(|m| m.t) else {
            self.coverage.after += self.query_list.len();
            return Ok(Vec::new());
        };
        let limit = last_t + self.extrapolate_us;
        let keep = self.query_list.partition_point(|&q| q <= limit);
        self.coverage.after += self.query_list.len() - keep;
        self.query_list.truncate(keep);
        let mut out = Vec::new();
        if let Some(lag) = self.lag_us {
            self.extend_rate_queries(last_t);
            while let Some(q) = self.next_query() {
                out.extend(self.run_window(q + lag, q)?);
            }
            return Ok(out);
        }
        let mut end = self.next_end_us.unwrap_or(last_t);
        loop {
            out.extend(self.run_window(end, end)?);
            if end >= last_t && self.next_query().is_none_or(|q| q <= end) {
                break;
            }
            end += self.stride_us;
        }
        Ok(out)
    }

    /// Runs the window ending at `end` and decides the undecided queries up to `decide_to`.
    fn run_window(&mut self, end: i64, decide_to: i64) -> crate::Result<Vec<FusedPose>> {
        self.extend_rate_queries(end);
        let start = end - self.window_us;
        let mut out = Vec::new();
        if !self.started
            && let Some(&q0) = self.query_list.first()
            && q0 <= decide_to
        {
            out.push(FusedPose {
                t_us: q0,
                pose: self.track.current,
            });
            for (track, poses) in &mut self.shadows {
                poses.push(FusedPose {
                    t_us: q0,
                    pose: track.current,
                });
            }
            self.started = true;
            self.decided = 1;
        }
        if !self.started {
            return Ok(out);
        }
        // Queries of this window: from the last decided one (its pose is the start of the next
        // relative pose) to the last query ≤ end.
        let lo = self.decided - 1;
        let hi = self.query_list.partition_point(|&q| q <= end);
        if self.query_list.partition_point(|&q| q <= decide_to) <= self.decided {
            return Ok(out);
        }
        // Decoding starts at the window's first query, as in training (a zero start token in the
        // middle of a window is a state the model never saw), and keeps the undecided steps.
        let first_in_window = self.query_list[..hi].partition_point(|&q| q < start);
        let base = first_in_window.min(lo);
        let queries: Vec<i64> = self.query_list[base..hi].to_vec();
        // Drop measurements that can no longer be part of any future window.
        let keep_from = start - self.window_us;
        self.measurements.retain(|m| m.t >= keep_from);
        let f = self.fusion;
        let feats = SequenceFeatures::new(&self.measurements, &f.cameras, &f.calibration, &f.cfg);
        let w = feats.window(start.min(queries[0]), end, queries.clone(), None, &f.norm);
        let rel: Vec<[f32; 6]> = if w.features.is_empty() {
            // Before the first measurement has arrived there is nothing to decide from (the
            // queries are within the extrapolation limit of the start): no motion. Later, an
            // empty window is a gap in the input, and motion is not invented across it.
            let waiting = self.first_t_us.is_none_or(|t| decide_to < t);
            if !waiting {
                return Err(crate::NnError::Gap {
                    start_s: start as f64 / 1e6,
                    end_s: end as f64 / 1e6,
                    query_s: decide_to as f64 / 1e6,
                });
            }
            vec![[0.0; 6]; queries.len() - 1]
        } else {
            let b = batch(
                std::slice::from_ref(&w),
                &f.cfg,
                f.cameras.cameras.len(),
                &f.device,
            );
            // The previous window's poses of the same steps (by the query each ends at), not
            // a number for the new ones.
            let guess: Option<Vec<f32>> = f.guesses().then(|| {
                queries[1..]
                    .iter()
                    .flat_map(|t| self.last_steps.get(t).copied().unwrap_or([f32::NAN; 6]))
                    .collect()
            });
            let rel: Vec<[f32; 6]> = f
                .decode_batch_guessed(&b, guess.as_deref())?
                .chunks(6)
                .map(|c| std::array::from_fn(|k| c[k]))
                .collect();
            if f.guesses() {
                self.last_steps = queries[1..]
                    .iter()
                    .copied()
                    .zip(rel.iter().copied())
                    .collect();
            }
            rel
        };
        if let Some(s) = rel.iter().position(|r| r.iter().any(|x| !x.is_finite())) {
            return Err(aftvo_core::Error::NonFinite {
                what: "the model's output".into(),
                detail: format!(
                    "the relative pose to the query at {:.6} s (window ending at {:.3} s) is not finite; check the run's weights (best.safetensors) and the measurements' values",
                    queries.get(s + 1).copied().unwrap_or(end) as f64 / 1e6,
                    end as f64 / 1e6
                ),
            }
            .into());
        }
        // Step s of the window goes from queries[s] to queries[s + 1]; a step settles half a
        // window before the window's end.
        let settle = end - self.window_us / 2;
        for (s, r) in rel.iter().enumerate() {
            let idx = base + s + 1;
            let v = Vector6::from_iterator(r.iter().map(|x| *x as f64));
            let (t, step) = (self.query_list[idx], Pose::from_vec6(&v));
            self.track.record(idx, t, step, self.decided, settle);
            for (track, _) in &mut self.shadows {
                track.record(idx, t, step, self.decided, settle);
            }
        }
        while self.decided < hi && self.query_list[self.decided] <= decide_to {
            let idx = self.decided;
            let t_us = self.query_list[idx];
            let dt = (t_us - self.query_list[idx - 1]) as f64 / 1e6;
            out.push(FusedPose {
                t_us,
                pose: self.track.decide(idx, dt),
            });
            for (track, poses) in &mut self.shadows {
                poses.push(FusedPose {
                    t_us,
                    pose: track.decide(idx, dt),
                });
            }
            self.decided = idx + 1;
        }
        // Decided queries before this window's start are never read again (later windows start
        // later; only the last decided one starts the next relative pose): their steps are final.
        let done = first_in_window.min(self.decided - 1);
        if done > 0 {
            self.query_list.drain(..done);
            self.track.drain(done);
            for (track, _) in &mut self.shadows {
                track.drain(done);
            }
            self.decided -= done;
        }
        Ok(out)
    }
}

/// Fuses a whole recorded sequence at the given query times (windows every half window).
pub fn fuse_sequence(
    fusion: &Fusion,
    measurements: &[Measurement],
    queries: Queries,
    window_s: f64,
) -> crate::Result<Trajectory> {
    fuse_sequence_strided(fusion, measurements, queries, window_s, window_s / 2.0)
}

/// [`fuse_sequence`] with windows ending every `stride_s`: a query is decided by the first window
/// ending at or after it, so it has seen at most `stride_s` of measurements after its time
/// (0.1 s: a real-time output 0.1 s late, at ten times the inference cost of the default).
/// [`fuse_sequence_lagged`] gives every query the same look-ahead (0: causal).
pub fn fuse_sequence_strided(
    fusion: &Fusion,
    measurements: &[Measurement],
    queries: Queries,
    window_s: f64,
    stride_s: f64,
) -> crate::Result<Trajectory> {
    fuse_recorded(
        StreamFuser::new(fusion, window_s, queries)?.with_stride(stride_s),
        measurements,
    )
}

/// Pushes a recorded sequence through a fuser and finishes it: the whole trajectory. Queries
/// outside the measurements' span (beyond the fuser's extrapolation limit) are an error
/// ([`crate::NnError::Uncovered`]); measurements of cameras the run does not know are skipped.
pub fn fuse_recorded(
    f: StreamFuser<'_>,
    measurements: &[Measurement],
) -> crate::Result<Trajectory> {
    let mut all = fuse_recorded_all(f, measurements)?;
    Ok(all.swap_remove(0))
}

/// [`fuse_recorded`] with every output of the fuser: its own trajectory first, then its
/// shadows' ([`StreamFuser::with_shadows`]).
pub fn fuse_recorded_all(
    mut f: StreamFuser<'_>,
    measurements: &[Measurement],
) -> crate::Result<Vec<Trajectory>> {
    let mut poses = Vec::new();
    for m in measurements.iter().filter(|m| f.fusion.knows(&m.camera)) {
        poses.extend(f.push(m.clone())?);
    }
    poses.extend(f.finish()?);
    let coverage = f.coverage();
    if !coverage.complete() {
        return Err(coverage.error("the queries"));
    }
    let traj = |poses: &[FusedPose]| {
        Trajectory::from_stamped(
            "aft",
            poses.iter().map(|p| p.t_us as f64 / 1e6).collect(),
            poses.iter().map(|p| p.pose).collect(),
        )
    };
    let mut out = vec![traj(&poses)];
    out.extend(f.shadows.iter().map(|(_, p)| traj(p)));
    Ok(out)
}

/// Fuses a whole recorded sequence with a window ending `lag_s` after every query
/// ([`StreamFuser::with_lag`]; 0 is causal), its poses as `output` says (`None`: the run's
/// choice, [`Fusion::poses`]).
pub fn fuse_sequence_lagged(
    fusion: &Fusion,
    measurements: &[Measurement],
    queries: Queries,
    window_s: f64,
    lag_s: f64,
    output: Option<PoseOutput>,
) -> crate::Result<Trajectory> {
    let f = StreamFuser::new(fusion, window_s, queries)?.with_lag(lag_s);
    fuse_recorded(
        match output {
            Some(o) => f.with_output(o),
            None => f,
        },
        measurements,
    )
}

/// How a live stream is fused ([`stream_jsonl`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamOptions {
    /// Window length, s.
    pub window_s: f64,
    /// A window this long after every query (see [`StreamFuser::with_lag`]); `None`: windows
    /// every half window.
    pub lag_s: Option<f64>,
    /// What each pose is ([`PoseOutput`]; `None`: the run's choice).
    pub poses: Option<PoseOutput>,
    /// Reordering bound, s ([`aftvo_core::measurement::Reorder`]): measurements up to this much
    /// out of order are placed correctly; the output is this much later.
    pub reorder_s: f64,
    /// Extrapolation limit, s ([`StreamFuser::with_extrapolate`]).
    pub extrapolate_s: f64,
}

impl Default for StreamOptions {
    fn default() -> Self {
        StreamOptions {
            window_s: 2.0,
            lag_s: None,
            poses: None,
            reorder_s: 0.2,
            extrapolate_s: DEFAULT_EXTRAPOLATE_S,
        }
    }
}

/// What a stream held besides the fused poses.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StreamReport {
    /// Poses written.
    pub poses: usize,
    /// Measurements read.
    pub measurements: usize,
    /// Measurements that arrived later than the reordering bound allows (dropped).
    pub late: usize,
    /// Repeated measurements (ignored).
    pub duplicates: usize,
    /// Measurements of cameras the run does not know, per camera (not fused).
    pub unknown: std::collections::BTreeMap<String, usize>,
    /// Queries outside the measurements' span (not fused).
    pub coverage: Coverage,
}

impl StreamReport {
    /// One warning sentence per thing that was not fused.
    pub fn warnings(&self, what: &str) -> Vec<String> {
        let mut out = Vec::new();
        if self.late > 0 {
            out.push(format!(
                "{what}: {} measurements arrived later than the reordering bound and were dropped (raise --reorder)",
                self.late
            ));
        }
        if self.duplicates > 0 {
            out.push(format!(
                "{what}: {} repeated measurements ignored",
                self.duplicates
            ));
        }
        let report = CameraReport {
            unknown: self.unknown.iter().map(|(c, n)| (c.clone(), *n)).collect(),
            missing: Vec::new(),
        };
        out.extend(report.warnings(what));
        if !self.coverage.complete() {
            out.push(format!("{}; they were skipped", self.coverage.error(what)));
        }
        out
    }
}

/// Live fusion of a JSON Lines stream: reads measurements from `input` (roughly in time order:
/// see [`StreamOptions::reorder_s`]) and writes each fused pose as a TUM line to `out` as soon as
/// it is decided, flushing after every measurement. `label` names the input in errors
/// (`<stdin>:LINE: …`) and warnings, which go to `warn` as they happen (a late measurement) or
/// in the report (counts).
pub fn stream_jsonl(
    fusion: &Fusion,
    opts: &StreamOptions,
    queries: Queries,
    input: impl std::io::BufRead,
    out: &mut dyn std::io::Write,
    label: &std::path::Path,
    warn: &mut dyn FnMut(String),
) -> crate::Result<StreamReport> {
    use aftvo_core::error::ParseError;
    use aftvo_core::measurement::{Arrival, Reorder};
    let io = |e: std::io::Error| aftvo_core::Error::io(label, e);
    aftvo_core::validate::in_range("reorder", opts.reorder_s, 0.0, 60.0)?;
    aftvo_core::validate::in_range("extrapolate", opts.extrapolate_s, 0.0, 3600.0)?;
    if let Some(lag) = opts.lag_s {
        aftvo_core::validate::in_range("lag", lag, 0.0, MAX_LAG_S)?;
    }
    let mut f =
        StreamFuser::new(fusion, opts.window_s, queries)?.with_extrapolate(opts.extrapolate_s);
    if let Some(o) = opts.poses {
        f = f.with_output(o);
    }
    if let Some(lag) = opts.lag_s {
        f = f.with_lag(lag);
    }
    let mut reorder = Reorder::new(opts.reorder_s);
    let mut report = StreamReport::default();
    let mut known = 0usize;
    let write = |out: &mut dyn std::io::Write,
                 poses: Vec<FusedPose>,
                 report: &mut StreamReport|
     -> crate::Result<()> {
        for p in poses {
            let t = Trajectory::from_stamped("", vec![p.t_us as f64 / 1e6], vec![p.pose]);
            let text = aftvo_core::formats::write_tum(&t)?;
            for line in text.lines().filter(|l| !l.starts_with('#')) {
                writeln!(out, "{line}").map_err(io)?;
                report.poses += 1;
            }
        }
        out.flush().map_err(io)?;
        Ok(())
    };
    for (i, line) in input.lines().enumerate() {
        let line = line.map_err(io)?;
        if line.trim().is_empty() {
            continue;
        }
        let mut ms = aftvo_core::measurement::parse_measurements(&line, label).map_err(|e| {
            aftvo_core::Error::from(ParseError {
                path: label.to_path_buf(),
                line: i + 1,
                problem: e.problem,
            })
        })?;
        let Some(m) = ms.pop() else { continue };
        report.measurements += 1;
        if !fusion.knows(&m.camera) {
            *report.unknown.entry(m.camera).or_default() += 1;
            continue;
        }
        known += 1;
        let (camera, t) = (m.camera.clone(), m.t);
        let (arrival, released) = reorder.push(m);
        match arrival {
            Arrival::Accepted => {}
            Arrival::Duplicate => report.duplicates += 1,
            Arrival::Late { behind_us } => {
                report.late += 1;
                warn(format!(
                    "{}:{}: measurement of {camera} ending at {:.6} s arrived {:.3} s after a later one was fused (more than --reorder {} s); dropped",
                    label.display(),
                    i + 1,
                    t as f64 / 1e6,
                    behind_us as f64 / 1e6,
                    opts.reorder_s
                ));
            }
        }
        for m in released {
            let poses = f.push(m)?;
            write(out, poses, &mut report)?;
        }
    }
    for m in reorder.finish() {
        let poses = f.push(m)?;
        write(out, poses, &mut report)?;
    }
    if known == 0 && !report.unknown.is_empty() {
        return Err(aftvo_core::Error::UnknownCamera {
            camera: report.unknown.keys().next().cloned().unwrap_or_default(),
            known: fusion.camera_names(),
            context: format!(
                "{}: none of its cameras is one the run was trained with",
                label.display()
            ),
        }
        .into());
    }
    let poses = f.finish()?;
    write(out, poses, &mut report)?;
    report.coverage = f.coverage();
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Drives a [`PoseTrack`] as [`StreamFuser`] does with windows of 2 s ending `lag_us` after
    /// every query (10 Hz): each window records its estimate `est(step, look-ahead)` of every
    /// step it holds, decides its query, and drops the queries before its start. Returns the
    /// decided poses.
    fn drive(
        output: PoseOutput,
        lag_us: i64,
        n: usize,
        est: impl Fn(usize, i64) -> Pose,
    ) -> Vec<Pose> {
        let (window, dt) = (2_000_000i64, 100_000i64);
        let mut track = PoseTrack::new(output);
        let mut poses = vec![Pose::identity()];
        // The list holds queries offset.. (its index 0 is query `offset`).
        let mut offset = 0usize;
        for u in 1..n {
            let end = u as i64 * dt + lag_us;
            let settle = end - window / 2;
            let first = (0..=u)
                .find(|&j| j as i64 * dt >= end - window)
                .unwrap_or(u);
            let decided = u - offset;
            for j in first.max(offset) + 1..n.min((end / dt) as usize + 1) {
                let t = j as i64 * dt;
                track.record(j - offset, t, est(j, end - t), decided, settle);
            }
            poses.push(track.decide(u - offset, 0.1));
            let done = (first.max(offset) - offset).min(u - offset);
            if done > 0 {
                track.drain(done);
                offset += done;
            }
        }
        poses
    }

    fn x(p: &Pose) -> f64 {
        p.translation.x
    }

    #[test]
    fn latest_poses_settle_and_corrected_ones_follow_them_with_their_time_constant() {
        // Every step is 1 m along x; the window that sees a step last (look-ahead 0) gets it
        // 0.1 m long, every later one exactly.
        let est = |_: usize, look_ahead: i64| {
            let len = if look_ahead == 0 { 1.1 } else { 1.0 };
            Pose::from_vec6(&Vector6::new(len, 0.0, 0.0, 0.0, 0.0, 0.0))
        };
        let n = 300;
        let steps = drive(PoseOutput::Steps, 0, n, est);
        let latest = drive(PoseOutput::Latest, 0, n, est);
        let corrected = drive(PoseOutput::Corrected(0.5), 0, n, est);
        let u = n - 1;
        // Steps: every error kept (0.1 m per step); latest: only the newest step's.
        assert!(
            (x(&steps[u]) - 1.1 * u as f64).abs() < 1e-9,
            "{}",
            x(&steps[u])
        );
        assert!(
            (x(&latest[u]) - (u as f64 + 0.1)).abs() < 1e-9,
            "{}",
            x(&latest[u])
        );
        // Corrected: the gap e to the latest obeys e ← (1 − α)(e + 0.1), α = 1 − exp(−0.1/0.5):
        // it settles at (1 − α) 0.1 / α instead of growing.
        let alpha = 1.0 - (-0.2f64).exp();
        let stationary = (1.0 - alpha) * 0.1 / alpha;
        let gap = x(&corrected[u]) - x(&latest[u]);
        assert!((gap - stationary).abs() < 1e-6, "{gap} vs {stationary}");
        // A shorter time constant follows the latest estimate more closely.
        let fast = drive(PoseOutput::Corrected(0.1), 0, n, est);
        assert!(x(&fast[u]) - x(&latest[u]) < 0.5 * gap);
    }

    #[test]
    fn with_half_a_window_of_look_ahead_every_output_is_the_same() {
        // Estimates that differ with the look-ahead and per step (a turn and a scale error).
        let est = |j: usize, look_ahead: i64| {
            let e = 1.0 + 0.05 * (look_ahead as f64 / 1e6).cos() + 0.01 * (j % 7) as f64;
            Pose::from_vec6(&Vector6::new(e, 0.02 * e, 0.0, 0.0, 0.0, 0.01 * e))
        };
        for lag in [1_000_000, 1_500_000] {
            let steps = drive(PoseOutput::Steps, lag, 120, est);
            for out in [PoseOutput::Latest, PoseOutput::Corrected(0.5)] {
                let other = drive(out, lag, 120, est);
                for (a, b) in steps.iter().zip(&other) {
                    assert!(
                        (a.matrix() - b.matrix()).abs().max() < 1e-9,
                        "{out:?}, lag {lag}"
                    );
                }
            }
        }
        // With less look-ahead the outputs differ.
        let a = drive(PoseOutput::Steps, 0, 120, est);
        let b = drive(PoseOutput::Latest, 0, 120, est);
        assert!((a[119].matrix() - b[119].matrix()).abs().max() > 1e-3);
    }
}
