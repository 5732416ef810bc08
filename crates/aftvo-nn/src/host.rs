//! The AFT's decoder run on the CPU without burn's per-operation machinery. Each step of the
//! paper's autoregressive decoder multiplies one new row per window by every decoder weight
//! (58.7 MB at paper size): matrix–vector products that burn's `flex` backend runs on one core
//! (below its parallel threshold) and surrounds with the cache's concatenations, the masks and
//! the re-embedding of the whole prefix. Here the weights are copied once, transposed so that
//! each output is one contiguous dot product, and every product is split across rayon's pool;
//! the self-attention keeps its keys and values per window, and the cross-attention's keys and
//! values of the memory are computed once per window (by burn, with the encoder). A decoder
//! without feedback runs all its steps in one such pass (causal, the padded steps masked as
//! burn's one pass masks them).
//!
//! Products of one to seven rows (the steps) are dot products over the weights packed in groups
//! of four outputs, one sequential stream per group ([`pack4`]), on AVX2 + FMA where the CPU has
//! them (detected at run time; the portable build targets baseline x86-64), with a portable
//! fallback; from eight rows (the one pass) one `gemm` call, burn's own kernel, on the weights in
//! burn's order. [`HostDecoder::with_half_step_weights`] keeps the steps' weights in half
//! precision as well (`aftvo fuse --half-weights`): half the bytes per step, poses within the
//! weights' rounding of burn's.
//!
//! The same arithmetic as [`crate::Aft::decode`] (post-norm layers, ReLU, softmax attention with
//! the memory's padding masked), in another summation order: the tests hold the two within
//! float rounding (`tests/host.rs`). A model this does not compute as burn does (norm first,
//! another activation, quiet softmax) gets `None` from [`HostDecoder::new`] and is decoded by
//! burn.

use crate::batch::Batch;
use crate::config::{Feedback, TimeEncoding};
use crate::error::Result;
use crate::model::Aft;
use crate::reference::{bools, floats, ints};
use burn::nn::Linear;
use burn::nn::activation::Activation;
use burn::nn::transformer::TransformerDecoderLayer;
use burn::tensor::{Device, Tensor};
use rayon::prelude::*;

/// burn's layer-norm epsilon (`TransformerDecoderConfig::layer_norm_eps`, 1e-5), which the
/// model keeps at its default (its `LayerNorm` does not expose it).
const LAYER_NORM_EPS: f32 = 1e-5;

/// Products smaller than this (multiply-adds) run on the calling thread: splitting them costs
/// more than it saves.
const PARALLEL_MIN: usize = 1 << 16;

/// Products of at least this many rows run as `gemm`'s blocked matrix product (burn's kernel;
/// the one pass's `B × U` rows); fewer (the autoregressive steps' one row per window) as dot
/// products, each weight read once per four rows.
const GEMM_MIN_ROWS: usize = 8;

/// `gemm` products smaller than this (multiply-adds) run on the calling thread: burn-flex's
/// threshold (192³), below which its rayon split cost more than it saved (the small model's
/// one pass took up to twice burn's time with the split).
const GEMM_PARALLEL_MIN: usize = 192 * 192 * 192;

/// A linear layer `y = x W + b` with `W` stored transposed, `[out][in]`.
#[derive(Debug, Clone)]
struct HostLinear {
    w: Vec<f32>,
    /// The same weights as stored by burn, `[in][out]` (for `gemm`, whose kernels read the
    /// weights in this order without repacking them).
    w_in_out: Vec<f32>,
    b: Vec<f32>,
    inp: usize,
    out: usize,
    /// `w` rounded to IEEE half precision (bits), read instead of `w` by the products of few
    /// rows ([`HostDecoder::with_half_step_weights`]).
    half: Option<Vec<u16>>,
    /// The weights the products of few rows read, in groups of four outputs ([`pack4`]):
    /// `w` or, with `half`, its half-precision bits.
    packed: Packed,
}

/// [`HostLinear::packed`].
#[derive(Debug, Clone)]
enum Packed {
    F32(Vec<f32>),
    Half(Vec<u16>),
}

/// Rows `[out][inp]` rearranged for [`dot_packed4_avx2`]: per group of four outputs (the last
/// `out % 4` left out) and block of 16 inputs (the last `inp % 16` left out), the four rows'
/// 16 values one after the other, so that a group's products read one sequential stream (four
/// rows read side by side were four short streams, 1–2 KB each, which the hardware
/// prefetchers hardly follow: measured 6–7 GB/s on one core).
fn pack4<T: Copy>(rows: &[T], inp: usize, out: usize) -> Vec<T> {
    let blocks = inp / 16;
    let mut p = Vec::with_capacity((out / 4) * blocks * 64);
    for g in 0..out / 4 {
        for i in 0..blocks {
            for q in 0..4 {
                let at = (4 * g + q) * inp + 16 * i;
                p.extend_from_slice(&rows[at..at + 16]);
            }
        }
    }
    p
}

impl HostLinear {
    fn new(l: &Linear) -> Result<HostLinear> {
        let [inp, out] = l.weight.val().dims();
        let w = floats(l.weight.val())?;
        let mut wt = vec![0.0f32; inp * out];
        for i in 0..inp {
            for j in 0..out {
                wt[j * inp + i] = w[i * out + j];
            }
        }
        let b = match &l.bias {
            Some(b) => floats(b.val())?,
            None => vec![0.0; out],
        };
        Ok(HostLinear {
            packed: Packed::F32(pack4(&wt, inp, out)),
            w: wt,
            w_in_out: w,
            b,
            inp,
            out,
            half: None,
        })
    }

    /// The same layer without its half-precision copy.
    #[cfg(test)]
    fn without_half(mut self) -> HostLinear {
        self.half = None;
        self.repacked()
    }

    /// Keeps a half-precision copy of the weights for the products of few rows.
    fn make_half(&mut self) {
        let bits: Vec<u16> = self
            .w
            .iter()
            .map(|&v| half::f16::from_f32(v).to_bits())
            .collect();
        self.packed = Packed::Half(pack4(&bits, self.inp, self.out));
        self.half = Some(bits);
    }

    /// The same layer with its half-precision copy ([`HostLinear::make_half`]).
    #[cfg(test)]
    fn with_half(mut self) -> HostLinear {
        self.make_half();
        self
    }

    /// Several linear layers of the same input as one (their outputs side by side).
    fn stack(parts: &[HostLinear]) -> HostLinear {
        let inp = parts[0].inp;
        debug_assert!(parts.iter().all(|p| p.inp == inp));
        HostLinear {
            w: parts.iter().flat_map(|p| p.w.iter().copied()).collect(),
            w_in_out: (0..inp)
                .flat_map(|i| {
                    parts
                        .iter()
                        .flat_map(move |p| p.w_in_out[i * p.out..(i + 1) * p.out].iter().copied())
                })
                .collect(),
            b: parts.iter().flat_map(|p| p.b.iter().copied()).collect(),
            inp,
            out: parts.iter().map(|p| p.out).sum(),
            half: None,
            packed: Packed::F32(Vec::new()),
        }
        .repacked()
    }

    /// [`HostLinear::packed`] rebuilt from `w` (f32).
    fn repacked(mut self) -> HostLinear {
        self.packed = Packed::F32(pack4(&self.w, self.inp, self.out));
        self
    }

    /// `y[r] = x[r] W + b` for the `rows` rows of `x` (`[rows][in]`), `y` `[rows][out]`: as
    /// one `gemm` product from [`GEMM_MIN_ROWS`] rows, else as dot products split across
    /// rayon's pool.
    fn apply(&self, x: &[f32], rows: usize) -> Vec<f32> {
        debug_assert_eq!(x.len(), rows * self.inp);
        if rows >= GEMM_MIN_ROWS {
            return self.apply_gemm(x, rows);
        }
        // Outputs in chunks of ≥ 64 KB of weights (a multiple of four outputs: the chunks start
        // at groups of [`pack4`]), each chunk's results `[j][r]`; split across rayon's pool
        // above the threshold.
        let per = (16_384 / self.inp).max(8).next_multiple_of(4);
        let fill = |(c, chunk): (usize, &mut [f32])| self.fill_chunk(c, chunk, x, rows, per);
        let mut yt = vec![0.0f32; rows * self.out];
        if rows * self.inp * self.out < PARALLEL_MIN {
            yt.chunks_mut(per * rows).enumerate().for_each(fill);
        } else {
            yt.par_chunks_mut(per * rows).enumerate().for_each(fill);
        }
        let mut y = vec![0.0f32; rows * self.out];
        for j in 0..self.out {
            for r in 0..rows {
                y[r * self.out + j] = yt[j * rows + r];
            }
        }
        y
    }

    /// Chunk `c` of a product's outputs (`per` outputs of `rows` rows, `[j][r]`): four weight
    /// rows at a time ([`HostLinear::dots4`]: one stream from memory, each load of `x` feeding
    /// four products).
    fn fill_chunk(&self, c: usize, chunk: &mut [f32], x: &[f32], rows: usize, per: usize) {
        let inp = self.inp;
        let j0 = c * per;
        let count = chunk.len() / rows;
        let mut g = 0;
        while g < count {
            let k = if g + 4 <= count { 4 } else { 1 };
            for r in 0..rows {
                let xr = &x[r * inp..(r + 1) * inp];
                if k == 4 {
                    let v = self.dots4(j0 + g, xr);
                    for (q, v) in v.into_iter().enumerate() {
                        chunk[(g + q) * rows + r] = v;
                    }
                } else {
                    chunk[g * rows + r] = self.dot1(j0 + g, xr);
                }
            }
            g += k;
        }
        for (q, out) in chunk.chunks_exact_mut(rows).enumerate() {
            for o in out.iter_mut() {
                *o += self.b[j0 + q];
            }
        }
    }

    /// The products of output rows `j..j + 4` (`j` a multiple of four) of the weights with `x`
    /// (one input row), from [`HostLinear::packed`].
    #[inline]
    fn dots4(&self, j: usize, x: &[f32]) -> [f32; 4] {
        debug_assert!(j.is_multiple_of(4) && j + 4 <= self.out);
        let n = self.inp;
        let blocks = n / 16;
        let group = (j / 4) * blocks * 64..(j / 4 + 1) * blocks * 64;
        // The inputs past the last full block, from the rows.
        let tail = |q: usize| -> f32 {
            let row = (j + q) * n;
            match &self.half {
                Some(h) => (blocks * 16..n)
                    .map(|k| half::f16::from_bits(h[row + k]).to_f32() * x[k])
                    .sum(),
                None => (blocks * 16..n).map(|k| self.w[row + k] * x[k]).sum(),
            }
        };
        match &self.packed {
            Packed::Half(p) => {
                #[cfg(target_arch = "x86_64")]
                if *AVX2_FMA_F16C {
                    // SAFETY: the CPU has AVX2, FMA and F16C (checked above).
                    let v = unsafe { dot_packed4_half_avx2(&p[group], &x[..blocks * 16]) };
                    return std::array::from_fn(|q| v[q] + tail(q));
                }
                self.dots4_portable(j, x)
            }
            Packed::F32(p) => {
                #[cfg(target_arch = "x86_64")]
                if *AVX2_FMA {
                    // SAFETY: the CPU has AVX2 and FMA (checked above).
                    let v = unsafe { dot_packed4_avx2(&p[group], &x[..blocks * 16]) };
                    return std::array::from_fn(|q| v[q] + tail(q));
                }
                self.dots4_portable(j, x)
            }
        }
    }

    /// [`HostLinear::dots4`] on a CPU without the vector instructions: row by row.
    fn dots4_portable(&self, j: usize, x: &[f32]) -> [f32; 4] {
        let n = self.inp;
        std::array::from_fn(|q| {
            let row = (j + q) * n..(j + q + 1) * n;
            match &self.half {
                Some(h) => dot_half_portable(&h[row], x),
                None => dot_portable(&self.w[row], x),
            }
        })
    }

    /// The product of output row `j` of the weights with `x`.
    #[inline]
    fn dot1(&self, j: usize, x: &[f32]) -> f32 {
        let row = j * self.inp..(j + 1) * self.inp;
        match &self.half {
            Some(h) => dot_half(&h[row], x),
            None => dot(&self.w[row], x),
        }
    }

    /// [`HostLinear::apply`] as one `gemm` call: `y` starts as the bias rows and gains `x W`.
    fn apply_gemm(&self, x: &[f32], rows: usize) -> Vec<f32> {
        let (inp, out) = (self.inp, self.out);
        assert!(x.len() >= rows * inp && self.w_in_out.len() >= inp * out);
        let mut y: Vec<f32> = (0..rows).flat_map(|_| self.b.iter().copied()).collect();
        let parallelism = if rows * inp * out < GEMM_PARALLEL_MIN {
            gemm::Parallelism::None
        } else {
            gemm::Parallelism::Rayon(0)
        };
        // SAFETY: `y` is `[rows][out]` (row stride `out`), `x` `[rows][inp]` (row stride
        // `inp`), `W` `[inp][out]` (row stride `out`): every index gemm reads or writes is
        // inside its slice (the lengths are asserted above).
        unsafe {
            gemm::gemm(
                rows,
                out,
                inp,
                y.as_mut_ptr(),
                1,
                out as isize,
                true,
                x.as_ptr(),
                1,
                inp as isize,
                self.w_in_out.as_ptr(),
                1,
                out as isize,
                1.0,
                1.0,
                false,
                false,
                false,
                parallelism,
            );
        }
        y
    }
}

/// Whether this CPU has AVX2 and FMA (detected once: the portable build targets baseline
/// x86-64, and the compiler left [`dot_portable`] scalar in the test build).
#[cfg(target_arch = "x86_64")]
static AVX2_FMA: std::sync::LazyLock<bool> = std::sync::LazyLock::new(|| {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
});

/// A dot product: AVX2 + FMA where the CPU has them, else [`dot_portable`]. The order of
/// summation is not a single chain, so it differs from burn's by rounding.
#[inline]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if *AVX2_FMA {
        // SAFETY: the CPU has AVX2 and FMA (checked above).
        return unsafe { dot_avx2(a, b) };
    }
    dot_portable(a, b)
}

/// A dot product in 16 independent lanes (the compiler left it scalar in the test build).
fn dot_portable(a: &[f32], b: &[f32]) -> f32 {
    let (ca, ra) = a.as_chunks::<16>();
    let (cb, rb) = b.as_chunks::<16>();
    let mut acc = [0.0f32; 16];
    for (x, y) in ca.iter().zip(cb) {
        for k in 0..16 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f32 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    acc.iter().sum::<f32>() + tail
}

/// A weight element the vector kernels widen to eight f32 lanes: `f32` itself, or IEEE half
/// precision bits (`u16`, by F16C's `vcvtph2ps`).
#[cfg(target_arch = "x86_64")]
trait Lanes: Copy {
    /// Eight weights as f32 lanes.
    ///
    /// # Safety
    /// The CPU has AVX2 (and F16C for `u16`).
    unsafe fn widen(w: &[Self; 8]) -> std::arch::x86_64::__m256;
    /// One weight as f32 (the tails).
    fn to_f32(self) -> f32;
}

#[cfg(target_arch = "x86_64")]
impl Lanes for f32 {
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn widen(w: &[f32; 8]) -> std::arch::x86_64::__m256 {
        lanes(w)
    }
    #[inline]
    fn to_f32(self) -> f32 {
        self
    }
}

#[cfg(target_arch = "x86_64")]
impl Lanes for u16 {
    #[inline]
    #[target_feature(enable = "avx2,f16c")]
    unsafe fn widen(w: &[u16; 8]) -> std::arch::x86_64::__m256 {
        // SAFETY: `__m128i` is 128 bits, the same as `[u16; 8]` (a copy by value).
        let h = unsafe { std::mem::transmute::<[u16; 8], std::arch::x86_64::__m128i>(*w) };
        std::arch::x86_64::_mm256_cvtph_ps(h)
    }
    #[inline]
    fn to_f32(self) -> f32 {
        half::f16::from_bits(self).to_f32()
    }
}

/// Eight f32 as a vector register.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn lanes(x: &[f32; 8]) -> std::arch::x86_64::__m256 {
    // SAFETY: `__m256` is eight f32 lanes, the same bits as `[f32; 8]` (a copy by value, so
    // alignment does not matter; unlike `_mm256_loadu_ps` it carries no debug-build overlap
    // check, which made the loops several times slower in the test build).
    unsafe { std::mem::transmute::<[f32; 8], std::arch::x86_64::__m256>(*x) }
}

/// The sum of a vector register's eight lanes.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn lane_sum(v: std::arch::x86_64::__m256) -> f32 {
    // SAFETY: as in `lanes`, the other way.
    let l = unsafe { std::mem::transmute::<std::arch::x86_64::__m256, [f32; 8]>(v) };
    l.iter().sum()
}

/// A dot product in four 8-lane FMA accumulators, over blocks of 32 (fixed-size arrays, so that
/// no load needs a check at run time); the weights `w` widened as they are read.
///
/// # Safety
/// The CPU has AVX2 and FMA (and F16C for `u16`).
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn dot_lanes<T: Lanes>(w: &[T], x: &[f32]) -> f32 {
    use std::arch::x86_64::{_mm256_add_ps, _mm256_fmadd_ps, _mm256_setzero_ps};
    let (cw, rw) = w.as_chunks::<32>();
    let (cx, rx) = x.as_chunks::<32>();
    let mut s = [_mm256_setzero_ps(); 4];
    for (a, b) in cw.iter().zip(cx) {
        let (a, b) = (a.as_chunks::<8>().0, b.as_chunks::<8>().0);
        for k in 0..4 {
            // SAFETY: the caller's.
            s[k] = _mm256_fmadd_ps(unsafe { T::widen(&a[k]) }, lanes(&b[k]), s[k]);
        }
    }
    let sum = _mm256_add_ps(_mm256_add_ps(s[0], s[1]), _mm256_add_ps(s[2], s[3]));
    lane_sum(sum) + rw.iter().zip(rx).map(|(a, b)| a.to_f32() * b).sum::<f32>()
}

/// A dot product on AVX2 + FMA ([`dot_lanes`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn dot_avx2(a: &[f32], b: &[f32]) -> f32 {
    // SAFETY: this function's features are the kernel's.
    unsafe { dot_lanes(a, b) }
}

/// [`dot_avx2`] with half-precision weights.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,f16c")]
fn dot_half_avx2(w: &[u16], x: &[f32]) -> f32 {
    // SAFETY: this function's features are the kernel's.
    unsafe { dot_lanes(w, x) }
}

/// The dot products of a group of four weight rows packed by [`pack4`] (`p`, `x.len() / 16`
/// blocks of 64) with `x` (a multiple of 16 long): one sequential stream, each load of `x`
/// feeding four products, eight accumulators.
///
/// # Safety
/// The CPU has AVX2 and FMA (and F16C for `u16`).
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn dot_packed4<T: Lanes>(p: &[T], x: &[f32]) -> [f32; 4] {
    use std::arch::x86_64::{_mm256_add_ps, _mm256_fmadd_ps, _mm256_setzero_ps};
    let (blocks, _) = p.as_chunks::<64>();
    let (xs, _) = x.as_chunks::<16>();
    let mut s = [_mm256_setzero_ps(); 8];
    for (b, xb) in blocks.iter().zip(xs) {
        let (w, xb) = (b.as_chunks::<8>().0, xb.as_chunks::<8>().0);
        let (x0, x1) = (lanes(&xb[0]), lanes(&xb[1]));
        for q in 0..4 {
            // SAFETY: the caller's.
            let (w0, w1) = unsafe { (T::widen(&w[2 * q]), T::widen(&w[2 * q + 1])) };
            s[2 * q] = _mm256_fmadd_ps(w0, x0, s[2 * q]);
            s[2 * q + 1] = _mm256_fmadd_ps(w1, x1, s[2 * q + 1]);
        }
    }
    std::array::from_fn(|q| lane_sum(_mm256_add_ps(s[2 * q], s[2 * q + 1])))
}

/// [`dot_packed4`] on AVX2 + FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn dot_packed4_avx2(p: &[f32], x: &[f32]) -> [f32; 4] {
    // SAFETY: this function's features are the kernel's.
    unsafe { dot_packed4(p, x) }
}

/// [`dot_packed4_avx2`] with half-precision weights.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,f16c")]
fn dot_packed4_half_avx2(p: &[u16], x: &[f32]) -> [f32; 4] {
    // SAFETY: this function's features are the kernel's.
    unsafe { dot_packed4(p, x) }
}

/// Whether this CPU converts half-precision floats in vector registers (F16C) beside AVX2 + FMA.
#[cfg(target_arch = "x86_64")]
static AVX2_FMA_F16C: std::sync::LazyLock<bool> =
    std::sync::LazyLock::new(|| *AVX2_FMA && std::arch::is_x86_feature_detected!("f16c"));

/// `w · x` with `w` in half precision (bits), widened to f32 as it is read, the products in f32.
fn dot_half(w: &[u16], x: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if *AVX2_FMA_F16C {
        // SAFETY: the CPU has AVX2, FMA and F16C (checked above).
        return unsafe { dot_half_avx2(w, x) };
    }
    dot_half_portable(w, x)
}

/// [`dot_half`] without vector conversions.
fn dot_half_portable(w: &[u16], x: &[f32]) -> f32 {
    let (cw, rw) = w.as_chunks::<16>();
    let (cx, rx) = x.as_chunks::<16>();
    let mut acc = [0.0f32; 16];
    for (a, b) in cw.iter().zip(cx) {
        for k in 0..16 {
            acc[k] += half::f16::from_bits(a[k]).to_f32() * b[k];
        }
    }
    let tail: f32 = rw
        .iter()
        .zip(rx)
        .map(|(a, b)| half::f16::from_bits(*a).to_f32() * b)
        .sum();
    acc.iter().sum::<f32>() + tail
}

/// Layer normalisation over the last dimension (biased variance, as burn's).
#[derive(Debug, Clone)]
struct HostNorm {
    gamma: Vec<f32>,
    beta: Vec<f32>,
}

impl HostNorm {
    fn new(n: &burn::nn::LayerNorm) -> Result<HostNorm> {
        let gamma = floats(n.gamma.val())?;
        let beta = match &n.beta {
            Some(b) => floats(b.val())?,
            None => vec![0.0; gamma.len()],
        };
        Ok(HostNorm { gamma, beta })
    }

    /// `x ← norm(x + r)` row by row.
    fn add_norm(&self, x: &mut [f32], r: &[f32]) {
        let d = self.gamma.len();
        for (row, res) in x.chunks_exact_mut(d).zip(r.chunks_exact(d)) {
            for (a, b) in row.iter_mut().zip(res) {
                *a += b;
            }
            let mean = row.iter().sum::<f32>() / d as f32;
            let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / d as f32;
            let inv = 1.0 / (var + LAYER_NORM_EPS).sqrt();
            for ((v, g), b) in row.iter_mut().zip(&self.gamma).zip(&self.beta) {
                *v = (*v - mean) * inv * g + b;
            }
        }
    }
}

/// One decoder layer's weights.
#[derive(Debug, Clone)]
struct HostLayer {
    /// Self-attention query, key and value, side by side (`[3d][d]`).
    self_qkv: HostLinear,
    self_out: HostLinear,
    cross_q: HostLinear,
    cross_out: HostLinear,
    ff_inner: HostLinear,
    ff_outer: HostLinear,
    norm_1: HostNorm,
    norm_2: HostNorm,
    norm_3: HostNorm,
}

/// The decoder of an [`Aft`] with what its steps need besides the memory: the input
/// embeddings, the time encoding, the output head and the standardisations.
#[derive(Debug, Clone)]
pub struct HostDecoder {
    /// Whether each step is fed the previous pose (decoded a step at a time) or not (one pass).
    feedback: bool,
    d: usize,
    heads: usize,
    layers: Vec<HostLayer>,
    target_embed: HostLinear,
    prior_embed: Option<HostLinear>,
    output: HostLinear,
    /// The positional table `[positions][d]`, absent without time encoding.
    pe: Option<Vec<f32>>,
    target_mean: Vec<f32>,
    target_std: Vec<f32>,
    residual_mean: Vec<f32>,
    residual_std: Vec<f32>,
}

/// Whether this module computes a decoder layer as burn does.
fn supported(layer: &TransformerDecoderLayer) -> bool {
    !layer.norm_first
        && matches!(layer.pwff.activation, Activation::Relu(_))
        && !layer.self_attn.quiet_softmax
        && !layer.cross_attn.quiet_softmax
}

impl HostDecoder {
    /// The host copy of `model`'s decoder, or `None` where burn decodes it: layers this module
    /// does not compute as burn does.
    pub fn new(model: &Aft) -> Result<Option<HostDecoder>> {
        if !model.decoder.layers.iter().all(supported) {
            return Ok(None);
        }
        let layers = model
            .decoder
            .layers
            .iter()
            .map(|l| {
                let (sa, ca) = (&l.self_attn, &l.cross_attn);
                Ok(HostLayer {
                    self_qkv: HostLinear::stack(&[
                        HostLinear::new(&sa.query)?,
                        HostLinear::new(&sa.key)?,
                        HostLinear::new(&sa.value)?,
                    ]),
                    self_out: HostLinear::new(&sa.output)?,
                    cross_q: HostLinear::new(&ca.query)?,
                    cross_out: HostLinear::new(&ca.output)?,
                    ff_inner: HostLinear::new(&l.pwff.linear_inner)?,
                    ff_outer: HostLinear::new(&l.pwff.linear_outer)?,
                    norm_1: HostNorm::new(&l.norm_1)?,
                    norm_2: HostNorm::new(&l.norm_2)?,
                    norm_3: HostNorm::new(&l.norm_3)?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let heads = model
            .decoder
            .layers
            .first()
            .map_or(1, |l| l.self_attn.n_heads);
        Ok(Some(HostDecoder {
            feedback: model.feedback() == Feedback::Outputs,
            d: model.decoder.d_model,
            heads,
            layers,
            target_embed: HostLinear::new(&model.target_embed)?,
            prior_embed: model
                .prior_embed
                .as_ref()
                .map(HostLinear::new)
                .transpose()?,
            output: HostLinear::new(&model.output)?,
            pe: match model.time_encoding() {
                TimeEncoding::None => None,
                _ => Some(floats(model.pe.clone())?),
            },
            target_mean: floats(model.target_mean.clone())?,
            target_std: floats(model.target_std.clone())?,
            residual_mean: floats(model.residual_mean.clone())?,
            residual_std: floats(model.residual_std.clone())?,
        }))
    }

    /// The decoder layers' weights also kept in IEEE half precision (11 significant bits, a
    /// relative rounding of at most 2⁻¹¹), read by the products of fewer than
    /// [`GEMM_MIN_ROWS`] rows: the autoregressive steps, which are bound by reading every
    /// weight once per step (58.7 MB at paper size in f32, 29.4 MB in half precision).
    /// Activations, accumulations and the one pass stay in f32. The poses then differ from
    /// burn's by the weights' rounding (`tests/host.rs`: up to 8e-4 on outputs up to 1.03), so
    /// it is a choice (`aftvo fuse --half-weights`), not the default.
    pub fn with_half_step_weights(mut self) -> HostDecoder {
        for l in &mut self.layers {
            for lin in [
                &mut l.self_qkv,
                &mut l.self_out,
                &mut l.cross_q,
                &mut l.cross_out,
                &mut l.ff_inner,
                &mut l.ff_outer,
            ] {
                lin.make_half();
            }
        }
        self
    }

    /// Whether the steps read half-precision weights ([`HostDecoder::with_half_step_weights`]).
    pub fn half_step_weights(&self) -> bool {
        self.layers.iter().any(|l| l.ff_inner.half.is_some())
    }

    /// [`HostDecoder::new`] where the model runs on burn's CPU backend (`flex`), `None` on
    /// other devices (a GPU decodes its own steps; LibTorch is kept as PyTorch's kernels).
    pub fn for_device(model: &Aft, device: &Device) -> Result<Option<HostDecoder>> {
        if *device != Device::flex() {
            return Ok(None);
        }
        HostDecoder::new(model)
    }

    /// Decoding of every window of `batch` as [`Aft::decode`]: autoregressively from its own
    /// outputs (`feedback = "outputs"`, a step at a time) or every step in one pass (`"none"`):
    /// the relative poses `[B, U, 6]`, flattened. `model` is the model this decoder was copied
    /// from (its encoder and the cross-attention's projections of the memory run in burn).
    pub fn decode(&self, model: &Aft, batch: &Batch) -> Result<Vec<f32>> {
        let d = self.d;
        let memory = model.encode(batch);
        let [b, n, _] = memory.dims();
        let [_, u] = batch.query_pos.dims();
        // The cross-attention's keys and values of the memory, every layer: `[L][2][B, N, d]`.
        let kv: Vec<Tensor<3>> = model
            .decoder
            .layers
            .iter()
            .flat_map(|l| {
                [
                    l.cross_attn.key.forward(memory.clone()),
                    l.cross_attn.value.forward(memory.clone()),
                ]
            })
            .collect();
        let kv = floats(Tensor::cat(kv, 0))?;
        let pad = bools(batch.token_pad.clone())?;
        let pos = ints(batch.query_pos.clone())?;
        let prior = floats(batch.prior.clone())?;
        // Per layer and window, the memory's unpadded keys and values, `[tokens][d]`.
        let block = b * n * d;
        let memory_kv: Vec<Vec<KeysValues>> = (0..self.layers.len())
            .map(|l| {
                (0..b)
                    .map(|w| {
                        let mut kv_w = KeysValues::default();
                        for t in (0..n).filter(|&t| !pad[w * n + t]) {
                            let at = (w * n + t) * d;
                            kv_w.keys
                                .extend_from_slice(&kv[2 * l * block + at..2 * l * block + at + d]);
                            kv_w.values.extend_from_slice(
                                &kv[(2 * l + 1) * block + at..(2 * l + 1) * block + at + d],
                            );
                        }
                        kv_w
                    })
                    .collect()
            })
            .collect();
        let mut state = State {
            memory: memory_kv,
            steps: vec![vec![KeysValues::default(); b]; self.layers.len()],
            windows: b,
            // burn's one pass masks the padded steps as keys (its decoding loop does not).
            step_pad: if self.feedback {
                None
            } else {
                Some(bools(batch.query_pad.clone())?)
            },
        };
        let inputs = Inputs {
            pos: &pos,
            prior: &prior,
            u,
        };
        if !self.feedback {
            // Every step at once: nothing is fed back. The rows are `[B][U]`, as the output.
            let x = self.embed(&inputs, 0..u, None, b)?;
            return Ok(self.run(x, u, &mut state, &inputs, 0..u));
        }
        let mut out = vec![0.0f32; b * u * 6];
        let mut previous = vec![0.0f32; b * 6];
        for step in 0..u {
            let x = self.embed(&inputs, step..step + 1, Some(&previous), b)?;
            let y = self.run(x, 1, &mut state, &inputs, step..step + 1);
            for w in 0..b {
                out[(w * u + step) * 6..(w * u + step + 1) * 6]
                    .copy_from_slice(&y[w * 6..(w + 1) * 6]);
            }
            previous = y;
        }
        Ok(out)
    }

    /// The decoder's input rows of `steps` of every window (`[B × steps][d]`): the previous
    /// poses (`fed`, one per window, with feedback), each step's prior and its query's time.
    fn embed(
        &self,
        inputs: &Inputs,
        steps: std::ops::Range<usize>,
        fed: Option<&[f32]>,
        b: usize,
    ) -> Result<Vec<f32>> {
        let (d, r, u) = (self.d, steps.len(), inputs.u);
        let standardise = |x: f32, k: usize| (x - self.target_mean[k]) / self.target_std[k];
        debug_assert!(
            fed.is_none() || r == 1,
            "poses are fed back a step at a time"
        );
        let mut x = match fed {
            Some(previous) => {
                let z: Vec<f32> = previous
                    .chunks_exact(6)
                    .flat_map(|p| (0..6).map(|k| standardise(p[k], k)))
                    .collect();
                self.target_embed.apply(&z, b)
            }
            // burn's embedding without feedback is zeros (not the embedding of a zero pose).
            None => vec![0.0f32; b * r * d],
        };
        if let Some(embed) = &self.prior_embed {
            let mut p = vec![0.0f32; b * r * 12];
            for w in 0..b {
                for (i, s) in steps.clone().enumerate() {
                    let src = &inputs.prior[(w * u + s) * 12..(w * u + s + 1) * 12];
                    let dst = &mut p[(w * r + i) * 12..(w * r + i + 1) * 12];
                    for k in 0..6 {
                        dst[k] = standardise(src[k], k);
                        dst[6 + k] = src[6 + k];
                    }
                }
            }
            for (a, e) in x.iter_mut().zip(embed.apply(&p, b * r)) {
                *a += e;
            }
        }
        if let Some(pe) = &self.pe {
            for w in 0..b {
                for (i, s) in steps.clone().enumerate() {
                    let q = inputs.pos[w * u + s];
                    let at = usize::try_from(q).unwrap_or(usize::MAX);
                    let row = pe.get(at * d..(at + 1) * d).ok_or_else(|| {
                        crate::NnError::Device(format!(
                            "query position {q} beyond the positional table's {} rows",
                            pe.len() / d
                        ))
                    })?;
                    let dst = &mut x[(w * r + i) * d..(w * r + i + 1) * d];
                    for (a, e) in dst.iter_mut().zip(row) {
                        *a += e;
                    }
                }
            }
        }
        Ok(x)
    }

    /// Runs the decoder layers and the output head on `r` new rows per window (`x`, `[B × r][d]`,
    /// the steps `steps`), each attending to its window's earlier steps and itself: the poses
    /// `[B × r][6]`.
    fn run(
        &self,
        mut x: Vec<f32>,
        r: usize,
        state: &mut State,
        inputs: &Inputs,
        steps: std::ops::Range<usize>,
    ) -> Vec<f32> {
        let (d, heads, b) = (self.d, self.heads, state.windows);
        let scale = 1.0 / ((d / heads) as f32).sqrt();
        let rows = b * r;
        let mut ctx = vec![0.0f32; rows * d];
        for (l, layer) in self.layers.iter().enumerate() {
            // Self-attention over the window's steps so far (causal by construction).
            let qkv = layer.self_qkv.apply(&x, rows);
            for w in 0..b {
                let cache = &mut state.steps[l][w];
                let before = cache.keys.len() / d;
                for i in 0..r {
                    let row = &qkv[(w * r + i) * 3 * d..(w * r + i + 1) * 3 * d];
                    cache.keys.extend_from_slice(&row[d..2 * d]);
                    cache.values.extend_from_slice(&row[2 * d..]);
                }
                for i in 0..r {
                    let seen = before + i + 1;
                    let q = &qkv[(w * r + i) * 3 * d..(w * r + i) * 3 * d + d];
                    let out = &mut ctx[(w * r + i) * d..(w * r + i + 1) * d];
                    let masked = state
                        .step_pad
                        .as_ref()
                        .map(|p| &p[w * inputs.u..w * inputs.u + seen])
                        .filter(|m| m.iter().any(|&x| x));
                    match masked {
                        None => attend(
                            q,
                            &cache.keys[..seen * d],
                            &cache.values[..seen * d],
                            heads,
                            scale,
                            out,
                        ),
                        Some(m) => {
                            let (mut k, mut v) = (Vec::new(), Vec::new());
                            for j in (0..seen).filter(|&j| !m[j]) {
                                k.extend_from_slice(&cache.keys[j * d..(j + 1) * d]);
                                v.extend_from_slice(&cache.values[j * d..(j + 1) * d]);
                            }
                            attend(q, &k, &v, heads, scale, out);
                        }
                    }
                }
            }
            let o = layer.self_out.apply(&ctx, rows);
            layer.norm_1.add_norm(&mut x, &o);
            // Cross-attention to the window's memory.
            let q = layer.cross_q.apply(&x, rows);
            for w in 0..b {
                let mem = &state.memory[l][w];
                for i in 0..r {
                    let at = (w * r + i) * d;
                    attend(
                        &q[at..at + d],
                        &mem.keys,
                        &mem.values,
                        heads,
                        scale,
                        &mut ctx[at..at + d],
                    );
                }
            }
            let o = layer.cross_out.apply(&ctx, rows);
            layer.norm_2.add_norm(&mut x, &o);
            // Feed-forward.
            let mut h = layer.ff_inner.apply(&x, rows);
            for v in &mut h {
                *v = v.max(0.0);
            }
            let f = layer.ff_outer.apply(&h, rows);
            layer.norm_3.add_norm(&mut x, &f);
        }
        let mut y = self.output.apply(&x, rows);
        let u = inputs.u;
        for w in 0..b {
            for (i, s) in steps.clone().enumerate() {
                let src = &inputs.prior[(w * u + s) * 12..(w * u + s) * 12 + 6];
                for k in 0..6 {
                    let v = &mut y[(w * r + i) * 6 + k];
                    *v = if self.prior_embed.is_some() {
                        src[k] + *v * self.residual_std[k] + self.residual_mean[k]
                    } else {
                        *v * self.target_std[k] + self.target_mean[k]
                    };
                }
            }
        }
        y
    }
}

/// Keys and values of one window in one layer, `[len][d]` each.
#[derive(Debug, Clone, Default)]
struct KeysValues {
    keys: Vec<f32>,
    values: Vec<f32>,
}

/// A decoding's state: per layer and window, the memory's keys and values and the steps' so far.
struct State {
    memory: Vec<Vec<KeysValues>>,
    steps: Vec<Vec<KeysValues>>,
    windows: usize,
    /// Padded steps `[B][U]`, masked as keys (one pass only).
    step_pad: Option<Vec<bool>>,
}

/// A batch's per-step inputs on the host: query positions `[B][U]`, priors `[B][U][12]`.
struct Inputs<'a> {
    pos: &'a [i64],
    prior: &'a [f32],
    u: usize,
}

/// Scaled dot-product attention of one query row over `keys`/`values` (`[len][d]`), head by
/// head, into `ctx` (`d`).
fn attend(q: &[f32], keys: &[f32], values: &[f32], heads: usize, scale: f32, ctx: &mut [f32]) {
    let d = q.len();
    let dk = d / heads;
    let len = keys.len() / d;
    let mut w = vec![0.0f32; len];
    for h in 0..heads {
        let qh = &q[h * dk..(h + 1) * dk];
        for (t, s) in w.iter_mut().enumerate() {
            *s = dot(qh, &keys[t * d + h * dk..t * d + (h + 1) * dk]) * scale;
        }
        let max = w.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let mut sum = 0.0f32;
        for s in &mut w {
            *s = (*s - max).exp();
            sum += *s;
        }
        let c = &mut ctx[h * dk..(h + 1) * dk];
        c.fill(0.0);
        for (t, s) in w.iter().enumerate() {
            let p = s / sum;
            for (a, v) in c
                .iter_mut()
                .zip(&values[t * d + h * dk..t * d + (h + 1) * dk])
            {
                *a += p * v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A layer from its transposed weights `[out][in]`.
    fn transposed(w: Vec<f32>, b: Vec<f32>, inp: usize, out: usize) -> HostLinear {
        let w_in_out = (0..inp * out)
            .map(|k| w[(k % out) * inp + k / out])
            .collect();
        HostLinear {
            w,
            w_in_out,
            b,
            inp,
            out,
            half: None,
            packed: Packed::F32(Vec::new()),
        }
        .repacked()
    }

    #[test]
    fn dot_products_agree_with_a_double_precision_sum_at_every_length() {
        let mut rng = aftvo_core::rng::Rng::new(9);
        for n in (0..80).chain([511, 512, 513, 2048]) {
            let a: Vec<f32> = (0..n).map(|_| rng.normal() as f32).collect();
            let b: Vec<f32> = (0..n).map(|_| rng.normal() as f32).collect();
            let exact: f64 = a.iter().zip(&b).map(|(x, y)| *x as f64 * *y as f64).sum();
            let tol = 1e-5 * (n as f64).max(1.0);
            assert!(
                (dot_portable(&a, &b) as f64 - exact).abs() < tol,
                "portable, n = {n}"
            );
            assert!(
                (dot(&a, &b) as f64 - exact).abs() < tol,
                "dispatched, n = {n}"
            );
            #[cfg(target_arch = "x86_64")]
            if *AVX2_FMA {
                // SAFETY: the CPU has AVX2 and FMA.
                let v = unsafe { dot_avx2(&a, &b) };
                assert!((v as f64 - exact).abs() < tol, "avx2, n = {n}");
            }
        }
    }

    #[test]
    fn half_precision_dot_products_are_the_products_of_the_rounded_weights() {
        let mut rng = aftvo_core::rng::Rng::new(11);
        for n in (0..80).chain([511, 512, 513, 2048]) {
            let w: Vec<u16> = (0..n)
                .map(|_| half::f16::from_f64(rng.normal() * 0.1).to_bits())
                .collect();
            let x: Vec<f32> = (0..n).map(|_| rng.normal() as f32).collect();
            let exact: f64 = w
                .iter()
                .zip(&x)
                .map(|(a, b)| half::f16::from_bits(*a).to_f64() * *b as f64)
                .sum();
            let tol = 1e-6 * (n as f64).max(1.0);
            let v = dot_half_portable(&w, &x);
            assert!((v as f64 - exact).abs() < tol, "portable, n = {n}");
            #[cfg(target_arch = "x86_64")]
            if *AVX2_FMA_F16C {
                // SAFETY: the CPU has AVX2, FMA and F16C.
                let v = unsafe { dot_half_avx2(&w, &x) };
                assert!((v as f64 - exact).abs() < tol, "f16c, n = {n}");
            }
            let v = dot_half(&w, &x);
            assert!((v as f64 - exact).abs() < tol, "dispatched, n = {n}");
        }
    }

    #[test]
    fn half_step_weights_round_each_weight_and_leave_many_rows_in_f32() {
        let mut rng = aftvo_core::rng::Rng::new(12);
        let (inp, out) = (64, 48);
        let lin = transposed(
            (0..inp * out).map(|_| rng.normal() as f32 * 0.1).collect(),
            (0..out).map(|_| rng.normal() as f32).collect(),
            inp,
            out,
        );
        let halved = lin.clone().with_half();
        let x: Vec<f32> = (0..GEMM_MIN_ROWS * inp)
            .map(|_| rng.normal() as f32)
            .collect();
        // One row: the rounded weights' product, not the f32 one.
        let y = halved.apply(&x[..inp], 1);
        let full = lin.apply(&x[..inp], 1);
        let mut moved = 0.0f32;
        for j in 0..out {
            let e: f64 = lin.b[j] as f64
                + (0..inp)
                    .map(|i| {
                        let w = half::f16::from_f32(lin.w[j * inp + i]).to_f64();
                        w * x[i] as f64
                    })
                    .sum::<f64>();
            assert!((y[j] as f64 - e).abs() < 1e-4, "out {j}: {} vs {e}", y[j]);
            moved = moved.max((y[j] - full[j]).abs());
        }
        assert!(moved > 0.0, "the rounding changed nothing");
        // Many rows: gemm on the f32 weights, as without the copy.
        assert_eq!(
            halved.apply(&x, GEMM_MIN_ROWS),
            lin.apply(&x, GEMM_MIN_ROWS)
        );
    }

    #[test]
    fn four_weight_rows_at_a_time_are_each_rows_dot() {
        let mut rng = aftvo_core::rng::Rng::new(5);
        for n in [16, 37, 512, 5, 100, 2048] {
            let lin = transposed(
                (0..4 * n).map(|_| rng.normal() as f32).collect(),
                vec![0.0; 4],
                n,
                4,
            )
            .with_half();
            let x: Vec<f32> = (0..n).map(|_| rng.normal() as f32).collect();
            let half_bits = lin.half.clone().unwrap_or_default();
            let f32_lin = lin.clone().without_half();
            let rounded: Vec<f32> = half_bits
                .iter()
                .map(|&b| half::f16::from_bits(b).to_f32())
                .collect();
            // The dispatched product (the vector kernels on this CPU) and the fallback of CPUs
            // without them.
            for (name, v, w) in [
                ("f32", f32_lin.dots4(0, &x), lin.w.clone()),
                ("f32 portable", f32_lin.dots4_portable(0, &x), lin.w.clone()),
                ("half", lin.dots4(0, &x), rounded.clone()),
                ("half portable", lin.dots4_portable(0, &x), rounded.clone()),
            ] {
                for (q, v) in v.iter().enumerate() {
                    let e: f64 = (0..n).map(|k| w[q * n + k] as f64 * x[k] as f64).sum();
                    assert!(
                        (*v as f64 - e).abs() < 1e-4,
                        "{name} n {n} row {q}: {v} vs {e}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_split_product_equals_the_unsplit_one() {
        let mut rng = aftvo_core::rng::Rng::new(4);
        // 3 rows × 100 inputs × 700 outputs: above the parallel threshold, uneven chunks.
        let (inp, out, rows) = (100, 700, 3);
        let lin = transposed(
            (0..inp * out).map(|_| rng.normal() as f32).collect(),
            (0..out).map(|_| rng.normal() as f32).collect(),
            inp,
            out,
        );
        assert!(rows * inp * out >= PARALLEL_MIN);
        let x: Vec<f32> = (0..rows * inp).map(|_| rng.normal() as f32).collect();
        let y = lin.apply(&x, rows);
        agrees_with_double_precision(&lin, &x, rows, &y);
    }

    fn agrees_with_double_precision(lin: &HostLinear, x: &[f32], rows: usize, y: &[f32]) {
        let (inp, out) = (lin.inp, lin.out);
        assert_eq!(y.len(), rows * out);
        for r in 0..rows {
            for j in 0..out {
                let e: f64 = lin.b[j] as f64
                    + (0..inp)
                        .map(|i| x[r * inp + i] as f64 * lin.w[j * inp + i] as f64)
                        .sum::<f64>();
                assert!((y[r * out + j] as f64 - e).abs() < 1e-3, "row {r} out {j}");
            }
        }
    }

    #[test]
    fn products_of_many_rows_through_gemm_are_the_product() {
        let mut rng = aftvo_core::rng::Rng::new(5);
        // Serial and split across threads, uneven shapes, and the row count at the switch.
        for (inp, out, rows) in [(7, 5, GEMM_MIN_ROWS), (100, 700, 21), (33, 129, 9)] {
            let lin = transposed(
                (0..inp * out).map(|_| rng.normal() as f32).collect(),
                (0..out).map(|_| rng.normal() as f32).collect(),
                inp,
                out,
            );
            let x: Vec<f32> = (0..rows * inp).map(|_| rng.normal() as f32).collect();
            let y = lin.apply(&x, rows);
            agrees_with_double_precision(&lin, &x, rows, &y);
            // The dot-product path gives the same rows (within rounding).
            let dots: Vec<f32> = (0..rows)
                .flat_map(|r| lin.apply(&x[r * inp..(r + 1) * inp], 1))
                .collect();
            for (a, b) in y.iter().zip(&dots) {
                assert!((a - b).abs() < 1e-4 * b.abs().max(1.0), "{a} against {b}");
            }
        }
    }
}
