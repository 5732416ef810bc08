//! The AFT's decoder run on the CPU without burn's per-operation machinery. Each step of the
//! paper's autoregressive decoder multiplies one new row per window by every decoder weight
//! (58.7 MB at paper size): matrix–vector products that burn's `flex` backend runs on one core
//! (below its parallel threshold) and surrounds with the cache's concatenations, the masks and
//! the re-embedding of the whole prefix. Here the weights are copied once, transposed so that
//! each output is one contiguous dot product, and every product is split across rayon's pool;
//! the self-attention keeps its keys and values per window, and the cross-attention's keys and
//! values of the memory are computed once per window, every layer's in one product. The
//! encoder's layers run here too ([`HostDecoder::memory`]; the tokens' embedding stays in burn),
//! on the unpadded tokens only, over the same panels: 0.85–0.90 of burn's encoder's time at
//! paper size. A decoder without feedback runs all its steps in one such pass (causal, the padded
//! steps masked as burn's one pass masks them); its cross-attention multiplies the queries by
//! the key and value weights instead of projecting the memory, where that is the smaller
//! product ([`HostDecoder::reassociates`]).
//!
//! Products of one row (a step of one window) are dot products over the weights packed in
//! groups of four outputs, one sequential stream per group ([`pack4`]), on AVX2 + FMA where the
//! CPU has them (detected at run time; the portable build targets baseline x86-64), with a
//! portable fallback; one window's steps split them on a [`Team`] of two threads that spin
//! between products instead of sleeping in rayon's pool. Products of 2 to 383 rows (the one pass's `B × U`, the steps of several
//! windows, a window's tokens in the encoder) run on AVX2 + FMA over the weights packed once in
//! panels of 16 outputs ([`panels16`], [`panel_rows_avx2`]: a `gemm` micro-kernel without
//! `gemm`'s packing of the weights at every call, which cost as much as the product at 20
//! rows); from 384 rows ([`GEMM_MIN_ROWS`]), and without AVX2 from 64, one `gemm` call, burn's
//! own kernel, on the weights in burn's order.
//! The paper's autoregressive steps can be decoded as a fixed point
//! ([`HostDecoder::with_fixed_point`]): passes over every undecided step of a window at once,
//! each fed the previous pass's poses, so that the weights are read once per pass instead of
//! once per step; the decided poses are the sequential decoding's within float rounding, and a
//! fixed point that converges too slowly hands its remaining steps to the decoding a step at a
//! time.
//! [`HostDecoder::with_step_weights`] keeps the steps' weights in half precision, in 16-bit or
//! in 8-bit integers as well (`aftvo fuse --half-weights`, `--int16-weights`, `--int8-weights`):
//! a half or a quarter of the bytes per step, poses within the weights' rounding of burn's.
//!
//! The same arithmetic as [`crate::Aft::encode`] and [`crate::Aft::decode`] (post-norm layers,
//! ReLU, softmax attention with the memory's padding masked), in another summation order: the
//! tests hold the two within float rounding (`tests/host.rs`). A model whose decoder this does
//! not compute as burn does (norm first, another activation, quiet softmax) gets `None` from
//! [`HostDecoder::new`] and is decoded by burn; such an encoder is left to burn
//! ([`HostDecoder::encodes`]).

use crate::batch::Batch;
use crate::config::{Feedback, TimeEncoding};
use crate::error::Result;
use crate::model::Aft;
use crate::reference::{bools, floats, ints};
use burn::nn::Linear;
use burn::nn::activation::Activation;
use burn::nn::transformer::{TransformerDecoderLayer, TransformerEncoderLayer};
use burn::tensor::Device;
use rayon::prelude::*;

/// The fixed point's tolerance (`aftvo fuse --fixed-point`, [`HostDecoder::with_fixed_point`]),
/// in standard deviations of each pose component. At paper size (untrained weights, one window
/// of 20 steps; a probe, stop 40) 1e-4 took 5 passes and moved the poses by 3.7e-6 from the
/// steps one at a time (outputs up to 2; those are 1.5e-6 from burn's); 1e-5 also 5 passes,
/// 1e-3 4 passes and 2.8e-5; 1e-6 is below the passes' rounding (a product of many rows sums in
/// another order than one row's) and did not converge.
pub const FIXED_POINT_TOL: f32 = 1e-4;

/// A fixed point whose remaining steps would take more than `1 / PASSES_PER_STEP` passes each
/// (predicted from the rate its largest residual fell at in its last pass) decodes them a step
/// at a time: a pass of 20 rows costs about two steps at paper size (6 against 2.8 ms, stop 40),
/// and a pass of fewer rows less.
const PASSES_PER_STEP: f32 = 3.0;

/// burn's layer-norm epsilon (`TransformerDecoderConfig::layer_norm_eps`, 1e-5), which the
/// model keeps at its default (its `LayerNorm` does not expose it).
const LAYER_NORM_EPS: f32 = 1e-5;

/// Products smaller than this (multiply-adds) run on the calling thread: splitting them costs
/// more than it saves.
const PARALLEL_MIN: usize = 1 << 16;

/// Element-wise passes over at least this many values (a layer norm, gathering a product's rows
/// from its panels, ReLU) run across rayon's pool: a window's encoder rows (138 × 512) do, the
/// one pass's 20 decoder rows do not.
const ROWS_PARALLEL_MIN: usize = 1 << 15;

/// Products of at least this many rows run as `gemm`'s blocked matrix product (burn's kernel,
/// which packs the weights at every call); from [`PANEL_MIN_ROWS`] (the one pass's `B × U`
/// rows, a window's 138 tokens in the encoder) on AVX2 + FMA as [`panel_rows_avx2`] over the
/// weights packed once in panels of 16 outputs; one row (an autoregressive step of one window)
/// as dot products ([`HostLinear::dots4`]). Measured on the encoder's 16 products of a paper-size
/// window (cold weights, 50 MB, two AVX2 cores, 2026-12-22): the panels against `gemm` split by
/// its own rayon threads (as burn calls it) at 64 rows 137 against 72 GFLOP/s, at 138 rows 155
/// against 138, at 276 rows 162–165 against 151–154, at 552 rows 161–170 against 173–175.
const GEMM_MIN_ROWS: usize = 384;

/// Products of at least this many rows that do not read the panels (without AVX2, a layer
/// without panels) run as one `gemm` product, not as dot products.
const DOTS_MAX_ROWS: usize = 64;

/// Products of at least this many rows (and fewer than [`GEMM_MIN_ROWS`]) read the panels.
const PANEL_MIN_ROWS: usize = 2;

/// Products of fewer rows than this read the reduced-precision weights where a layer has them
/// ([`HostDecoder::with_step_weights`]): the autoregressive steps of up to 7 windows.
const REDUCED_MAX_ROWS: usize = 8;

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
    /// `w` in fewer bits, read instead of `w` by the products of few rows
    /// ([`HostDecoder::with_step_weights`]).
    reduced: Option<Reduced>,
    /// The weights the products of few rows read, in groups of four outputs ([`pack4`]):
    /// `w` or, with `reduced`, its half-precision bits or 8-bit integers.
    packed: Packed,
    /// `w_in_out` in panels of 16 outputs ([`panels16`]), read by the products of
    /// [`PANEL_MIN_ROWS`] to [`GEMM_MIN_ROWS`] rows.
    panels: Vec<f32>,
    /// The weights by input, `[in][out]`, in the step weights' kind, where the products of one
    /// row skip the rows of its zero inputs ([`HostLinear::apply_sparse`]; the feed-forward's
    /// second layer, after the ReLU).
    input_rows: Option<InputRows>,
}

/// [`HostLinear::input_rows`].
#[derive(Debug, Clone)]
enum InputRows {
    /// The layer's own `w_in_out`.
    F32,
    /// `w_in_out` in IEEE half precision (bits).
    Half(Vec<u16>),
    /// `w_in_out` as the 8-bit integers of [`Reduced::Int8`] (whose scales are the outputs').
    Int8(Vec<i8>),
    /// `w_in_out` as the 16-bit integers of [`Reduced::Int16`] (whose scales are the outputs').
    Int16(Vec<i16>),
}

/// [`HostLinear::apply_sparse`] reads the rows of the nonzero inputs only up to this share of
/// them nonzero (above it, the dense products' packed stream is as fast).
const SPARSE_MAX_DENSITY: f32 = 0.9;

/// Weights `[inp][out]` rearranged in panels of 16 outputs, `[⌈out / 16⌉][inp][16]`, the last
/// panel's missing outputs zero: one panel is one sequential stream of `inp × 16` values.
fn panels16(w: &[f32], inp: usize, out: usize) -> Vec<f32> {
    let count = out.div_ceil(16);
    let mut p = vec![0.0f32; count * inp * 16];
    for (c, panel) in p.chunks_exact_mut(inp * 16).enumerate() {
        let width = 16.min(out - 16 * c);
        for (k, dst) in panel.chunks_exact_mut(16).enumerate() {
            dst[..width].copy_from_slice(&w[k * out + 16 * c..k * out + 16 * c + width]);
        }
    }
    p
}

/// [`HostLinear::packed`].
#[derive(Debug, Clone)]
enum Packed {
    F32(Vec<f32>),
    Half(Vec<u16>),
    /// [`Reduced::Int8`]'s integers (its scales are the rows').
    Int8(Vec<i8>),
    /// [`Reduced::Int16`]'s integers (its scales are the rows').
    Int16(Vec<i16>),
}

/// A layer's weights `[out][in]` in fewer bits ([`HostLinear::reduced`]).
#[derive(Debug, Clone)]
enum Reduced {
    /// IEEE half precision (bits).
    Half(Vec<u16>),
    /// Symmetric 8-bit integers per output: `w[j][k] ≈ scale[j] · q[j][k]`, `scale[j]` the
    /// row's largest magnitude over 127, `q` rounded to the nearest integer.
    Int8 { q: Vec<i8>, scale: Vec<f32> },
    /// Symmetric 16-bit integers per output, as [`Reduced::Int8`] with 32767 for 127.
    Int16 { q: Vec<i16>, scale: Vec<f32> },
}

impl Reduced {
    /// Weight `k` of the rows `[out][in]` as f32, without the row's scale.
    #[inline]
    fn unscaled(&self, k: usize) -> f32 {
        match self {
            Reduced::Half(h) => half::f16::from_bits(h[k]).to_f32(),
            Reduced::Int8 { q, .. } => q[k] as f32,
            Reduced::Int16 { q, .. } => q[k] as f32,
        }
    }

    /// The factor of output `j`'s products (1 in half precision).
    #[inline]
    fn scale(&self, j: usize) -> f32 {
        match self {
            Reduced::Half(_) => 1.0,
            Reduced::Int8 { scale, .. } | Reduced::Int16 { scale, .. } => scale[j],
        }
    }
}

/// Which weights the decoder's autoregressive steps read ([`HostDecoder::with_step_weights`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StepWeights {
    /// The model's own (the default): the poses are burn's within float rounding.
    #[default]
    F32,
    /// IEEE half precision: half the bytes per step (`aftvo fuse --half-weights`).
    Half,
    /// 8-bit integers with a scale per output: a quarter of the bytes per step
    /// (`aftvo fuse --int8-weights`).
    Int8,
    /// 16-bit integers with a scale per output: half the bytes per step, as half precision,
    /// multiplied in integers with each row rounded to 16 bits ([`Int16Rows`]), a rounding of
    /// 2⁻¹⁶ of each row's and each output's largest magnitude (`aftvo fuse --int16-weights`).
    Int16,
}

/// Rows `[out][inp]` as symmetric 8-bit integers with one scale per row ([`Reduced::Int8`]).
fn quantise_rows(w: &[f32], inp: usize, out: usize) -> (Vec<i8>, Vec<f32>) {
    quantise_rows_to(w, inp, out, 127.0, |v| v as i8)
}

/// Rows `[out][inp]` as symmetric 16-bit integers with one scale per row ([`Reduced::Int16`]).
fn quantise_rows16(w: &[f32], inp: usize, out: usize) -> (Vec<i16>, Vec<f32>) {
    quantise_rows_to(w, inp, out, 32767.0, |v| v as i16)
}

/// Rows `[out][inp]` as symmetric integers of `top` levels a side with one scale per row, the
/// row's largest magnitude over `top`: each weight rounded to the nearest level (`to` casts a
/// rounded level, within ±`top`).
fn quantise_rows_to<T>(
    w: &[f32],
    inp: usize,
    out: usize,
    top: f32,
    to: impl Fn(f32) -> T,
) -> (Vec<T>, Vec<f32>) {
    let mut q = Vec::with_capacity(inp * out);
    let mut scale = Vec::with_capacity(out);
    for row in w.chunks_exact(inp.max(1)).take(out) {
        let largest = row.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let s = largest / top;
        scale.push(s);
        q.extend(row.iter().map(|v| {
            if s > 0.0 {
                to((v / s).round().clamp(-top, top))
            } else {
                to(0.0)
            }
        }));
    }
    (q, scale)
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

/// `m` (`[rows][cols]`, row-major) transposed: `[cols][rows]`.
fn transpose<T: Copy>(m: &[T], rows: usize, cols: usize) -> Vec<T> {
    debug_assert_eq!(m.len(), rows * cols);
    (0..rows * cols)
        .map(|k| m[(k % rows) * cols + k / rows])
        .collect()
}

impl HostLinear {
    fn new(l: &Linear) -> Result<HostLinear> {
        let [inp, out] = l.weight.val().dims();
        let w = floats(l.weight.val())?;
        let wt = transpose(&w, inp, out);
        let b = match &l.bias {
            Some(b) => floats(b.val())?,
            None => vec![0.0; out],
        };
        Ok(HostLinear {
            packed: Packed::F32(pack4(&wt, inp, out)),
            panels: panels16(&w, inp, out),
            w: wt,
            w_in_out: w,
            b,
            inp,
            out,
            reduced: None,
            input_rows: None,
        })
    }

    /// The layer for products of many rows only (the encoder's, the memory's projections):
    /// burn's weights and their panels, without the transposed and packed copies that the
    /// products of one row read ([`HostLinear::apply`] runs `gemm` on one row of it).
    fn for_rows(l: &Linear) -> Result<HostLinear> {
        HostLinear::for_rows_stacked(&[l])
    }

    /// [`HostLinear::for_rows`] of several layers of the same input as one (their outputs side
    /// by side, as [`HostLinear::stack`]), the panels built once, for the stacked weights.
    fn for_rows_stacked(ls: &[&Linear]) -> Result<HostLinear> {
        let parts = ls
            .iter()
            .map(|l| {
                let [inp, out] = l.weight.val().dims();
                let b = match &l.bias {
                    Some(b) => floats(b.val())?,
                    None => vec![0.0; out],
                };
                Ok(HostLinear {
                    w: Vec::new(),
                    w_in_out: floats(l.weight.val())?,
                    b,
                    inp,
                    out,
                    reduced: None,
                    input_rows: None,
                    packed: Packed::F32(Vec::new()),
                    panels: Vec::new(),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let s = match parts.len() {
            1 => parts.into_iter().next().expect("one part"),
            _ => HostLinear::stack(&parts),
        };
        Ok(HostLinear::from_in_out(s.w_in_out, s.b, s.inp, s.out))
    }

    /// [`HostLinear::for_rows`] from weights `[inp][out]` and a bias.
    fn from_in_out(w_in_out: Vec<f32>, b: Vec<f32>, inp: usize, out: usize) -> HostLinear {
        assert!(w_in_out.len() == inp * out && b.len() == out);
        HostLinear {
            w: Vec::new(),
            panels: panels16(&w_in_out, inp, out),
            w_in_out,
            b,
            inp,
            out,
            reduced: None,
            input_rows: None,
            packed: Packed::F32(Vec::new()),
        }
    }

    /// The same layer without its reduced-precision copy.
    #[cfg(test)]
    fn without_reduced(mut self) -> HostLinear {
        self.reduced = None;
        self.repacked()
    }

    /// The same layer with its weights by input for [`HostLinear::apply_sparse`] (in the kind
    /// [`HostLinear::make_reduced`] sets later).
    fn reading_input_rows(mut self) -> HostLinear {
        self.input_rows = Some(InputRows::F32);
        self
    }

    /// Keeps a copy of the weights in fewer bits for the products of few rows (none for
    /// [`StepWeights::F32`]), and of the weights by input where the layer has them.
    fn make_reduced(&mut self, kind: StepWeights) {
        let (inp, out) = (self.inp, self.out);
        match kind {
            StepWeights::F32 => {
                if self.reduced.take().is_some() {
                    self.packed = Packed::F32(pack4(&self.w, inp, out));
                }
            }
            StepWeights::Half => {
                let bits: Vec<u16> = self
                    .w
                    .iter()
                    .map(|&v| half::f16::from_f32(v).to_bits())
                    .collect();
                self.packed = Packed::Half(pack4(&bits, inp, out));
                self.reduced = Some(Reduced::Half(bits));
            }
            StepWeights::Int8 => {
                let (q, scale) = quantise_rows(&self.w, inp, out);
                self.packed = Packed::Int8(pack4(&q, inp, out));
                self.reduced = Some(Reduced::Int8 { q, scale });
            }
            StepWeights::Int16 => {
                let (q, scale) = quantise_rows16(&self.w, inp, out);
                self.packed = Packed::Int16(pack4(&q, inp, out));
                self.reduced = Some(Reduced::Int16 { q, scale });
            }
        }
        if self.input_rows.is_some() {
            // `[in][out]` from the rows `[out][in]` the dense products read.
            self.input_rows = Some(match &self.reduced {
                None => InputRows::F32,
                Some(Reduced::Half(h)) => InputRows::Half(transpose(h, out, inp)),
                Some(Reduced::Int8 { q, .. }) => InputRows::Int8(transpose(q, out, inp)),
                Some(Reduced::Int16 { q, .. }) => InputRows::Int16(transpose(q, out, inp)),
            });
        }
    }

    /// The same layer with a copy of its weights in fewer bits ([`HostLinear::make_reduced`]).
    #[cfg(test)]
    fn with_reduced(mut self, kind: StepWeights) -> HostLinear {
        self.make_reduced(kind);
        self
    }

    /// Several linear layers of the same input as one (their outputs side by side).
    fn stack(parts: &[HostLinear]) -> HostLinear {
        let inp = parts[0].inp;
        debug_assert!(parts.iter().all(|p| p.inp == inp));
        let mut stacked = HostLinear {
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
            reduced: None,
            input_rows: None,
            packed: Packed::F32(Vec::new()),
            panels: Vec::new(),
        };
        if stacked.w.is_empty() {
            stacked
        } else {
            stacked.panels = panels16(&stacked.w_in_out, inp, stacked.out);
            stacked.repacked()
        }
    }

    /// The same layer with its panels built from `w_in_out`.
    #[cfg(test)]
    fn with_panels(mut self) -> HostLinear {
        self.panels = panels16(&self.w_in_out, self.inp, self.out);
        self
    }

    /// [`HostLinear::packed`] rebuilt from `w` (f32).
    fn repacked(mut self) -> HostLinear {
        self.packed = Packed::F32(pack4(&self.w, self.inp, self.out));
        self
    }

    /// `y[r] = x[r] W + b` for the `rows` rows of `x` (`[rows][in]`), `y` `[rows][out]`: as
    /// one `gemm` product from [`GEMM_MIN_ROWS`] rows, from [`PANEL_MIN_ROWS`] over the panels
    /// on AVX2 + FMA (below [`REDUCED_MAX_ROWS`] rows, not where the layer has
    /// reduced-precision weights), else as dot products below [`DOTS_MAX_ROWS`] rows (`gemm`
    /// from there, and for a layer made [`HostLinear::for_rows`]); the last two split across
    /// rayon's pool.
    fn apply(&self, x: &[f32], rows: usize) -> Vec<f32> {
        assert_eq!(x.len(), rows * self.inp);
        #[cfg(target_arch = "x86_64")]
        if (PANEL_MIN_ROWS..GEMM_MIN_ROWS).contains(&rows)
            && !self.panels.is_empty()
            && *AVX2_FMA
            && !(self.reduced.is_some() && rows < REDUCED_MAX_ROWS)
        {
            return self.apply_panels(x, rows);
        }
        if rows >= DOTS_MAX_ROWS || self.w.is_empty() {
            return self.apply_gemm(x, rows);
        }
        // Outputs in chunks of ≥ 64 KB of weights (a multiple of four outputs: the chunks start
        // at groups of [`pack4`]), each chunk's results `[j][r]`; split across rayon's pool
        // above the threshold.
        let per = (16_384 / self.inp).max(8).next_multiple_of(4);
        let q16 = self.int16_rows(x, rows);
        let q16 = q16.as_ref();
        let fill = |(c, chunk): (usize, &mut [f32])| self.fill_chunk(c, chunk, x, q16, rows, per);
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

    /// [`HostLinear::apply`] on one row with `team`: each of its two threads computes half of
    /// the outputs (a multiple of four), as one chunk of [`HostLinear::fill_chunk`].
    fn apply_team(&self, x: &[f32], team: &Team) -> Vec<f32> {
        assert!(x.len() == self.inp && !self.w.is_empty());
        let half = self.out.div_ceil(2).next_multiple_of(4).min(self.out);
        let mut y = vec![0.0f32; self.out];
        let (first, second) = y.split_at_mut(half);
        let there = &Half(second.as_mut_ptr(), second.len());
        let q16 = self.int16_rows(x, 1);
        let q16 = q16.as_ref();
        team.both(|| self.fill_chunk(0, first, x, q16, 1, half), &|| {
            // SAFETY: `there` is `second`, borrowed mutably for this call only (`Half`).
            let second = unsafe { std::slice::from_raw_parts_mut(there.0, there.1) };
            self.fill_chunk(1, second, x, q16, 1, half);
        });
        y
    }

    /// The rows of `x` (`[rows][in]`) in 16-bit integers for the 8- or 16-bit weights' products
    /// ([`Int16Rows`]); `None` (the products widen the weights to f32 instead) where the weights
    /// are not integers, the CPU lacks AVX2, the layer has no whole block of 16 inputs or, with
    /// 8-bit weights, so many that their sums could overflow 32 bits (more than
    /// [`INT16_ROWS_MAX_INPUTS`]), or a row is not finite (so that a NaN reaches the outputs as
    /// it would in f32).
    fn int16_rows(&self, x: &[f32], rows: usize) -> Option<Int16Rows> {
        #[cfg(target_arch = "x86_64")]
        if *AVX2_FMA
            && self.inp >= 16
            && match self.packed {
                Packed::Int8(_) => self.inp <= INT16_ROWS_MAX_INPUTS,
                Packed::Int16(_) => true,
                _ => false,
            }
        {
            // SAFETY: the CPU has AVX2 (checked above).
            return unsafe { Int16Rows::new(x, rows, self.inp) };
        }
        let _ = (x, rows);
        None
    }

    /// Chunk `c` of a product's outputs (`per` outputs of `rows` rows, `[j][r]`): four weight
    /// rows at a time ([`HostLinear::dots4`]: one stream from memory, each load of `x` feeding
    /// four products); integer weights times the rows in 16 bits `q16` where it is given.
    fn fill_chunk(
        &self,
        c: usize,
        chunk: &mut [f32],
        x: &[f32],
        q16: Option<&Int16Rows>,
        rows: usize,
        per: usize,
    ) {
        let inp = self.inp;
        let j0 = c * per;
        let count = chunk.len() / rows;
        // The groups of four outputs in sets of one from each of the chunk's `S` parts, so that
        // `S` streams of weights far apart are read side by side ([`HostLinear::dots4n`]);
        // then the groups left over and the outputs past the last group.
        let groups = count / 4;
        // More streams where the weights are wider: the decoder's steps through a paper-size
        // model trained two epochs (the decoder alone, medians of 15, three runs, stop 42) in f32
        // 41.5–49.2 ms with one stream a thread, 37.5–44.5 with two, 37.5–44.8 with three,
        // 35.4–42.9 with four; in half precision 30.7–32.4, 28.7–31.4, 26.7–29.2 and 28.0–30.6;
        // in 8-bit integers 18.0–22.1, 18.2–21.9, 18.1–22.0 and 20.0–24.4 (their widening needs
        // registers that four groups' accumulators take). Integer weights times rows in 16 bits,
        // where there are such rows, run apart ([`HostLinear::fill_groups_int16`]).
        if !self.fill_groups_int16(j0, groups, x, q16, rows, chunk) {
            let mut put = |g: usize, r: usize, v: [f32; 4]| {
                for (q, v) in v.into_iter().enumerate() {
                    chunk[(g + q) * rows + r] = v;
                }
            };
            let done = match self.packed {
                Packed::F32(_) => self.fill_groups::<4>(j0, 0..groups, x, rows, &mut put),
                Packed::Half(_) => self.fill_groups::<3>(j0, 0..groups, x, rows, &mut put),
                Packed::Int8(_) | Packed::Int16(_) => {
                    self.fill_groups::<2>(j0, 0..groups, x, rows, &mut put)
                }
            };
            self.fill_groups::<1>(j0, done..groups, x, rows, &mut put);
        }
        for g in 4 * groups..count {
            for r in 0..rows {
                chunk[g * rows + r] = self.dot1(j0 + g, &x[r * inp..(r + 1) * inp]);
            }
        }
        for (q, out) in chunk.chunks_exact_mut(rows).enumerate() {
            for o in out.iter_mut() {
                *o += self.b[j0 + q];
            }
        }
    }

    /// The `groups` of four outputs from `j0` of the 8- or 16-bit weights times the 16-bit rows
    /// `q16` into `chunk` (`[j][r]`, before the biases): every group in one kernel call per row
    /// ([`groups_int_avx2`]), each output then finished as alone
    /// ([`HostLinear::finish`]). Whether it did (not without `q16`, which exists only for
    /// integer weights on AVX2).
    fn fill_groups_int16(
        &self,
        j0: usize,
        groups: usize,
        x: &[f32],
        q16: Option<&Int16Rows>,
        rows: usize,
        chunk: &mut [f32],
    ) -> bool {
        #[cfg(target_arch = "x86_64")]
        if let Some(q16) = q16 {
            let (inp, range) = (self.inp, j0 / 4..j0 / 4 + groups);
            // SAFETY (both): `Int16Rows` exist only on a CPU with AVX2 and FMA
            // ([`HostLinear::int16_rows`]).
            let kernel = |xq: &[i16], sums: &mut [f64]| match &self.packed {
                Packed::Int8(p) => unsafe {
                    groups_int_avx2::<i8, 3>(p, inp / 16, range.clone(), xq, sums)
                },
                Packed::Int16(p) => unsafe {
                    groups_int_avx2::<i16, 2>(p, inp / 16, range.clone(), xq, sums)
                },
                // Rows in 16 bits are made only for integer weights.
                _ => unreachable!("16-bit rows for weights that are not integers"),
            };
            let mut sums = vec![0.0f64; 4 * groups];
            for r in 0..rows {
                let (xq, xs) = q16.row(r);
                let xr = &x[r * inp..(r + 1) * inp];
                kernel(xq, &mut sums);
                for (k, &v) in sums.iter().enumerate() {
                    chunk[k * rows + r] = self.finish(j0 + k, int16_sum(v, xs), xr);
                }
            }
            return true;
        }
        let _ = (j0, groups, x, q16, rows, chunk);
        false
    }

    /// The products of output rows `j..j + 4` (`j` a multiple of four) of the weights with `x`
    /// (one input row), from [`HostLinear::packed`]: one group alone (the products read them in
    /// sets, [`HostLinear::fill_groups`]).
    #[cfg(test)]
    fn dots4(&self, j: usize, x: &[f32]) -> [f32; 4] {
        let q16 = self.int16_rows(x, 1);
        let mut v = [0.0f32; 4];
        if !self.fill_groups_int16(j, 1, x, q16.as_ref(), 1, &mut v) {
            v = self.dots4n([j], x)[0];
        }
        v
    }

    /// The first `S · (len / S)` of `groups` (groups of four outputs from `j0`) in sets of `S`,
    /// one from each `S`-th of them ([`HostLinear::dots4n`]), into `put(g, row, values)` (`g`
    /// the group's first output from `j0`); the end of the groups done.
    fn fill_groups<const S: usize>(
        &self,
        j0: usize,
        groups: std::ops::Range<usize>,
        x: &[f32],
        rows: usize,
        put: &mut impl FnMut(usize, usize, [f32; 4]),
    ) -> usize {
        let inp = self.inp;
        let sets = groups.len() / S;
        for i in 0..sets {
            let gs: [usize; S] = std::array::from_fn(|k| 4 * (groups.start + i + k * sets));
            for r in 0..rows {
                let v = self.dots4n(gs.map(|g| j0 + g), &x[r * inp..(r + 1) * inp]);
                for (g, v) in gs.into_iter().zip(v) {
                    put(g, r, v);
                }
            }
        }
        groups.start + S * sets
    }

    /// [`HostLinear::dots4`] of `N` groups of four rows at once (`js`, multiples of four): their
    /// packed weights read as `N` streams side by side ([`dot_packed4`]), each group's products
    /// the same as alone. 8-bit weights are widened to f32 here (where the rows are not in 16
    /// bits, [`HostLinear::fill_groups_int16`]).
    #[inline]
    fn dots4n<const N: usize>(&self, js: [usize; N], x: &[f32]) -> [[f32; 4]; N] {
        debug_assert!(js.iter().all(|&j| j.is_multiple_of(4) && j + 4 <= self.out));
        let n = self.inp;
        let blocks = n / 16;
        let group = |j: usize| (j / 4) * blocks * 64..(j / 4 + 1) * blocks * 64;
        let finish = |v: [[f32; 4]; N]| -> [[f32; 4]; N] {
            std::array::from_fn(|g| std::array::from_fn(|q| self.finish(js[g] + q, v[g][q], x)))
        };
        let xb = &x[..blocks * 16];
        #[cfg(target_arch = "x86_64")]
        match &self.packed {
            Packed::Half(p) if *AVX2_FMA_F16C => {
                // SAFETY: the CPU has AVX2, FMA and F16C (checked above).
                return finish(unsafe { dot_packed4_half_avx2(js.map(|j| &p[group(j)]), xb) });
            }
            Packed::Int8(p) if *AVX2_FMA => {
                // SAFETY: the CPU has AVX2 and FMA (checked above).
                return finish(unsafe { dot_packed4_int8_avx2(js.map(|j| &p[group(j)]), xb) });
            }
            Packed::Int16(p) if *AVX2_FMA => {
                // SAFETY: the CPU has AVX2 and FMA (checked above).
                return finish(unsafe { dot_packed4_int16_avx2(js.map(|j| &p[group(j)]), xb) });
            }
            Packed::F32(p) if *AVX2_FMA => {
                // SAFETY: the CPU has AVX2 and FMA (checked above).
                return finish(unsafe { dot_packed4_avx2(js.map(|j| &p[group(j)]), xb) });
            }
            _ => {}
        }
        js.map(|j| self.dots4_portable(j, x))
    }

    /// Output `j`'s product from `v`, its sum over the inputs of whole blocks of 16 (without its
    /// row's scale): the inputs past them added from the rows, then the row's scale (1 but for
    /// 8-bit integers, exact: `v · 1.0 = v`).
    #[inline]
    fn finish(&self, j: usize, v: f32, x: &[f32]) -> f32 {
        let n = self.inp;
        let (row, rest) = (j * n, n / 16 * 16..n);
        let tail: f32 = match &self.reduced {
            Some(r) => rest.map(|k| r.unscaled(row + k) * x[k]).sum(),
            None => rest.map(|k| self.w[row + k] * x[k]).sum(),
        };
        (v + tail) * self.reduced.as_ref().map_or(1.0, |r| r.scale(j))
    }

    /// [`HostLinear::dots4`] on a CPU without the vector instructions: row by row.
    fn dots4_portable(&self, j: usize, x: &[f32]) -> [f32; 4] {
        let n = self.inp;
        std::array::from_fn(|q| {
            let row = (j + q) * n..(j + q + 1) * n;
            match &self.reduced {
                Some(Reduced::Half(h)) => dot_half_portable(&h[row], x),
                Some(Reduced::Int8 { q: w, scale }) => dot_int8_portable(&w[row], x) * scale[j + q],
                Some(Reduced::Int16 { q: w, scale }) => {
                    dot_int16_portable(&w[row], x) * scale[j + q]
                }
                None => dot_portable(&self.w[row], x),
            }
        })
    }

    /// The product of output row `j` of the weights with `x`.
    #[inline]
    fn dot1(&self, j: usize, x: &[f32]) -> f32 {
        let row = j * self.inp..(j + 1) * self.inp;
        match &self.reduced {
            Some(Reduced::Half(h)) => dot_half(&h[row], x),
            Some(Reduced::Int8 { q, scale }) => dot_int8(&q[row], x) * scale[j],
            Some(Reduced::Int16 { q, scale }) => dot_int16(&q[row], x) * scale[j],
            None => dot(&self.w[row], x),
        }
    }

    /// [`HostLinear::apply`] over the panels ([`panel_rows_avx2`], AVX2 + FMA): each panel's 16
    /// outputs of every row, the panels split across rayon's pool above [`PARALLEL_MIN`].
    #[cfg(target_arch = "x86_64")]
    fn apply_panels(&self, x: &[f32], rows: usize) -> Vec<f32> {
        let (inp, out) = (self.inp, self.out);
        let count = out.div_ceil(16);
        assert!(x.len() >= rows * inp && self.panels.len() == count * inp * 16);
        // Per panel, its outputs of every row, `[rows][16]`.
        let mut yt = vec![0.0f32; count * rows * 16];
        let fill = |(c, dst): (usize, &mut [f32])| {
            let panel = &self.panels[c * inp * 16..(c + 1) * inp * 16];
            let next = self
                .panels
                .get((c + 1) * inp * 16..(c + 2) * inp * 16)
                .unwrap_or(&[]);
            // SAFETY: the CPU has AVX2 and FMA (checked by the caller); `panel` is `inp × 16`
            // values, `x` `rows × inp` (asserted above), `dst` `rows × 16`.
            unsafe { panel_rows_avx2(panel, next, x, inp, rows, dst) }
        };
        if rows * inp * out < PARALLEL_MIN {
            yt.chunks_mut(rows * 16).enumerate().for_each(fill);
        } else {
            yt.par_chunks_mut(rows * 16)
                .with_min_len(2)
                .enumerate()
                .for_each(fill);
        }
        let mut y = vec![0.0f32; rows * out];
        let gather = |(r, yr): (usize, &mut [f32])| {
            for (c, part) in yr.chunks_mut(16).enumerate() {
                let src = &yt[(c * rows + r) * 16..(c * rows + r) * 16 + part.len()];
                for ((v, s), b) in part.iter_mut().zip(src).zip(&self.b[16 * c..]) {
                    *v = s + b;
                }
            }
        };
        // The rows back from the panels' order across the pool too, where the product was
        // (one core gathered a window's 138 rows while the other waited).
        if rows * out < ROWS_PARALLEL_MIN {
            y.chunks_exact_mut(out).enumerate().for_each(gather);
        } else {
            y.par_chunks_exact_mut(out)
                .with_min_len(8)
                .enumerate()
                .for_each(gather);
        }
        y
    }

    /// `y = x W + b` for one row `x` reading only the weight rows of its nonzero inputs
    /// ([`HostLinear::input_rows`], `[in][out]`: each row one sequential stream of `out`
    /// values), or `None` where the layer has no such rows or more than
    /// [`SPARSE_MAX_DENSITY`] of `x` is nonzero. After the ReLU about half of a feed-forward's
    /// inputs are zero, and its second layer is 1.05 of the 3.67 M weights of a paper-size decoder
    /// layer that a step reads. The nonzero inputs are split in two halves, each summed in
    /// order (on `team`'s two threads where it is given, so the sums are the same either way).
    /// With the outputs, the nonzero inputs' count.
    fn apply_sparse(&self, x: &[f32], team: Option<&Team>) -> Option<(Vec<f32>, usize)> {
        let rows = self.input_rows.as_ref()?;
        if x.len() != self.inp {
            return None;
        }
        let nonzero: Vec<u32> = (0..self.inp as u32)
            .filter(|&i| x[i as usize] != 0.0)
            .collect();
        if nonzero.len() as f32 > SPARSE_MAX_DENSITY * self.inp as f32 {
            return None;
        }
        let out = self.out;
        let mut acc = vec![0.0f32; 2 * out];
        let (first, second) = acc.split_at_mut(out);
        let (mine, theirs) = nonzero.split_at(nonzero.len() / 2);
        match team {
            Some(team) => {
                let there = &Half(second.as_mut_ptr(), out);
                team.both(|| self.add_input_rows(rows, mine, x, first), &|| {
                    // SAFETY: `there` is `second`, borrowed mutably for this call only (`Half`).
                    let second = unsafe { std::slice::from_raw_parts_mut(there.0, there.1) };
                    self.add_input_rows(rows, theirs, x, second);
                });
            }
            None => {
                self.add_input_rows(rows, mine, x, first);
                self.add_input_rows(rows, theirs, x, second);
            }
        }
        let scale = |j: usize| self.reduced.as_ref().map_or(1.0, |r| r.scale(j));
        let y = (0..out)
            .map(|j| (first[j] + second[j]) * scale(j) + self.b[j])
            .collect();
        Some((y, nonzero.len()))
    }

    /// `acc[j] += Σ x[i] · W[i][j]` over the inputs `idx` in order, from `rows` (without the
    /// 8-bit integers' scales).
    fn add_input_rows(&self, rows: &InputRows, idx: &[u32], x: &[f32], acc: &mut [f32]) {
        let out = self.out;
        assert!(acc.len() == out && idx.iter().all(|&i| (i as usize) < self.inp));
        #[cfg(target_arch = "x86_64")]
        match rows {
            // SAFETY (each): the CPU has the kernel's features (checked); the lengths are
            // checked above and by the kernel.
            InputRows::F32 if *AVX2_FMA => {
                return unsafe { input_rows_avx2(&self.w_in_out, out, idx, x, acc) };
            }
            InputRows::Half(h) if *AVX2_FMA_F16C => {
                return unsafe { input_rows_half_avx2(h, out, idx, x, acc) };
            }
            InputRows::Int8(q) if *AVX2_FMA => {
                return unsafe { input_rows_int8_avx2(q, out, idx, x, acc) };
            }
            InputRows::Int16(q) if *AVX2_FMA => {
                return unsafe { input_rows_int16_avx2(q, out, idx, x, acc) };
            }
            _ => {}
        }
        let weight = |k: usize| match rows {
            InputRows::F32 => self.w_in_out[k],
            InputRows::Half(h) => half::f16::from_bits(h[k]).to_f32(),
            InputRows::Int8(q) => q[k] as f32,
            InputRows::Int16(q) => q[k] as f32,
        };
        for &i in idx {
            let (i, v) = (i as usize, x[i as usize]);
            for (j, a) in acc.iter_mut().enumerate() {
                *a += v * weight(i * out + j);
            }
        }
    }

    /// [`HostLinear::apply`] as one `gemm` product ([`gemm_product`]): `y` starts as the bias
    /// rows and gains `x W`.
    fn apply_gemm(&self, x: &[f32], rows: usize) -> Vec<f32> {
        let mut y: Vec<f32> = (0..rows).flat_map(|_| self.b.iter().copied()).collect();
        gemm_product(&mut y, x, &self.w_in_out, rows, self.inp, self.out);
        y
    }
}

/// `y += x W` for `x` `[rows][inp]`, `W` `[inp][out]` and `y` `[rows][out]`, all row-major, by
/// `gemm`: on the calling thread below [`GEMM_PARALLEL_MIN`] multiply-adds, else split by
/// `gemm` itself across rayon's pool (as burn calls it). On the encoder's 16 products of a
/// paper-size window at 552 rows (cold weights, two AVX2 cores, 2026-12-22) that reached
/// 173–175 GFLOP/s, where `y`'s columns in one single-threaded `gemm` call per thread (this
/// function before) reached 149–154, and 121–122 against 137–138 at 138 rows; an earlier
/// standalone probe, with the weights hot, had favoured the column blocks at 138 rows.
fn gemm_product(y: &mut [f32], x: &[f32], w: &[f32], rows: usize, inp: usize, out: usize) {
    assert!(x.len() >= rows * inp && w.len() >= inp * out && y.len() >= rows * out);
    let threads = rayon::current_num_threads();
    let parallelism = if rows * inp * out < GEMM_PARALLEL_MIN || threads < 2 {
        gemm::Parallelism::None
    } else {
        gemm::Parallelism::Rayon(threads)
    };
    // SAFETY: `y` is `[rows][out]` (row stride `out`), `x` `[rows][inp]` (row stride `inp`),
    // `W` `[inp][out]` (row stride `out`), their lengths asserted above.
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
            w.as_ptr(),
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
}

/// Whether this CPU has AVX2 and FMA (detected once: the portable build targets baseline
/// x86-64, and the compiler left [`dot_portable`] scalar in the test build).
#[cfg(target_arch = "x86_64")]
pub(crate) static AVX2_FMA: std::sync::LazyLock<bool> = std::sync::LazyLock::new(|| {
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
    dot_widened(a, b, |v| v)
}

/// `w · x` in 16 independent lanes, each weight widened to f32 by `widen` as it is read: the
/// portable dot products of every weight type ([`dot_portable`], [`dot_half_portable`],
/// [`dot_int8_portable`]).
#[inline]
fn dot_widened<T: Copy>(w: &[T], x: &[f32], widen: impl Fn(T) -> f32) -> f32 {
    let (cw, rw) = w.as_chunks::<16>();
    let (cx, rx) = x.as_chunks::<16>();
    let mut acc = [0.0f32; 16];
    for (a, b) in cw.iter().zip(cx) {
        for k in 0..16 {
            acc[k] += widen(a[k]) * b[k];
        }
    }
    let tail: f32 = rw.iter().zip(rx).map(|(a, b)| widen(*a) * b).sum();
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

#[cfg(target_arch = "x86_64")]
impl Lanes for i8 {
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn widen(w: &[i8; 8]) -> std::arch::x86_64::__m256 {
        use std::arch::x86_64::{_mm_cvtsi64_si128, _mm256_cvtepi8_epi32, _mm256_cvtepi32_ps};
        // The eight bytes as one 64-bit lane (a copy by value), sign-extended to eight 32-bit
        // integers and converted to f32: exact (|q| ≤ 127).
        // SAFETY: `[i8; 8]` and `i64` are both eight bytes.
        let v = unsafe { std::mem::transmute::<[i8; 8], i64>(*w) };
        _mm256_cvtepi32_ps(_mm256_cvtepi8_epi32(_mm_cvtsi64_si128(v)))
    }
    #[inline]
    fn to_f32(self) -> f32 {
        self as f32
    }
}

#[cfg(target_arch = "x86_64")]
impl Lanes for i16 {
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn widen(w: &[i16; 8]) -> std::arch::x86_64::__m256 {
        use std::arch::x86_64::{__m128i, _mm256_cvtepi16_epi32, _mm256_cvtepi32_ps};
        // Sign-extended to eight 32-bit integers and converted to f32: exact (|q| ≤ 32767).
        // SAFETY: `[i16; 8]` and `__m128i` are both 16 bytes (a copy by value).
        let v = unsafe { std::mem::transmute::<[i16; 8], __m128i>(*w) };
        _mm256_cvtepi32_ps(_mm256_cvtepi16_epi32(v))
    }
    #[inline]
    fn to_f32(self) -> f32 {
        self as f32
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

/// `_mm256_loadu_ps(p)` without the test build's checks. The intrinsic copies through
/// `copy_nonoverlapping`, whose debug-build precondition check (and a round trip of the vector
/// through the stack) ran inside every kernel loop of the test build, which CI, the demo and
/// every benchmark here run: the panels' and the direct convolutions' inner loops had about
/// twice their instructions. A plain load of eight floats is the same instruction in a release
/// build.
///
/// # Safety
/// `p` points to eight readable floats (aligned as `f32`).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) unsafe fn load8(p: *const f32) -> std::arch::x86_64::__m256 {
    // SAFETY: the caller's; `[f32; 8]` and `__m256` are the same 32 bytes.
    unsafe { std::mem::transmute::<[f32; 8], std::arch::x86_64::__m256>(*p.cast::<[f32; 8]>()) }
}

/// `_mm256_storeu_ps(p, v)` without the test build's checks ([`load8`]).
///
/// # Safety
/// `p` points to eight writable floats (aligned as `f32`).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) unsafe fn store8(p: *mut f32, v: std::arch::x86_64::__m256) {
    // SAFETY: the caller's; as in `load8`.
    unsafe { *p.cast::<[f32; 8]>() = std::mem::transmute::<std::arch::x86_64::__m256, [f32; 8]>(v) }
}

/// `_mm512_loadu_ps(p)` without the test build's checks ([`load8`]).
///
/// # Safety
/// `p` points to 16 readable floats (aligned as `f32`); the CPU has AVX-512F.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) unsafe fn load16(p: *const f32) -> std::arch::x86_64::__m512 {
    // SAFETY: the caller's; `[f32; 16]` and `__m512` are the same 64 bytes.
    unsafe { std::mem::transmute::<[f32; 16], std::arch::x86_64::__m512>(*p.cast::<[f32; 16]>()) }
}

/// `_mm512_storeu_ps(p, v)` without the test build's checks ([`load8`]).
///
/// # Safety
/// `p` points to 16 writable floats (aligned as `f32`); the CPU has AVX-512F.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) unsafe fn store16(p: *mut f32, v: std::arch::x86_64::__m512) {
    // SAFETY: the caller's; as in `load16`.
    unsafe {
        *p.cast::<[f32; 16]>() = std::mem::transmute::<std::arch::x86_64::__m512, [f32; 16]>(v)
    }
}

/// The sum of a vector register's eight lanes.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) fn lane_sum(v: std::arch::x86_64::__m256) -> f32 {
    // SAFETY: as in `lanes`, the other way.
    let l = unsafe { std::mem::transmute::<std::arch::x86_64::__m256, [f32; 8]>(v) };
    l.iter().sum()
}

/// A dot product in four 8-lane FMA accumulators, over blocks of 32 (fixed-size arrays, so that
/// no load needs a check at run time); the weights `w` widened as they are read.
///
/// Always inlined into its wrappers, without features of its own ([`input_rows`]).
///
/// # Safety
/// The CPU has AVX2 and FMA (and F16C for `u16`).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn dot_lanes<T: Lanes>(w: &[T], x: &[f32]) -> f32 {
    use std::arch::x86_64::{_mm256_add_ps, _mm256_fmadd_ps, _mm256_setzero_ps};
    let (cw, rw) = w.as_chunks::<32>();
    let (cx, rx) = x.as_chunks::<32>();
    // SAFETY (the intrinsics and the widening): the caller's.
    unsafe {
        let mut s = [_mm256_setzero_ps(); 4];
        for (a, b) in cw.iter().zip(cx) {
            let (a, b) = (a.as_chunks::<8>().0, b.as_chunks::<8>().0);
            for k in 0..4 {
                s[k] = _mm256_fmadd_ps(T::widen(&a[k]), lanes(&b[k]), s[k]);
            }
        }
        let sum = _mm256_add_ps(_mm256_add_ps(s[0], s[1]), _mm256_add_ps(s[2], s[3]));
        lane_sum(sum) + rw.iter().zip(rx).map(|(a, b)| a.to_f32() * b).sum::<f32>()
    }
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

/// The dot products of `N` groups of four weight rows packed by [`pack4`] (each of `ps`,
/// `x.len() / 16` blocks of 64) with `x` (a multiple of 16 long): one sequential stream per
/// group, read side by side, each load of `x` feeding four products of each group, eight
/// accumulators per group. Each group's sums are the same whatever `N` (the same operations in
/// the same order); two streams read memory faster than one: on this project's two cores a
/// 50 MB buffer summed as one sequential stream per thread read at 27–37 GB/s, as two
/// interleaved streams 36–41, as four 42–72 (`bench::read_gb_per_s` reads four).
///
/// Always inlined into its wrappers, without features of its own ([`input_rows`]); its sums are
/// written out in loops, not through closures, which would be compiled without the wrapper's
/// features.
///
/// # Safety
/// The CPU has AVX2 and FMA (and F16C for `u16`).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn dot_packed4<T: Lanes, const N: usize>(ps: [&[T]; N], x: &[f32]) -> [[f32; 4]; N] {
    use std::arch::x86_64::{_mm256_add_ps, _mm256_fmadd_ps, _mm256_setzero_ps};
    let blocks = ps.map(|p| p.as_chunks::<64>().0);
    let (xs, _) = x.as_chunks::<16>();
    let n = blocks.iter().fold(xs.len(), |n, b| n.min(b.len()));
    let mut out = [[0.0f32; 4]; N];
    // SAFETY (the intrinsics and the widening): the caller's.
    unsafe {
        let mut s = [[_mm256_setzero_ps(); 8]; N];
        for (i, xb) in xs[..n].iter().enumerate() {
            let xb = xb.as_chunks::<8>().0;
            let (x0, x1) = (lanes(&xb[0]), lanes(&xb[1]));
            for (g, s) in s.iter_mut().enumerate() {
                let w = blocks[g][i].as_chunks::<8>().0;
                for q in 0..4 {
                    let (w0, w1) = (T::widen(&w[2 * q]), T::widen(&w[2 * q + 1]));
                    s[2 * q] = _mm256_fmadd_ps(w0, x0, s[2 * q]);
                    s[2 * q + 1] = _mm256_fmadd_ps(w1, x1, s[2 * q + 1]);
                }
            }
        }
        for (o, s) in out.iter_mut().zip(&s) {
            for (q, o) in o.iter_mut().enumerate() {
                *o = lane_sum(_mm256_add_ps(s[2 * q], s[2 * q + 1]));
            }
        }
    }
    out
}

/// One panel of 16 outputs ([`panels16`], `panel`: `inp × 16`) times `rows` rows of `x`
/// (`[rows][inp]`) into `dst` (`[rows][16]`), up to six rows at a time: per input, the panel's 16
/// weights (two loads) meet each row's input (a broadcast) in twelve accumulators, the
/// register-blocked product of a `gemm` micro-kernel without its packing (the panels are packed
/// once, with the model). Each output is one FMA chain over the inputs in order.
///
/// The first block reads the panel from memory (the decoder's 58.7 MB of panels at paper size
/// do not stay in the cache between windows), the later ones from the cache; the second block
/// also prefetches `next` (the following panel, or empty), a line per input, so that its first
/// block does not wait on memory: the paper-size one-pass decoder 12.3–14.3 → 11.6–12.1 ms in
/// seven alternated runs (2026-12-22, stop 38). Hardware prefetchers follow the first pass's
/// stream but not across the passes that hit the cache.
///
/// # Safety
/// The CPU has AVX2 and FMA (the lengths, `panel` ≥ `inp × 16`, `x` ≥ `rows × inp`, `dst` ≥
/// `rows × 16`, are checked; `next` is prefetched only where it is `inp × 16` long).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn panel_rows_avx2(
    panel: &[f32],
    next: &[f32],
    x: &[f32],
    inp: usize,
    rows: usize,
    dst: &mut [f32],
) {
    assert!(panel.len() >= inp * 16 && x.len() >= rows * inp && dst.len() >= rows * 16);
    // Blocks of at most six rows, as even as they can be (20 rows: 5, 5, 5, 5, not 6, 6, 6, 2).
    let blocks = rows.div_ceil(6);
    let mut r = 0;
    for b in 0..blocks {
        let n = (rows - r) / (blocks - b);
        debug_assert!((1..=6).contains(&n));
        let (xs, out) = (&x[r * inp..], &mut dst[r * 16..]);
        let pf = if b == 1 && next.len() >= inp * 16 {
            next
        } else {
            &[][..]
        };
        // SAFETY: the caller's, for rows `r..r + n`.
        unsafe {
            match n {
                6 => panel_block::<6>(panel, pf, xs, inp, out),
                5 => panel_block::<5>(panel, pf, xs, inp, out),
                4 => panel_block::<4>(panel, pf, xs, inp, out),
                3 => panel_block::<3>(panel, pf, xs, inp, out),
                2 => panel_block::<2>(panel, pf, xs, inp, out),
                _ => panel_block::<1>(panel, pf, xs, inp, out),
            }
        }
        r += n;
    }
}

/// [`panel_rows_avx2`] on `R` rows, prefetching `pf` (one line per input) where it holds a
/// whole panel.
///
/// # Safety
/// The CPU has AVX2 and FMA (the lengths are checked).
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn panel_block<const R: usize>(
    panel: &[f32],
    pf: &[f32],
    x: &[f32],
    inp: usize,
    dst: &mut [f32],
) {
    use std::arch::x86_64::{
        _MM_HINT_T0, _mm_prefetch, _mm256_fmadd_ps, _mm256_set1_ps, _mm256_setzero_ps,
    };
    assert!(panel.len() >= inp * 16 && x.len() >= R * inp && dst.len() >= R * 16);
    let prefetch = pf.len() >= inp * 16;
    let mut acc = [[_mm256_setzero_ps(); 2]; R];
    let (p, xp) = (panel.as_ptr(), x.as_ptr());
    for k in 0..inp {
        // SAFETY: `16k + 16 ≤ inp × 16 ≤ panel.len()`; `r × inp + k < R × inp ≤ x.len()`.
        unsafe {
            if prefetch {
                _mm_prefetch::<_MM_HINT_T0>(pf.as_ptr().add(16 * k) as *const i8);
            }
            let w0 = load8(p.add(16 * k));
            let w1 = load8(p.add(16 * k + 8));
            for (r, a) in acc.iter_mut().enumerate() {
                let xv = _mm256_set1_ps(*xp.add(r * inp + k));
                a[0] = _mm256_fmadd_ps(xv, w0, a[0]);
                a[1] = _mm256_fmadd_ps(xv, w1, a[1]);
            }
        }
    }
    for (r, a) in acc.iter().enumerate() {
        // SAFETY: `16r + 16 ≤ 16R ≤ dst.len()`.
        unsafe {
            store8(dst.as_mut_ptr().add(16 * r), a[0]);
            store8(dst.as_mut_ptr().add(16 * r + 8), a[1]);
        }
    }
}

/// `acc[j] += Σ x[i] · w[i][j]` over the inputs `idx` in order (`w` `[inputs][out]`, `acc`
/// `out` long): four input rows at a time, each block of eight outputs loaded from `acc`
/// once for the four (it stays in the L1 cache), the rows read as four sequential streams,
/// the next four prefetched.
///
/// Always inlined, and without features of its own, so that each instance is compiled with its
/// wrapper's ([`input_rows_half_avx2`] adds F16C), as are [`dot_packed4`] and [`dot_lanes`]:
/// with `avx2,fma` here, the half-precision instance was left out of line and could not inline
/// F16C's widening, a call per eight weights (the sparse feed-forward in half precision read
/// 18 GB/s where the dense products read 36). The other two had been inlined into their wrappers
/// by the compiler's choice, not by their attributes.
///
/// # Safety
/// The CPU has AVX2 and FMA (and F16C for `u16`); the lengths are checked.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn input_rows<T: Lanes>(w: &[T], out: usize, idx: &[u32], x: &[f32], acc: &mut [f32]) {
    use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch, _mm256_fmadd_ps, _mm256_set1_ps};
    assert!(acc.len() == out);
    assert!(
        idx.iter()
            .all(|&i| (i as usize) < x.len() && (i as usize + 1) * out <= w.len())
    );
    let blocks = out / 8;
    let a = acc.as_mut_ptr();
    let (quads, rest) = idx.as_chunks::<4>();
    let per_line = (8 / std::mem::size_of::<T>()).max(1);
    for (g, quad) in quads.iter().enumerate() {
        let p: [*const T; 4] = std::array::from_fn(|k| w[quad[k] as usize * out..].as_ptr());
        // The next four rows, a line per line while these are read: without it the kernel read
        // 27–29 GB/s on two cores, with it 36–38, where the dense products read 35–45 (half of
        // 2048 rows of 512, 48 MB of weights in turn, stop 41).
        let next: Option<[*const T; 4]> = quads
            .get(g + 1)
            .map(|q| std::array::from_fn(|k| w[q[k] as usize * out..].as_ptr()));
        // SAFETY: the CPU has AVX2 and FMA (the caller's). Not through a closure (`map`),
        // which would be compiled without the wrapper's features and call the intrinsic.
        let v = unsafe {
            [
                _mm256_set1_ps(x[quad[0] as usize]),
                _mm256_set1_ps(x[quad[1] as usize]),
                _mm256_set1_ps(x[quad[2] as usize]),
                _mm256_set1_ps(x[quad[3] as usize]),
            ]
        };
        for b in 0..blocks {
            // SAFETY: `8b + 8 ≤ out`: within `acc` and within each of the four rows (checked).
            unsafe {
                if let Some(n) = next
                    && b % per_line == 0
                {
                    for r in n {
                        _mm_prefetch::<_MM_HINT_T0>(r.add(8 * b).cast::<i8>());
                    }
                }
                let mut s = load8(a.add(8 * b));
                for k in 0..4 {
                    let wk = T::widen(&*p[k].add(8 * b).cast::<[T; 8]>());
                    s = _mm256_fmadd_ps(v[k], wk, s);
                }
                store8(a.add(8 * b), s);
            }
        }
    }
    for &i in rest {
        let p = w[i as usize * out..].as_ptr();
        // SAFETY: the caller's.
        let v = unsafe { _mm256_set1_ps(x[i as usize]) };
        for b in 0..blocks {
            // SAFETY: as above, for one row.
            unsafe {
                let wk = T::widen(&*p.add(8 * b).cast::<[T; 8]>());
                store8(a.add(8 * b), _mm256_fmadd_ps(v, wk, load8(a.add(8 * b))));
            }
        }
    }
    for (j, a) in acc.iter_mut().enumerate().skip(8 * blocks) {
        for &i in idx {
            *a += x[i as usize] * w[i as usize * out + j].to_f32();
        }
    }
}

/// [`input_rows`] on AVX2 + FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn input_rows_avx2(w: &[f32], out: usize, idx: &[u32], x: &[f32], acc: &mut [f32]) {
    // SAFETY: this function's features are the kernel's.
    unsafe { input_rows(w, out, idx, x, acc) }
}

/// [`input_rows_avx2`] with half-precision weights.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,f16c")]
fn input_rows_half_avx2(w: &[u16], out: usize, idx: &[u32], x: &[f32], acc: &mut [f32]) {
    // SAFETY: this function's features are the kernel's.
    unsafe { input_rows(w, out, idx, x, acc) }
}

/// [`input_rows_avx2`] with 8-bit integer weights (their scales not applied).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn input_rows_int8_avx2(w: &[i8], out: usize, idx: &[u32], x: &[f32], acc: &mut [f32]) {
    // SAFETY: this function's features are the kernel's.
    unsafe { input_rows(w, out, idx, x, acc) }
}

/// [`input_rows_avx2`] with 16-bit integer weights (their scales not applied).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn input_rows_int16_avx2(w: &[i16], out: usize, idx: &[u32], x: &[f32], acc: &mut [f32]) {
    // SAFETY: this function's features are the kernel's.
    unsafe { input_rows(w, out, idx, x, acc) }
}

/// [`dot_packed4`] on AVX2 + FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn dot_packed4_avx2<const N: usize>(ps: [&[f32]; N], x: &[f32]) -> [[f32; 4]; N] {
    // SAFETY: this function's features are the kernel's.
    unsafe { dot_packed4(ps, x) }
}

/// [`dot_packed4_avx2`] with half-precision weights.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,f16c")]
fn dot_packed4_half_avx2<const N: usize>(ps: [&[u16]; N], x: &[f32]) -> [[f32; 4]; N] {
    // SAFETY: this function's features are the kernel's.
    unsafe { dot_packed4(ps, x) }
}

/// [`dot_packed4_avx2`] with 8-bit integer weights (the rows' scales not applied).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn dot_packed4_int8_avx2<const N: usize>(ps: [&[i8]; N], x: &[f32]) -> [[f32; 4]; N] {
    // SAFETY: this function's features are the kernel's.
    unsafe { dot_packed4(ps, x) }
}

/// The most inputs of a layer whose 8-bit weights multiply 16-bit rows ([`Int16Rows`]): each of
/// [`dot_packed4_i16`]'s 32-bit lanes adds one pair of products, at most
/// 2 · 127 · 32767 = 8 322 818, per block of 16 inputs, so 256 blocks stay below 2³¹.
const INT16_ROWS_MAX_INPUTS: usize = 4096;

/// Rows of a product's input in 16-bit integers with one scale per row, `x[r][k] ≈ scale[r] ·
/// q[r][k]` (`scale[r]` the row's largest magnitude over 32767, `q` rounded to the nearest),
/// the inputs of whole blocks of 16 only (the rest stays in f32, [`HostLinear::finish`]).
///
/// With them the 8-bit step weights multiply in integers: AVX2's `vpmaddwd` multiplies 16 pairs
/// and adds adjacent products into eight 32-bit lanes, so 16 weights take a load with sign
/// extension, the multiply-add and an add, where widening them to f32 took a load with sign
/// extension, a conversion and an FMA per eight. The 8-bit products ran at the speed of their
/// instructions, not of the memory: one thread's products of a 512 × 2048 layer read its
/// weights at 12–15 GB/s widened whether 1 or 48 MB of them were read in turn, and at 23–31 GB/s
/// in integers (stop 46, the test build). The rows' rounding is 2⁻¹⁶ of their largest
/// magnitude, small beside the weights' 2⁻⁸ of theirs.
#[derive(Debug)]
struct Int16Rows {
    q: Vec<i16>,
    scale: Vec<f32>,
    /// Values per row (the inputs of whole blocks of 16).
    len: usize,
}

impl Int16Rows {
    /// The first `16 · ⌊inp / 16⌋` inputs (at least 16) of each of the `rows` rows of `x`
    /// (`[rows][inp]`); `None` where a value is not finite.
    ///
    /// # Safety
    /// The CPU has AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn new(x: &[f32], rows: usize, inp: usize) -> Option<Int16Rows> {
        use std::arch::x86_64::{
            __m256i, _CMP_EQ_OQ, _mm256_and_ps, _mm256_cmp_ps, _mm256_cvtps_epi32, _mm256_max_ps,
            _mm256_movemask_ps, _mm256_mul_ps, _mm256_packs_epi32, _mm256_permute4x64_epi64,
            _mm256_set1_ps, _mm256_setzero_ps,
        };
        let len = inp / 16 * 16;
        let mut q = vec![0i16; rows * len];
        let mut scale = Vec::with_capacity(rows);
        let magnitude = _mm256_set1_ps(f32::from_bits(0x7fff_ffff));
        for (row, q) in x
            .chunks_exact(inp.max(1))
            .zip(q.chunks_exact_mut(len.max(1)))
        {
            let (row, _) = row[..len].as_chunks::<8>();
            // The largest magnitude, and whether every value is finite (`v · 0 = 0`: not for a
            // NaN or an infinity, which `max` would pass over).
            let (mut top, mut finite) = (_mm256_setzero_ps(), 0xff);
            for v in row {
                let v = lanes(v);
                top = _mm256_max_ps(top, _mm256_and_ps(v, magnitude));
                let zero = _mm256_mul_ps(v, _mm256_setzero_ps());
                finite &=
                    _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_EQ_OQ>(zero, _mm256_setzero_ps()));
            }
            // SAFETY: `__m256` and `[f32; 8]` are both 32 bytes.
            let top = unsafe { std::mem::transmute::<std::arch::x86_64::__m256, [f32; 8]>(top) }
                .into_iter()
                .fold(0.0f32, f32::max);
            if finite != 0xff {
                return None;
            }
            scale.push(top / 32767.0);
            if top > 0.0 {
                // Rounded to the nearest (even on ties), at most 32767 in magnitude; packed with
                // saturation, then the two 128-bit halves' pairs put back in order.
                let inv = _mm256_set1_ps(32767.0 / top);
                for (v, q) in row.as_chunks::<2>().0.iter().zip(q.as_chunks_mut::<16>().0) {
                    let a = _mm256_cvtps_epi32(_mm256_mul_ps(lanes(&v[0]), inv));
                    let b = _mm256_cvtps_epi32(_mm256_mul_ps(lanes(&v[1]), inv));
                    let p = _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_packs_epi32(a, b));
                    // SAFETY: `__m256i` and `[i16; 16]` are both 32 bytes.
                    *q = unsafe { std::mem::transmute::<__m256i, [i16; 16]>(p) };
                }
            }
        }
        Some(Int16Rows { q, scale, len })
    }

    /// Row `r`'s integers and scale.
    fn row(&self, r: usize) -> (&[i16], f32) {
        (&self.q[r * self.len..(r + 1) * self.len], self.scale[r])
    }
}

/// The integer products of `N` groups of four 8-bit weight rows packed by [`pack4`] (each of
/// `ps`, `x.len() / 16` blocks of 64) with the 16-bit row `x` (a multiple of 16 long,
/// [`Int16Rows`]): per block, each row's 16 weights sign-extended to 16 bits and multiplied with
/// the block's 16 inputs by `vpmaddwd` into eight 32-bit lanes, four accumulators per group.
/// Exact below [`INT16_ROWS_MAX_INPUTS`] inputs; the lanes are summed in 64 bits.
///
/// Always inlined into its wrappers, without features of its own ([`input_rows`]).
///
/// # Safety
/// The CPU has AVX2.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn dot_packed4_i16<const N: usize>(ps: [&[i8]; N], x: &[i16]) -> [[i64; 4]; N] {
    use std::arch::x86_64::{
        __m128i, __m256i, _mm256_add_epi32, _mm256_cvtepi8_epi16, _mm256_madd_epi16,
        _mm256_setzero_si256,
    };
    let blocks = ps.map(|p| p.as_chunks::<64>().0);
    let (xs, _) = x.as_chunks::<16>();
    let n = blocks.iter().fold(xs.len(), |n, b| n.min(b.len()));
    let mut out = [[0i64; 4]; N];
    // SAFETY (the intrinsics): the caller's. The loads are by value (copies: no alignment
    // needed, and no debug-build check, [`load8`]); `[i16; 16]` and `__m256i` are both 32 bytes,
    // `[i8; 16]` and `__m128i` 16, `__m256i` and `[i32; 8]` 32.
    unsafe {
        let mut s = [[_mm256_setzero_si256(); 4]; N];
        for (i, xb) in xs[..n].iter().enumerate() {
            let xv = std::mem::transmute::<[i16; 16], __m256i>(*xb);
            for (g, s) in s.iter_mut().enumerate() {
                let w = blocks[g][i].as_chunks::<16>().0;
                for q in 0..4 {
                    let wq = std::mem::transmute::<[i8; 16], __m128i>(w[q]);
                    let p = _mm256_madd_epi16(_mm256_cvtepi8_epi16(wq), xv);
                    s[q] = _mm256_add_epi32(s[q], p);
                }
            }
        }
        for (o, s) in out.iter_mut().zip(&s) {
            for (o, s) in o.iter_mut().zip(s) {
                let lanes = std::mem::transmute::<__m256i, [i32; 8]>(*s);
                *o = lanes.iter().map(|&v| v as i64).sum();
            }
        }
    }
    out
}

/// The products of 16-bit weights packed by [`pack4`] with the 16-bit row `x`, as
/// [`dot_packed4_i16`] for 8-bit ones: per block, each row's 16 weights multiplied with the
/// block's 16 inputs by `vpmaddwd` (each pair's sum below 2³¹: |q|, |x| ≤ 32767), converted to
/// f32 and added to four f32 accumulators per group, so that no sum can overflow.
///
/// # Safety
/// The CPU has AVX2.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn dot_packed4_w16<const N: usize>(ps: [&[i16]; N], x: &[i16]) -> [[f32; 4]; N] {
    use std::arch::x86_64::{
        __m256i, _mm256_add_ps, _mm256_cvtepi32_ps, _mm256_madd_epi16, _mm256_setzero_ps,
    };
    let blocks = ps.map(|p| p.as_chunks::<64>().0);
    let (xs, _) = x.as_chunks::<16>();
    let n = blocks.iter().fold(xs.len(), |n, b| n.min(b.len()));
    let mut out = [[0.0f32; 4]; N];
    // SAFETY (the intrinsics): the caller's. The loads are by value ([`load8`]): `[i16; 16]`
    // and `__m256i` are both 32 bytes.
    unsafe {
        let mut s = [[_mm256_setzero_ps(); 4]; N];
        for (i, xb) in xs[..n].iter().enumerate() {
            let xv = std::mem::transmute::<[i16; 16], __m256i>(*xb);
            for (g, s) in s.iter_mut().enumerate() {
                let w = blocks[g][i].as_chunks::<16>().0;
                for q in 0..4 {
                    let wq = std::mem::transmute::<[i16; 16], __m256i>(w[q]);
                    s[q] = _mm256_add_ps(s[q], _mm256_cvtepi32_ps(_mm256_madd_epi16(wq, xv)));
                }
            }
        }
        for (o, s) in out.iter_mut().zip(&s) {
            for (o, s) in o.iter_mut().zip(s) {
                *o = lane_sum(*s);
            }
        }
    }
    out
}

/// The integer weights that multiply 16-bit rows ([`groups_int_avx2`]).
#[cfg(target_arch = "x86_64")]
trait IntegerWeights: Sized {
    /// The products of `N` groups of four rows with the row `x`: [`dot_packed4_i16`] for 8-bit
    /// weights (exact sums), [`dot_packed4_w16`] for 16-bit ones.
    ///
    /// # Safety
    /// The CPU has AVX2.
    unsafe fn dots4<const N: usize>(ps: [&[Self]; N], x: &[i16]) -> [[f64; 4]; N];
}

#[cfg(target_arch = "x86_64")]
impl IntegerWeights for i8 {
    #[inline(always)]
    unsafe fn dots4<const N: usize>(ps: [&[i8]; N], x: &[i16]) -> [[f64; 4]; N] {
        // SAFETY: the caller's. Exact: the sums are below 2⁵³.
        unsafe { dot_packed4_i16(ps, x) }.map(|v| v.map(|v| v as f64))
    }
}

#[cfg(target_arch = "x86_64")]
impl IntegerWeights for i16 {
    #[inline(always)]
    unsafe fn dots4<const N: usize>(ps: [&[i16]; N], x: &[i16]) -> [[f64; 4]; N] {
        // SAFETY: the caller's.
        unsafe { dot_packed4_w16(ps, x) }.map(|v| v.map(|v| v as f64))
    }
}

/// The products of the `groups` of four outputs of the integer weights `p` ([`pack4`], `blocks`
/// blocks of 16 inputs a group) with the 16-bit row `x`, into `sums` (`4 · groups.len()`, from
/// the first group's first output): in sets of `S` groups, one from each `S`-th of them, read
/// as `S` streams side by side, then the groups left over. One call for a whole chunk of a
/// product: through [`HostLinear::dots4n`] the calls' own work (a set's slices, its scales and
/// tails) had taken a third of the time of the 8-bit products in integers.
///
/// One thread's products of a 512 × 2048 layer (stop 46): 8-bit weights read at 28.4 GB/s in
/// sets of two, 29.0 in sets of three (the callers') and 23.0 in sets of four (whose 16
/// accumulators and the row do not fit in the 16 vector registers) from the cache, 17–20 GB/s
/// each from 24–48 MB; 16-bit weights (sets of two) took 37 µs from the cache where half
/// precision's took 113 µs, 70 and 122 µs from 24 MB.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn groups_int_avx2<T: IntegerWeights, const S: usize>(
    p: &[T],
    blocks: usize,
    groups: std::ops::Range<usize>,
    x: &[i16],
    sums: &mut [f64],
) {
    let size = blocks * 64;
    let group = |g: usize| &p[g * size..(g + 1) * size];
    let first = groups.start;
    let sets = groups.len() / S;
    for i in 0..sets {
        let gs: [usize; S] = std::array::from_fn(|k| first + i + k * sets);
        // SAFETY: this function's features are the kernel's.
        let v = unsafe { T::dots4(gs.map(group), x) };
        for (g, v) in gs.into_iter().zip(v) {
            sums[4 * (g - first)..4 * (g - first + 1)].copy_from_slice(&v);
        }
    }
    for g in first + S * sets..groups.end {
        // SAFETY: as above.
        let [v] = unsafe { T::dots4([group(g)], x) };
        sums[4 * (g - first)..4 * (g - first + 1)].copy_from_slice(&v);
    }
}

/// A sum of integer weights and a 16-bit row ([`dot_packed4_i16`], exact; [`dot_packed4_w16`])
/// times the row's scale: one rounding to f64 and one to f32.
#[inline]
fn int16_sum(v: f64, scale: f32) -> f32 {
    (v * scale as f64) as f32
}

/// [`dot_packed4_avx2`] with 16-bit integer weights (the rows' scales not applied).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn dot_packed4_int16_avx2<const N: usize>(ps: [&[i16]; N], x: &[f32]) -> [[f32; 4]; N] {
    // SAFETY: this function's features are the kernel's.
    unsafe { dot_packed4(ps, x) }
}

/// `q · x` with `q` 16-bit integers (without their row's scale), the products in f32.
fn dot_int16(q: &[i16], x: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if *AVX2_FMA {
        // SAFETY: the CPU has AVX2 and FMA (checked above).
        return unsafe { dot_int16_avx2(q, x) };
    }
    dot_int16_portable(q, x)
}

/// [`dot_int16`] without vector instructions.
fn dot_int16_portable(q: &[i16], x: &[f32]) -> f32 {
    dot_widened(q, x, |v| v as f32)
}

/// [`dot_avx2`] with 16-bit integer weights (without their row's scale).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn dot_int16_avx2(w: &[i16], x: &[f32]) -> f32 {
    // SAFETY: this function's features are the kernel's.
    unsafe { dot_lanes(w, x) }
}

/// [`dot_avx2`] with 8-bit integer weights (without their row's scale).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn dot_int8_avx2(w: &[i8], x: &[f32]) -> f32 {
    // SAFETY: this function's features are the kernel's.
    unsafe { dot_lanes(w, x) }
}

/// `q · x` with `q` 8-bit integers (without their row's scale), the products in f32.
fn dot_int8(q: &[i8], x: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if *AVX2_FMA {
        // SAFETY: the CPU has AVX2 and FMA (checked above).
        return unsafe { dot_int8_avx2(q, x) };
    }
    dot_int8_portable(q, x)
}

/// [`dot_int8`] without vector instructions.
fn dot_int8_portable(q: &[i8], x: &[f32]) -> f32 {
    dot_widened(q, x, |v| v as f32)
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
    dot_widened(w, x, |v| half::f16::from_bits(v).to_f32())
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

    /// `x ← norm(x + r)` row by row (across rayon's pool for many rows).
    fn add_norm(&self, x: &mut [f32], r: &[f32]) {
        let d = self.gamma.len();
        let norm = |(row, res): (&mut [f32], &[f32])| {
            for (a, b) in row.iter_mut().zip(res) {
                *a += b;
            }
            let mean = row.iter().sum::<f32>() / d as f32;
            let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / d as f32;
            let inv = 1.0 / (var + LAYER_NORM_EPS).sqrt();
            for ((v, g), b) in row.iter_mut().zip(&self.gamma).zip(&self.beta) {
                *v = (*v - mean) * inv * g + b;
            }
        };
        if x.len() < ROWS_PARALLEL_MIN {
            x.chunks_exact_mut(d).zip(r.chunks_exact(d)).for_each(norm);
        } else {
            x.par_chunks_exact_mut(d)
                .zip(r.par_chunks_exact(d))
                .with_min_len(8)
                .for_each(norm);
        }
    }
}

/// The encoder's memory of a batch's windows without their padding ([`HostDecoder::memory`]):
/// rows `[tokens][d]`, window `w`'s rows at `spans[w]` (the decoder masks the padded tokens as
/// keys).
#[derive(Debug, Clone)]
pub struct Memory {
    rows: Vec<f32>,
    spans: Vec<std::ops::Range<usize>>,
}

impl Memory {
    /// The rows `[tokens][d]` of every window, one after the other.
    pub fn rows(&self) -> &[f32] {
        &self.rows
    }

    /// Each window's rows (as row indices of [`Memory::rows`]).
    pub fn spans(&self) -> &[std::ops::Range<usize>] {
        &self.spans
    }

    /// The unpadded rows of `x` (`[B, N, d]`, flattened) under the padding `pad` (`[B][N]`).
    fn unpadded(x: &[f32], pad: &[bool], b: usize, n: usize, d: usize) -> Memory {
        let mut rows = Vec::with_capacity(x.len());
        let mut spans = Vec::with_capacity(b);
        for w in 0..b {
            let start = rows.len() / d;
            for t in (0..n).filter(|&t| !pad[w * n + t]) {
                rows.extend_from_slice(&x[(w * n + t) * d..(w * n + t + 1) * d]);
            }
            spans.push(start..rows.len() / d);
        }
        Memory { rows, spans }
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

/// One encoder layer's weights (post-norm: `x ← norm_1(x + attention(x))`, `x ← norm_2(x +
/// feed_forward(x))`, as burn's `TransformerEncoderLayer`).
#[derive(Debug, Clone)]
struct HostEncoderLayer {
    /// Query, key and value, side by side (`[d][3d]`).
    qkv: HostLinear,
    out: HostLinear,
    ff_inner: HostLinear,
    ff_outer: HostLinear,
    norm_1: HostNorm,
    norm_2: HostNorm,
}

impl HostEncoderLayer {
    fn new(l: &TransformerEncoderLayer) -> Result<HostEncoderLayer> {
        let m = &l.mha;
        Ok(HostEncoderLayer {
            qkv: HostLinear::for_rows_stacked(&[&m.query, &m.key, &m.value])?,
            out: HostLinear::for_rows(&m.output)?,
            ff_inner: HostLinear::for_rows(&l.pwff.linear_inner)?,
            ff_outer: HostLinear::for_rows(&l.pwff.linear_outer)?,
            norm_1: HostNorm::new(&l.norm_1)?,
            norm_2: HostNorm::new(&l.norm_2)?,
        })
    }

    /// The layer on the memory's rows in place, each window's tokens attending to its own
    /// (the padded tokens are not among the rows: burn masks them as keys).
    fn apply(&self, memory: &mut Memory, d: usize, heads: usize) {
        let rows = memory.rows.len() / d;
        let scale = 1.0 / ((d / heads) as f32).sqrt();
        let qkv = self.qkv.apply(&memory.rows, rows);
        let mut ctx = vec![0.0f32; rows * d];
        for span in &memory.spans {
            let n = span.len();
            let (mut q, mut k, mut v) = (
                Vec::with_capacity(n * d),
                Vec::with_capacity(n * d),
                Vec::with_capacity(n * d),
            );
            for row in qkv[span.start * 3 * d..span.end * 3 * d].chunks_exact(3 * d) {
                q.extend_from_slice(&row[..d]);
                k.extend_from_slice(&row[d..2 * d]);
                v.extend_from_slice(&row[2 * d..]);
            }
            let out = &mut ctx[span.start * d..span.end * d];
            attend_rows(&q, &k, &v, (d, heads), scale, out);
        }
        let o = self.out.apply(&ctx, rows);
        self.norm_1.add_norm(&mut memory.rows, &o);
        let mut h = self.ff_inner.apply(&memory.rows, rows);
        h.par_chunks_mut(ROWS_PARALLEL_MIN / 4)
            .for_each(|c| c.iter_mut().for_each(|v| *v = v.max(0.0)));
        let f = self.ff_outer.apply(&h, rows);
        self.norm_2.add_norm(&mut memory.rows, &f);
    }
}

/// The decoder of an [`Aft`] with what its steps need besides the memory: the input
/// embeddings, the time encoding, the output head and the standardisations; and its encoder's
/// layers where this module computes them as burn does.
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
    /// Every decoder layer's cross-attention key and value projections side by side
    /// (`[d][2 L d]`: layer 0's keys, its values, layer 1's keys, …), applied to the memory once
    /// per window as one product.
    memory_kv: HostLinear,
    /// Per decoder layer and head, the reassociated cross-attention's weights
    /// ([`head_weights`]; none with feedback).
    reassociation: Vec<Vec<HeadWeights>>,
    /// The encoder's layers and heads, `None` where burn encodes ([`supported_encoder`]).
    encoder: Option<(Vec<HostEncoderLayer>, usize)>,
    /// The fixed point's tolerance asked for ([`HostDecoder::with_fixed_point`]; in effect as
    /// [`HostDecoder::fixed_point`] says), `None` a step at a time.
    fixed_point: Option<f32>,
    /// The fixed point's passes and the steps it left to the decoding a step at a time, so far
    /// over every decoding (shared by clones).
    passes: std::sync::Arc<[std::sync::atomic::AtomicUsize; 2]>,
    /// Over the feed-forward's second layers' products of one row so far, the inputs whose
    /// weight rows they read (nonzero, [`HostLinear::apply_sparse`]) and all their inputs
    /// (shared by clones).
    feed_forward_reads: std::sync::Arc<[std::sync::atomic::AtomicUsize; 2]>,
    /// Whether those products read every weight row ([`HostDecoder::with_dense_feed_forward`]).
    dense_feed_forward: bool,
    /// The first decoder layer's self-attention projections of the fed pose's embedding,
    /// composed: `A = W_qkv W_t` (`[6][3d]`) and `a = W_qkv b_t` (`[3d]`), with `W_t` and `b_t`
    /// the pose embedding's weights and bias. A step's input row is the fed pose's embedding
    /// plus parts known before the first step (the prior's and the query time's embeddings), so
    /// its projections are those parts' (one product of every step's rows, [`FirstQkv`]) plus
    /// `A z + a` for the standardised pose `z`: 18 multiply-adds per output a step, where the
    /// layer's product read its 3 d² weights (at paper size 3.1 MB a step, 5 % of the weights a
    /// cached step reads). `None` without feedback.
    pose_qkv: Option<(Vec<f32>, Vec<f32>)>,
}

/// The first decoder layer's self-attention projections of the parts of every step's input
/// row that do not depend on the fed pose ([`HostDecoder::pose_qkv`]), `[B][steps][3d]`, for
/// the steps left to decode.
struct FirstQkv {
    rows: Vec<f32>,
    steps: usize,
}

/// `A = W_qkv W_t` and `a = W_qkv b_t` of [`HostDecoder::pose_qkv`], summed in f64: `qkv`'s
/// weights `[3d][d]`, the embedding's `[d][6]` and its bias.
fn compose_pose_qkv(qkv: &HostLinear, embed: &HostLinear) -> (Vec<f32>, Vec<f32>) {
    let (d, out, k) = (qkv.inp, qkv.out, embed.inp);
    debug_assert_eq!(embed.out, d);
    let mut a = vec![0.0f32; k * out];
    let mut bias = vec![0.0f32; out];
    for j in 0..out {
        let row = &qkv.w[j * d..(j + 1) * d];
        for c in 0..k {
            let v: f64 = (0..d)
                .map(|m| row[m] as f64 * embed.w[m * k + c] as f64)
                .sum();
            a[c * out + j] = v as f32;
        }
        let v: f64 = (0..d).map(|m| row[m] as f64 * embed.b[m] as f64).sum();
        bias[j] = v as f32;
    }
    (a, bias)
}

/// Whether this module computes an encoder layer as burn does.
fn supported_encoder(layer: &TransformerEncoderLayer) -> bool {
    !layer.norm_first
        && matches!(layer.pwff.activation, Activation::Relu(_))
        && !layer.mha.quiet_softmax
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
                    ff_outer: HostLinear::new(&l.pwff.linear_outer)?.reading_input_rows(),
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
        let memory_kv = HostLinear::for_rows_stacked(
            &model
                .decoder
                .layers
                .iter()
                .flat_map(|l| [&l.cross_attn.key, &l.cross_attn.value])
                .collect::<Vec<_>>(),
        )?;
        let d = model.decoder.d_model;
        let feedback = model.feedback() == Feedback::Outputs;
        let target_embed = HostLinear::new(&model.target_embed)?;
        let pose_qkv = match layers.first() {
            Some(l) if feedback => Some(compose_pose_qkv(&l.self_qkv, &target_embed)),
            _ => None,
        };
        // (Never reassociated with feedback: [`HostDecoder::reassociates`].)
        let reassociation = match feedback {
            true => Vec::new(),
            false => (0..layers.len())
                .map(|l| head_weights(&memory_kv, l, d, heads))
                .collect(),
        };
        Ok(Some(HostDecoder {
            feedback,
            d: model.decoder.d_model,
            heads,
            layers,
            target_embed,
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
            memory_kv,
            reassociation,
            encoder: if model.encoder.layers.iter().all(supported_encoder) {
                let layers = model
                    .encoder
                    .layers
                    .iter()
                    .map(HostEncoderLayer::new)
                    .collect::<Result<Vec<_>>>()?;
                let heads = model.encoder.layers.first().map_or(1, |l| l.mha.n_heads);
                Some((layers, heads))
            } else {
                None
            },
            fixed_point: None,
            passes: Default::default(),
            feed_forward_reads: Default::default(),
            dense_feed_forward: false,
            pose_qkv,
        }))
    }

    /// The encoder's memory of every window of `batch` ([`Aft::encode`]), its padded tokens
    /// left out: the first half of [`HostDecoder::decode`]. The tokens are embedded by burn;
    /// the encoder's layers run here where [`HostDecoder::new`] copied them (else in burn), on
    /// the unpadded tokens only, each window's attending to its own.
    pub fn memory(&self, model: &Aft, batch: &Batch) -> Result<Memory> {
        let pad = bools(batch.token_pad.clone())?;
        let [b, n] = batch.token_pad.dims();
        let Some((layers, heads)) = &self.encoder else {
            let memory = floats(model.encode(batch))?;
            return Ok(Memory::unpadded(&memory, &pad, b, n, self.d));
        };
        let x = floats(model.embedded_tokens(batch))?;
        let mut memory = Memory::unpadded(&x, &pad, b, n, self.d);
        for layer in layers {
            layer.apply(&mut memory, self.d, *heads);
        }
        Ok(memory)
    }

    /// Whether the encoder's layers run on the host ([`HostDecoder::memory`]).
    pub fn encodes(&self) -> bool {
        self.encoder.is_some()
    }

    /// The decoder layers' weights also kept in IEEE half precision:
    /// [`HostDecoder::with_step_weights`] with [`StepWeights::Half`].
    pub fn with_half_step_weights(self) -> HostDecoder {
        self.with_step_weights(StepWeights::Half)
    }

    /// The decoder layers' weights also kept in fewer bits, read by the products of fewer than
    /// [`REDUCED_MAX_ROWS`] rows: the autoregressive steps, which are bound by reading every
    /// weight once per step (58.7 MB at paper size in f32, 29.4 MB in half precision, 14.7 MB
    /// in 8-bit integers and their scales; still bound by memory bandwidth, ~15 GB/s on this
    /// project's two cores, not by widening the integers). [`StepWeights::Half`] rounds each weight to 11 significant bits (a
    /// relative rounding of at most 2⁻¹¹); [`StepWeights::Int8`] to one of 255 levels of its
    /// output's largest magnitude (a rounding of at most 1/254 of it), [`StepWeights::Int16`]
    /// to one of 65535 (and the rows they multiply to 16 bits as well, [`Int16Rows`]). Activations,
    /// accumulations and the one pass stay in f32. The poses then differ from burn's by the
    /// weights' rounding (`tests/host.rs`), so it is a choice (`aftvo fuse --half-weights`,
    /// `--int16-weights`, `--int8-weights`), not the default; [`StepWeights::F32`] drops the copies. With reduced
    /// weights the steps are decoded one at a time (not as a fixed point, whose passes of many
    /// rows read the f32 weights).
    pub fn with_step_weights(mut self, kind: StepWeights) -> HostDecoder {
        for l in &mut self.layers {
            for lin in [
                &mut l.self_qkv,
                &mut l.self_out,
                &mut l.cross_q,
                &mut l.cross_out,
                &mut l.ff_inner,
                &mut l.ff_outer,
            ] {
                lin.make_reduced(kind);
            }
        }
        self
    }

    /// With feedback, every window's steps decoded as a fixed point ([`HostDecoder::
    /// fixed_point_steps`]): passes over all the undecided steps at once, each reading the
    /// weights once for all of them, until every step's fed pose is within `tol` standard
    /// deviations of its predecessor's decoded pose (`aftvo fuse --fixed-point`, with
    /// [`FIXED_POINT_TOL`]); `None` (the default) decodes a step at a time. A decoder without
    /// feedback runs its one pass either way. The passes a window takes depend on the weights:
    /// how much a step's pose moves the next one's. At paper size with untrained weights 5
    /// passes for 20 steps took 0.46–0.55 of the time of the steps one at a time (the decoder
    /// alone), and a model trained for two epochs 2.6 passes per window; a small model trained
    /// to convergence (`configs/aft-report-paper-decoder.toml`) cut its residuals by only ~3×
    /// per pass, took 8–14 passes and was slower than its steps (docs/performance.md), so it
    /// is a choice, not the default.
    pub fn with_fixed_point(mut self, tol: Option<f32>) -> HostDecoder {
        self.fixed_point = tol;
        self
    }

    /// The fixed point's tolerance, `None` where the steps are decoded one at a time
    /// ([`HostDecoder::with_fixed_point`]): none asked for, a decoder without feedback, or
    /// reduced step weights (for products of a few rows: the steps one at a time), in whichever
    /// order they were set.
    pub fn fixed_point(&self) -> Option<f32> {
        self.fixed_point
            .filter(|_| self.feedback && self.step_weights() == StepWeights::F32)
    }

    /// The same decoder with the feed-forward's second layers read whole by the products of one
    /// row, their zero inputs' rows too (as before [`HostLinear::apply_sparse`]): what the
    /// benchmark compares with.
    pub fn with_dense_feed_forward(mut self) -> HostDecoder {
        self.dense_feed_forward = true;
        self
    }

    /// [`HostDecoder::feed_forward_density`]'s counts so far: the inputs whose rows were read
    /// and all the inputs.
    pub fn feed_forward_reads(&self) -> [usize; 2] {
        [0, 1].map(|k| self.feed_forward_reads[k].load(std::sync::atomic::Ordering::Relaxed))
    }

    /// The share of the feed-forward's second layers' weights that their products of one row
    /// (the steps a step at a time) read so far: only the rows of the ReLU's nonzero outputs
    /// ([`HostLinear::apply_sparse`]); `None` before any.
    pub fn feed_forward_density(&self) -> Option<f64> {
        let [read, all] = self.feed_forward_reads();
        (all > 0).then(|| read as f64 / all as f64)
    }

    /// The fixed point's passes over every decoding so far ([`HostDecoder::with_fixed_point`]).
    pub fn fixed_point_passes(&self) -> usize {
        self.passes[0].load(std::sync::atomic::Ordering::Relaxed)
    }

    /// The steps the fixed point left to the decoding a step at a time (slow to converge), over
    /// every decoding so far.
    pub fn fixed_point_steps_left(&self) -> usize {
        self.passes[1].load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Whether the steps read half-precision weights ([`HostDecoder::with_half_step_weights`]).
    pub fn half_step_weights(&self) -> bool {
        self.step_weights() == StepWeights::Half
    }

    /// The weights the steps read ([`HostDecoder::with_step_weights`]).
    pub fn step_weights(&self) -> StepWeights {
        match self
            .layers
            .first()
            .and_then(|l| l.ff_inner.reduced.as_ref())
        {
            None => StepWeights::F32,
            Some(Reduced::Half(_)) => StepWeights::Half,
            Some(Reduced::Int8 { .. }) => StepWeights::Int8,
            Some(Reduced::Int16 { .. }) => StepWeights::Int16,
        }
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
    /// from (its token embedding runs in burn).
    pub fn decode(&self, model: &Aft, batch: &Batch) -> Result<Vec<f32>> {
        self.decode_memory(&self.memory(model, batch)?, batch)
    }

    /// [`HostDecoder::decode`] with a guess of every step's pose (`guess`, `[B][U][6]`, not a
    /// number where there is none): where the steps are decoded as a fixed point
    /// ([`HostDecoder::with_fixed_point`]), its first pass feeds each step the guess for the
    /// step before it where there is one, instead of that step's prior. A stream's previous
    /// window decoded most of the same steps (`StreamFuser` guesses with them). The poses do
    /// not depend on the guess beyond the tolerance (a step is decided only once its fed pose
    /// agrees with its predecessor's decoded one); the passes do.
    pub fn decode_guessed(
        &self,
        model: &Aft,
        batch: &Batch,
        guess: Option<&[f32]>,
    ) -> Result<Vec<f32>> {
        self.decode_memory_guessed(&self.memory(model, batch)?, batch, guess)
    }

    /// Per decoder layer and window, the memory's keys and values for the cross-attention:
    /// every layer's projections of every window's tokens in one product.
    fn memory_keys_values(&self, memory: &Memory) -> Vec<Vec<KeysValues>> {
        let d = self.d;
        let kv = self.memory_kv.apply(&memory.rows, memory.rows.len() / d);
        let width = 2 * self.layers.len() * d;
        (0..self.layers.len())
            .map(|l| {
                memory
                    .spans
                    .iter()
                    .map(|span| {
                        let mut kv_w = KeysValues::default();
                        for t in span.clone() {
                            let at = t * width + 2 * l * d;
                            kv_w.keys.extend_from_slice(&kv[at..at + d]);
                            kv_w.values.extend_from_slice(&kv[at + d..at + 2 * d]);
                        }
                        kv_w
                    })
                    .collect()
            })
            .collect()
    }

    /// Whether the one pass's cross-attention multiplies its queries by the key and value
    /// weights instead of the memory (`S = (Q W_kᵀ) Mᵀ`, `C = (P M) W_v + b_v`: the keys'
    /// bias adds a constant to each row of scores, which the softmax ignores, and each row of
    /// `P` sums to 1), as [`reassociated_attention`] computes it. Per layer and window of `n`
    /// tokens and `r` steps, projecting the memory costs `2 n d² + 2 r n d` multiply-adds, the
    /// reassociated products `2 r d² + 2 h r n d`: at paper size (n 138, r 20, d 512, h 4)
    /// 0.9 against 3.0 × 10⁸ for the four layers. Never with feedback: the steps would multiply
    /// one row by the key and value weights each (bound by reading the weights already).
    fn reassociates(&self, memory: &Memory, u: usize) -> bool {
        let (d, h) = (self.d, self.heads);
        let (projected, reassociated) = memory.spans.iter().fold((0, 0), |(p, q), span| {
            let n = span.len();
            (
                p + 2 * n * d * d + 2 * u * n * d,
                q + 2 * u * d * d + 2 * h * u * n * d,
            )
        });
        !self.feedback && reassociated < projected
    }

    /// The second half of [`HostDecoder::decode`]: the decoding of `batch` attending to its
    /// windows' `memory` ([`HostDecoder::memory`] of the same batch).
    pub fn decode_memory(&self, memory: &Memory, batch: &Batch) -> Result<Vec<f32>> {
        self.decode_memory_guessed(memory, batch, None)
    }

    /// [`HostDecoder::decode_memory`] with a guess of the steps' poses
    /// ([`HostDecoder::decode_guessed`]).
    fn decode_memory_guessed(
        &self,
        memory: &Memory,
        batch: &Batch,
        guess: Option<&[f32]>,
    ) -> Result<Vec<f32>> {
        let b = memory.spans.len();
        let [_, u] = batch.query_pos.dims();
        let reassociate = self.reassociates(memory, u);
        // Per layer and window, the memory's keys and values for the cross-attention (not
        // needed where it is reassociated).
        let memory_kv: Vec<Vec<KeysValues>> = if reassociate {
            Vec::new()
        } else {
            self.memory_keys_values(memory)
        };
        let pos = ints(batch.query_pos.clone())?;
        let prior = floats(batch.prior.clone())?;
        let mut state = State {
            memory: memory_kv,
            raw: reassociate.then_some(memory),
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
            return Ok(self.run(x, u, &mut state, &inputs, 0..u, None, None));
        }
        if let Some(tol) = self.fixed_point() {
            let guess = guess.filter(|g| g.len() == b * u * 6);
            return self.fixed_point_steps(&mut state, &inputs, b, tol, guess);
        }
        let mut out = vec![0.0f32; b * u * 6];
        self.steps_one_at_a_time(&mut state, &inputs, b, 0, &mut out)?;
        Ok(out)
    }

    /// Decodes steps `start..U` of every window one at a time, the first fed the pose of step
    /// `start - 1` in `out` (`[B][U][6]`; the start token, zeros, at step 0), each later one the
    /// pose before it, into `out`. One window's steps (a stream's) run on two threads that spin
    /// between products ([`Team`]).
    fn steps_one_at_a_time(
        &self,
        state: &mut State<'_>,
        inputs: &Inputs,
        b: usize,
        start: usize,
        out: &mut [f32],
    ) -> Result<()> {
        let u = inputs.u;
        let mut previous: Vec<f32> = match start {
            0 => vec![0.0f32; b * 6],
            _ => (0..b)
                .flat_map(|w| out[(w * u + start - 1) * 6..(w * u + start) * 6].to_vec())
                .collect(),
        };
        // The first layer's projections of the steps' parts known now, in one product.
        let first = match (&self.pose_qkv, self.layers.first()) {
            (Some(_), Some(layer)) if u - start > 1 => {
                let x = self.embed(inputs, start..u, None, b)?;
                Some(FirstQkv {
                    rows: layer.self_qkv.apply(&x, b * (u - start)),
                    steps: u - start,
                })
            }
            _ => None,
        };
        let mut steps = |team: Option<&Team>| -> Result<()> {
            for step in start..u {
                let x = self.embed(inputs, step..step + 1, Some(&previous), b)?;
                let qkv = first
                    .as_ref()
                    .map(|f| self.first_qkv(f, step - start, &previous, b));
                let y = self.run(x, 1, state, inputs, step..step + 1, team, qkv);
                for w in 0..b {
                    out[(w * u + step) * 6..(w * u + step + 1) * 6]
                        .copy_from_slice(&y[w * 6..(w + 1) * 6]);
                }
                previous = y;
            }
            Ok(())
        };
        if b == 1 && rayon::current_num_threads() >= 2 {
            Team::run(|team| steps(Some(team)))
        } else {
            steps(None)
        }
    }

    /// The autoregressive steps of every window decoded as a fixed point (Jacobi iteration, as
    /// in parallel decoding of translations): each pass runs every step not yet decided at
    /// once, one product of several rows per weight (the weights read once for all of them,
    /// where a step at a time reads them per step), fed the poses the previous pass decoded (at
    /// first each step the prior of the step before it; the first step its start token). A
    /// pass decides its first step (whose input was decided) and each following step whose fed
    /// pose was, in every window, within `tol` standard deviations (per component, the
    /// targets') of the pose this pass decoded for the step before it; the steps from the first
    /// that was not are dropped from the self-attention's cache and run again, fed this pass's
    /// poses. From the second pass on, where the largest residual fell too slowly for the rest
    /// to converge in a third of as many passes as steps remain ([`PASSES_PER_STEP`]), the rest
    /// are decoded a step at a time. So at most `U` passes, and every decided pose is
    /// the sequential decoding's up to inputs within `tol` of its own (`tests/host.rs` holds
    /// both to burn's).
    fn fixed_point_steps(
        &self,
        state: &mut State<'_>,
        inputs: &Inputs,
        b: usize,
        tol: f32,
        guess: Option<&[f32]>,
    ) -> Result<Vec<f32>> {
        let u = inputs.u;
        let d = self.d;
        // The poses fed to every step, `[B][U][6]`: the start token (zeros) at the first step,
        // at the others the guess for the step before where there is one (a finite pose),
        // else its prior (the measurements' inverse-variance fusion, which every window
        // carries whether the model reads it or not).
        let mut fed = vec![0.0f32; b * u * 6];
        for w in 0..b {
            for s in 1..u {
                let at = (w * u + s - 1) * 6;
                let p = match guess.map(|g| &g[at..at + 6]) {
                    Some(g) if g.iter().all(|v| v.is_finite()) => g,
                    _ => &inputs.prior[(w * u + s - 1) * 12..(w * u + s - 1) * 12 + 6],
                };
                fed[(w * u + s) * 6..(w * u + s + 1) * 6].copy_from_slice(p);
            }
        }
        let mut out = vec![0.0f32; b * u * 6];
        let mut start = 0;
        let mut passes = 0usize;
        let mut last_worst: Option<f32> = None;
        while start < u {
            let r = u - start;
            let mut rows_fed = Vec::with_capacity(b * r * 6);
            for w in 0..b {
                rows_fed.extend_from_slice(&fed[(w * u + start) * 6..(w * u + u) * 6]);
            }
            let x = self.embed(inputs, start..u, Some(&rows_fed), b)?;
            let y = self.run(x, r, state, inputs, start..u, None, None);
            passes += 1;
            // Per undecided step after the first, how far its fed pose was from the pose this
            // pass decoded for the step before it: the largest of every window's components,
            // in the targets' standard deviations (not a number: infinitely far).
            let residual: Vec<f32> = (start + 1..u)
                .map(|s| {
                    (0..b)
                        .flat_map(|w| {
                            let given = &fed[(w * u + s) * 6..(w * u + s + 1) * 6];
                            let made = &y[(w * r + s - 1 - start) * 6..(w * r + s - start) * 6];
                            (0..6).map(move |k| (given[k] - made[k]).abs() / self.target_std[k])
                        })
                        .fold(
                            0.0f32,
                            |m, e| if e.is_nan() { f32::INFINITY } else { m.max(e) },
                        )
                })
                .collect();
            // Decided: the first step and each after it whose fed pose was within `tol`.
            let next = start + 1 + residual.iter().take_while(|&&e| e <= tol).count();
            let worst = residual.iter().copied().fold(0.0f32, f32::max);
            for w in 0..b {
                for s in start..next {
                    let i = (w * r + s - start) * 6;
                    out[(w * u + s) * 6..(w * u + s + 1) * 6].copy_from_slice(&y[i..i + 6]);
                }
                // This pass's poses feed the next pass's steps.
                for s in start + 1..u {
                    let i = (w * r + s - 1 - start) * 6;
                    fed[(w * u + s) * 6..(w * u + s + 1) * 6].copy_from_slice(&y[i..i + 6]);
                }
            }
            for layer in &mut state.steps {
                for cache in layer.iter_mut() {
                    cache.keys.truncate(next * d);
                    cache.values.truncate(next * d);
                }
            }
            // The passes the rest would take at the rate the worst residual fell in this pass.
            let rate = last_worst.map(|w| worst / w);
            last_worst = Some(worst);
            let remaining = match rate {
                Some(q) if q < 1.0 => (tol / worst).ln() / q.ln(),
                Some(_) => f32::INFINITY,
                None => 0.0,
            };
            start = next;
            if start < u && remaining > (u - start) as f32 / PASSES_PER_STEP {
                // Too slow to converge: the rest a step at a time.
                self.passes[1].fetch_add(u - start, std::sync::atomic::Ordering::Relaxed);
                self.steps_one_at_a_time(state, inputs, b, start, &mut out)?;
                break;
            }
        }
        self.passes[0].fetch_add(passes, std::sync::atomic::Ordering::Relaxed);
        Ok(out)
    }

    /// Pose component `k`'s value `x` in the targets' standard units, as the decoder is fed it.
    fn standardise(&self, x: f32, k: usize) -> f32 {
        (x - self.target_mean[k]) / self.target_std[k]
    }

    /// The first layer's self-attention projections of the input rows of `first`'s step `i`
    /// (`[B][3d]`, the windows' fed poses `previous`, `[B][6]`): the parts known before the
    /// first step (`first`) plus `A z + a` ([`HostDecoder::pose_qkv`]), `z` the standardised
    /// pose.
    fn first_qkv(&self, first: &FirstQkv, i: usize, previous: &[f32], b: usize) -> Vec<f32> {
        let (a, bias) = self
            .pose_qkv
            .as_ref()
            .expect("the first layer's pose projections (HostDecoder::pose_qkv)");
        let out = bias.len();
        let mut q = Vec::with_capacity(b * out);
        for w in 0..b {
            let at = (w * first.steps + i) * out;
            q.extend(
                first.rows[at..at + out]
                    .iter()
                    .zip(bias)
                    .map(|(r, c)| r + c),
            );
            let row = &mut q[w * out..(w + 1) * out];
            for k in 0..6 {
                let z = self.standardise(previous[w * 6 + k], k);
                for (o, v) in row.iter_mut().zip(&a[k * out..(k + 1) * out]) {
                    *o += z * v;
                }
            }
        }
        q
    }

    /// The decoder's input rows of `steps` of every window (`[B × steps][d]`): the previous
    /// poses (`fed`, `[B][steps][6]`, with feedback), each step's prior and its query's time.
    fn embed(
        &self,
        inputs: &Inputs,
        steps: std::ops::Range<usize>,
        fed: Option<&[f32]>,
        b: usize,
    ) -> Result<Vec<f32>> {
        let (d, r, u) = (self.d, steps.len(), inputs.u);
        debug_assert!(fed.is_none_or(|f| f.len() == b * r * 6));
        let mut x = match fed {
            Some(previous) => {
                let z: Vec<f32> = previous
                    .chunks_exact(6)
                    .flat_map(|p| (0..6).map(|k| self.standardise(p[k], k)))
                    .collect();
                self.target_embed.apply(&z, b * r)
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
                        dst[k] = self.standardise(src[k], k);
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
    ///
    /// `first_qkv`: the first layer's self-attention projections of `x`, where the caller has
    /// them ([`HostDecoder::first_qkv`]).
    #[allow(clippy::too_many_arguments)]
    fn run(
        &self,
        mut x: Vec<f32>,
        r: usize,
        state: &mut State<'_>,
        inputs: &Inputs,
        steps: std::ops::Range<usize>,
        team: Option<&Team>,
        mut first_qkv: Option<Vec<f32>>,
    ) -> Vec<f32> {
        // The one-row products on `team`'s two threads where it is given.
        let apply = |lin: &HostLinear, x: &[f32], rows: usize| match team {
            Some(team) if rows == 1 && !lin.w.is_empty() => lin.apply_team(x, team),
            _ => lin.apply(x, rows),
        };
        let (d, heads, b) = (self.d, self.heads, state.windows);
        let scale = 1.0 / ((d / heads) as f32).sqrt();
        let rows = b * r;
        let mut ctx = vec![0.0f32; rows * d];
        for (l, layer) in self.layers.iter().enumerate() {
            // Self-attention over the window's steps so far (causal by construction).
            let qkv = match first_qkv.take() {
                Some(qkv) if l == 0 => qkv,
                _ => apply(&layer.self_qkv, &x, rows),
            };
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
            let o = apply(&layer.self_out, &ctx, rows);
            layer.norm_1.add_norm(&mut x, &o);
            // Cross-attention to the window's memory.
            let q = apply(&layer.cross_q, &x, rows);
            for w in 0..b {
                let rows_w = w * r * d..(w + 1) * r * d;
                if let Some(raw) = state.raw {
                    let span = &raw.spans[w];
                    reassociated_attention(
                        &q[rows_w.clone()],
                        &raw.rows[span.start * d..span.end * d],
                        &self.reassociation[l],
                        (d, heads),
                        scale,
                        &mut ctx[rows_w],
                    );
                    continue;
                }
                let mem = &state.memory[l][w];
                if r >= ATTEND_GEMM_MIN_ROWS {
                    attend_rows(
                        &q[rows_w.clone()],
                        &mem.keys,
                        &mem.values,
                        (d, heads),
                        scale,
                        &mut ctx[rows_w],
                    );
                    continue;
                }
                for i in 0..r {
                    let at = (w * r + i) * d;
                    let (q, ctx) = (&q[at..at + d], &mut ctx[at..at + d]);
                    match team {
                        // Half of the heads on each thread, where there are two.
                        Some(team) if heads >= 2 => {
                            attend_team(q, &mem.keys, &mem.values, heads, scale, ctx, team)
                        }
                        _ => attend(q, &mem.keys, &mem.values, heads, scale, ctx),
                    }
                }
            }
            let o = apply(&layer.cross_out, &ctx, rows);
            layer.norm_2.add_norm(&mut x, &o);
            // Feed-forward.
            let mut h = apply(&layer.ff_inner, &x, rows);
            for v in &mut h {
                *v = v.max(0.0);
            }
            // On one row, only the weight rows of the ReLU's nonzero outputs.
            let sparse = (rows == 1 && !self.dense_feed_forward)
                .then(|| layer.ff_outer.apply_sparse(&h, team))
                .flatten();
            if rows == 1 {
                use std::sync::atomic::Ordering::Relaxed;
                let inp = layer.ff_outer.inp;
                self.feed_forward_reads[1].fetch_add(inp, Relaxed);
                let read = sparse.as_ref().map_or(inp, |(_, n)| *n);
                self.feed_forward_reads[0].fetch_add(read, Relaxed);
            }
            let f = match sparse {
                Some((y, _)) => y,
                None => apply(&layer.ff_outer, &h, rows),
            };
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
struct State<'a> {
    /// Per layer and window, the memory's keys and values (empty where `raw` is set).
    memory: Vec<Vec<KeysValues>>,
    /// The memory itself where the cross-attention is reassociated
    /// ([`HostDecoder::reassociates`]).
    raw: Option<&'a Memory>,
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

/// Each row of `s` (rows of `len`) replaced by its softmax: `exp(s - max) / sum`.
fn softmax_rows(s: &mut [f32], len: usize) {
    for row in s.chunks_exact_mut(len.max(1)) {
        let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let mut sum = 0.0f32;
        for v in row.iter_mut() {
            *v = (*v - max).exp();
            sum += *v;
        }
        for v in row.iter_mut() {
            *v /= sum;
        }
    }
}

/// The heads' contexts (`parts[h]`: `[rows][d_k]`) side by side into `ctx` (`[rows][d]`).
fn heads_into(parts: &[Vec<f32>], d: usize, ctx: &mut [f32]) {
    let dk = d / parts.len().max(1);
    for (h, c) in parts.iter().enumerate() {
        for (i, src) in c.chunks_exact(dk).enumerate() {
            ctx[i * d + h * dk..i * d + (h + 1) * dk].copy_from_slice(src);
        }
    }
}

/// One `gemm` product `dst[m][n] = beta · lhs[m][k] · rhs[k][n]` on the calling thread, `dst`
/// contiguous (`[m][n]`), `lhs` and `rhs` each given by its pointer and its (row, column)
/// strides.
///
/// # Safety
/// `dst` points to `m × n` writable values; every element of `lhs` and `rhs` the strides reach
/// (`i · row + j · column` for `i`, `j` inside the shapes) is readable.
unsafe fn strided_product(
    (m, n, k): (usize, usize, usize),
    dst: *mut f32,
    lhs: (*const f32, isize, isize),
    rhs: (*const f32, isize, isize),
    beta: f32,
) {
    // SAFETY: the caller's.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            n as isize,
            false,
            lhs.0,
            lhs.2,
            lhs.1,
            rhs.0,
            rhs.2,
            rhs.1,
            0.0,
            beta,
            false,
            false,
            false,
            gemm::Parallelism::None,
        )
    }
}

/// Per head, the weights of decoder layer `l`'s reassociated cross-attention
/// ([`reassociated_attention`]), with their panels.
#[derive(Debug, Clone)]
struct HeadWeights {
    /// `W_k,hᵀ` (`[d_k][d]`; the keys' bias is left out: the softmax ignores it).
    key_t: HostLinear,
    /// `W_v,h` (`[d][d_k]`) with the values' bias.
    value: HostLinear,
}

/// [`HeadWeights`] of layer `l` from `kv` ([`HostDecoder::memory_kv`]: layer `l`'s keys at
/// columns `2 l d`, its values at `(2 l + 1) d`).
fn head_weights(kv: &HostLinear, l: usize, d: usize, heads: usize) -> Vec<HeadWeights> {
    let (dk, width, w) = (d / heads, kv.out, &kv.w_in_out);
    let (wk, wv) = (2 * l * d, (2 * l + 1) * d);
    assert!(kv.inp == d && width >= wv + d && w.len() == d * width);
    (0..heads)
        .map(|h| {
            let (k0, v0) = (wk + h * dk, wv + h * dk);
            let key_t = (0..dk)
                .flat_map(|c| (0..d).map(move |i| w[i * width + k0 + c]))
                .collect();
            let value = (0..d)
                .flat_map(|i| w[i * width + v0..i * width + v0 + dk].iter().copied())
                .collect();
            HeadWeights {
                key_t: HostLinear::from_in_out(key_t, vec![0.0; d], dk, d),
                value: HostLinear::from_in_out(value, kv.b[v0..v0 + dk].to_vec(), d, dk),
            }
        })
        .collect()
}

/// The cross-attention of one decoder layer from the query rows `q` (`[rows][d]`) to one
/// window's memory `memory` (`[len][d]`, not projected) into `ctx` (`[rows][d]`), reassociated
/// ([`HostDecoder::reassociates`]): per head `h`, `Q' = Q_h W_k,hᵀ` (`[rows][d]`), `S = Q' Mᵀ ·
/// scale`, `P = softmax(S)`, `C_h = (P M) W_v,h + b_v,h`, the two products by the weights
/// ([`HeadWeights`]) over their panels, the two by the memory by `gemm`, the heads split across
/// rayon's pool. (The weights' products through `gemm`, reading `W_k,hᵀ` at a stride of the
/// four layers' keys and values, took a quarter of the paper-size one pass's decoder.)
fn reassociated_attention(
    q: &[f32],
    memory: &[f32],
    weights: &[HeadWeights],
    (d, heads): (usize, usize),
    scale: f32,
    ctx: &mut [f32],
) {
    let rows = q.len() / d;
    let len = memory.len() / d;
    let dk = d / heads;
    assert!(
        dk * heads == d
            && weights.len() == heads
            && q.len() == rows * d
            && ctx.len() == rows * d
            && memory.len() == len * d
    );
    if len == 0 {
        ctx.fill(0.0);
        return;
    }
    let (di, li) = (d as isize, len as isize);
    let parts: Vec<Vec<f32>> = (0..heads)
        .into_par_iter()
        .map(|h| {
            let q_h: Vec<f32> = q
                .chunks_exact(d)
                .flat_map(|row| row[h * dk..(h + 1) * dk].iter().copied())
                .collect();
            let qk = weights[h].key_t.apply(&q_h, rows);
            let mut s = vec![0.0f32; rows * len];
            let mut pm = vec![0.0f32; rows * d];
            let m = memory.as_ptr();
            // SAFETY: `qk` is `[rows][d]`, `memory` `[len][d]` (asserted above), `s`
            // `[rows][len]`, owned here.
            unsafe {
                // S = Q' · Mᵀ · scale: rhs[i][t] = M[t][i].
                strided_product(
                    (rows, len, d),
                    s.as_mut_ptr(),
                    (qk.as_ptr(), di, 1),
                    (m, 1, di),
                    scale,
                );
            }
            softmax_rows(&mut s, len);
            // SAFETY: as above; `s` now holds the weights `P`, `pm` is `[rows][d]`, owned here.
            unsafe {
                strided_product(
                    (rows, d, len),
                    pm.as_mut_ptr(),
                    (s.as_ptr(), li, 1),
                    (m, di, 1),
                    1.0,
                );
            }
            weights[h].value.apply(&pm, rows)
        })
        .collect();
    heads_into(&parts, d, ctx);
}

/// A window's cross-attention from this many query rows on runs as [`attend_rows`]'s products.
const ATTEND_GEMM_MIN_ROWS: usize = 4;

/// Scaled dot-product attention of the query rows `q` (`[rows][d]`) over `keys`/`values`
/// (`[len][d]`) with `heads` heads into `ctx` (`[rows][d]`), as [`attend`] on each row: per head two `gemm`
/// products, `S = Q Kᵀ · scale` and `softmax(S) V`, the heads split across rayon's pool (row by
/// row, the 20 rows of a paper-size one pass read each head's keys and values 20 times).
fn attend_rows(
    q: &[f32],
    keys: &[f32],
    values: &[f32],
    (d, heads): (usize, usize),
    scale: f32,
    ctx: &mut [f32],
) {
    let rows = q.len() / d;
    let len = keys.len() / d;
    let dk = d / heads;
    assert!(
        dk * heads == d
            && q.len() == rows * d
            && ctx.len() == rows * d
            && values.len() == keys.len()
    );
    if len == 0 {
        ctx.fill(0.0);
        return;
    }
    let parts: Vec<Vec<f32>> = (0..heads)
        .into_par_iter()
        .map(|h| {
            let mut s = vec![0.0f32; rows * len];
            let mut c = vec![0.0f32; rows * dk];
            let (di, li) = (d as isize, len as isize);
            // SAFETY: head `h`'s columns `h·d_k .. (h + 1)·d_k` of `q` (`[rows][d]`), `keys` and
            // `values` (`[len][d]`), their lengths asserted above: `Q` is `[rows][d_k]` and `V`
            // `[len][d_k]` at row stride `d`, `Kᵀ` `[d_k][len]` at column stride `d`; `s`
            // (`[rows][len]`) and `c` (`[rows][d_k]`) are contiguous and owned here.
            unsafe {
                let (q_h, k_h) = (q.as_ptr().add(h * dk), keys.as_ptr().add(h * dk));
                strided_product(
                    (rows, len, dk),
                    s.as_mut_ptr(),
                    (q_h, di, 1),
                    (k_h, 1, di),
                    scale,
                );
            }
            softmax_rows(&mut s, len);
            // SAFETY: as above; `s` now holds the weights.
            unsafe {
                let v_h = values.as_ptr().add(h * dk);
                strided_product(
                    (rows, dk, len),
                    c.as_mut_ptr(),
                    (s.as_ptr(), li, 1),
                    (v_h, di, 1),
                    1.0,
                );
            }
            c
        })
        .collect();
    heads_into(&parts, d, ctx);
}

/// Scaled dot-product attention of one query row over `keys`/`values` (`[len][d]`), head by
/// head, into `ctx` (`d`).
fn attend(q: &[f32], keys: &[f32], values: &[f32], heads: usize, scale: f32, ctx: &mut [f32]) {
    attend_heads(q, keys, values, (heads, 0..heads), scale, ctx);
}

/// [`attend`] on `team`'s two threads, half of the heads each: a step's cross-attention over a
/// window's memory (138 keys and values per layer at paper size, evicted from the cache by the
/// weights each step reads) had run on one thread while the other spun; the paper-size decoder
/// alone 45.4 → 42.5 ms (medians of 40 alternated decodings, untrained, stop 41).
fn attend_team(
    q: &[f32],
    keys: &[f32],
    values: &[f32],
    heads: usize,
    scale: f32,
    ctx: &mut [f32],
    team: &Team,
) {
    let (half, dk) = (heads / 2, q.len() / heads);
    let (first, second) = ctx.split_at_mut(half * dk);
    let there = &Half(second.as_mut_ptr(), second.len());
    team.both(
        || attend_heads(q, keys, values, (heads, 0..half), scale, first),
        &|| {
            // SAFETY: `there` is `second`, borrowed mutably for this call only (`Half`).
            let second = unsafe { std::slice::from_raw_parts_mut(there.0, there.1) };
            attend_heads(q, keys, values, (heads, half..heads), scale, second);
        },
    );
}

/// [`attend`] of the heads `range` of `heads` only, into `ctx` (their `range.len() · d / heads`
/// values).
fn attend_heads(
    q: &[f32],
    keys: &[f32],
    values: &[f32],
    (heads, range): (usize, std::ops::Range<usize>),
    scale: f32,
    ctx: &mut [f32],
) {
    let d = q.len();
    let dk = d / heads;
    let len = keys.len() / d;
    let mut w = vec![0.0f32; len];
    let first = range.start;
    for h in range {
        let qh = &q[h * dk..(h + 1) * dk];
        for (t, s) in w.iter_mut().enumerate() {
            *s = dot(qh, &keys[t * d + h * dk..t * d + (h + 1) * dk]) * scale;
        }
        softmax_rows(&mut w, len);
        let c = &mut ctx[(h - first) * dk..(h - first + 1) * dk];
        c.fill(0.0);
        for (t, &p) in w.iter().enumerate() {
            for (a, v) in c
                .iter_mut()
                .zip(&values[t * d + h * dk..t * d + (h + 1) * dk])
            {
                *a += p * v;
            }
        }
    }
}

/// Two threads that run an autoregressive decoding's one-row products together, the second
/// spinning between them ([`Team::run`]). Through rayon each product was a parallel operation
/// whose workers slept and woke between the ~24 products of a step: ~18 % of a paper-size int8
/// decoding's samples were the scheduler's (`perf`, stop 39).
struct Team {
    /// Jobs published so far.
    published: std::sync::atomic::AtomicUsize,
    /// The last job the helper finished.
    done: std::sync::atomic::AtomicUsize,
    /// Whether the helper thread is in [`Team::help`].
    alive: std::sync::atomic::AtomicBool,
    /// Whether the work is over (the helper returns).
    exit: std::sync::atomic::AtomicBool,
    /// Whether a job panicked on the helper.
    poisoned: std::sync::atomic::AtomicBool,
    /// The published job, valid while [`Team::both`] waits for it.
    job: std::cell::UnsafeCell<Option<*const (dyn Fn() + Sync)>>,
}

// SAFETY: `job` is written by the publishing thread before `published` is raised (release) and
// read by the helper after it sees the raise (acquire); the publisher does not return from
// `both` (so the job outlives its use) before the helper raises `done`.
unsafe impl Sync for Team {}

impl Team {
    /// `work(team)` on this thread with a helper from rayon's pool beside it (or without one,
    /// where no other thread takes the helper's task: then `work` does every part itself).
    fn run<R: Send>(work: impl FnOnce(&Team) -> R + Send) -> R {
        use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
        let team = Team {
            published: AtomicUsize::new(0),
            done: AtomicUsize::new(0),
            alive: AtomicBool::new(false),
            exit: AtomicBool::new(false),
            poisoned: AtomicBool::new(false),
            job: std::cell::UnsafeCell::new(None),
        };
        let (r, ()) = rayon::join(
            || {
                let r = work(&team);
                team.exit.store(true, Ordering::Release);
                r
            },
            || team.help(),
        );
        r
    }

    /// The helper's loop: each published job, until the work is over.
    fn help(&self) {
        use std::sync::atomic::Ordering;
        if self.exit.load(Ordering::Acquire) {
            return;
        }
        // `seen` before `alive`: a job is published only once `alive` is seen, so after this
        // load (the other order could miss a job published in between, and its owner would wait
        // for it forever).
        let mut seen = self.published.load(Ordering::Acquire);
        self.alive.store(true, Ordering::Release);
        loop {
            let now = self.published.load(Ordering::Acquire);
            if now != seen {
                seen = now;
                // SAFETY: published before `seen` was raised; alive until `done` is (`Sync`).
                let job = unsafe { (*self.job.get()).expect("a published job") };
                // SAFETY: as above.
                let ok =
                    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| unsafe { (*job)() }));
                if ok.is_err() {
                    self.poisoned.store(true, Ordering::Release);
                }
                self.done.store(seen, Ordering::Release);
            } else if self.exit.load(Ordering::Acquire) {
                return;
            } else {
                std::hint::spin_loop();
            }
        }
    }

    /// `here` on this thread and `there` on the helper where it is running (else here after
    /// `here`), returning when both are done.
    fn both(&self, here: impl FnOnce(), there: &(dyn Fn() + Sync)) {
        use std::sync::atomic::Ordering;
        if !self.alive.load(Ordering::Acquire) {
            here();
            there();
            return;
        }
        // SAFETY: the pointer is used by the helper only until it raises `done`, which this
        // function waits for before returning (`there` outlives that use).
        let ptr: *const (dyn Fn() + Sync + 'static) = unsafe {
            std::mem::transmute::<*const (dyn Fn() + Sync + '_), *const (dyn Fn() + Sync)>(there)
        };
        // SAFETY: the helper reads `job` only after the raise below (`Sync`).
        unsafe { *self.job.get() = Some(ptr) };
        let id = self.published.fetch_add(1, Ordering::AcqRel) + 1;
        here();
        while self.done.load(Ordering::Acquire) != id {
            std::hint::spin_loop();
        }
        assert!(
            !self.poisoned.load(Ordering::Acquire),
            "a product panicked on the helper thread"
        );
    }
}

/// A pointer to a product's second half of outputs, written by the helper ([`Team::both`]).
struct Half(*mut f32, usize);

// SAFETY: the two halves of a product's outputs are disjoint; the helper writes its half only
// while the owner waits in `Team::both`.
unsafe impl Send for Half {}
unsafe impl Sync for Half {}

#[cfg(test)]
mod tests {
    use super::*;

    /// `x` (`[rows][inp]`) as `lin`'s 8-bit products read it on this CPU: its inputs of whole
    /// blocks of 16 rounded to 16 bits where they multiply in integers ([`Int16Rows`]), else as
    /// it is.
    fn as_int8_products_read(lin: &HostLinear, x: &[f32], rows: usize) -> Vec<f32> {
        let mut read = x.to_vec();
        if let Some(q16) = lin.int16_rows(x, rows) {
            for (r, row) in read.chunks_exact_mut(lin.inp).enumerate() {
                let (q, s) = q16.row(r);
                for (v, &q) in row.iter_mut().zip(q) {
                    *v = q as f32 * s;
                }
            }
        }
        read
    }

    /// A layer from its transposed weights `[out][in]`.
    fn transposed(w: Vec<f32>, b: Vec<f32>, inp: usize, out: usize) -> HostLinear {
        let w_in_out = transpose(&w, out, inp);
        HostLinear {
            w,
            w_in_out,
            b,
            inp,
            out,
            reduced: None,
            input_rows: None,
            packed: Packed::F32(Vec::new()),
            panels: Vec::new(),
        }
        .repacked()
        .with_panels()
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
        let halved = lin.clone().with_reduced(StepWeights::Half);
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
        // Many rows: the panels or gemm on the f32 weights, as without the copy.
        for rows in [REDUCED_MAX_ROWS, GEMM_MIN_ROWS] {
            let x = &x[..rows * inp];
            assert_eq!(halved.apply(x, rows), lin.apply(x, rows), "{rows} rows");
        }
    }

    #[test]
    fn int8_rows_round_each_weight_to_its_rows_nearest_level() {
        let mut rng = aftvo_core::rng::Rng::new(13);
        let (inp, out) = (37, 5);
        let mut w: Vec<f32> = (0..inp * out).map(|_| rng.normal() as f32 * 0.2).collect();
        // A zero row stays zero (no division by its zero scale).
        w[2 * inp..3 * inp].fill(0.0);
        let (q, scale) = quantise_rows(&w, inp, out);
        assert_eq!((q.len(), scale.len()), (inp * out, out));
        assert_eq!(scale[2], 0.0);
        for j in 0..out {
            let row = &w[j * inp..(j + 1) * inp];
            let top = row.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            assert!((scale[j] * 127.0 - top).abs() <= 1e-6 * top.max(1e-30));
            let mut extreme = false;
            for (k, v) in row.iter().enumerate() {
                let level = q[j * inp + k] as f32 * scale[j];
                assert!(
                    (v - level).abs() <= 0.5 * scale[j] * (1.0 + 1e-5),
                    "{j} {k}"
                );
                extreme |= q[j * inp + k].unsigned_abs() == 127;
            }
            assert!(
                extreme || top == 0.0,
                "row {j}: its largest weight is level ±127"
            );
        }
    }

    #[test]
    fn int8_dot_products_are_the_products_of_the_integers() {
        let mut rng = aftvo_core::rng::Rng::new(14);
        for n in (0..80).chain([511, 512, 513, 2048]) {
            let q: Vec<i8> = (0..n)
                .map(|_| (rng.normal() * 50.0).clamp(-127.0, 127.0) as i8)
                .collect();
            let x: Vec<f32> = (0..n).map(|_| rng.normal() as f32).collect();
            let exact: f64 = q.iter().zip(&x).map(|(a, b)| *a as f64 * *b as f64).sum();
            let tol = 1e-4 * (n as f64).max(1.0);
            let v = dot_int8_portable(&q, &x);
            assert!((v as f64 - exact).abs() < tol, "portable, n = {n}");
            #[cfg(target_arch = "x86_64")]
            if *AVX2_FMA {
                // SAFETY: the CPU has AVX2 and FMA.
                let v = unsafe { dot_int8_avx2(&q, &x) };
                assert!((v as f64 - exact).abs() < tol, "avx2, n = {n}");
            }
            let v = dot_int8(&q, &x);
            assert!((v as f64 - exact).abs() < tol, "dispatched, n = {n}");
        }
    }

    #[test]
    fn int8_step_weights_move_one_row_and_leave_many_rows_in_f32() {
        let mut rng = aftvo_core::rng::Rng::new(15);
        let (inp, out) = (70, 44);
        let lin = transposed(
            (0..inp * out).map(|_| rng.normal() as f32 * 0.1).collect(),
            (0..out).map(|_| rng.normal() as f32).collect(),
            inp,
            out,
        );
        let int8 = lin.clone().with_reduced(StepWeights::Int8);
        let (q, scale) = quantise_rows(&lin.w, inp, out);
        let x: Vec<f32> = (0..GEMM_MIN_ROWS * inp)
            .map(|_| rng.normal() as f32)
            .collect();
        for rows in [1, REDUCED_MAX_ROWS - 1] {
            let y = int8.apply(&x[..rows * inp], rows);
            let full = lin.apply(&x[..rows * inp], rows);
            let mut moved = 0.0f32;
            for r in 0..rows {
                for j in 0..out {
                    let e: f64 = lin.b[j] as f64
                        + (0..inp)
                            .map(|i| {
                                q[j * inp + i] as f64 * scale[j] as f64 * x[r * inp + i] as f64
                            })
                            .sum::<f64>();
                    let v = y[r * out + j];
                    assert!(
                        (v as f64 - e).abs() < 1e-4,
                        "{rows} rows, out {j}: {v} vs {e}"
                    );
                    moved = moved.max((v - full[r * out + j]).abs());
                }
            }
            assert!(moved > 0.0, "{rows} rows: the rounding changed nothing");
        }
        for rows in [REDUCED_MAX_ROWS, GEMM_MIN_ROWS] {
            let x = &x[..rows * inp];
            assert_eq!(int8.apply(x, rows), lin.apply(x, rows), "{rows} rows");
        }
        // Back to f32: the copies dropped, the products the model's again.
        let back = int8.with_reduced(StepWeights::F32);
        assert_eq!(back.apply(&x[..inp], 1), lin.apply(&x[..inp], 1));
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn rows_in_16_bits_round_to_the_nearest_level_of_their_largest_magnitude() {
        if !*AVX2_FMA {
            return;
        }
        let mut rng = aftvo_core::rng::Rng::new(21);
        // Three rows of 37 inputs: 32 rounded (two blocks), the last 5 left to f32.
        let (rows, inp) = (3, 37);
        let mut x: Vec<f32> = (0..rows * inp).map(|_| rng.normal() as f32).collect();
        x[inp + 7] = -9.5; // the second row's largest magnitude, negative
        x[2 * inp..3 * inp].fill(0.0); // a row of zeros
        // SAFETY: the CPU has AVX2 (checked above).
        let q = unsafe { Int16Rows::new(&x, rows, inp) }.expect("finite rows");
        for r in 0..rows {
            let (qr, s) = q.row(r);
            assert_eq!(qr.len(), 32);
            let row = &x[r * inp..r * inp + 32];
            let top = row.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            assert_eq!(s, top / 32767.0, "row {r}");
            for (k, (&v, &q)) in row.iter().zip(qr).enumerate() {
                if s == 0.0 {
                    assert_eq!(q, 0);
                    continue;
                }
                let level = v as f64 / s as f64;
                assert!(
                    (q as f64 - level).abs() <= 0.5 + 1e-3,
                    "row {r}, {k}: {q} for {level}"
                );
            }
        }
        assert_eq!(q.row(1).0[7], -32767);
        // A value that is not finite, in any row or lane: no rows (the products stay in f32).
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            for at in [0, 13, inp + 31] {
                let mut x = x.clone();
                x[at] = bad;
                // SAFETY: as above.
                assert!(
                    unsafe { Int16Rows::new(&x, rows, inp) }.is_none(),
                    "{bad} at {at}"
                );
            }
        }
    }

    #[test]
    fn integer_weights_multiply_16_bit_rows_without_overflow_and_keep_a_nan() {
        // The integer sums' worst case: every weight and input at its largest magnitude, in the
        // largest layer that multiplies in integers (one more input widens to f32 instead).
        for inp in [INT16_ROWS_MAX_INPUTS, INT16_ROWS_MAX_INPUTS + 16] {
            let out = 8;
            let w: Vec<f32> = (0..inp * out)
                .map(|k| if (k / inp) % 2 == 0 { 1.0 } else { -1.0 })
                .collect();
            let lin = transposed(w, vec![0.0; out], inp, out).with_reduced(StepWeights::Int8);
            let x = vec![-3.0f32; inp];
            assert_eq!(
                lin.int16_rows(&x, 1).is_some(),
                *AVX2_FMA && inp <= INT16_ROWS_MAX_INPUTS
            );
            let y = lin.apply(&x, 1);
            for (j, v) in y.iter().enumerate() {
                let e = if j % 2 == 0 { -3.0 } else { 3.0 } * inp as f32;
                assert!(
                    (v - e).abs() < 1e-5 * e.abs(),
                    "{inp} inputs, out {j}: {v} vs {e}"
                );
            }
            // A NaN in the row reaches every output, as in f32.
            let mut x = x;
            x[5] = f32::NAN;
            assert!(lin.int16_rows(&x, 1).is_none());
            assert!(lin.apply(&x, 1).iter().all(|v| v.is_nan()));
        }
        // 16-bit weights: each pair of products below 2³¹ (32767² · 2), their sums in f32, so
        // any number of inputs.
        let (inp, out) = (4 * INT16_ROWS_MAX_INPUTS, 8);
        let w: Vec<f32> = (0..inp * out)
            .map(|k| if (k / inp) % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let lin = transposed(w, vec![0.0; out], inp, out).with_reduced(StepWeights::Int16);
        let x = vec![-3.0f32; inp];
        assert_eq!(lin.int16_rows(&x, 1).is_some(), *AVX2_FMA);
        for (j, v) in lin.apply(&x, 1).iter().enumerate() {
            let e = if j % 2 == 0 { -3.0 } else { 3.0 } * inp as f32;
            assert!(
                (v - e).abs() < 1e-5 * e.abs(),
                "16-bit weights, out {j}: {v} vs {e}"
            );
        }
    }

    #[test]
    fn groups_read_side_by_side_give_each_groups_products_alone() {
        // A row's product reads its groups of four outputs in sets of two to four streams: each
        // output is exactly its group's product alone plus its bias, whatever set it was in, the
        // groups left over and the outputs past the last group included.
        let mut rng = aftvo_core::rng::Rng::new(15);
        for (inp, out) in [(64, 100), (40, 31), (48, 8), (16, 4), (32, 3)] {
            let lin = transposed(
                (0..inp * out).map(|_| rng.normal() as f32).collect(),
                (0..out).map(|_| rng.normal() as f32).collect(),
                inp,
                out,
            );
            let x: Vec<f32> = (0..inp).map(|_| rng.normal() as f32).collect();
            for kind in [
                StepWeights::F32,
                StepWeights::Half,
                StepWeights::Int8,
                StepWeights::Int16,
            ] {
                let lin = lin.clone().with_reduced(kind);
                let y = lin.apply(&x, 1);
                assert_eq!(y.len(), out);
                for (j, &got) in y.iter().enumerate() {
                    let alone = if j < out / 4 * 4 {
                        lin.dots4(j / 4 * 4, &x)[j % 4]
                    } else {
                        lin.dot1(j, &x)
                    };
                    assert_eq!(got, alone + lin.b[j], "{kind:?} {inp} × {out}, output {j}");
                }
            }
        }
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
            .with_reduced(StepWeights::Half);
            let x: Vec<f32> = (0..n).map(|_| rng.normal() as f32).collect();
            let rounded: Vec<f32> = (0..4 * n)
                .map(|k| lin.reduced.as_ref().map_or(f32::NAN, |r| r.unscaled(k)))
                .collect();
            let f32_lin = lin.clone().without_reduced();
            let int8_lin = f32_lin.clone().with_reduced(StepWeights::Int8);
            let levels: Vec<f32> = (0..4 * n)
                .map(|k| {
                    let r = int8_lin.reduced.as_ref();
                    r.map_or(f32::NAN, |r| r.unscaled(k) * r.scale(k / n))
                })
                .collect();
            let int16_lin = f32_lin.clone().with_reduced(StepWeights::Int16);
            let levels16: Vec<f32> = (0..4 * n)
                .map(|k| {
                    let r = int16_lin.reduced.as_ref();
                    r.map_or(f32::NAN, |r| r.unscaled(k) * r.scale(k / n))
                })
                .collect();
            let x16_16 = as_int8_products_read(&int16_lin, &x, 1);
            // The dispatched product (the vector kernels on this CPU) and the fallback of CPUs
            // without them; the 8-bit weights' dispatched product of `x` in 16 bits.
            let x16 = as_int8_products_read(&int8_lin, &x, 1);
            if n >= 16 && *AVX2_FMA {
                assert_ne!(x16, x, "n {n}: the row was not rounded to 16 bits");
            }
            for (name, v, w, x) in [
                ("f32", f32_lin.dots4(0, &x), lin.w.clone(), &x),
                (
                    "f32 portable",
                    f32_lin.dots4_portable(0, &x),
                    lin.w.clone(),
                    &x,
                ),
                ("half", lin.dots4(0, &x), rounded.clone(), &x),
                (
                    "half portable",
                    lin.dots4_portable(0, &x),
                    rounded.clone(),
                    &x,
                ),
                ("int8", int8_lin.dots4(0, &x), levels.clone(), &x16),
                (
                    "int8 portable",
                    int8_lin.dots4_portable(0, &x),
                    levels.clone(),
                    &x,
                ),
                ("int16", int16_lin.dots4(0, &x), levels16.clone(), &x16_16),
                (
                    "int16 portable",
                    int16_lin.dots4_portable(0, &x),
                    levels16.clone(),
                    &x,
                ),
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
    fn the_reassociated_cross_attention_is_the_attention_to_the_projected_memory() {
        let mut rng = aftvo_core::rng::Rng::new(9);
        for (d, heads, rows, len, layers) in
            [(32, 4, 7, 30, 2), (64, 1, 20, 138, 1), (48, 3, 5, 1, 2)]
        {
            let kv = transposed(
                (0..2 * layers * d * d)
                    .map(|_| rng.normal() as f32 * 0.2)
                    .collect(),
                (0..2 * layers * d).map(|_| rng.normal() as f32).collect(),
                d,
                2 * layers * d,
            );
            let q: Vec<f32> = (0..rows * d).map(|_| rng.normal() as f32).collect();
            let memory: Vec<f32> = (0..len * d).map(|_| rng.normal() as f32).collect();
            let projected = kv.apply(&memory, len);
            let scale = 1.0 / ((d / heads) as f32).sqrt();
            for l in 0..layers {
                let pick = |at: usize| -> Vec<f32> {
                    projected
                        .chunks_exact(2 * layers * d)
                        .flat_map(|row| row[at..at + d].iter().copied())
                        .collect()
                };
                let (keys, values) = (pick(2 * l * d), pick((2 * l + 1) * d));
                let mut want = vec![0.0f32; rows * d];
                attend_rows(&q, &keys, &values, (d, heads), scale, &mut want);
                let mut got = vec![f32::NAN; rows * d];
                let weights = head_weights(&kv, l, d, heads);
                reassociated_attention(&q, &memory, &weights, (d, heads), scale, &mut got);
                let diff = want
                    .iter()
                    .zip(&got)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0f32, f32::max);
                let top = want.iter().map(|a| a.abs()).fold(0.0f32, f32::max);
                assert!(top > 0.1, "d {d}, layer {l}: outputs near zero");
                assert!(
                    diff < 2e-5 * top.max(1.0),
                    "d {d}, layer {l}: {diff} on {top}"
                );
            }
        }
    }

    #[test]
    fn products_of_up_to_383_rows_over_the_panels_are_the_product() {
        let mut rng = aftvo_core::rng::Rng::new(8);
        // Every row count of a block (1–6) and several blocks; outputs not a multiple of 16
        // (a zero-padded last panel), fewer than one panel, inputs of any length; serial and
        // split across threads.
        for (inp, out, rows) in [
            (7, 5, 2),
            (33, 129, 9),
            (100, 700, 21),
            (64, 48, 13),
            (512, 2048, 20),
            (5, 16, 63),
            (40, 70, 138),
            (17, 33, GEMM_MIN_ROWS - 1),
        ] {
            let lin = transposed(
                (0..inp * out).map(|_| rng.normal() as f32).collect(),
                (0..out).map(|_| rng.normal() as f32).collect(),
                inp,
                out,
            );
            let x: Vec<f32> = (0..rows * inp).map(|_| rng.normal() as f32).collect();
            let y = lin.apply(&x, rows);
            agrees_with_double_precision(&lin, &x, rows, &y);
            #[cfg(target_arch = "x86_64")]
            if *AVX2_FMA {
                // What apply ran: the panels.
                assert_eq!(lin.apply_panels(&x, rows), y, "{inp} × {out}, {rows} rows");
            }
        }
    }

    #[test]
    fn a_sparse_row_reads_the_rows_of_its_nonzero_inputs_as_the_dense_product() {
        let mut rng = aftvo_core::rng::Rng::new(11);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        // The paper's feed-forward, and shapes with tails of inputs (past four) and outputs
        // (past eight).
        for (inp, out) in [(2048, 512), (37, 21), (64, 8), (6, 3)] {
            let lin = transposed(
                (0..inp * out).map(|_| rng.normal() as f32).collect(),
                (0..out).map(|_| rng.normal() as f32).collect(),
                inp,
                out,
            );
            // ReLU outputs: about half zero (at least two nonzero, at least one zero).
            let mut x: Vec<f32> = (0..inp).map(|_| (rng.normal() as f32).max(0.0)).collect();
            (x[0], x[1], x[inp - 1]) = (0.5, 1.5, 0.0);
            assert!(lin.apply_sparse(&x, None).is_none(), "no input rows");
            let lin = lin.reading_input_rows();
            let (y, read) = lin.apply_sparse(&x, None).expect("a sparse row");
            assert_eq!(read, x.iter().filter(|&&v| v != 0.0).count());
            agrees_with_double_precision(&lin, &x, 1, &y);
            // On a team: the same sums.
            let teamed = pool.install(|| Team::run(|team| lin.apply_sparse(&x, Some(team))));
            assert_eq!(
                teamed.map(|t| t.0).as_deref(),
                Some(&y[..]),
                "{inp} × {out}"
            );
            // Dense inputs take the dense product.
            let dense: Vec<f32> = (0..inp).map(|_| 1.0 + rng.uniform() as f32).collect();
            assert!(lin.apply_sparse(&dense, None).is_none());
            // In fewer bits, the same weights as the dense products of one row read.
            // (The 8-bit dense product reads the row in 16 bits: both read it so.)
            for kind in [
                StepWeights::Half,
                StepWeights::Int8,
                StepWeights::Int16,
                StepWeights::F32,
            ] {
                let reduced = lin.clone().with_reduced(kind);
                let x = as_int8_products_read(&reduced, &x, 1);
                let (sparse, dense) = (
                    reduced.apply_sparse(&x, None).expect("a sparse row").0,
                    reduced.apply(&x, 1),
                );
                for (j, (a, b)) in sparse.iter().zip(&dense).enumerate() {
                    assert!(
                        (a - b).abs() < 1e-4 * (1.0 + b.abs()),
                        "{kind:?} out {j}: {a} {b}"
                    );
                }
                if kind != StepWeights::F32 {
                    assert!(sparse != y, "{kind:?} read the f32 weights");
                }
            }
        }
    }

    #[test]
    fn attention_on_a_team_is_the_attention_head_by_head() {
        let mut rng = aftvo_core::rng::Rng::new(12);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        for (d, heads, len) in [(512, 4, 138), (12, 3, 7), (8, 2, 1)] {
            let mut normal =
                |n: usize| -> Vec<f32> { (0..n).map(|_| rng.normal() as f32).collect() };
            let (q, keys, values) = (normal(d), normal(len * d), normal(len * d));
            let mut alone = vec![0.0f32; d];
            attend(&q, &keys, &values, heads, 0.3, &mut alone);
            let teamed = pool.install(|| {
                Team::run(|team| {
                    let mut ctx = vec![f32::NAN; d];
                    attend_team(&q, &keys, &values, heads, 0.3, &mut ctx, team);
                    ctx
                })
            });
            assert_eq!(teamed, alone, "d {d}, {heads} heads");
            // Each head's context is a convex combination of its values.
            let dk = d / heads;
            for (j, c) in alone.iter().enumerate() {
                let column = (0..len).map(|t| values[t * d + j]);
                let (lo, hi) = column.fold((f32::MAX, f32::MIN), |(a, b), v| (a.min(v), b.max(v)));
                assert!(
                    *c >= lo - 1e-5 && *c <= hi + 1e-5,
                    "head {} output {j}",
                    j / dk
                );
            }
        }
    }

    #[test]
    fn a_team_runs_both_parts_with_or_without_its_helper() {
        use std::sync::atomic::{AtomicUsize, Ordering::SeqCst};
        // A pool of one: the helper's task runs only after the work, which then does every
        // part itself (no wait on a helper that never comes).
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let total = pool.install(|| {
                Team::run(|team| {
                    (0..200)
                        .map(|i| {
                            let (a, b) = (AtomicUsize::new(0), AtomicUsize::new(0));
                            team.both(
                                || {
                                    a.fetch_add(i, SeqCst);
                                },
                                &|| {
                                    b.fetch_add(2 * i, SeqCst);
                                },
                            );
                            a.load(SeqCst) + b.load(SeqCst)
                        })
                        .sum::<usize>()
                })
            });
            assert_eq!(total, 3 * 199 * 200 / 2, "{threads} threads");
        }
    }

    #[test]
    fn products_of_many_rows_through_gemm_are_the_product() {
        let mut rng = aftvo_core::rng::Rng::new(5);
        // Serial and split by `gemm` across threads (200 × 700 × 390 is above
        // GEMM_PARALLEL_MIN), uneven shapes, and the row count at the switch.
        const { assert!(200 * 700 * 390 >= GEMM_PARALLEL_MIN) };
        for (inp, out, rows) in [
            (7, 5, GEMM_MIN_ROWS),
            (200, 700, 390),
            (33, 129, GEMM_MIN_ROWS + 1),
        ] {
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
