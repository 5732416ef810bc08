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
            if !(hz.is_finite() && hz > 0.0) {
                return Err(aftvo_core::Error::invalid(
                    "queries",
                    format!("{spec}: the rate must be > 0"),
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
    /// Where it runs.
    pub device: Device,
}

impl Fusion {
    /// Loads the best checkpoint of a run.
    pub fn load(run: &crate::run::RunDir, device: &Device) -> crate::run::Result<Fusion> {
        let (model, cfg, state) = run.load_best(device)?;
        Ok(Fusion {
            model,
            cfg,
            cameras: state.cameras,
            norm: state.norm,
            calibration: state.calibration,
            device: device.clone(),
        })
    }
}

impl Fusion {
    /// Whether any of `measurements` comes from a camera the run was trained with; `what` names
    /// them in the error.
    pub fn check_cameras(&self, measurements: &[Measurement], what: &str) -> crate::Result<()> {
        let known: Vec<String> = self
            .cameras
            .cameras
            .iter()
            .map(|c| c.name.clone())
            .collect();
        match measurements.iter().find(|m| known.contains(&m.camera)) {
            Some(_) => Ok(()),
            None => Err(aftvo_core::Error::UnknownCamera {
                camera: measurements
                    .first()
                    .map(|m| m.camera.clone())
                    .unwrap_or_default(),
                known,
                context: format!("{what}: none of its cameras is one the run was trained with"),
            }
            .into()),
        }
    }
}

/// Streaming fusion with a trained model.
pub struct StreamFuser<'a> {
    fusion: &'a Fusion,
    window_us: i64,
    stride_us: i64,
    queries: Queries,
    measurements: Vec<Measurement>,
    /// End of the next window to run.
    next_end_us: Option<i64>,
    /// Queries already decided (index into the query list) and the running pose.
    decided: usize,
    current: Pose,
    query_list: Vec<i64>,
    started: bool,
    /// Windows end at each query time + this lag (µs) instead of every stride.
    lag_us: Option<i64>,
}

impl<'a> StreamFuser<'a> {
    /// A fuser with windows of `window_s` seconds advancing by half a window.
    pub fn new(fusion: &'a Fusion, window_s: f64, queries: Queries) -> Self {
        let window_us = (window_s * 1e6) as i64;
        let query_list = match &queries {
            Queries::Times(t) => t.clone(),
            Queries::Rate(_) => Vec::new(),
        };
        StreamFuser {
            fusion,
            window_us,
            stride_us: (window_us / 2).max(1),
            queries,
            measurements: Vec::new(),
            next_end_us: None,
            decided: 0,
            current: Pose::identity(),
            query_list,
            started: false,
            lag_us: None,
        }
    }

    /// Causal fusion: a window ends at every query time and decides it from the measurements
    /// that arrived by then (look-ahead 0; one decoding per query).
    pub fn causal(self) -> Self {
        self.with_lag(0.0)
    }

    /// Fixed look-ahead: a window ends `lag_s` after every query and decides it (so every query
    /// has seen exactly `lag_s` of later measurements; one decoding per query).
    pub fn with_lag(mut self, lag_s: f64) -> Self {
        self.lag_us = Some((lag_s.max(0.0) * 1e6).round() as i64);
        self
    }

    /// The next query not decided yet.
    fn next_query(&self) -> Option<i64> {
        let i = if self.started { self.decided } else { 0 };
        self.query_list.get(i).copied()
    }

    fn extend_rate_queries(&mut self, up_to_us: i64) {
        if let Queries::Rate(hz) = self.queries {
            let step = (1e6 / hz).round() as i64;
            let first = self.measurements.first().map(|m| m.t_prev).unwrap_or(0);
            if self.query_list.is_empty() {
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

    /// Adds a measurement (in time order) and returns the poses that became decided.
    pub fn push(&mut self, m: Measurement) -> Vec<FusedPose> {
        let t = m.t;
        if self.next_end_us.is_none() {
            self.next_end_us = Some(m.t_prev + self.window_us);
        }
        self.measurements.push(m);
        let mut out = Vec::new();
        if let Some(lag) = self.lag_us {
            // Every measurement with t ≤ q + lag is in once a later one arrives (time order).
            self.extend_rate_queries(t - lag);
            while let Some(q) = self.next_query().filter(|&q| q + lag < t) {
                out.extend(self.run_window(q + lag, q));
            }
            return out;
        }
        while let Some(end) = self.next_end_us {
            if t <= end {
                break;
            }
            out.extend(self.run_window(end, end));
            self.next_end_us = Some(end + self.stride_us);
        }
        out
    }

    /// Windows end every `stride_s` (default half a window; at most the window).
    pub fn with_stride(mut self, stride_s: f64) -> Self {
        self.stride_us = ((stride_s * 1e6).round() as i64).clamp(1, self.window_us.max(1));
        self
    }

    /// Ends the stream: decides every remaining query.
    pub fn finish(&mut self) -> Vec<FusedPose> {
        let Some(last_t) = self.measurements.last().map(|m| m.t) else {
            return Vec::new();
        };
        let mut out = Vec::new();
        if let Some(lag) = self.lag_us {
            self.extend_rate_queries(last_t);
            while let Some(q) = self.next_query() {
                out.extend(self.run_window(q + lag, q));
            }
            return out;
        }
        let mut end = self.next_end_us.unwrap_or(last_t);
        loop {
            out.extend(self.run_window(end, end));
            if end >= last_t {
                break;
            }
            end += self.stride_us;
        }
        out
    }

    /// Runs the window ending at `end` and decides the undecided queries up to `end`.
    fn run_window(&mut self, end: i64, decide_to: i64) -> Vec<FusedPose> {
        self.extend_rate_queries(end);
        let start = end - self.window_us;
        let mut out = Vec::new();
        if !self.started
            && let Some(&q0) = self.query_list.first()
            && q0 <= decide_to
        {
            out.push(FusedPose {
                t_us: q0,
                pose: self.current,
            });
            self.started = true;
            self.decided = 1;
        }
        if !self.started {
            return out;
        }
        // Queries of this window: from the last decided one (its pose is the start of the next
        // relative pose) to the last query ≤ end.
        let lo = self.decided - 1;
        let hi = self.query_list.partition_point(|&q| q <= end);
        if self.query_list.partition_point(|&q| q <= decide_to) <= self.decided {
            return out;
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
            vec![[0.0; 6]; queries.len() - 1]
        } else {
            let b = batch(
                std::slice::from_ref(&w),
                &f.cfg,
                f.cameras.cameras.len(),
                &f.device,
            );
            let pred = f.model.decode(&b, true);
            let data: Vec<f32> = pred.into_data().try_to_vec::<f32>().unwrap_or_default();
            data.chunks(6)
                .map(|c| std::array::from_fn(|k| c[k]))
                .collect()
        };
        // Step s of the window goes from queries[s] to queries[s + 1].
        for (s, r) in rel.iter().enumerate() {
            let idx = base + s + 1;
            if idx < self.decided {
                continue;
            }
            if self.query_list[idx] > decide_to {
                break;
            }
            let v = Vector6::from_iterator(r.iter().map(|x| *x as f64));
            self.current = self.current.compose(&Pose::from_vec6(&v));
            out.push(FusedPose {
                t_us: self.query_list[idx],
                pose: self.current,
            });
            self.decided = idx + 1;
        }
        out
    }
}

/// Fuses a whole recorded sequence at the given query times (windows every half window).
pub fn fuse_sequence(
    fusion: &Fusion,
    measurements: &[Measurement],
    queries: Queries,
    window_s: f64,
) -> Trajectory {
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
) -> Trajectory {
    fuse_recorded(
        StreamFuser::new(fusion, window_s, queries).with_stride(stride_s),
        measurements,
    )
}

/// Pushes a recorded sequence through a fuser and finishes it: the whole trajectory.
fn fuse_recorded(mut f: StreamFuser<'_>, measurements: &[Measurement]) -> Trajectory {
    let mut poses = Vec::new();
    for m in measurements {
        poses.extend(f.push(m.clone()));
    }
    poses.extend(f.finish());
    Trajectory::from_stamped(
        "aft",
        poses.iter().map(|p| p.t_us as f64 / 1e6).collect(),
        poses.iter().map(|p| p.pose).collect(),
    )
}

/// Fuses a whole recorded sequence with a window ending `lag_s` after every query
/// ([`StreamFuser::with_lag`]; 0 is causal).
pub fn fuse_sequence_lagged(
    fusion: &Fusion,
    measurements: &[Measurement],
    queries: Queries,
    window_s: f64,
    lag_s: f64,
) -> Trajectory {
    fuse_recorded(
        StreamFuser::new(fusion, window_s, queries).with_lag(lag_s),
        measurements,
    )
}

/// Live fusion of a JSON Lines stream (`lag_s`: a window that long after every query, see
/// [`StreamFuser::with_lag`]; default windows every half window): reads measurements (in time order) from `input` and writes each fused
/// pose as a TUM line to `out` as soon as it is decided, flushing after every
/// measurement. `label` names the input in errors (`<stdin>:LINE: …`). Returns the poses written.
pub fn stream_jsonl(
    fusion: &Fusion,
    window_s: f64,
    lag_s: Option<f64>,
    queries: Queries,
    input: impl std::io::BufRead,
    out: &mut dyn std::io::Write,
    label: &std::path::Path,
) -> crate::Result<usize> {
    use aftvo_core::error::{LineProblem, ParseError};
    let io = |e: std::io::Error| aftvo_core::Error::io(label, e);
    let mut f = StreamFuser::new(fusion, window_s, queries);
    if let Some(lag) = lag_s {
        f = f.with_lag(lag);
    }
    let mut written = 0;
    let mut write = |out: &mut dyn std::io::Write, poses: Vec<FusedPose>| -> crate::Result<()> {
        for p in poses {
            let t = Trajectory::from_stamped("", vec![p.t_us as f64 / 1e6], vec![p.pose]);
            let text = aftvo_core::formats::write_tum(&t)?;
            for line in text.lines().filter(|l| !l.starts_with('#')) {
                writeln!(out, "{line}").map_err(io)?;
                written += 1;
            }
        }
        out.flush().map_err(io)?;
        Ok(())
    };
    let mut previous: Option<i64> = None;
    for (i, line) in input.lines().enumerate() {
        let line = line.map_err(io)?;
        if line.trim().is_empty() {
            continue;
        }
        let at = |problem| ParseError {
            path: label.to_path_buf(),
            line: i + 1,
            problem,
        };
        let mut ms = aftvo_core::measurement::parse_measurements(&line, label)
            .map_err(|e| aftvo_core::Error::from(at(e.problem)))?;
        let Some(m) = ms.pop() else { continue };
        if let Some(p) = previous.filter(|&p| m.t < p) {
            return Err(aftvo_core::Error::from(at(LineProblem::NonIncreasingTime {
                previous: p as f64,
                this: m.t as f64,
            }))
            .into());
        }
        previous = Some(m.t);
        write(out, f.push(m))?;
    }
    write(out, f.finish())?;
    Ok(written)
}
