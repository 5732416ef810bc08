//! The AFT's workloads timed (`aftvo bench aft`, `bench/aft_torch_reference.py`): a training
//! step, fusing one window, and streaming latency per arriving measurement.
//!
//! The window shape is the performance issue's: 138 tokens (six cameras at ~12 Hz over 2 s) and
//! 20 decoder steps (queries at 10 Hz), random values of the configuration's feature width; the
//! PyTorch reference builds the same shapes.

use crate::batch::batch;
use crate::config::{AftConfig, Feedback};
use crate::error::Result;
use crate::features::{Calibration, CameraSet, FeatureNorm, Window};
use crate::fuse::{Fusion, Queries, StreamFuser};
use crate::reference::{floats, random_window};
use aftvo_core::dataset::{Dataset, Split};
use aftvo_core::measurement::Measurement;
use burn::tensor::Device;
use std::time::Instant;

/// Tokens per benchmark window.
pub const TOKENS: usize = 138;
/// Decoder steps per benchmark window.
pub const STEPS: usize = 20;
/// Cameras of the benchmark windows.
pub const CAMERAS: usize = 6;

/// `n` random windows of [`TOKENS`] tokens and [`STEPS`] steps, with targets and priors: six
/// cameras at ~12 Hz over 2 s, staggered (a token every ~14.5 ms).
pub fn random_windows(cfg: &AftConfig, n: usize, seed: u64) -> Vec<Window> {
    let mut rng = aftvo_core::rng::Rng::new(seed);
    (0..n)
        .map(|_| {
            let size = (TOKENS, STEPS + 1);
            random_window(
                cfg.feature_dim(),
                size,
                (14_500, 5_000.0),
                CAMERAS,
                &mut rng,
            )
        })
        .collect()
}

/// Training throughput: windows per second over `steps` steps at the configuration's batch
/// size (after one warm-up step): [`crate::train::step`] — batching, teacher-forced forward with
/// dropout, the paper's loss, backward (on `train.micro_batches` threads) and Adam.
pub fn train_windows_per_s(cfg: &AftConfig, steps: usize, device: &Device) -> Result<f64> {
    let ad = device.clone().autodiff();
    ad.seed(1);
    let b = cfg.train.batch_size.max(1);
    let windows = random_windows(cfg, b, 2);
    let mut model = cfg.init(CAMERAS, &ad);
    let mut optim = crate::train::adam(cfg);
    let mut rng = aftvo_core::rng::Rng::new(3);
    let mut step = |model: crate::Aft| {
        let (model, loss) = crate::train::step(
            model,
            &mut optim,
            &windows,
            cfg,
            CAMERAS,
            std::slice::from_ref(&ad),
            &mut rng,
        );
        debug_assert!(loss.is_finite());
        model
    };
    model = step(model);
    let t0 = Instant::now();
    for _ in 0..steps.max(1) {
        model = step(model);
    }
    Ok((steps.max(1) * b) as f64 / t0.elapsed().as_secs_f64())
}

/// The median (ms) of `reps` runs of `once` after one warm-up run.
fn median_ms(reps: usize, once: impl Fn() -> Result<f64>) -> Result<f64> {
    once()?;
    let mut times = (0..reps.max(1))
        .map(|_| once())
        .collect::<Result<Vec<_>>>()?;
    Ok(percentile(&mut times, 0.5))
}

/// `cfg` with its decoder's feedback replaced by `feedback` where given.
fn with_feedback(cfg: &AftConfig, feedback: Option<Feedback>) -> AftConfig {
    let mut cfg = cfg.clone();
    if let Some(f) = feedback {
        cfg.model.feedback = f;
    }
    cfg
}

/// How a window's decoder runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decoding {
    /// burn's decoder re-run over the whole prefix at every step (no cache).
    Rerun,
    /// burn's decoder: with its key/value cache (autoregressive), its forward pass (one pass).
    Cached,
    /// [`crate::host::HostDecoder`] (what `aftvo fuse` runs on `flex`); burn's decoder on other
    /// devices.
    Host,
    /// [`Decoding::Host`] with the autoregressive steps decoded as a fixed point
    /// ([`crate::host::HostDecoder::with_fixed_point`], `aftvo fuse --fixed-point`).
    HostFixedPoint,
    /// [`Decoding::Host`] with the feed-forward's second layers read whole at every step, their
    /// zero inputs' rows too ([`crate::host::HostDecoder::with_dense_feed_forward`]).
    HostDense,
    /// [`Decoding::Host`] with half-precision step weights
    /// ([`crate::host::HostDecoder::with_half_step_weights`], `aftvo fuse --half-weights`).
    HostHalf,
    /// [`Decoding::Host`] with 8-bit integer step weights
    /// ([`crate::host::StepWeights::Int8`], `aftvo fuse --int8-weights`).
    HostInt8,
    /// [`Decoding::Host`] with 16-bit integer step weights
    /// ([`crate::host::StepWeights::Int16`], `aftvo fuse --int16-weights`).
    HostInt16,
}

/// Median time (ms) to fuse one window at batch 1 — batching, encoder, decoding of every step,
/// reading the poses back — over `reps` repetitions (after a warm-up), with the configuration's
/// decoder (`feedback = "none"`: one pass) or, with `feedback` given, another one; `decoding`
/// selects how the decoder runs.
pub fn fuse_window_ms(
    cfg: &AftConfig,
    feedback: Option<Feedback>,
    decoding: Decoding,
    reps: usize,
    device: &Device,
) -> Result<f64> {
    Ok(fuse_window(cfg, feedback, decoding, reps, device)?.0)
}

/// [`fuse_window_ms`], the host's fixed-point passes per decoding of the window (`None`
/// where the host does not decode it as a fixed point) and the share of the feed-forward's
/// second layers' weights its steps read ([`crate::host::HostDecoder::feed_forward_density`]).
fn fuse_window(
    cfg: &AftConfig,
    feedback: Option<Feedback>,
    decoding: Decoding,
    reps: usize,
    device: &Device,
) -> Result<(f64, Option<usize>, Option<f64>)> {
    let cfg = with_feedback(cfg, feedback);
    device.seed(1);
    let model = cfg.init(CAMERAS, device);
    let weights = match decoding {
        Decoding::HostHalf => crate::host::StepWeights::Half,
        Decoding::HostInt8 => crate::host::StepWeights::Int8,
        Decoding::HostInt16 => crate::host::StepWeights::Int16,
        _ => crate::host::StepWeights::F32,
    };
    let host = match decoding {
        Decoding::Host | Decoding::HostHalf | Decoding::HostInt8 | Decoding::HostInt16 => {
            crate::host::HostDecoder::for_device(&model, device)?
                .map(|h| h.with_step_weights(weights))
        }
        Decoding::HostFixedPoint => crate::host::HostDecoder::for_device(&model, device)?
            .map(|h| h.with_fixed_point(Some(crate::host::FIXED_POINT_TOL))),
        Decoding::HostDense => crate::host::HostDecoder::for_device(&model, device)?
            .map(|h| h.with_dense_feed_forward()),
        Decoding::Rerun | Decoding::Cached => None,
    };
    let w = random_windows(&cfg, 1, 5);
    let decodings = std::cell::Cell::new(0usize);
    let once = || -> Result<f64> {
        let t0 = Instant::now();
        let b = batch(&w, &cfg, CAMERAS, device);
        let out = match &host {
            Some(h) => h.decode(&model, &b)?,
            None => floats(model.decode(&b, decoding != Decoding::Rerun))?,
        };
        debug_assert_eq!(out.len(), STEPS * 6);
        decodings.set(decodings.get() + 1);
        Ok(t0.elapsed().as_secs_f64() * 1e3)
    };
    let ms = median_ms(reps, once)?;
    // The same window every time: the same passes.
    let passes = host
        .as_ref()
        .filter(|h| h.fixed_point().is_some())
        .map(|h| h.fixed_point_passes() / decodings.get().max(1));
    let density = host.as_ref().and_then(|h| h.feed_forward_density());
    Ok((ms, passes, density))
}

/// Median time (ms) of the host's decoder alone on one window at batch 1 with the
/// configuration's decoder or `feedback`, after its encoder ([`crate::host::HostDecoder::
/// decode_memory`]: the memory's keys and values, the decoder layers, the head) over `reps`
/// repetitions after a warm-up; `None` where the model's decoder does not run on the host.
pub fn host_decoder_ms(
    cfg: &AftConfig,
    feedback: Option<Feedback>,
    reps: usize,
    device: &Device,
) -> Result<Option<f64>> {
    let cfg = with_feedback(cfg, feedback);
    device.seed(1);
    let model = cfg.init(CAMERAS, device);
    let Some(host) = crate::host::HostDecoder::for_device(&model, device)? else {
        return Ok(None);
    };
    let w = random_windows(&cfg, 1, 5);
    let b = batch(&w, &cfg, CAMERAS, device);
    let memory = host.memory(&model, &b)?;
    let once = || -> Result<f64> {
        let t0 = Instant::now();
        let out = host.decode_memory(&memory, &b)?;
        debug_assert_eq!(out.len(), STEPS * 6);
        Ok(t0.elapsed().as_secs_f64() * 1e3)
    };
    median_ms(reps, once).map(Some)
}

/// Median time (ms) to encode one window at batch 1 (batching, the encoder, reading the memory
/// back) over `reps` repetitions after a warm-up: the encoder's share of [`fuse_window_ms`].
/// `in_burn`: by burn's encoder; else as `aftvo fuse` encodes (its layers on the host where
/// [`crate::host::HostDecoder::for_device`] copies them, [`crate::host::HostDecoder::memory`]).
pub fn encode_window_ms(
    cfg: &AftConfig,
    in_burn: bool,
    reps: usize,
    device: &Device,
) -> Result<f64> {
    device.seed(1);
    let model = cfg.init(CAMERAS, device);
    let host = match in_burn {
        true => None,
        false => crate::host::HostDecoder::for_device(&model, device)?,
    };
    let w = random_windows(cfg, 1, 5);
    let once = || -> Result<f64> {
        let t0 = Instant::now();
        let b = batch(&w, cfg, CAMERAS, device);
        match &host {
            Some(host) => drop(host.memory(&model, &b)?),
            None => drop(floats(model.encode(&b))?),
        }
        Ok(t0.elapsed().as_secs_f64() * 1e3)
    };
    median_ms(reps, once)
}

/// The weights (32-bit floats, MB; biases and norms left out) that one step of the
/// autoregressive decoder with burn's cache multiplies by its one new row: per decoder layer
/// the self-attention's four projections, the cross-attention's query and output projections
/// (its keys and values of the memory are computed once per window) and the feed-forward's two
/// matrices. Each step reads them all once: matrix–vector products, bound by memory bandwidth.
pub fn decoder_step_mb(cfg: &AftConfig) -> f64 {
    let m = &cfg.model;
    let (d, ff) = (m.d_model as f64, m.d_ff as f64);
    m.decoder_layers as f64 * (6.0 * d * d + 2.0 * d * ff) * 4.0 / 1e6
}

/// This machine's limits, measured in the same run as the figures they bound: the rate of
/// multiply-adds on every thread of rayon's pool at once, and the rate at which those threads
/// read memory beyond the caches.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Machine {
    /// Multiply-adds (2 FLOP each) of independent chains of 8-lane AVX2 + FMA registers on
    /// every thread (where the CPU has them, as the host's kernels; else the portable build's
    /// vectors), best of five, GFLOP/s.
    pub peak_gflop_per_s: f64,
    /// [`read_gb_per_s`] of [`BANDWIDTH_MIB`] MiB: memory beyond the caches, GB/s.
    pub memory_gb_per_s: f64,
    /// The threads measured (rayon's pool).
    pub threads: usize,
}

/// The buffer of [`Machine::memory_gb_per_s`], MiB: four times this project's 32 MB L3 cache.
pub const BANDWIDTH_MIB: usize = 128;

/// Measures [`Machine`] (~0.2 s).
pub fn machine() -> Machine {
    let threads = rayon::current_num_threads().max(1);
    // ~20 ms per thread at 3 GHz and two multiply-adds per cycle.
    const ITERS: usize = 5_000_000;
    let fma = || {
        let t0 = Instant::now();
        let sums = rayon::broadcast(|_| fma_chains(std::hint::black_box(ITERS)));
        std::hint::black_box(sums);
        let flop = (threads * ITERS * FMA_CHAINS * 8 * 2) as f64;
        flop / t0.elapsed().as_secs_f64() / 1e9
    };
    Machine {
        peak_gflop_per_s: (0..5).map(|_| fma()).fold(0.0, f64::max),
        memory_gb_per_s: read_gb_per_s(BANDWIDTH_MIB << 20),
        threads,
    }
}

/// The best rate (GB/s, of five) at which every thread of rayon's pool together reads a
/// buffer of `bytes` (at least 64 KiB) of floats, again and again, as the autoregressive steps
/// read their weights: each thread sums its part as four sequential streams (in a C probe on
/// this project's two cores, one stream a thread read a 128 MB buffer at 27–29 GB/s, four at
/// 35–39, stop 42). A buffer the caches hold in part is read faster than memory: the steps'
/// weights too.
pub fn read_gb_per_s(bytes: usize) -> f64 {
    let threads = rayon::current_num_threads().max(1);
    let part = (bytes / 4)
        .div_ceil(threads)
        .max(16_384)
        .next_multiple_of(64);
    // Written once, so that every page is mapped before the timed reads.
    let buf = vec![1.0f32; part * threads];
    // At least 64 MiB a timing: a small buffer read many times by each thread.
    let passes = ((64 << 20) / (buf.len() * 4)).clamp(1, 4096);
    let read = || {
        let t0 = Instant::now();
        let sums = rayon::broadcast(|c| {
            let mine = &buf[c.index() * part..(c.index() + 1) * part];
            (0..passes)
                .map(|_| sum_streams(std::hint::black_box(mine)))
                .sum::<f32>()
        });
        std::hint::black_box(sums);
        (passes * buf.len() * 4) as f64 / t0.elapsed().as_secs_f64() / 1e9
    };
    read();
    (0..5).map(|_| read()).fold(0.0, f64::max)
}

/// Independent multiply-add chains of [`fma_chains`]: enough to cover the latency of two FMA
/// units (4 cycles each) and few enough to stay in the 16 AVX2 registers.
const FMA_CHAINS: usize = 12;

/// `iters` multiply-adds on each of [`FMA_CHAINS`] chains of 8 lanes; their sum (so that none
/// is optimised away).
fn fma_chains(iters: usize) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if *crate::host::AVX2_FMA {
        // SAFETY: the CPU has AVX2 and FMA (checked above).
        return unsafe { fma_chains_avx2(iters) };
    }
    let (x, y) = (
        std::hint::black_box(0.9999f32),
        std::hint::black_box(1e-4f32),
    );
    let mut a = [[0.1f32; 8]; FMA_CHAINS];
    for _ in 0..iters {
        for c in &mut a {
            for v in c.iter_mut() {
                *v = *v * x + y;
            }
        }
    }
    a.iter().flatten().sum()
}

/// [`fma_chains`] in AVX2 + FMA registers.
///
/// # Safety
/// The CPU has AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn fma_chains_avx2(iters: usize) -> f32 {
    use crate::host::lane_sum;
    use std::arch::x86_64::{_mm256_add_ps, _mm256_fmadd_ps, _mm256_set1_ps};
    let x = _mm256_set1_ps(std::hint::black_box(0.9999));
    let y = _mm256_set1_ps(std::hint::black_box(1e-4));
    let mut a = [_mm256_set1_ps(0.1); FMA_CHAINS];
    for _ in 0..iters {
        for v in &mut a {
            *v = _mm256_fmadd_ps(*v, x, y);
        }
    }
    let mut s = a[0];
    for v in &a[1..] {
        s = _mm256_add_ps(s, *v);
    }
    lane_sum(s)
}

/// The sum of `v` read as four sequential streams (its quarters) side by side, 8 lanes each
/// (AVX2 registers where the CPU has them); `v`'s length a multiple of 64.
fn sum_streams(v: &[f32]) -> f32 {
    assert!(v.len().is_multiple_of(64));
    #[cfg(target_arch = "x86_64")]
    if *crate::host::AVX2_FMA {
        // SAFETY: the CPU has AVX2 (checked above); the length is asserted.
        return unsafe { sum_streams_avx2(v) };
    }
    let q = v.len() / 4;
    let mut acc = [[0.0f32; 8]; 4];
    for i in (0..q).step_by(8) {
        for (s, a) in acc.iter_mut().enumerate() {
            for (k, a) in a.iter_mut().enumerate() {
                *a += v[s * q + i + k];
            }
        }
    }
    acc.iter().flatten().sum()
}

/// [`sum_streams`] in AVX2 registers.
///
/// # Safety
/// The CPU has AVX2; `v`'s length is a multiple of 64.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sum_streams_avx2(v: &[f32]) -> f32 {
    use crate::host::{lane_sum, load8};
    use std::arch::x86_64::{_mm256_add_ps, _mm256_setzero_ps};
    assert!(v.len().is_multiple_of(64));
    let q = v.len() / 4;
    let p = v.as_ptr();
    // Two accumulators a stream, so that the additions' latency does not bound a buffer the
    // caches hold.
    let mut acc = [_mm256_setzero_ps(); 8];
    for i in (0..q).step_by(16) {
        for (s, a) in acc.chunks_exact_mut(2).enumerate() {
            // SAFETY: `s · q + i + 16 ≤ 4q = v.len()` (`q` a multiple of 8, `i + 16 ≤ q`).
            unsafe {
                a[0] = _mm256_add_ps(a[0], load8(p.add(s * q + i)));
                a[1] = _mm256_add_ps(a[1], load8(p.add(s * q + i + 8)));
            }
        }
    }
    let s = acc
        .iter()
        .fold(_mm256_setzero_ps(), |s, a| _mm256_add_ps(s, *a));
    lane_sum(s)
}

/// The least time fusing one window can take on this machine (ms), from the products'
/// operations and the weights the steps read: every product at the multiply-add peak, and each
/// autoregressive step no faster than reading its weights at the rate this machine reads a
/// buffer of their size again and again ([`read_gb_per_s`]: from memory where they are larger
/// than the caches, as the paper size's 58.7 MB of f32 weights; 14.7 MB of 8-bit integers stay
/// in part in a 32 MB L3 cache, and so does such a buffer).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct WindowBounds {
    /// The decoder in one pass: the window's products ([`window_gflop`]) at the peak.
    pub one_pass_ms: f64,
    /// The autoregressive decoder a step at a time in f32: the products before the steps (the
    /// embeddings, the encoder, the memory's keys and values, the attention's scores) at the
    /// peak, then per step the longer of its products at the peak and its weights read.
    pub autoregressive_ms: f64,
    /// The same with half-precision step weights (2 bytes a weight).
    pub autoregressive_half_ms: f64,
    /// The same with 8-bit integer step weights (1 byte a weight; the scales left out).
    pub autoregressive_int8_ms: f64,
    /// The share of the feed-forward's second weights the steps read (the ReLU's nonzero
    /// outputs, [`crate::host::HostDecoder::feed_forward_density`]; 1 where every weight is).
    pub feed_forward_density: f64,
    /// The weights each step reads, MB, in f32, half precision and 8-bit integers.
    pub step_mb: [f64; 3],
    /// The rates at which this machine read buffers of those sizes, GB/s.
    pub step_read_gb_per_s: [f64; 3],
}

/// [`WindowBounds`] of `cfg`'s windows of `tokens` tokens and `steps` steps at a multiply-add
/// peak of `peak_gflop_per_s`, the steps reading `density` of the feed-forward's second weights
/// at the rate `read_gb_per_s` gives for their size in bytes.
pub fn window_bounds(
    cfg: &AftConfig,
    (tokens, steps): (usize, usize),
    density: f64,
    peak_gflop_per_s: f64,
    read_gb_per_s: &dyn Fn(usize) -> f64,
) -> WindowBounds {
    let m = &cfg.model;
    let density = if density.is_finite() {
        density.clamp(0.0, 1.0)
    } else {
        1.0
    };
    let gflop = window_gflop(cfg, tokens, steps);
    // Per step, one row by every decoder weight (one multiply-add each) but the feed-forward's
    // second weights of the ReLU's zero outputs and the first layer's self-attention
    // projections: the host computes those of every step's parts known before the first in one
    // product of the steps' rows, before them, and each step's fed pose's through their
    // composition with its embedding (`HostDecoder::pose_qkv`, 18 multiply-adds an output).
    let first_qkv = if m.decoder_layers > 0 {
        3.0 * (m.d_model * m.d_model) as f64
    } else {
        0.0
    };
    let dense_weights = decoder_step_mb(cfg) * 1e6 / 4.0 - first_qkv;
    let skipped = (1.0 - density) * (m.decoder_layers * m.d_model * m.d_ff) as f64;
    let weights = dense_weights - skipped;
    let before = gflop - steps as f64 * 2.0 * dense_weights / 1e9;
    let step_mb = [4.0, 2.0, 1.0].map(|bytes| weights * bytes / 1e6);
    let rates = step_mb.map(|mb| read_gb_per_s((mb * 1e6) as usize));
    let autoregressive = |k: usize| {
        let compute = 2.0 * weights / 1e9 / peak_gflop_per_s;
        let read = step_mb[k] / 1e3 / rates[k];
        (before / peak_gflop_per_s + steps as f64 * compute.max(read)) * 1e3
    };
    WindowBounds {
        one_pass_ms: gflop / peak_gflop_per_s * 1e3,
        autoregressive_ms: autoregressive(0),
        autoregressive_half_ms: autoregressive(1),
        autoregressive_int8_ms: autoregressive(2),
        feed_forward_density: density,
        step_mb,
        step_read_gb_per_s: rates,
    }
}

/// How the host decoder decodes a stream's autoregressive steps ([`stream_latency`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Steps {
    /// One at a time, as `aftvo fuse` does by default.
    OneAtATime,
    /// One at a time, every feed-forward weight read
    /// ([`crate::host::HostDecoder::with_dense_feed_forward`]).
    Dense,
    /// As a fixed point (`aftvo fuse --fixed-point`).
    FixedPoint,
}

impl Steps {
    /// `host` decoding its steps so.
    pub fn apply(self, host: crate::host::HostDecoder) -> crate::host::HostDecoder {
        match self {
            Steps::OneAtATime => host,
            Steps::Dense => host.with_dense_feed_forward(),
            Steps::FixedPoint => host.with_fixed_point(Some(crate::host::FIXED_POINT_TOL)),
        }
    }
}

/// Latency of each arriving measurement of a stream, ms.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Latency {
    /// Median over every push.
    pub p50_ms: f64,
    /// 99th percentile over every push.
    pub p99_ms: f64,
    /// The longest push.
    pub max_ms: f64,
    /// Median over the pushes that decided poses (those that ran a window).
    pub deciding_p50_ms: f64,
    /// Measurements pushed.
    pub pushes: usize,
    /// Pushes that decided at least one pose.
    pub deciding: usize,
    /// The share of the feed-forward's second layers' weights the steps read in this stream
    /// ([`crate::host::HostDecoder::feed_forward_density`]; absent where none ran on the host).
    pub feed_forward_density: Option<f64>,
}

/// Streams the first training sequence of `ds` measurement by measurement through an
/// untrained model of `cfg` (identity normalisations: the cost does not depend on the weights),
/// queries at 10 Hz, windows of `window_s`, and times every push. `lag_s`: `Some(0)` is causal
/// fusion (a window per query as soon as it is covered), `None` windows every half window.
/// `weights`: what the host decoder's steps read (`aftvo fuse --half-weights`, `--int16-weights`,
/// `--int8-weights`);
/// `steps`: how the autoregressive steps are decoded (as a fixed point, `aftvo fuse
/// --fixed-point`, its passes depending on the weights: untrained here).
pub fn stream_latency(
    ds: &Dataset,
    cfg: &AftConfig,
    window_s: f64,
    lag_s: Option<f64>,
    weights: crate::host::StepWeights,
    steps: Steps,
    device: &Device,
) -> Result<Latency> {
    let cameras = CameraSet::of(ds, &[])?;
    let n = cameras.cameras.len();
    device.seed(1);
    let model = cfg.init(n, device);
    let host = crate::host::HostDecoder::for_device(&model, device)?;
    let fusion = Fusion {
        host: host.map(|h| steps.apply(h.with_step_weights(weights))),
        model,
        cfg: cfg.clone(),
        cameras,
        norm: FeatureNorm::identity(cfg.feature_dim()),
        calibration: Calibration::identity(n),
        poses: crate::fuse::PoseOutput::Steps,
        device: device.clone(),
    };
    stream_latency_of(&fusion, ds, window_s, lag_s)
}

/// [`stream_latency`] with `fusion` (a trained run's, say: `aftvo bench aft --run`): the first
/// training sequence of `ds` streamed through it, queries at 10 Hz, every push timed.
pub fn stream_latency_of(
    fusion: &Fusion,
    ds: &Dataset,
    window_s: f64,
    lag_s: Option<f64>,
) -> Result<Latency> {
    let seq = ds
        .load_split(Split::Train, &[])?
        .into_iter()
        .next()
        .ok_or_else(|| aftvo_core::Error::EmptySplit {
            dir: ds.dir.clone(),
            split: Split::Train,
        })?;
    // As `aftvo fuse --stream` does before it reads its first measurement.
    fusion.warm_up(window_s)?;
    let mut fuser = StreamFuser::new(fusion, window_s, Queries::Rate(10.0))?;
    if let Some(lag) = lag_s {
        fuser = fuser.with_lag(lag);
    }
    let reads_before = fusion.host.as_ref().map(|h| h.feed_forward_reads());
    let ms: Vec<Measurement> = seq.measurements;
    let mut all = Vec::with_capacity(ms.len());
    let mut deciding = Vec::new();
    for m in ms {
        let t0 = Instant::now();
        let poses = fuser.push(m)?;
        let dt = t0.elapsed().as_secs_f64() * 1e3;
        all.push(dt);
        if !poses.is_empty() {
            deciding.push(dt);
        }
    }
    let pushes = all.len();
    let n_deciding = deciding.len();
    let feed_forward_density =
        fusion
            .host
            .as_ref()
            .zip(reads_before)
            .and_then(|(h, [read0, all0])| {
                let [read, all] = h.feed_forward_reads();
                (all > all0).then(|| (read - read0) as f64 / (all - all0) as f64)
            });
    Ok(Latency {
        p50_ms: percentile(&mut all, 0.5),
        p99_ms: percentile(&mut all, 0.99),
        max_ms: all.iter().copied().fold(0.0, f64::max),
        deciding_p50_ms: percentile(&mut deciding, 0.5),
        pushes,
        deciding: n_deciding,
        feed_forward_density,
    })
}

/// The `q` quantile (nearest rank) of `v` (sorted in place); NaN when empty.
pub fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let i = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    v[i]
}

/// Everything `aftvo bench aft` measures for one configuration.
#[derive(Debug, Clone, serde::Serialize)]
pub struct AftBench {
    /// d_model of the configuration.
    pub d_model: usize,
    /// Encoder and decoder layers.
    pub layers: [usize; 2],
    /// Training batch size.
    pub batch_size: usize,
    /// Micro-batches per training step (`train.micro_batches`).
    pub micro_batches: usize,
    /// Token feature width.
    pub features: usize,
    /// Tokens per window.
    pub tokens: usize,
    /// Decoder steps per window.
    pub steps: usize,
    /// Training steps timed.
    pub train_steps: usize,
    /// Training throughput, windows per second.
    pub train_windows_per_s: f64,
    /// Fusing one window with the configuration's decoder as `aftvo fuse` runs it, ms (median).
    pub fuse_ms: f64,
    /// Fusing one window with the decoder in one pass (`feedback = "none"`) as `aftvo fuse`
    /// runs it (on `flex` on the host, [`crate::host`]), ms: the same figure as `fuse_ms` for a
    /// configuration without feedback.
    pub fuse_one_pass_ms: f64,
    /// The same with burn's forward pass, ms.
    pub fuse_one_pass_burn_ms: f64,
    /// Of `fuse_one_pass_ms`, the decoder alone on the host after the encoder
    /// ([`host_decoder_ms`]), ms; absent where it does not run on the host.
    pub one_pass_host_decoder_ms: Option<f64>,
    /// Fusing one window with the paper's autoregressive decoder (`feedback = "outputs"`) as
    /// `aftvo fuse` decodes it: on `flex` its steps on the host ([`crate::host`]), elsewhere
    /// with burn's key/value cache, ms.
    pub fuse_autoregressive_host_ms: f64,
    /// The same with the steps as a fixed point on the host (`aftvo fuse --fixed-point`;
    /// burn's cache on other devices), ms. Its passes depend on the weights: untrained here.
    pub fuse_autoregressive_host_fixed_point_ms: f64,
    /// The fixed point's passes in `fuse_autoregressive_host_fixed_point_ms` (absent where burn
    /// decodes).
    pub fixed_point_passes: Option<usize>,
    /// `fuse_autoregressive_host_ms` with every feed-forward weight read at every step, the
    /// rows of the ReLU's zero outputs too (as before stop 41), ms.
    pub fuse_autoregressive_host_dense_ms: f64,
    /// The share of the feed-forward's second layers' weights the steps of
    /// `fuse_autoregressive_host_ms` read (absent where burn decodes): the rows of the ReLU's
    /// nonzero outputs. Untrained weights here.
    pub feed_forward_density: Option<f64>,
    /// The same with half-precision step weights on the host (`aftvo fuse --half-weights`;
    /// burn's cache on other devices), ms.
    pub fuse_autoregressive_host_half_ms: f64,
    /// The same with 8-bit integer step weights on the host (`aftvo fuse --int8-weights`;
    /// burn's cache on other devices), ms.
    pub fuse_autoregressive_host_int8_ms: f64,
    /// The same with 16-bit integer step weights on the host (`aftvo fuse --int16-weights`;
    /// burn's cache on other devices), ms. Its bound is half precision's (the same bytes).
    pub fuse_autoregressive_host_int16_ms: f64,
    /// The same with burn's key/value cache, ms.
    pub fuse_autoregressive_cached_ms: f64,
    /// The same without the cache (the decoder re-run over the prefix at every step), ms.
    pub fuse_autoregressive_uncached_ms: f64,
    /// Encoding one window alone as `aftvo fuse` encodes it (on `flex` its layers on the host),
    /// ms (median): the encoder's share of the figures above.
    pub encode_ms: f64,
    /// The same by burn's encoder, ms.
    pub encode_burn_ms: f64,
    /// The decoder weights each cached autoregressive step reads, MB ([`decoder_step_mb`]).
    pub decoder_step_mb: f64,
    /// Repetitions of each fusing figure.
    pub fuse_reps: usize,
    /// The matrix products of one window with the one-pass decoder, GFLOP
    /// ([`window_gflop`]).
    pub window_gflop: f64,
    /// The device's rate on one of the window's products (`[tokens, d_model] × [d_model,
    /// d_ff]`, median of the fusing repetitions), GFLOP/s, measured in this run.
    pub matmul_gflop_per_s: f64,
    /// `window_gflop` at that rate: what one window costs in matrix products alone, ms.
    pub window_matmul_ms: f64,
    /// This machine's multiply-add peak and memory bandwidth, measured before and after the
    /// figures above (the better of each).
    pub machine: Machine,
    /// The least time each way of fusing one window can take on it ([`window_bounds`], the
    /// steps reading the share of the feed-forward's weights they read here).
    pub bounds: WindowBounds,
}

/// The floating-point operations (2 per multiply-add) of the matrix products of fusing one
/// window of `tokens` tokens and `steps` steps in one decoder pass: the input embedding,
/// per encoder layer the four attention projections, the scores and the context, the
/// feed-forward's two products; per decoder layer the same for the self-attention over the
/// steps, the cross-attention (queries and output from the steps, keys and values from the
/// memory) and the feed-forward; the output. Element-wise work (softmax, norms) is left out.
pub fn window_gflop(cfg: &AftConfig, tokens: usize, steps: usize) -> f64 {
    let m = &cfg.model;
    let (n, u, d, ff) = (tokens as f64, steps as f64, m.d_model as f64, m.d_ff as f64);
    let attention = |q: f64, kv: f64| 2.0 * (2.0 * q * d * d + 2.0 * kv * d * d + 2.0 * q * kv * d);
    let feed_forward = |rows: f64| 2.0 * 2.0 * rows * d * ff;
    let encoder = attention(n, n) + feed_forward(n);
    let decoder = attention(u, u) + attention(u, n) + feed_forward(u);
    let embed = 2.0 * n * cfg.feature_dim() as f64 * d + 2.0 * u * d * 6.0;
    (embed + m.encoder_layers as f64 * encoder + m.decoder_layers as f64 * decoder) / 1e9
}

/// The device's rate (GFLOP/s, median of `reps`) on a `[rows, k] × [k, n]` product.
pub fn matmul_gflop_per_s(rows: usize, k: usize, n: usize, reps: usize, device: &Device) -> f64 {
    use burn::tensor::{Distribution, Tensor};
    let a: Tensor<2> = Tensor::random([rows, k], Distribution::Default, device);
    let b: Tensor<2> = Tensor::random([k, n], Distribution::Default, device);
    let once = || {
        let t0 = Instant::now();
        let _ = a.clone().matmul(b.clone()).into_data();
        t0.elapsed().as_secs_f64()
    };
    once();
    // Each repetition times several products (one is ~1–10 ms).
    let mut rates: Vec<f64> = (0..reps.max(1))
        .map(|_| {
            let s: f64 = (0..5).map(|_| once()).sum::<f64>() / 5.0;
            2.0 * (rows * k * n) as f64 / s / 1e9
        })
        .collect();
    percentile(&mut rates, 0.5)
}

/// Times the training step and the fusing of one window for `cfg`.
pub fn bench_aft(
    cfg: &AftConfig,
    train_steps: usize,
    fuse_reps: usize,
    device: &Device,
) -> Result<AftBench> {
    let m = &cfg.model;
    let first = machine();
    let rate = matmul_gflop_per_s(TOKENS, m.d_model, m.d_ff, fuse_reps, device);
    let gflop = window_gflop(cfg, TOKENS, STEPS);
    let fuse_ms = fuse_window_ms(cfg, None, Decoding::Host, fuse_reps, device)?;
    let fuse_one_pass_ms = if m.feedback == Feedback::None {
        fuse_ms
    } else {
        fuse_window_ms(cfg, Some(Feedback::None), Decoding::Host, fuse_reps, device)?
    };
    let fuse_one_pass_burn_ms = fuse_window_ms(
        cfg,
        Some(Feedback::None),
        Decoding::Cached,
        fuse_reps,
        device,
    )?;
    let autoregressive_window =
        |decoding| fuse_window(cfg, Some(Feedback::Outputs), decoding, fuse_reps, device);
    let autoregressive = |decoding| autoregressive_window(decoding).map(|w| w.0);
    let steps = autoregressive_window(Decoding::Host)?;
    let fixed_point = autoregressive_window(Decoding::HostFixedPoint)?;
    // In the order these ran in before stop 42 (the figures depend a little on what ran
    // before them).
    let train = train_windows_per_s(cfg, train_steps, device)?;
    let one_pass_host_decoder_ms = host_decoder_ms(cfg, Some(Feedback::None), fuse_reps, device)?;
    let dense = autoregressive(Decoding::HostDense)?;
    let half = autoregressive(Decoding::HostHalf)?;
    let int8 = autoregressive(Decoding::HostInt8)?;
    let cached = autoregressive(Decoding::Cached)?;
    let rerun = autoregressive(Decoding::Rerun)?;
    let encode_ms = encode_window_ms(cfg, false, fuse_reps, device)?;
    let encode_burn_ms = encode_window_ms(cfg, true, fuse_reps, device)?;
    // After the others (added in stop 46: what ran before them stays as it was).
    let int16 = autoregressive(Decoding::HostInt16)?;
    // This machine's limits before and after the figures: the better of each (the machine's
    // speed swings with the hour; the bounds are its best).
    let last = machine();
    let limits = Machine {
        peak_gflop_per_s: first.peak_gflop_per_s.max(last.peak_gflop_per_s),
        memory_gb_per_s: first.memory_gb_per_s.max(last.memory_gb_per_s),
        threads: first.threads,
    };
    let bounds = window_bounds(
        cfg,
        (TOKENS, STEPS),
        steps.2.unwrap_or(1.0),
        limits.peak_gflop_per_s,
        &read_gb_per_s,
    );
    Ok(AftBench {
        d_model: m.d_model,
        layers: [m.encoder_layers, m.decoder_layers],
        batch_size: cfg.train.batch_size,
        micro_batches: cfg.train.micro_batches,
        features: cfg.feature_dim(),
        tokens: TOKENS,
        steps: STEPS,
        train_steps,
        train_windows_per_s: train,
        fuse_ms,
        fuse_one_pass_ms,
        fuse_one_pass_burn_ms,
        one_pass_host_decoder_ms,
        fuse_autoregressive_host_ms: steps.0,
        fuse_autoregressive_host_fixed_point_ms: fixed_point.0,
        fixed_point_passes: fixed_point.1,
        fuse_autoregressive_host_dense_ms: dense,
        feed_forward_density: steps.2,
        fuse_autoregressive_host_half_ms: half,
        fuse_autoregressive_host_int8_ms: int8,
        fuse_autoregressive_host_int16_ms: int16,
        fuse_autoregressive_cached_ms: cached,
        fuse_autoregressive_uncached_ms: rerun,
        encode_ms,
        encode_burn_ms,
        decoder_step_mb: decoder_step_mb(cfg),
        fuse_reps,
        window_gflop: gflop,
        matmul_gflop_per_s: rate,
        window_matmul_ms: gflop / rate * 1e3,
        machine: limits,
        bounds,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank() {
        let mut v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&mut v, 0.5), 50.0);
        assert_eq!(percentile(&mut v, 0.99), 99.0);
        assert_eq!(percentile(&mut v, 1.0), 100.0);
        assert_eq!(percentile(&mut [3.0, 1.0, 2.0], 0.5), 2.0);
        assert!(percentile(&mut [], 0.5).is_nan());
    }

    #[test]
    fn benchmark_windows_have_the_issue_shape_and_decode() {
        let mut cfg = AftConfig::small();
        cfg.model.d_model = 16;
        cfg.model.d_ff = 32;
        cfg.model.n_heads = 2;
        cfg.model.encoder_layers = 1;
        cfg.model.decoder_layers = 1;
        let w = random_windows(&cfg, 2, 1);
        assert_eq!(w.len(), 2);
        assert_eq!(w[0].features.len(), TOKENS);
        assert_eq!(w[0].steps(), STEPS);
        assert!(w[0].features.iter().all(|r| r.len() == cfg.feature_dim()));
        let dev = Device::flex();
        let ms = fuse_window_ms(&cfg, Some(Feedback::Outputs), Decoding::Host, 1, &dev).unwrap();
        assert!(ms.is_finite() && ms > 0.0);
        let wps = train_windows_per_s(&cfg, 1, &dev).unwrap();
        assert!(wps.is_finite() && wps > 0.0);
        let rate = matmul_gflop_per_s(8, 16, 32, 1, &dev);
        assert!(rate.is_finite() && rate > 0.0);
    }

    #[test]
    fn a_paper_size_window_is_4_8_gflop_of_matrix_products() {
        // By hand, d 512, d_ff 2048, 138 tokens, 20 steps, 39 features: per encoder layer
        // 4 · 2·138·512² + 2 · 2·138²·512 + 2 · 2·138·512·2048 = 907.3 M; per decoder layer
        // self-attention 4 · 2·20·512² + 2 · 2·20²·512, cross-attention 2 · 2·20·512² +
        // 2 · 2·138·512² + 2 · 2·20·138·512, feed-forward 2 · 2·20·512·2048: 298.0 M;
        // embeddings 2·138·39·512 + 2·20·512·6 = 5.6 M.
        let cfg = AftConfig::paper();
        assert_eq!(cfg.feature_dim(), 39);
        let by_hand = (4.0 * 907.3e6 + 4.0 * 298.0e6 + 5.6e6) / 1e9;
        let g = window_gflop(&cfg, 138, 20);
        assert!((g - by_hand).abs() < 0.01, "{g} against {by_hand}");
    }

    #[test]
    fn a_windows_bounds_are_its_products_at_the_peak_and_its_steps_weights_read() {
        // By hand, at paper size (the two tests below): 4.8268 GFLOP a window, 14 680 064
        // weights a step less the first layer's 3 · 512² self-attention projections (computed
        // before the steps): 13 893 632, 2 · 13 893 632 FLOP a step; half of the 4 · 512 · 2048
        // feed-forward's second weights skipped: 11 796 480 weights read a step. Memory read at
        // 10 GB/s, the smallest buffer at 20.
        let cfg = AftConfig::paper();
        let slow = |bytes: usize| if bytes < 20_000_000 { 20.0 } else { 10.0 };
        let b = window_bounds(&cfg, (138, 20), 0.5, 100.0, &slow);
        let window = (4.0 * 907.3e6 + 4.0 * 298.0e6 + 5.6e6) / 1e9;
        let before_ms = (window - 20.0 * 2.0 * 13_893_632.0 / 1e9) / 100.0 * 1e3;
        let read_ms = |bytes: f64, rate: f64| 11_796_480.0 * bytes / 1e9 / rate * 1e3;
        assert!((b.one_pass_ms - window * 10.0).abs() < 0.1, "{b:?}");
        for (got, bytes, rate) in [
            (b.autoregressive_ms, 4.0, 10.0),
            (b.autoregressive_half_ms, 2.0, 10.0),
            (b.autoregressive_int8_ms, 1.0, 20.0),
        ] {
            let by_hand = before_ms + 20.0 * read_ms(bytes, rate);
            assert!((got - by_hand).abs() < 0.1, "{got} against {by_hand}");
        }
        assert_eq!(b.feed_forward_density, 0.5);
        assert!((b.step_mb[0] - 47.19).abs() < 0.01 && (b.step_mb[2] - 11.80).abs() < 0.01);
        assert_eq!(b.step_read_gb_per_s, [10.0, 10.0, 20.0]);
        // With memory fast enough the steps are bound by their products instead.
        let b = window_bounds(&cfg, (138, 20), 0.5, 100.0, &|_| 1000.0);
        let compute_ms = 2.0 * 11_796_480.0 / 1e9 / 100.0 * 1e3;
        assert!((b.autoregressive_int8_ms - (before_ms + 20.0 * compute_ms)).abs() < 0.1);
        assert!(
            (b.autoregressive_ms - b.autoregressive_int8_ms).abs() < 1e-9,
            "{b:?}"
        );
        // Every weight read where the density is not a number.
        let dense = window_bounds(&cfg, (138, 20), f64::NAN, 100.0, &slow);
        assert_eq!(dense.feed_forward_density, 1.0);
        let by_hand = before_ms + 20.0 * 13_893_632.0 * 4.0 / 1e9 / 10.0 * 1e3;
        assert!((dense.autoregressive_ms - by_hand).abs() < 0.1);
    }

    #[test]
    fn this_machines_limits_are_measured() {
        let m = machine();
        assert!(
            m.peak_gflop_per_s.is_finite() && m.peak_gflop_per_s > 0.1,
            "{m:?}"
        );
        assert!(
            m.memory_gb_per_s.is_finite() && m.memory_gb_per_s > 0.1,
            "{m:?}"
        );
        assert_eq!(m.threads, rayon::current_num_threads());
        let small = read_gb_per_s(1000);
        assert!(small.is_finite() && small > 0.1, "{small}");
        // The chains' sum: each of the 96 lanes converges to y / (1 − x) = 1 from 0.1 (to
        // about 0.9995 in f32's rounding of the steps of 1e-4; a lane left out would miss by ~1).
        let s = fma_chains(100_000);
        assert!((s - (FMA_CHAINS * 8) as f32).abs() < 0.1, "{s}");
        // Four streams, each read whole.
        let v: Vec<f32> = (0..1024).map(|i| i as f32).collect();
        assert_eq!(sum_streams(&v), 523_776.0);
    }

    #[test]
    fn a_paper_size_decoder_step_reads_59_mb_of_weights() {
        // By hand, 4 layers of d 512, d_ff 2048: 6 · 512² + 2 · 512 · 2048 = 3 670 016 floats
        // a layer, 14.68 M floats, 58.72 MB.
        let mb = decoder_step_mb(&AftConfig::paper());
        assert!((mb - 58.72).abs() < 0.01, "{mb}");
        // The small configuration (2 layers of d 128, d_ff 512): 2 · (6 · 128² + 2 · 128 · 512)
        // floats.
        let small = decoder_step_mb(&AftConfig::small());
        assert!((small - 2.0 * (6.0 * 16384.0 + 131072.0) * 4.0 / 1e6).abs() < 1e-9);
    }
}
