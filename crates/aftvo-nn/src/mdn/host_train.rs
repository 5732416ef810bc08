//! MDN-VO's CNN trained on the CPU without burn's per-operation machinery: the forward pass of
//! [`super::host`] in training mode (batch norm with the batch's statistics) and its backward
//! pass written out, for burn's `flex` backend, whose convolutions run image by image.
//!
//! A training step ([`super::train::train_step`]) runs the encoder here, hands the features to
//! burn as a leaf that requires its gradient, lets burn run the LSTM, the head, the loss and its
//! backward pass, and runs the encoder's backward pass here from the features' gradient. The
//! encoder's gradients join burn's in the step's `GradientsParams` under the parameters' ids,
//! so Adam, gradient accumulation over micro-batches and the checkpoints are burn's as before;
//! batch norm's running statistics are updated as burn's `BatchNorm` updates them (momentum,
//! the batch's biased variance).
//!
//! Per convolution, channels-last maps `[rows][C]` (rows = images × pixels):
//! - forward: `z = conv(a)`, with batch norm `x̂ = (z − μ) / √(σ² + ε)`, `y = γ x̂ + β` (without
//!   it `y = z + b`), `a' = LeakyReLU(y)`;
//! - backward from `da'`: `dy = da' · (1 if y > 0 else 0.1)`; `dγ = Σ dy x̂`, `dβ = Σ dy`,
//!   `dz = (1/σ̂)(dx̂ − mean(dx̂) − x̂ · mean(dx̂ x̂))` with `dx̂ = γ dy`; `dW = im2col(a)ᵀ dz`
//!   and `da = col2im(dz Wᵀ)`, both `gemm` products a block of rows at a time; for the
//!   layers the forward pass computes per kernel tap ([`super::host::HostConv::taps`]), one
//!   product per tap inside the map instead (`taps_backward`).
//!
//! Each convolution's images are split across rayon's pool in parts of a fixed number of
//! output rows (`PART_ROWS`), their weight gradients summed in order (the per-tap layers, on
//! maps of at most 8 positions, on the calling thread in one part): the result does not depend
//! on the thread count (`tests/mdn.rs` runs it on 1 and 3 threads).
//!
//! `tests/mdn.rs` holds its gradients and its step to burn's within float rounding. Networks
//! this does not compute ([`TrainNet::new`]: FlowNetC's correlation, the flow head, pooling
//! instead of the 1 × 1 reduction) and other devices keep burn's own pass.

use super::host::{
    HostConv, Tap, best_ms, buffer, burn_layout, product, recycle, scratch, transpose_images,
    transpose_images_owned,
};
use super::model::MdnVo;
use crate::error::Result;
use crate::reference::floats;
use burn::module::ParamId;
use burn::tensor::Device;
use rayon::prelude::*;

/// LeakyReLU's negative slope (FlowNetS's 0.1).
const SLOPE: f32 = 0.1;

/// Batch norm of one convolution.
#[derive(Debug, Clone)]
struct TrainBn {
    gamma: Vec<f32>,
    beta: Vec<f32>,
    eps: f32,
    gamma_id: ParamId,
    beta_id: ParamId,
}

/// One convolution (weights `[k·k·C_in][C_out]`, its bias in `conv.b` or zeros) with its batch
/// norm and the ids of its parameters.
#[derive(Debug, Clone)]
struct TrainLayer {
    conv: HostConv,
    bn: Option<TrainBn>,
    weight_id: ParamId,
    bias_id: Option<ParamId>,
}

/// MDN-VO's encoder in a trainable host form: the weights of one training step.
#[derive(Debug, Clone)]
pub struct TrainNet {
    layers: Vec<TrainLayer>,
    /// The 1 × 1 reduction (with its bias), then LeakyReLU.
    reduce: TrainLayer,
}

/// What the backward pass needs of one forward pass.
#[derive(Debug)]
pub struct Cache {
    n: usize,
    /// Each convolution's input map (channels-last), the reduction's last.
    inputs: Vec<Vec<f32>>,
    /// Each input's size `(h, w)`.
    sizes: Vec<(usize, usize)>,
    /// Per convolution: `x̂` with batch norm, `y` without; the reduction's `y` last.
    pre: Vec<Vec<f32>>,
    /// Per convolution with batch norm: `1 / √(σ² + ε)` per channel.
    inv_std: Vec<Vec<f32>>,
    /// Per convolution with batch norm: the batch's mean and biased variance per channel.
    pub stats: Vec<Option<(Vec<f32>, Vec<f32>)>>,
}

/// One convolution's training passes in [`TrainNet::layer_times`], milliseconds.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TrainLayerTime {
    /// FlowNetS's name of the layer (`reduce` for the 1 × 1 reduction).
    pub layer: &'static str,
    /// The forward pass: the convolution, batch norm with the batch's statistics, LeakyReLU.
    pub forward_ms: f64,
    /// The backward pass as a training step runs it: activation, batch norm, `dW` and (past
    /// the first layer) the input's gradient.
    pub backward_ms: f64,
    /// The weight gradient alone as the backward pass computes it past the first layer:
    /// `dW = im2col(a)ᵀ dz` by `gemm` (im2col included), or per tap where
    /// [`super::host::HostConv::taps`] uses the per-tap products ([`Self::weight_grad_by`]).
    pub weight_grad_ms: f64,
    /// How [`Self::weight_grad_ms`] was computed: `im2col + gemm` or `per tap`.
    pub weight_grad_by: &'static str,
    /// The same by the direct kernel (`HostConv::weight_grad_direct`), where it computes this
    /// layer (the forward pass is direct). The backward pass uses it for the first layer only
    /// (`TrainLayer::backward`); the others keep im2col and `gemm`, or the per-tap products.
    pub weight_grad_direct_ms: Option<f64>,
}

/// The encoder's gradients of one backward pass, in burn's layouts, by parameter id.
#[derive(Debug, Default)]
pub struct TrainGrads {
    /// `(id, values, shape)`: convolution weights `[C_out, C_in, k, k]`, biases, γ and β.
    pub tensors: Vec<(ParamId, Vec<f32>, Vec<usize>)>,
}

impl TrainLayer {
    fn new(
        conv: &burn::nn::conv::Conv2d,
        bn: Option<&burn::nn::BatchNorm>,
    ) -> Result<Option<TrainLayer>> {
        let Some(host) = HostConv::new(conv, None, false)? else {
            return Ok(None);
        };
        let bn = match bn {
            Some(bn) => Some(TrainBn {
                gamma: floats(bn.gamma.val())?,
                beta: floats(bn.beta.val())?,
                eps: bn.epsilon as f32,
                gamma_id: bn.gamma.id,
                beta_id: bn.beta.id,
            }),
            None => None,
        };
        Ok(Some(TrainLayer {
            conv: host,
            bn,
            weight_id: conv.weight.id,
            bias_id: conv.bias.as_ref().map(|b| b.id),
        }))
    }

    /// Forward over `n` images (`[n][h][w][cin]`): the output map, `x̂` or `y`, `1/σ̂` and the
    /// batch's statistics (with batch norm).
    #[allow(clippy::type_complexity)]
    fn forward(
        &self,
        x: &[f32],
        n: usize,
        h: usize,
        w: usize,
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>, Option<(Vec<f32>, Vec<f32>)>) {
        let c = self.conv.cout;
        let (z, ho, wo) = par_forward(&self.conv, x, n, h, w);
        let rows = n * ho * wo;
        // Every value is written below.
        let mut out = scratch(rows * c);
        match &self.bn {
            Some(bn) => {
                // The batch's mean and biased variance per channel.
                let mean: Vec<f32> = channel_sums(&z, c)
                    .into_iter()
                    .map(|s| (s / rows as f64) as f32)
                    .collect();
                let var: Vec<f64> = blocked_sums(rows, c, |r, part| {
                    for ((p, v), m) in part.iter_mut().zip(&z[r * c..(r + 1) * c]).zip(&mean) {
                        let d = v - m;
                        *p += d * d;
                    }
                })
                .into_iter()
                .map(|s| s / rows as f64)
                .collect();
                let inv: Vec<f32> = var
                    .iter()
                    .map(|v| (1.0 / (v + bn.eps as f64).sqrt()) as f32)
                    .collect();
                let mut xhat = z;
                for (row, o) in xhat.chunks_exact_mut(c).zip(out.chunks_exact_mut(c)) {
                    for ((((x, o), m), s), (g, b)) in row
                        .iter_mut()
                        .zip(o.iter_mut())
                        .zip(&mean)
                        .zip(&inv)
                        .zip(bn.gamma.iter().zip(&bn.beta))
                    {
                        let xh = (*x - m) * s;
                        *x = xh;
                        let y = g * xh + b;
                        *o = if y < 0.0 { y * SLOPE } else { y };
                    }
                }
                let stats = (mean, var.iter().map(|&v| v as f32).collect());
                (out, xhat, inv, Some(stats))
            }
            None => {
                for (y, o) in z.iter().zip(out.iter_mut()) {
                    *o = if *y < 0.0 { y * SLOPE } else { *y };
                }
                (out, z, Vec::new(), None)
            }
        }
    }

    /// Backward from `dout` (the output map's gradient, `[rows][cout]`, consumed): the input's
    /// gradient (None for the first layer) and the parameters' gradients appended to `grads`.
    #[allow(clippy::too_many_arguments)]
    fn backward(
        &self,
        mut d: Vec<f32>,
        x: &[f32],
        pre: &[f32],
        inv: &[f32],
        n: usize,
        (h, w): (usize, usize),
        input_grad: bool,
        grads: &mut TrainGrads,
    ) -> Option<Vec<f32>> {
        let c = self.conv.cout;
        let rows = d.len() / c;
        match &self.bn {
            Some(bn) => {
                // dy through LeakyReLU (y = γ x̂ + β), in place (a select, vectorised).
                for (dr, xr) in d.chunks_exact_mut(c).zip(pre.chunks_exact(c)) {
                    for ((dv, x), (g, b)) in
                        dr.iter_mut().zip(xr).zip(bn.gamma.iter().zip(&bn.beta))
                    {
                        *dv *= if g * x + b > 0.0 { 1.0 } else { SLOPE };
                    }
                }
                // dβ = Σ dy, dγ = Σ dy x̂; with dx̂ = γ dy: mean(dx̂) = γ dβ / N,
                // mean(dx̂ x̂) = γ dγ / N.
                let db = channel_sums(&d, c);
                let dg = blocked_sums(rows, c, |r, part| {
                    let (dr, xr) = (&d[r * c..(r + 1) * c], &pre[r * c..(r + 1) * c]);
                    for ((p, a), b) in part.iter_mut().zip(dr).zip(xr) {
                        *p += a * b;
                    }
                });
                let mdx: Vec<f32> = (0..c)
                    .map(|ch| (bn.gamma[ch] as f64 * db[ch] / rows as f64) as f32)
                    .collect();
                let mdxx: Vec<f32> = (0..c)
                    .map(|ch| (bn.gamma[ch] as f64 * dg[ch] / rows as f64) as f32)
                    .collect();
                for (dr, xr) in d.chunks_exact_mut(c).zip(pre.chunks_exact(c)) {
                    for ((((dv, x), g), s), (m1, m2)) in dr
                        .iter_mut()
                        .zip(xr)
                        .zip(&bn.gamma)
                        .zip(inv)
                        .zip(mdx.iter().zip(&mdxx))
                    {
                        *dv = s * (g * *dv - m1 - x * m2);
                    }
                }
                let as_f32 = |v: Vec<f64>| v.into_iter().map(|x| x as f32).collect::<Vec<_>>();
                grads.tensors.push((bn.gamma_id, as_f32(dg), vec![c]));
                grads.tensors.push((bn.beta_id, as_f32(db), vec![c]));
            }
            None => {
                for (dv, y) in d.iter_mut().zip(pre) {
                    *dv *= if *y > 0.0 { 1.0 } else { SLOPE };
                }
                let db = channel_sums(&d, c);
                if let Some(id) = self.bias_id {
                    grads
                        .tensors
                        .push((id, db.into_iter().map(|v| v as f32).collect(), vec![c]));
                }
            }
        }
        // The first layer (no input gradient) takes its weight gradient from the direct kernel
        // where it computes it, without im2col: conv1, whose 6 input channels make the largest
        // im2col, 14.9–15.4 against 19.3–19.5 ms at 160 × 90 (24 pairs on one thread, best of
        // three; 2026-12-22, stop 38, AVX2). conv2's took 1.2× im2col and `gemm`'s time, and the
        // later layers' input gradients read im2col's layout anyway.
        let conv = &self.conv;
        let (k, cin) = (conv.k, conv.cin);
        let direct_dw = !input_grad && conv.weight_grad_is_direct();
        let (wb, dx) = match conv.taps(h, w) {
            Some(taps) if !direct_dw => taps_backward(conv, &taps, x, &d, n, (h, w), input_grad),
            _ => {
                let (dw, dx) = par_conv_backward(conv, x, &d, n, h, w, input_grad, direct_dw);
                let wb = burn_layout(&dw, c, cin, k * k);
                recycle(dw);
                (wb, dx)
            }
        };
        recycle(d);
        grads.tensors.push((self.weight_id, wb, vec![c, cin, k, k]));
        dx
    }
}

/// Rows of a map summed in f32 per block before the f64 total (accurate and vectorised).
const SUM_BLOCK: usize = 256;

/// Per channel, the sum over the `rows` rows of what `add(row, part)` adds to each channel of
/// `part`, summed in f32 per block of [`SUM_BLOCK`] rows before the f64 total.
fn blocked_sums(rows: usize, c: usize, mut add: impl FnMut(usize, &mut [f32])) -> Vec<f64> {
    let mut total = vec![0.0f64; c];
    let mut part = vec![0.0f32; c];
    for b0 in (0..rows).step_by(SUM_BLOCK) {
        part.fill(0.0);
        for r in b0..(b0 + SUM_BLOCK).min(rows) {
            add(r, &mut part);
        }
        for (t, p) in total.iter_mut().zip(&part) {
            *t += *p as f64;
        }
    }
    total
}

/// Per channel, `Σ_rows x[row][ch]` of a map `[rows][c]`.
fn channel_sums(x: &[f32], c: usize) -> Vec<f64> {
    blocked_sums(x.len() / c, c, |r, part| {
        for (p, v) in part.iter_mut().zip(&x[r * c..(r + 1) * c]) {
            *p += v;
        }
    })
}

/// Output rows (images × output pixels) per part of a convolution's images split across
/// rayon's pool: enough for efficient products, and fixed, so that the parts — whose weight
/// gradients are summed in order — and hence the result do not depend on the thread count
/// (as `train.micro_batches` promises).
const PART_ROWS: usize = 2048;

/// Images per part for output maps of `pixels` pixels ([`PART_ROWS`]).
fn part_images(pixels: usize) -> usize {
    (PART_ROWS / pixels.max(1)).max(1)
}

/// [`HostConv::forward`] with the images split across rayon's pool.
fn par_forward(
    conv: &HostConv,
    x: &[f32],
    n: usize,
    h: usize,
    w: usize,
) -> (Vec<f32>, usize, usize) {
    let (ho, wo) = conv.out_size(h, w);
    let per = part_images(ho * wo);
    if per >= n {
        return conv.forward(x, n, h, w);
    }
    let (inl, outl) = (h * w * conv.cin, ho * wo * conv.cout);
    // Every value is written, each part's into its own rows.
    let mut y = scratch(n * outl);
    y.par_chunks_mut(per * outl)
        .zip(x.par_chunks(per * inl))
        .for_each(|(y, x)| conv.forward_into(x, x.len() / inl, h, w, y));
    (y, ho, wo)
}

/// The backward products of one convolution over `n` images (`x` its input, `dz` its output's
/// gradient before the activation): `dW` (`[k·k·cin][cout]`) and, if `input_grad`, `dx`. The
/// images are split across rayon's pool; the parts' `dW` are summed in order. `direct_dw`
/// (without `input_grad`, where [`HostConv::weight_grad_is_direct`]): `dW` by the direct kernel
/// instead of im2col and `gemm`.
#[allow(clippy::too_many_arguments)]
fn par_conv_backward(
    conv: &HostConv,
    x: &[f32],
    dz: &[f32],
    n: usize,
    h: usize,
    w: usize,
    input_grad: bool,
    direct_dw: bool,
) -> (Vec<f32>, Option<Vec<f32>>) {
    let (ho, wo) = conv.out_size(h, w);
    let per = part_images(ho * wo);
    let (inl, outl) = (h * w * conv.cin, ho * wo * conv.cout);
    // Zeros, each part's rows written or added to by its own task.
    let mut dx = input_grad.then(|| buffer(n * inl));
    let mut parts: Vec<Option<&mut [f32]>> = match dx.as_mut() {
        Some(dx) => dx.chunks_mut(per * inl).map(Some).collect(),
        None => (0..n.div_ceil(per)).map(|_| None).collect(),
    };
    let dws: Vec<Vec<f32>> = parts
        .par_iter_mut()
        .zip(x.par_chunks(per * inl).zip(dz.par_chunks(per * outl)))
        .map(|(dx, (x, dz))| {
            conv_backward(
                conv,
                x,
                dz,
                x.len() / inl,
                h,
                w,
                dx.as_deref_mut(),
                direct_dw,
            )
        })
        .collect();
    // The parts' dW summed in order (the first as it is: 0 + a = a).
    let mut dws = dws.into_iter();
    let mut dw = dws.next().unwrap_or_else(|| vec![0.0; conv.w.len()]);
    for pw in dws {
        for (a, b) in dw.iter_mut().zip(&pw) {
            *a += b;
        }
        recycle(pw);
    }
    (dw, dx)
}

/// [`par_conv_backward`] for one part of the images, on the calling thread: its `dW` and, into
/// `dx` (zeros) if given, its input gradient.
#[allow(clippy::too_many_arguments)]
fn conv_backward(
    conv: &HostConv,
    x: &[f32],
    dz: &[f32],
    n: usize,
    h: usize,
    w: usize,
    mut dx: Option<&mut [f32]>,
    direct_dw: bool,
) -> Vec<f32> {
    let (cin, cout, k) = (conv.cin, conv.cout, conv.k);
    let (ho, wo) = conv.out_size(h, w);
    let rows = n * ho * wo;
    let kk = k * k * cin;
    // Written by the first block's product (which does not read it), added to by the others.
    let mut dw = scratch(kk * cout);
    let input_grad = dx.is_some();
    if direct_dw {
        conv.weight_grad_direct(x, n, (h, w), dz, &mut dw);
        return dw;
    }
    let (direct, block) = conv.blocking(rows);
    if rows == 0 {
        dw.fill(0.0);
    }
    let mut col = if direct {
        Vec::new()
    } else {
        scratch(block * kk)
    };
    let mut dcol = if input_grad && !direct {
        scratch(block * kk)
    } else {
        Vec::new()
    };
    for r0 in (0..rows).step_by(block) {
        let m = block.min(rows - r0);
        let dzb = &dz[r0 * cout..(r0 + m) * cout];
        let lhs: &[f32] = if direct {
            &x[r0 * cin..(r0 + m) * cin]
        } else {
            conv.im2col(x, h, w, ho, wo, r0, &mut col[..m * kk]);
            &col[..m * kk]
        };
        // dW (kk × cout) += colᵀ (kk × m) · dz (m × cout).
        product(
            kk,
            cout,
            m,
            &mut dw,
            (cout, 1),
            r0 > 0,
            lhs,
            (1, kk),
            dzb,
            (cout, 1),
            gemm::Parallelism::None,
        );
        if let Some(dx) = dx.as_mut() {
            if direct {
                // dx (m × cin) = dz (m × cout) · Wᵀ (cout × cin).
                let out = &mut dx[r0 * cin..(r0 + m) * cin];
                product(
                    m,
                    cin,
                    cout,
                    out,
                    (cin, 1),
                    false,
                    dzb,
                    (cout, 1),
                    &conv.w,
                    (1, cout),
                    gemm::Parallelism::None,
                );
            } else {
                let dc = &mut dcol[..m * kk];
                product(
                    m,
                    kk,
                    cout,
                    dc,
                    (kk, 1),
                    false,
                    dzb,
                    (cout, 1),
                    &conv.w,
                    (1, cout),
                    gemm::Parallelism::None,
                );
                col2im(conv, dc, dx, h, w, ho, wo, r0);
            }
        }
    }
    recycle(col);
    recycle(dcol);
    dw
}

/// A convolution's backward products as the per-tap products of [`HostConv::forward_taps`]
/// (`taps` its [`HostConv::taps`]) over all `n` images on the calling thread. For each tap
/// inside the map somewhere, `dW_tap = Σ x[·][pixel]ᵀ · dz[·][pos]` over its positions as one
/// product: the rows of its positions' inputs and output gradients gathered (`cin × n·P` by
/// `n·P × cout`), written straight into burn's layout `[cout][cin][k·k]` by the product's
/// destination strides, in a buffer of its own whose taps outside the map stay zero (no layout
/// conversion: for conv6_1 at 80 × 45 the conversion took longer than the products). If
/// `input_grad`, `dx[·][pixel] += dz[·][pos] · W_tapᵀ` for each tap at each position.
#[allow(clippy::too_many_arguments)]
fn taps_backward(
    conv: &HostConv,
    taps: &[Tap],
    x: &[f32],
    dz: &[f32],
    n: usize,
    (h, w): (usize, usize),
    input_grad: bool,
) -> (Vec<f32>, Option<Vec<f32>>) {
    let (cin, cout, area) = (conv.cin, conv.cout, conv.k * conv.k);
    let (ho, wo) = conv.out_size(h, w);
    let (inl, outl) = (h * w * cin, ho * wo * cout);
    let plane = cin * cout;
    let mut dw = vec![0.0f32; area * plane];
    let most = (0..area)
        .map(|k| taps.iter().filter(|t| t.tap == k).count())
        .max()
        .unwrap_or(0);
    // Every row a product reads is gathered first.
    let mut xs = scratch(most * n * cin);
    let mut dzs = scratch(most * n * cout);
    for k in 0..area {
        let mut rows = 0;
        for t in taps.iter().filter(|t| t.tap == k) {
            for img in 0..n {
                let at = img * inl + t.pixel * cin;
                xs[rows * cin..(rows + 1) * cin].copy_from_slice(&x[at..at + cin]);
                let at = img * outl + t.pos * cout;
                dzs[rows * cout..(rows + 1) * cout].copy_from_slice(&dz[at..at + cout]);
                rows += 1;
            }
        }
        if rows == 0 {
            continue;
        }
        product(
            cin,
            cout,
            rows,
            &mut dw[k..],
            (area, cin * area),
            false,
            &xs[..rows * cin],
            (1, cin),
            &dzs[..rows * cout],
            (cout, 1),
            gemm::Parallelism::None,
        );
    }
    recycle(xs);
    recycle(dzs);
    // Zeros, added to.
    let mut dx = input_grad.then(|| buffer(n * inl));
    if let Some(dx) = dx.as_mut() {
        for t in taps {
            product(
                n,
                cin,
                cout,
                &mut dx[t.pixel * cin..],
                (inl, 1),
                true,
                &dz[t.pos * cout..],
                (outl, 1),
                &conv.w[t.tap * plane..(t.tap + 1) * plane],
                (1, cout),
                gemm::Parallelism::None,
            );
        }
    }
    (dw, dx)
}

/// Adds the im2col rows `r0..` (`dcol`, `k·k·cin` each) back into the map `dx` (`[n][h][w][cin]`):
/// the transpose of [`HostConv::im2col`].
#[allow(clippy::too_many_arguments)]
fn col2im(
    conv: &HostConv,
    dcol: &[f32],
    dx: &mut [f32],
    h: usize,
    w: usize,
    ho: usize,
    wo: usize,
    r0: usize,
) {
    let cin = conv.cin;
    let run = conv.k * cin;
    for (r, src) in dcol.chunks_exact(conv.k * run).enumerate() {
        let (lo, hi, rows) = conv.receptive((h, w), (ho, wo), r0 + r);
        for (seg, at) in src.chunks_exact(run).zip(rows) {
            if let Some(at) = at {
                for (a, b) in dx[at..at + (hi - lo) * cin]
                    .iter_mut()
                    .zip(&seg[lo * cin..hi * cin])
                {
                    *a += b;
                }
            }
        }
    }
}

impl TrainNet {
    /// The trainable host copy of `model`'s encoder (this step's weights), or `None` where
    /// burn trains it: FlowNetC's correlation, a flow head, pooling instead of the reduction,
    /// convolutions the host does not compute.
    pub fn new(model: &MdnVo) -> Result<Option<TrainNet>> {
        if model.encoder.correlation > 0 || model.flow_head.is_some() {
            return Ok(None);
        }
        let Some(reduce) = &model.reduce else {
            return Ok(None);
        };
        // The layers' weights copied in parallel (once per training step), after burn has
        // drawn any lazy parameter's initial value in the module's order (drawn on the
        // threads, they would depend on which ran first).
        burn::module::Module::visit(model, &mut super::train::Materialise);
        let blocks = model.encoder.blocks();
        let convs: Vec<_> = blocks
            .iter()
            .map(|b| (&b.conv, b.bn.as_ref()))
            .chain([(reduce, None)])
            .collect();
        let mut layers = convs
            .into_par_iter()
            .map(|(conv, bn)| TrainLayer::new(conv, bn))
            .collect::<Result<Option<Vec<TrainLayer>>>>()?;
        let Some(reduce) = layers.as_mut().and_then(|l| l.pop()) else {
            return Ok(None);
        };
        Ok(layers.map(|layers| TrainNet { layers, reduce }))
    }

    /// [`TrainNet::new`] where the model trains on burn's CPU backend (`flex` with autodiff).
    pub fn for_device(model: &MdnVo, device: &Device) -> Result<Option<TrainNet>> {
        if *device != Device::flex().autodiff() {
            return Ok(None);
        }
        TrainNet::new(model)
    }

    /// The features `[n][F]` (as [`MdnVo::features`] in training: batch norm with the batch's
    /// statistics) of `n` stacked pairs (`[n][6][h][w]`), and what the backward pass needs.
    pub fn forward(&self, pairs: &[f32], n: usize, h: usize, w: usize) -> (Vec<f32>, Cache) {
        let c0 = self.layers.first().map_or(6, |l| l.conv.cin);
        assert_eq!(pairs.len(), n * c0 * h * w, "stacked pairs [n, 6, H, W]");
        // Every value is written below.
        let mut x = transpose_images(pairs, n, c0, h * w);
        let mut cache = Cache {
            n,
            inputs: Vec::with_capacity(11),
            sizes: Vec::with_capacity(11),
            pre: Vec::with_capacity(11),
            inv_std: Vec::with_capacity(11),
            stats: Vec::with_capacity(10),
        };
        let (mut h, mut w) = (h, w);
        let encoder = self.layers.len();
        for (i, layer) in self.layers.iter().chain([&self.reduce]).enumerate() {
            let (y, pre, inv, stats) = layer.forward(&x, n, h, w);
            cache.sizes.push((h, w));
            (h, w) = layer.conv.out_size(h, w);
            cache.inputs.push(std::mem::replace(&mut x, y));
            cache.pre.push(pre);
            cache.inv_std.push(inv);
            if i < encoder {
                cache.stats.push(stats);
            }
        }
        // Flattened channel-major, as burn's `[N, C, H, W]` reshape.
        let f = transpose_images_owned(&x, n, h * w, self.reduce.conv.cout);
        recycle(x);
        (f, cache)
    }

    /// Each layer's forward and backward times over `n` stacked pairs (`[n][6][h][w]`, a
    /// micro-batch's) on the calling thread's rayon pool, best of `reps`: what `aftvo bench
    /// mdn` prints of a training step's encoder. The output gradients are random.
    pub fn layer_times(
        &self,
        pairs: &[f32],
        n: usize,
        (h, w): (usize, usize),
        reps: usize,
    ) -> Vec<TrainLayerTime> {
        let best = |f: &mut dyn FnMut()| best_ms(reps, f);
        let c0 = self.layers.first().map_or(6, |l| l.conv.cin);
        let mut x = transpose_images(pairs, n, c0, h * w);
        let (mut h, mut w) = (h, w);
        let mut rng = aftvo_core::rng::Rng::new(11);
        let names = super::config::FLOWNETS_LAYERS
            .iter()
            .map(|l| l.0)
            .chain(["reduce"]);
        let mut out = Vec::with_capacity(self.layers.len() + 1);
        for (i, (layer, name)) in self
            .layers
            .iter()
            .chain([&self.reduce])
            .zip(names)
            .enumerate()
        {
            let mut fwd = None;
            let forward_ms = best(&mut || {
                if let Some((y, pre, _, _)) = fwd.replace(layer.forward(&x, n, h, w)) {
                    recycle(y);
                    recycle(pre);
                }
            });
            let (y, pre, inv, _) = fwd.expect("timed at least once");
            let dy: Vec<f32> = (0..y.len()).map(|_| rng.uniform() as f32 - 0.5).collect();
            let backward_ms = best(&mut || {
                let mut grads = TrainGrads::default();
                let dx = layer.backward(dy.clone(), &x, &pre, &inv, n, (h, w), i > 0, &mut grads);
                if let Some(dx) = dx {
                    recycle(std::hint::black_box(dx));
                }
            });
            let taps = layer.conv.taps(h, w);
            let weight_grad_ms = best(&mut || match &taps {
                Some(taps) => {
                    let dw = taps_backward(&layer.conv, taps, &x, &dy, n, (h, w), false).0;
                    std::hint::black_box(dw);
                }
                None => {
                    let (dw, _) = par_conv_backward(&layer.conv, &x, &dy, n, h, w, false, false);
                    recycle(std::hint::black_box(dw));
                }
            });
            let weight_grad_direct_ms = layer.conv.weight_grad_is_direct().then(|| {
                let mut dw = scratch(layer.conv.w.len());
                let ms = best(&mut || layer.conv.weight_grad_direct(&x, n, (h, w), &dy, &mut dw));
                recycle(std::hint::black_box(dw));
                ms
            });
            out.push(TrainLayerTime {
                layer: name,
                forward_ms,
                backward_ms,
                weight_grad_by: if taps.is_some() {
                    "per tap"
                } else {
                    "im2col + gemm"
                },
                weight_grad_ms,
                weight_grad_direct_ms,
            });
            recycle(pre);
            (h, w) = layer.conv.out_size(h, w);
            recycle(std::mem::replace(&mut x, y));
        }
        out
    }

    /// The encoder's gradients from the features' gradient `df` (`[n][F]`).
    pub fn backward(&self, cache: Cache, df: &[f32]) -> TrainGrads {
        let n = cache.n;
        let c = self.reduce.conv.cout;
        let (h6, w6) = *cache.sizes.last().expect("the reduction's input");
        let hw = h6 * w6;
        let mut d = transpose_images(df, n, c, hw);
        let mut grads = TrainGrads::default();
        let all: Vec<&TrainLayer> = self
            .layers
            .iter()
            .chain(std::iter::once(&self.reduce))
            .collect();
        for (i, layer) in all.iter().enumerate().rev() {
            let dx = layer.backward(
                d,
                &cache.inputs[i],
                &cache.pre[i],
                &cache.inv_std[i],
                n,
                cache.sizes[i],
                i > 0,
                &mut grads,
            );
            match dx {
                Some(dx) => d = dx,
                None => break,
            }
        }
        // The pass's maps back to this thread's pool, for the next pass.
        for v in cache.inputs.into_iter().chain(cache.pre) {
            recycle(v);
        }
        grads
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The per-tap backward products give im2col's weight gradient (in burn's layout) and input
    /// gradient: one and several positions, taps shared by positions and taps inside nowhere
    /// (zero), strides 1 and 2, more images than a product's tile of rows.
    #[test]
    fn the_per_tap_backward_is_the_im2col_backward() {
        for (k, s, p, cin, cout, h, w) in [
            (3, 1, 1, 24, 16, 2, 1),
            (3, 2, 1, 16, 32, 3, 2),
            (3, 1, 1, 8, 12, 3, 2),
            (5, 2, 2, 6, 16, 3, 3),
        ] {
            let r = |i: usize, f: f32| (i as f32 * f).sin() * 0.3;
            let conv = HostConv {
                k,
                stride: s,
                pad: p,
                cin,
                cout,
                w: (0..k * k * cin * cout).map(|i| r(i, 0.37)).collect(),
                b: vec![0.0; cout],
                leaky: false,
                winograd: None,
            };
            let n = 19;
            let (ho, wo) = conv.out_size(h, w);
            let x: Vec<f32> = (0..n * h * w * cin).map(|i| r(i, 0.013)).collect();
            let dz: Vec<f32> = (0..n * ho * wo * cout).map(|i| r(i, 0.029)).collect();
            let taps = conv.tap_list(h, w);
            let (dw, dx) = taps_backward(&conv, &taps, &x, &dz, n, (h, w), true);
            let (want_dw, want_dx) = par_conv_backward(&conv, &x, &dz, n, h, w, true, false);
            let want_dw = burn_layout(&want_dw, cout, cin, k * k);
            let close = |got: &[f32], want: &[f32], what: &str| {
                assert_eq!(got.len(), want.len(), "{what}");
                let (worst, scale) = super::super::host::largest_difference(want, got);
                assert!(
                    scale > 0.01 && worst <= 1e-5 * scale,
                    "k {k} stride {s} on {h} × {w}: {what} {worst} off (up to {scale})"
                );
            };
            close(&dw, &want_dw, "dW");
            close(&dx.expect("asked for"), &want_dx.expect("asked for"), "dx");
            // Taps outside the map everywhere have a zero gradient, exactly.
            for t in (0..k * k).filter(|t| !taps.iter().any(|x| x.tap == *t)) {
                assert!(
                    dw.iter().skip(t).step_by(k * k).all(|v| *v == 0.0),
                    "tap {t}"
                );
            }
        }
    }
}
