//! MDN-VO at inference on the CPU without burn's per-operation machinery.
//!
//! burn's `flex` backend computes each convolution image by image (`burn_flex::ops::conv`): it
//! converts the input to channels-last, flattens the weights again, builds im2col columns for
//! tiles of up to 512 output pixels of one image and multiplies them by the weights with `gemm`,
//! then writes the result back channels-first; batch norm and LeakyReLU follow as two more
//! passes over the map. The deep layers' maps have 2–15 pixels per image, so their products have
//! 2–15 columns. Here the maps stay channels-last (`[N][H][W][C]`) from layer to layer; a
//! convolution's im2col rows cover every image of the chunk, a block of rows at a time (a
//! quarter of a megabyte, so that they stay in the core's cache while `gemm` reads them), one
//! product per block; the weights are flattened once, with batch norm's running statistics
//! folded into them and the bias; the bias and LeakyReLU are applied to each block of output as
//! soon as it is computed; the maps' buffers are kept per thread. conv1 (6 input channels, the
//! largest im2col) and conv2 are computed directly, without im2col, by an AVX-512 or AVX2 kernel
//! (`DIRECT_MAX_WEIGHTS`, `Simd`). A direct weight-gradient kernel
//! (`HostConv::weight_grad_direct`) gives training the first layer's `dW`. The deepest layers,
//! whose 3 × 3 kernels mostly cover the padding of their 2 × 1 to 3 × 2 maps, are one product
//! per kernel tap inside the map instead ([`HostConv::taps`]; training's backward products as
//! well, `host_train::taps_backward`): im2col's product would multiply the padding's zeros
//! too. At inference the other 3 × 3 convolutions of stride 1 (conv3_1, conv4_1, conv5_1) are
//! Winograd's F(2 × 2, 3 × 3) ([`HostConv::with_winograd`]: 2.25× fewer multiplications).
//! `aftvo bench mdn` times each beside im2col and `gemm`, and the unit tests check them against
//! those. The LSTM and the
//! mixture head run here too ([`HostRecurrent`]): every step's input projection in one
//! product, then the steps.
//!
//! The same arithmetic as [`MdnVo::features`] at inference (batch norm with its running
//! statistics) and [`MdnVo::recurrent`], in another summation order: `tests/mdn.rs` holds the
//! two within float rounding. Networks this does not compute (FlowNetC's correlation, the flow
//! head fed to the LSTM, padding other than the symmetric `(k − 1) / 2`) get `None` from
//! [`HostMdn::new`] and keep burn's forward pass; an LSTM burn computes otherwise (reversed,
//! clipped, coupled gates) keeps burn's recurrent part. Training's encoder passes on the host
//! are `host_train`'s.

use super::config::{FLOWNETS_LAYERS, MdnConfig};
use super::model::{ConvBlock, MdnVo};
use crate::error::Result;
use crate::reference::floats;
use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::tensor::Device;
use rayon::prelude::*;

#[cfg(target_arch = "x86_64")]
use crate::host::{load8, load16, store8, store16};

/// LeakyReLU's negative slope (FlowNetS's 0.1, as [`ConvBlock`]'s).
const LEAKY_SLOPE: f32 = 0.1;

/// Floats of im2col columns per block of output rows: 256 KB, within a core's L2 cache beside
/// `gemm`'s packed weights.
const BLOCK_FLOATS: usize = 64 * 1024;

/// Fewest output rows per block (a multiple of 64, the rows of `gemm`'s widest AVX-512 kernel):
/// `gemm` packs the weights again for every product, so the deep layers' wide columns (up to
/// 2304 values) still get products of many rows.
const BLOCK_MIN_ROWS: usize = 256;

/// Output channels per block of the layout conversions: one cache line of a host-layout row,
/// sixteen burn rows read side by side.
const LAYOUT_BLOCK: usize = 16;

/// Calls `f(host, burn, o)` for every weight of a `cout × cin × area` convolution (area = k·k
/// taps): its index in the host's layout `[area·cin][cout]` (row `tap·cin + c`), its index in
/// burn's `[cout][cin][area]`, and its output channel.
///
/// Blocked by [`LAYOUT_BLOCK`] outputs: each host-layout row's block is one cache line, and
/// the block's burn rows are visited in order (a value at a time, a whole row apart, the
/// copy of `camera`'s 1.5 M weights took 10 ms, once per training step).
fn layout_pairs(cout: usize, cin: usize, area: usize, mut f: impl FnMut(usize, usize, usize)) {
    for o0 in (0..cout).step_by(LAYOUT_BLOCK) {
        let o1 = (o0 + LAYOUT_BLOCK).min(cout);
        for c in 0..cin {
            for t in 0..area {
                let row = (t * cin + c) * cout;
                for o in o0..o1 {
                    f(row + o, (o * cin + c) * area + t, o);
                }
            }
        }
    }
}

/// burn's convolution weights `[cout][cin][area]`, each output's scaled by `scale[o]`, in the
/// host's layout `[area·cin][cout]`.
pub(super) fn host_layout(
    weight: &[f32],
    cout: usize,
    cin: usize,
    area: usize,
    scale: &[f32],
) -> Vec<f32> {
    assert_eq!(weight.len(), cout * cin * area, "weights [cout][cin][area]");
    let mut w = vec![0.0f32; weight.len()];
    layout_pairs(cout, cin, area, |h, b, o| w[h] = weight[b] * scale[o]);
    w
}

/// The host's layout `[area·cin][cout]` back in burn's `[cout][cin][area]` (the inverse of
/// [`host_layout`] without the scale; the weight gradients).
pub(super) fn burn_layout(w: &[f32], cout: usize, cin: usize, area: usize) -> Vec<f32> {
    assert_eq!(w.len(), cout * cin * area, "weights [area·cin][cout]");
    let mut out = vec![0.0f32; w.len()];
    layout_pairs(cout, cin, area, |h, b, _| out[b] = w[h]);
    out
}

/// Output positions at most for the per-tap products ([`HostConv::taps`]).
const TAP_MAX_POSITIONS: usize = 8;

/// The per-tap products where at most this share of the output positions' kernel taps fall
/// inside the map ([`HostConv::taps`]).
const TAP_MAX_SHARE: f64 = 0.6;

/// One kernel tap inside the input map at one output position.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Tap {
    /// The output position `oy·wo + ox`.
    pub(super) pos: usize,
    /// The tap `ky·k + kx` (its weights: rows `tap·cin..` of the host's layout).
    pub(super) tap: usize,
    /// The input pixel `iy·w + ix` it reads.
    pub(super) pixel: usize,
}

/// How [`HostConv::forward_into`] computes a convolution on a given input size
/// ([`HostConv::kernel`]), in order of preference.
#[derive(Debug)]
enum Kernel {
    /// One product per kernel tap inside the map ([`HostConv::taps`]).
    Taps(Vec<Tap>),
    /// Winograd's F(2 × 2, 3 × 3) ([`HostConv::with_winograd`]).
    Winograd,
    /// The direct kernel on these instructions ([`HostConv::direct`]).
    Direct(Simd),
    /// im2col and `gemm`.
    Gemm,
}

impl Kernel {
    /// Its name in `aftvo bench mdn`'s per-layer times.
    fn name(&self) -> &'static str {
        match self {
            Kernel::Taps(_) => "taps",
            Kernel::Winograd => "winograd",
            Kernel::Direct(_) => "direct",
            Kernel::Gemm => "gemm",
        }
    }
}

/// Winograd F(2 × 2, 3 × 3)'s weight transform `G` (4 × 3).
const WINO_G: [[f32; 3]; 4] = [
    [1.0, 0.0, 0.0],
    [0.5, 0.5, 0.5],
    [0.5, -0.5, 0.5],
    [0.0, 0.0, 1.0],
];

/// Its input transform `Bᵀ`, row by row as `(a, b, sign)`: row `k` of `Bᵀ d` is
/// `d_a + sign · d_b` (`Bᵀ` = [1 0 −1 0; 0 1 1 0; 0 −1 1 0; 0 1 0 −1]).
const WINO_B: [(usize, usize, f32); 4] = [(0, 2, -1.0), (1, 2, 1.0), (2, 1, -1.0), (1, 3, -1.0)];

/// Output tiles per block of the Winograd products: the sixteen transformed blocks of inputs
/// and of products stay within a core's L2 cache for the layers' widths.
const WINO_TILES: usize = 64;

/// `out += Σ_k G[row][k] · plane(k)` (`G` = [`WINO_G`]): a sum of at most three weight planes,
/// [`HostConv::with_winograd`]'s step along one axis of the kernel.
fn wino_g_sum<'a>(out: &mut [f32], row: usize, plane: impl Fn(usize) -> &'a [f32]) {
    for (k, &c) in WINO_G[row].iter().enumerate().filter(|(_, c)| **c != 0.0) {
        for (o, v) in out.iter_mut().zip(plane(k)) {
            *o += c * v;
        }
    }
}

/// `out = a + sign · b`, value by value.
fn combine(out: &mut [f32], a: &[f32], b: &[f32], sign: f32) {
    for ((o, x), y) in out.iter_mut().zip(a).zip(b) {
        *o = x + sign * y;
    }
}

/// `out = a + sign · (b + c)`, value by value: the output transform's `M₀ + M₁ + M₂` and
/// `M₁ − M₂ − M₃` (`Aᵀ` = [1 1 1 0; 0 1 −1 −1]).
fn combine3(out: &mut [f32], a: &[f32], b: &[f32], c: &[f32], sign: f32) {
    for (((o, x), y), z) in out.iter_mut().zip(a).zip(b).zip(c) {
        *o = x + sign * (y + z);
    }
}

/// A convolution with batch norm folded in, weights `[k·k·C_in][C_out]` (row `(ky·k + kx)·C_in
/// + c`), then LeakyReLU if `leaky`.
#[derive(Debug, Clone)]
pub(super) struct HostConv {
    pub(super) k: usize,
    pub(super) stride: usize,
    pub(super) pad: usize,
    pub(super) cin: usize,
    pub(super) cout: usize,
    pub(super) w: Vec<f32>,
    pub(super) b: Vec<f32>,
    pub(super) leaky: bool,
    /// The weights in Winograd's F(2 × 2, 3 × 3) form, `[16][C_in][C_out]`, where inference
    /// computes this 3 × 3 convolution of stride 1 that way ([`HostConv::with_winograd`]).
    pub(super) winograd: Option<Vec<f32>>,
}

impl HostConv {
    /// The host form of `conv` followed by `bn` (running statistics) and LeakyReLU if `leaky`;
    /// `None` for a convolution this module does not compute (groups, dilation, non-square or
    /// asymmetric padding).
    pub(super) fn new(
        conv: &Conv2d,
        bn: Option<&burn::nn::BatchNorm>,
        leaky: bool,
    ) -> Result<Option<HostConv>> {
        let [cout, cin, k, k2] = conv.weight.val().dims();
        let pad = match conv.padding {
            PaddingConfig2d::Valid => 0,
            PaddingConfig2d::Explicit(a, b, c, d) if a == b && b == c && c == d => a,
            _ => return Ok(None),
        };
        if k != k2
            || conv.groups != 1
            || conv.dilation != [1, 1]
            || conv.stride[0] != conv.stride[1]
        {
            return Ok(None);
        }
        let weight = floats(conv.weight.val())?; // [cout][cin][k][k]
        let mut bias = match &conv.bias {
            Some(b) => floats(b.val())?,
            None => vec![0.0; cout],
        };
        let mut scale = vec![1.0f32; cout];
        if let Some(bn) = bn {
            let gamma = floats(bn.gamma.val())?;
            let beta = floats(bn.beta.val())?;
            let mean = floats(bn.running_mean.value())?;
            let var = floats(bn.running_var.value())?;
            for o in 0..cout {
                let s = gamma[o] / (var[o] + bn.epsilon as f32).sqrt();
                scale[o] = s;
                bias[o] = (bias[o] - mean[o]) * s + beta[o];
            }
        }
        let w = host_layout(&weight, cout, cin, k * k, &scale);
        Ok(Some(HostConv {
            k,
            stride: conv.stride[0],
            pad,
            cin,
            cout,
            w,
            b: bias,
            leaky,
            winograd: None,
        }))
    }

    /// A FlowNetS block (convolution, batch norm, LeakyReLU).
    fn block(block: &ConvBlock) -> Result<Option<HostConv>> {
        HostConv::new(&block.conv, block.bn.as_ref(), true)
    }

    /// The output map's size for an input of `h × w`.
    pub(super) fn out_size(&self, h: usize, w: usize) -> (usize, usize) {
        let o = |n: usize| (n + 2 * self.pad - self.k) / self.stride + 1;
        (o(h), o(w))
    }

    /// The convolution of `n` channels-last maps `x` (`[n][h][w][cin]`): `[n][ho][wo][cout]`
    /// and its size, on the calling thread.
    pub(super) fn forward(
        &self,
        x: &[f32],
        n: usize,
        h: usize,
        w: usize,
    ) -> (Vec<f32>, usize, usize) {
        let (ho, wo) = self.out_size(h, w);
        // Every value is written.
        let mut y = scratch(n * ho * wo * self.cout);
        self.forward_into(x, n, h, w, &mut y);
        (y, ho, wo)
    }

    /// [`HostConv::forward`] of channels-first images (`[n][cin][h][w]`, burn's input) where
    /// the direct kernels compute this convolution: padded as they are transposed, one copy of
    /// the input, not a transpose and then a padded copy. None elsewhere (the caller transposes
    /// them for [`HostConv::forward`]).
    pub(super) fn forward_planes(
        &self,
        x: &[f32],
        n: usize,
        h: usize,
        w: usize,
    ) -> Option<(Vec<f32>, usize, usize)> {
        let Kernel::Direct(simd) = self.kernel(h, w) else {
            return None;
        };
        let (ho, wo) = self.out_size(h, w);
        // Every value is written.
        let mut y = scratch(n * ho * wo * self.cout);
        self.forward_direct_from(simd, x, true, n, (h, w), (ho, wo), &mut y);
        Some((y, ho, wo))
    }

    /// [`HostConv::forward`] into `y` (`[n][ho][wo][cout]`, every value written).
    pub(super) fn forward_into(&self, x: &[f32], n: usize, h: usize, w: usize, y: &mut [f32]) {
        assert_eq!(x.len(), n * h * w * self.cin, "input map size");
        let (ho, wo) = self.out_size(h, w);
        assert_eq!(y.len(), n * ho * wo * self.cout, "output map size");
        match self.kernel(h, w) {
            Kernel::Taps(taps) => self.forward_taps(&taps, x, n, (h, w), (ho, wo), y),
            Kernel::Winograd => self.forward_winograd(x, n, (h, w), y),
            Kernel::Direct(simd) => self.forward_direct(simd, x, n, h, w, ho, wo, y),
            Kernel::Gemm => self.forward_gemm(x, n, h, w, ho, wo, y),
        }
    }

    /// How [`HostConv::forward_into`] computes this convolution on an `h × w` input: per tap
    /// where [`HostConv::taps`] pays, else by Winograd where the weights have that form, else
    /// by the direct kernel where [`HostConv::direct`] takes it, else by im2col and `gemm`.
    fn kernel(&self, h: usize, w: usize) -> Kernel {
        if let Some(taps) = self.taps(h, w) {
            Kernel::Taps(taps)
        } else if self.winograd.is_some() {
            Kernel::Winograd
        } else if let Some(simd) = self.direct() {
            Kernel::Direct(simd)
        } else {
            Kernel::Gemm
        }
    }

    /// This convolution with its weights also in Winograd's F(2 × 2, 3 × 3) form (Lavin & Gray,
    /// 2016), `U = G g Gᵀ` per input and output channel, if it is a 3 × 3 convolution of
    /// stride 1 and padding 1: [`HostConv::forward_into`] then computes it from 16 products of
    /// 4 × 4 input tiles' transforms instead of 36 (2.25× fewer multiplications), where the
    /// per-tap products do not. For inference (the weights transformed once per
    /// [`HostMdn`]); training keeps im2col, whose backward products it shares.
    pub(super) fn with_winograd(mut self) -> HostConv {
        if self.k != 3 || self.stride != 1 || self.pad != 1 {
            return self;
        }
        let plane = self.cin * self.cout;
        // G g over the taps' columns (`[ky][ν]`), then G (G g)ᵀ over their rows (`[ξ][ν]`).
        let mut gg = vec![0.0f32; 12 * plane];
        for (i, out) in gg.chunks_exact_mut(plane).enumerate() {
            let (ky, nu) = (i / 4, i % 4);
            wino_g_sum(out, nu, |kx| &self.w[(ky * 3 + kx) * plane..][..plane]);
        }
        let mut u = vec![0.0f32; 16 * plane];
        for (i, out) in u.chunks_exact_mut(plane).enumerate() {
            let (xi, nu) = (i / 4, i % 4);
            wino_g_sum(out, xi, |ky| &gg[(ky * 4 + nu) * plane..][..plane]);
        }
        self.winograd = Some(u);
        self
    }

    /// The 3 × 3 convolution (stride 1, padding 1) by Winograd's F(2 × 2, 3 × 3) with the
    /// transformed weights `u` ([`HostConv::with_winograd`]), then bias and LeakyReLU, into `y`
    /// (every value written): blocks of [`WINO_TILES`] output tiles of 2 × 2, each tile's 4 × 4
    /// input patch (zeros outside the map) transformed as `V = Bᵀ d B`, sixteen products
    /// `M_ξν = V_ξν U_ξν` (tiles × cin by cin × cout), and the outputs `Aᵀ M A`.
    fn forward_winograd(&self, x: &[f32], n: usize, (h, w): (usize, usize), y: &mut [f32]) {
        let u = self
            .winograd
            .as_deref()
            .expect("Winograd's weights (HostConv::with_winograd)");
        let (cin, cout) = (self.cin, self.cout);
        let plane = cin * cout;
        let (th, tw) = (h.div_ceil(2), w.div_ceil(2));
        let tiles = n * th * tw;
        if tiles == 0 {
            return;
        }
        let tb = WINO_TILES.min(tiles);
        // Every value a product reads is written first.
        let mut v = scratch(16 * tb * cin);
        let mut m = scratch(16 * tb * cout);
        let (mut d, mut e) = (vec![0.0f32; 16 * cin], vec![0.0f32; 16 * cin]);
        let mut sa = vec![0.0f32; 8 * cout];
        let tile = |t: usize| (t / (th * tw), (t % (th * tw)) / tw, t % tw);
        for t0 in (0..tiles).step_by(tb) {
            let nb = tb.min(tiles - t0);
            for bt in 0..nb {
                let (img, ty, tx) = tile(t0 + bt);
                for i in 0..4 {
                    for j in 0..4 {
                        let dst = &mut d[(i * 4 + j) * cin..][..cin];
                        // Input row 2·ty + i − 1 and column 2·tx + j − 1 (wrapping below 0).
                        let (iy, ix) = ((2 * ty + i).wrapping_sub(1), (2 * tx + j).wrapping_sub(1));
                        if iy < h && ix < w {
                            dst.copy_from_slice(&x[((img * h + iy) * w + ix) * cin..][..cin]);
                        } else {
                            dst.fill(0.0);
                        }
                    }
                }
                // e = Bᵀ d over the patch's rows, then V = e B over its columns.
                for j in 0..4 {
                    for (k, &(a, b, sign)) in WINO_B.iter().enumerate() {
                        let (ra, rb) = ((a * 4 + j) * cin, (b * 4 + j) * cin);
                        combine(
                            &mut e[(k * 4 + j) * cin..][..cin],
                            &d[ra..ra + cin],
                            &d[rb..rb + cin],
                            sign,
                        );
                    }
                }
                for i in 0..4 {
                    for (k, &(a, b, sign)) in WINO_B.iter().enumerate() {
                        let (ra, rb) = ((i * 4 + a) * cin, (i * 4 + b) * cin);
                        let at = ((i * 4 + k) * tb + bt) * cin;
                        combine(
                            &mut v[at..at + cin],
                            &e[ra..ra + cin],
                            &e[rb..rb + cin],
                            sign,
                        );
                    }
                }
            }
            for q in 0..16 {
                product(
                    nb,
                    cout,
                    cin,
                    &mut m[q * tb * cout..],
                    (cout, 1),
                    false,
                    &v[q * tb * cin..],
                    (cin, 1),
                    &u[q * plane..(q + 1) * plane],
                    (cout, 1),
                    gemm::Parallelism::None,
                );
            }
            for bt in 0..nb {
                let (img, ty, tx) = tile(t0 + bt);
                let mq = |xi: usize, nu: usize| {
                    let at = ((xi * 4 + nu) * tb + bt) * cout;
                    &m[at..at + cout]
                };
                // sa = Aᵀ M over the rows: row 0 = M₀ + M₁ + M₂, row 1 = M₁ − M₂ − M₃.
                for nu in 0..4 {
                    let (s0, s1) = sa.split_at_mut(4 * cout);
                    combine3(
                        &mut s0[nu * cout..][..cout],
                        mq(0, nu),
                        mq(1, nu),
                        mq(2, nu),
                        1.0,
                    );
                    combine3(
                        &mut s1[nu * cout..][..cout],
                        mq(1, nu),
                        mq(2, nu),
                        mq(3, nu),
                        -1.0,
                    );
                }
                for a in 0..2 {
                    let oy = 2 * ty + a;
                    let r = |nu: usize| &sa[(a * 4 + nu) * cout..][..cout];
                    for b in 0..2 {
                        let ox = 2 * tx + b;
                        if oy >= h || ox >= w {
                            continue;
                        }
                        // Columns likewise: 0 = S₀ + S₁ + S₂, 1 = S₁ − S₂ − S₃.
                        let row = &mut y[((img * h + oy) * w + ox) * cout..][..cout];
                        match b {
                            0 => combine3(row, r(0), r(1), r(2), 1.0),
                            _ => combine3(row, r(1), r(2), r(3), -1.0),
                        }
                        self.epilogue(row);
                    }
                }
            }
        }
        recycle(v);
        recycle(m);
    }

    /// Every kernel tap inside an `h × w` input map, output position by position.
    pub(super) fn tap_list(&self, h: usize, w: usize) -> Vec<Tap> {
        let (ho, wo) = self.out_size(h, w);
        let (k, s, p) = (self.k, self.stride, self.pad as isize);
        // Input coordinate `i − pad` inside `0..n` (`i` the output's `o·s + k`).
        let inside = |i: usize, n: usize| i as isize >= p && (i as isize - p) < n as isize;
        let mut taps = Vec::new();
        for oy in 0..ho {
            for ox in 0..wo {
                for ky in (0..k).filter(|&ky| inside(oy * s + ky, h)) {
                    for kx in (0..k).filter(|&kx| inside(ox * s + kx, w)) {
                        let (iy, ix) = (oy * s + ky - self.pad, ox * s + kx - self.pad);
                        taps.push(Tap {
                            pos: oy * wo + ox,
                            tap: ky * k + kx,
                            pixel: iy * w + ix,
                        });
                    }
                }
            }
        }
        taps
    }

    /// The taps for the per-tap products on an `h × w` input, where they pay: maps of at
    /// most [`TAP_MAX_POSITIONS`] output positions whose taps are at most [`TAP_MAX_SHARE`]
    /// inside the map (the deepest layers, whose 3 × 3 kernels mostly cover the padding: at
    /// 80 × 45, conv6_1's two positions read 4 of their 18 taps). im2col's product multiplies
    /// the padding's zeros too; per tap only the taps inside are multiplied.
    pub(super) fn taps(&self, h: usize, w: usize) -> Option<Vec<Tap>> {
        let (ho, wo) = self.out_size(h, w);
        if self.k == 1 || ho * wo > TAP_MAX_POSITIONS {
            return None;
        }
        let taps = self.tap_list(h, w);
        (taps.len() as f64 <= TAP_MAX_SHARE * (ho * wo * self.k * self.k) as f64).then_some(taps)
    }

    /// The convolution as one product per tap inside the map ([`HostConv::taps`]): at each
    /// output position, `y[img][pos] (+)= x[img][pixel] · W_tap` over the images (`n × cin` by
    /// `cin × cout`, the input and output rows read in place, one image apart), then bias and
    /// LeakyReLU; into `y` (every value written).
    pub(super) fn forward_taps(
        &self,
        taps: &[Tap],
        x: &[f32],
        n: usize,
        (h, w): (usize, usize),
        (ho, wo): (usize, usize),
        y: &mut [f32],
    ) {
        let (cin, cout) = (self.cin, self.cout);
        let (inl, outl) = (h * w * cin, ho * wo * cout);
        let mut written = vec![false; ho * wo];
        for t in taps {
            product(
                n,
                cout,
                cin,
                &mut y[t.pos * cout..],
                (outl, 1),
                written[t.pos],
                &x[t.pixel * cin..],
                (inl, 1),
                &self.w[t.tap * cin * cout..(t.tap + 1) * cin * cout],
                (cout, 1),
                gemm::Parallelism::None,
            );
            written[t.pos] = true;
        }
        for out in y.chunks_exact_mut(outl) {
            for (row, done) in out.chunks_exact_mut(cout).zip(&written) {
                if !done {
                    row.fill(0.0);
                }
                self.epilogue(row);
            }
        }
    }

    /// The convolution as im2col and `gemm`, a block of output rows at a time, into `y` (every
    /// value written by `gemm`, which does not read it).
    #[allow(clippy::too_many_arguments)]
    fn forward_gemm(
        &self,
        x: &[f32],
        n: usize,
        h: usize,
        w: usize,
        ho: usize,
        wo: usize,
        y: &mut [f32],
    ) {
        let (cin, cout, k) = (self.cin, self.cout, self.k);
        let rows = n * ho * wo;
        let kk = k * k * cin;
        let (direct, block) = self.blocking(rows);
        let mut col = if direct {
            Vec::new()
        } else {
            // im2col writes every value of the rows it fills.
            scratch(block * kk)
        };
        for r0 in (0..rows).step_by(block) {
            let m = block.min(rows - r0);
            let lhs: &[f32] = if direct {
                &x[r0 * cin..(r0 + m) * cin]
            } else {
                self.im2col(x, h, w, ho, wo, r0, &mut col[..m * kk]);
                &col[..m * kk]
            };
            let out = &mut y[r0 * cout..(r0 + m) * cout];
            product(
                m,
                cout,
                kk,
                out,
                (cout, 1),
                false,
                lhs,
                (kk, 1),
                &self.w,
                (cout, 1),
                gemm::Parallelism::None,
            );
            for row in out.chunks_exact_mut(cout) {
                self.epilogue(row);
            }
        }
        recycle(col);
    }

    /// How the products over `rows` output rows are cut: whether the input is read as the
    /// product's rows without im2col (a 1 × 1 convolution of stride 1), and the rows per block.
    pub(super) fn blocking(&self, rows: usize) -> (bool, usize) {
        let direct = self.k == 1 && self.stride == 1 && self.pad == 0;
        let kk = self.k * self.k * self.cin;
        let block = (BLOCK_FLOATS / kk)
            .max(BLOCK_MIN_ROWS)
            .next_multiple_of(64)
            .min(rows.max(1));
        (direct, block)
    }

    /// `row ← LeakyReLU(row + b)` (or without LeakyReLU).
    fn epilogue(&self, row: &mut [f32]) {
        for (v, b) in row.iter_mut().zip(&self.b) {
            let z = *v + b;
            *v = if self.leaky && z < 0.0 {
                z * LEAKY_SLOPE
            } else {
                z
            };
        }
    }

    /// Whether the direct kernels compute this convolution, and on which instructions: a CPU
    /// with AVX-512 or AVX2 ([`Simd::best`]), the output channels in whole vectors of 16, the
    /// weights up to [`DIRECT_MAX_WEIGHTS`], a kernel larger than 1 × 1 (whose products read the
    /// input without im2col anyway).
    fn direct_kernel(&self) -> Option<Simd> {
        Simd::best().filter(|_| {
            self.cout.is_multiple_of(LANES) && self.w.len() <= DIRECT_MAX_WEIGHTS && self.k > 1
        })
    }

    /// Whether this convolution runs as [`HostConv::forward_direct`] (no im2col): wherever the
    /// direct kernels compute it, on AVX-512 and on AVX2. The AVX2 kernel was slower than
    /// im2col and `gemm` until its loads and stores went through [`load8`] / [`store8`] and its
    /// weights through one stepped pointer (2026-12-22, stop 38): before, the test build's
    /// checks of `_mm256_loadu_ps` and of each `q·cout` had spilled its twelve accumulators to
    /// the stack. `aftvo bench mdn` at 160 × 90 (32 pairs on one core, best of five), the
    /// kernel then against im2col and `gemm`: conv1 14.9–16.2 against 25.1–25.2 ms (before
    /// 30.2–32.7), conv2 9.4–10.2 against 11.3–11.6 ms (before 20.2–21.9).
    fn direct(&self) -> Option<Simd> {
        self.direct_kernel()
    }

    /// The convolution computed directly on a zero-padded copy of the input: tiles of
    /// [`TILE`] output pixels × 16 output channels (× 32 where they come in multiples of 32)
    /// accumulated in registers over the kernel's `k·k·C_in` weights, each weight vector read
    /// once per tile ([`direct_tile_avx512`], [`direct_tile_avx2`]), bias and LeakyReLU applied
    /// as each tile is stored, into `y` (every value written). `simd` must be one of
    /// [`Simd::available`].
    #[allow(clippy::too_many_arguments)]
    fn forward_direct(
        &self,
        simd: Simd,
        x: &[f32],
        n: usize,
        h: usize,
        w: usize,
        ho: usize,
        wo: usize,
        y: &mut [f32],
    ) {
        self.forward_direct_from(simd, x, false, n, (h, w), (ho, wo), y)
    }

    /// [`HostConv::forward_direct`] of `x` as channels-last maps or, where `planes`, as
    /// channels-first images (`[n][cin][h][w]`, burn's input), padded in the same copy.
    #[allow(clippy::too_many_arguments)]
    fn forward_direct_from(
        &self,
        simd: Simd,
        x: &[f32],
        planes: bool,
        n: usize,
        (h, w): (usize, usize),
        (ho, wo): (usize, usize),
        y: &mut [f32],
    ) {
        let (xp, at, geometry) = self.padded_from(x, planes, n, (h, w), (ho, wo), 0);
        match simd {
            Simd::Avx512 if self.cout.is_multiple_of(2 * LANES) => {
                self.direct_tiles::<2, TILE>(simd, &xp, &geometry, &at, y)
            }
            Simd::Avx512 => self.direct_tiles::<1, TILE>(simd, &xp, &geometry, &at, y),
            Simd::Avx2 => self.direct_tiles::<1, AVX2_TILE>(simd, &xp, &geometry, &at, y),
        }
        recycle(xp);
    }

    /// A zero-padded copy of the `n` channels-last maps `x` (`[n][h + 2p][w + 2p][cin]`, then
    /// `slack` zeros), each output pixel's receptive field as the offset of its first value in
    /// it, and the geometry the direct kernels read.
    fn padded(
        &self,
        x: &[f32],
        n: usize,
        (h, w): (usize, usize),
        (ho, wo): (usize, usize),
        slack: usize,
    ) -> (Vec<f32>, Vec<usize>, Geometry) {
        self.padded_from(x, false, n, (h, w), (ho, wo), slack)
    }

    /// [`HostConv::padded`] of channels-last maps or, where `planes`, of channels-first images
    /// (`[n][cin][h][w]`), transposed as they are copied.
    fn padded_from(
        &self,
        x: &[f32],
        planes: bool,
        n: usize,
        (h, w): (usize, usize),
        (ho, wo): (usize, usize),
        slack: usize,
    ) -> (Vec<f32>, Vec<usize>, Geometry) {
        assert_eq!(x.len(), n * h * w * self.cin, "input map size");
        let (cin, cout, k, s, p) = (self.cin, self.cout, self.k, self.stride, self.pad);
        let (hp, wp) = (h + 2 * p, w + 2 * p);
        // Only the border and the slack are zeroed; the copy writes the rest (the whole map
        // had been zeroed first, the interior then overwritten).
        let mut xp = scratch(n * hp * wp * cin + slack);
        let (row, side) = (wp * cin, p * cin);
        let mut rows: Vec<&[f32]> = Vec::with_capacity(cin);
        for img in 0..n {
            let map = img * hp * row;
            xp[map..map + p * row].fill(0.0);
            xp[map + (p + h) * row..map + hp * row].fill(0.0);
            for y in 0..h {
                let dst = map + (y + p) * row;
                xp[dst..dst + side].fill(0.0);
                let out = &mut xp[dst + side..dst + side + w * cin];
                if planes {
                    // Image `img`'s row `y` of each channel, interleaved pixel by pixel (the
                    // writes in order, the reads from `cin` sequential rows).
                    rows.clear();
                    rows.extend((0..cin).map(|c| &x[((img * cin + c) * h + y) * w..][..w]));
                    for (xx, px) in out.chunks_exact_mut(cin).enumerate() {
                        for (o, r) in px.iter_mut().zip(&rows) {
                            *o = r[xx];
                        }
                    }
                } else {
                    let src = ((img * h + y) * w) * cin;
                    out.copy_from_slice(&x[src..src + w * cin]);
                }
                xp[dst + side + w * cin..dst + row].fill(0.0);
            }
        }
        xp[n * hp * row..].fill(0.0);
        let mut at = Vec::with_capacity(n * ho * wo);
        for img in 0..n {
            for oy in 0..ho {
                let row = (img * hp + oy * s) * wp;
                at.extend((0..wo).map(|ox| (row + ox * s) * cin));
            }
        }
        let geometry = Geometry {
            k,
            cin,
            cout,
            row_stride: wp * cin,
        };
        (xp, at, geometry)
    }

    /// Whether [`HostConv::weight_grad_direct`] computes this convolution's weight gradient:
    /// where the direct kernels compute it ([`HostConv::direct_kernel`], AVX2 included).
    pub(super) fn weight_grad_is_direct(&self) -> bool {
        self.direct_kernel().is_some()
    }

    /// The weight gradient `dW[(ky·k + kx)·cin + c][o] = Σ_p x[p's field + (ky, kx, c)] ·
    /// dz[p][o]` of `n` images (`x` channels-last `[n][h][w][cin]`, `dz` `[pixels][cout]`)
    /// into `dw` (`[k·k·cin][cout]`, every value written), without im2col: blocks of
    /// [`DW_PIXELS`] output pixels, and per block each kernel row's `k·cin` consecutive input
    /// values in runs of `Q` accumulated against the pixels' `dz` rows in registers
    /// ([`weight_grad_tile_avx512`], [`weight_grad_tile_avx2`]). Only where
    /// [`HostConv::weight_grad_is_direct`].
    pub(super) fn weight_grad_direct(
        &self,
        x: &[f32],
        n: usize,
        (h, w): (usize, usize),
        dz: &[f32],
        dw: &mut [f32],
    ) {
        let simd = self
            .direct_kernel()
            .expect("a weight gradient the direct kernels compute");
        self.weight_grad_direct_on(simd, x, n, (h, w), dz, dw);
    }

    /// [`HostConv::weight_grad_direct`] on `simd` (one of [`Simd::available`]).
    fn weight_grad_direct_on(
        &self,
        simd: Simd,
        x: &[f32],
        n: usize,
        (h, w): (usize, usize),
        dz: &[f32],
        dw: &mut [f32],
    ) {
        match simd {
            Simd::Avx512 if self.cout.is_multiple_of(2 * LANES) => {
                self.weight_grad_tiles::<2, 10>(simd, x, n, (h, w), dz, dw)
            }
            Simd::Avx512 => self.weight_grad_tiles::<1, 21>(simd, x, n, (h, w), dz, dw),
            // 16 of AVX2's registers: 12 accumulators (6 rows × two halves of 16 channels).
            Simd::Avx2 => self.weight_grad_tiles::<1, 6>(simd, x, n, (h, w), dz, dw),
        }
    }

    /// [`HostConv::weight_grad_direct`] in tiles of `Q` weight rows × `G` vectors of outputs.
    fn weight_grad_tiles<const G: usize, const Q: usize>(
        &self,
        simd: Simd,
        x: &[f32],
        n: usize,
        (h, w): (usize, usize),
        dz: &[f32],
        dw: &mut [f32],
    ) {
        let (ho, wo) = self.out_size(h, w);
        let (cout, run) = (self.cout, self.k * self.cin);
        assert!(
            Simd::available().contains(&simd) && cout.is_multiple_of(G * LANES),
            "a CPU with the instructions, whole groups of output channels"
        );
        assert_eq!(dz.len(), n * ho * wo * cout, "output gradient size");
        assert_eq!(dw.len(), self.w.len(), "weight gradient size");
        // A run's last tile reads up to `Q − 1` values past the run (its rows are not stored):
        // past the map's end, the slack.
        let (xp, at, geo) = self.padded(x, n, (h, w), (ho, wo), Q);
        dw.fill(0.0);
        for (pix, dzb) in at.chunks(DW_PIXELS).zip(dz.chunks(DW_PIXELS * cout)) {
            let pix = &PixelBlock::new(pix);
            for ky in 0..self.k {
                for q0 in (0..run).step_by(Q) {
                    let rows = Q.min(run - q0);
                    for g in 0..cout / (G * LANES) {
                        let mut acc = [[[0.0f32; LANES]; G]; Q];
                        let xo = ky * geo.row_stride + q0;
                        // SAFETY: each kernel runs only where the CPU has its instructions
                        // (asserted above: `Simd::available`); every field's offset plus
                        // `(k − 1)·row_stride + run + Q` lies inside `xp` (its slack), `dzb`
                        // holds a row of `cout` per pixel.
                        unsafe {
                            match simd {
                                Simd::Avx512 => weight_grad_tile_avx512::<G, Q>(
                                    &xp, pix, xo, dzb, cout, g, &mut acc,
                                ),
                                Simd::Avx2 => weight_grad_tile_avx2::<G, Q>(
                                    &xp, pix, xo, dzb, cout, g, &mut acc,
                                ),
                            }
                        };
                        for (i, a) in acc.iter().enumerate().take(rows) {
                            let r0 = (ky * run + q0 + i) * cout + g * G * LANES;
                            for (v, a) in a.iter().enumerate() {
                                for (d, a) in
                                    dw[r0 + v * LANES..r0 + (v + 1) * LANES].iter_mut().zip(a)
                                {
                                    *d += a;
                                }
                            }
                        }
                    }
                }
            }
        }
        recycle(xp);
    }

    /// The direct convolution's tiles over the output pixels whose receptive fields start at
    /// `at` in the padded map `xp`: [`TILE`] pixels × `G` vectors of 16 output channels each,
    /// into `y` (`[pixels][cout]`, every value written), the epilogue applied to each pixel's
    /// row of channels once the tile has written it.
    fn direct_tiles<const G: usize, const T: usize>(
        &self,
        simd: Simd,
        xp: &[f32],
        geo: &Geometry,
        at: &[usize],
        y: &mut [f32],
    ) {
        let (rows, cout) = (at.len(), self.cout);
        assert!(
            Simd::available().contains(&simd) && cout.is_multiple_of(G * LANES),
            "a CPU with the instructions, whole groups of output channels"
        );
        assert_eq!(y.len(), rows * cout, "output map size");
        for r0 in (0..rows).step_by(T) {
            let m = T.min(rows - r0);
            // A partial tile repeats its last pixel; only its `m` rows are stored.
            let offs: [usize; T] = std::array::from_fn(|j| at[r0 + j.min(m - 1)]);
            for g in 0..cout / (G * LANES) {
                let mut acc = [[[0.0f32; LANES]; G]; T];
                // SAFETY: each kernel runs only where the CPU has its instructions (asserted
                // above); every offset plus the kernel's reach (`(k − 1)·row_stride + k·cin`)
                // lies inside the padded map `xp`, and the weights are `[k·k·cin][cout]`.
                unsafe {
                    match simd {
                        Simd::Avx512 => {
                            direct_tile_avx512::<G, T>(xp, &offs, &self.w, g, geo, &mut acc)
                        }
                        Simd::Avx2 => {
                            direct_tile_avx2::<G, T>(xp, &offs, &self.w, g, geo, &mut acc)
                        }
                    }
                };
                for (j, a) in acc.iter().enumerate().take(m) {
                    let c0 = (r0 + j) * cout + g * G * LANES;
                    for (v, a) in a.iter().enumerate() {
                        y[c0 + v * LANES..c0 + (v + 1) * LANES].copy_from_slice(a);
                    }
                }
            }
            for row in y[r0 * cout..(r0 + m) * cout].chunks_exact_mut(cout) {
                self.epilogue(row);
            }
        }
    }

    /// The im2col rows `r0..` (as many as `col` holds, `k·k·cin` each) of channels-last maps
    /// `x` of `h × w`: output pixel `(image, oy, ox)`'s receptive field, `(ky, kx, c)` order,
    /// zero beyond the border.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn im2col(
        &self,
        x: &[f32],
        h: usize,
        w: usize,
        ho: usize,
        wo: usize,
        r0: usize,
        col: &mut [f32],
    ) {
        let run = self.k * self.cin;
        for (r, dst) in col.chunks_exact_mut(self.k * run).enumerate() {
            let (lo, hi, rows) = self.receptive((h, w), (ho, wo), r0 + r);
            for (seg, at) in dst.chunks_exact_mut(run).zip(rows) {
                match at {
                    Some(at) => {
                        seg[..lo * self.cin].fill(0.0);
                        seg[hi * self.cin..].fill(0.0);
                        copy_short(&mut seg[lo * self.cin..hi * self.cin], &x[at..]);
                    }
                    None => seg.fill(0.0),
                }
            }
        }
    }

    /// Output row `row`'s receptive field (image, oy, ox) in channels-last maps of `h × w`
    /// (output `ho × wo`): the kernel columns `lo..hi` inside the map and, per kernel row, the
    /// offset of its column `lo` in the map (None where that row is outside the map, or no
    /// column is inside). im2col's rows and col2im's, their transpose.
    pub(super) fn receptive(
        &self,
        (h, w): (usize, usize),
        (ho, wo): (usize, usize),
        row: usize,
    ) -> (usize, usize, impl Iterator<Item = Option<usize>>) {
        let (k, cin, s) = (self.k, self.cin, self.stride);
        let p = self.pad as isize;
        let img = row / (ho * wo);
        let oy = (row / wo) % ho;
        let ix0 = ((row % wo) * s) as isize - p;
        // The kernel columns inside the map: ix0 + kx ∈ [0, w).
        let lo = (-ix0).clamp(0, k as isize) as usize;
        let hi = (w as isize - ix0).clamp(lo as isize, k as isize) as usize;
        let rows = (0..k).map(move |ky| {
            let iy = (oy * s + ky) as isize - p;
            (iy >= 0 && iy < h as isize && hi > lo)
                .then(|| ((img * h + iy as usize) * w + (ix0 + lo as isize) as usize) * cin)
        });
        (lo, hi, rows)
    }
}

thread_local! {
    /// Buffers of earlier maps, kept for the next ones: each map in a fresh allocation was
    /// mapped and zeroed page by page by the kernel (page faults, a tenth of the encoder's time).
    static POOL: std::cell::RefCell<Vec<Vec<f32>>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Buffers a thread keeps ([`POOL`]): the maps and columns of one convolution.
/// Enough for a training pass's maps (three per layer, kept until its backward pass).
const POOL_BUFFERS: usize = 48;

/// The pool's smallest buffer of at least `len` floats, else its largest (or a new one).
fn take(len: usize) -> Vec<f32> {
    POOL.with(|p| {
        let mut p = p.borrow_mut();
        let fit = p
            .iter()
            .enumerate()
            .filter(|(_, v)| v.len() >= len)
            .min_by_key(|(_, v)| v.len())
            .or_else(|| p.iter().enumerate().max_by_key(|(_, v)| v.len()))
            .map(|(i, _)| i);
        fit.map(|i| p.swap_remove(i)).unwrap_or_default()
    })
}

/// A zeroed buffer of `len` floats, from the thread's pool where it has one.
pub(super) fn buffer(len: usize) -> Vec<f32> {
    let mut v = take(len);
    v.clear();
    v.resize(len, 0.0);
    v
}

/// A buffer of `len` floats whose values are those an earlier map left (or zeros), for a
/// caller that writes every one: the zeroing that [`buffer`] costs was 3 % of the encoder's
/// time.
pub(super) fn scratch(len: usize) -> Vec<f32> {
    let mut v = take(len);
    if v.len() >= len {
        v.truncate(len);
    } else {
        v.resize(len, 0.0);
    }
    v
}

/// Returns a buffer to the thread's pool.
pub(super) fn recycle(v: Vec<f32>) {
    POOL.with(|p| {
        let mut p = p.borrow_mut();
        if p.len() < POOL_BUFFERS {
            p.push(v);
        }
    });
}

/// Each of `n` images `[a][b]` (row-major, one after the other) transposed to `[b][a]`:
/// channels-first pairs to channels-last maps (`a` channels, `b` pixels), and channels-last
/// maps to burn's flattened channel-major features and back. The result comes from the
/// thread's pool.
pub(super) fn transpose_images(x: &[f32], n: usize, a: usize, b: usize) -> Vec<f32> {
    let mut y = scratch(x.len());
    transpose_images_into(x, n, a, b, &mut y);
    y
}

/// [`transpose_images`] into a buffer of its own (not the pool's), for a result that leaves the
/// thread (the features): a pooled buffer, often with one of the largest maps' capacity
/// (megabytes, where the features are kilobytes), would leave the pool with it, and the next
/// chunk would allocate and zero a map's buffer again.
pub(super) fn transpose_images_owned(x: &[f32], n: usize, a: usize, b: usize) -> Vec<f32> {
    let mut y = vec![0.0f32; x.len()];
    transpose_images_into(x, n, a, b, &mut y);
    y
}

/// [`transpose_images`] into `y` (as long as `x`, every value written).
fn transpose_images_into(x: &[f32], n: usize, a: usize, b: usize, y: &mut [f32]) {
    assert_eq!(x.len(), n * a * b, "{n} images of {a} × {b}");
    assert_eq!(y.len(), x.len(), "the transposed images' size");
    for (src, dst) in x.chunks_exact(a * b).zip(y.chunks_exact_mut(a * b)) {
        for (i, row) in src.chunks_exact(b).enumerate() {
            for (d, v) in dst[i..].iter_mut().step_by(a).zip(row) {
                *d = *v;
            }
        }
    }
}

/// A map returned to the pool when dropped.
struct Recycled(Vec<f32>);

impl std::ops::Deref for Recycled {
    type Target = [f32];
    fn deref(&self) -> &[f32] {
        &self.0
    }
}

impl Drop for Recycled {
    fn drop(&mut self) {
        recycle(std::mem::take(&mut self.0));
    }
}

/// The best of `reps` (at least one) timings of `f`, in milliseconds (the benches' per-layer
/// times).
pub(super) fn best_ms(reps: usize, f: &mut dyn FnMut()) -> f64 {
    (0..reps.max(1))
        .map(|_| {
            let t = std::time::Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .fold(f64::INFINITY, f64::min)
}

/// Output channels per vector of the direct kernel (one AVX-512 register).
const LANES: usize = 16;

/// Output pixels per tile of the direct kernel: 8 accumulators of 16 channels.
const TILE: usize = 8;

/// Output pixels per tile of the AVX2 direct kernel: 6 × 2 registers of 8 channels, 12 of its
/// 16 registers.
const AVX2_TILE: usize = 6;

/// Largest weight count (`k·k·C_in·C_out`) computed by the direct kernels
/// ([`HostConv::direct`]): conv1 and conv2 of the CPU configurations. On AVX-512, measured per layer (`aftvo bench mdn`, 32 pairs on one core, best of
/// five): conv1 (4704 weights, 6 input channels, whose im2col is the largest) took 0.57–0.88 of
/// im2col and `gemm`'s time at 80 × 45 and 0.63–0.73 at 160 × 90 (2026-12-22); conv2 (12 800,
/// 32 output channels: two vectors per tile) 0.85–1.08, median 0.90, over six runs of both
/// sizes (with one vector per tile it had been 1.03–1.08); `gemm` was 5–45 % faster on the
/// deeper layers.
const DIRECT_MAX_WEIGHTS: usize = 16 * 1024;

/// The vector instructions of the direct kernels ([`HostConv::forward_direct`],
/// [`HostConv::weight_grad_direct`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Simd {
    /// AVX-512F: a vector of 16 output channels in one register.
    Avx512,
    /// AVX2 and FMA: a vector of 16 channels in two registers.
    Avx2,
}

impl Simd {
    /// Those this CPU has, widest first (detected once; the portable build targets baseline
    /// x86-64).
    fn available() -> &'static [Simd] {
        &SIMD_AVAILABLE
    }

    /// The widest this CPU has: the direct kernels' (None: neither, no direct kernel).
    fn best() -> Option<Simd> {
        Simd::available().first().copied()
    }
}

/// [`Simd::available`], detected once.
static SIMD_AVAILABLE: std::sync::LazyLock<Vec<Simd>> = std::sync::LazyLock::new(|| {
    #[cfg(target_arch = "x86_64")]
    {
        let mut found = Vec::new();
        if std::arch::is_x86_feature_detected!("avx512f") {
            found.push(Simd::Avx512);
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            found.push(Simd::Avx2);
        }
        found
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        Vec::new()
    }
});

/// The shape [`direct_tile_avx512`] reads.
struct Geometry {
    k: usize,
    cin: usize,
    cout: usize,
    /// Floats per row of the padded input map.
    row_stride: usize,
}

impl Geometry {
    /// The bounds the direct convolution's tile kernels rely on (asserted): every receptive
    /// field of `offs` (`(k − 1)·row_stride + k·cin` floats from its offset) inside `xp`, `w`
    /// holding `k·k·cin` rows of `cout ≥ 16·vectors·(g + 1)` weights.
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    fn check_tile(&self, xp: &[f32], offs: &[usize], w: &[f32], g: usize, vectors: usize) {
        let (k, cin, cout) = (self.k, self.cin, self.cout);
        let reach = (k - 1) * self.row_stride + k * cin;
        assert!(
            offs.iter().all(|&o| o + reach <= xp.len()),
            "tile inside the map"
        );
        assert!(
            w.len() >= k * k * cin * cout && cout >= vectors * LANES * (g + 1),
            "weights"
        );
    }
}

/// A block of output pixels' receptive-field offsets (as [`HostConv::padded`] gives them) and
/// the largest of them, found once per block: each of the block's tiles of the direct weight
/// gradient (`k · ⌈k·cin / Q⌉` per vector of outputs) then checks its reach with one comparison.
/// Checking every offset in every tile took 0.6–0.7 % of `aftvo bench mdn --config
/// configs/mdn-camera.toml`'s samples, a fifth of the kernel's own; now 0.01–0.02 % (`perf`,
/// stop 43).
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
struct PixelBlock<'a> {
    offs: &'a [usize],
    max: usize,
}

impl<'a> PixelBlock<'a> {
    fn new(offs: &'a [usize]) -> PixelBlock<'a> {
        let max = offs.iter().copied().max().unwrap_or(0);
        PixelBlock { offs, max }
    }
}

/// The bounds the direct weight gradient's tile kernels rely on (asserted): `reach` floats from
/// every pixel's offset in `pix` inside `xp`, `dz` holding `pix.offs.len()` rows of
/// `cout ≥ 16·vectors·(g + 1)` values.
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
fn check_weight_grad_tile(
    xp: &[f32],
    pix: &PixelBlock,
    reach: usize,
    dz: &[f32],
    cout: usize,
    g: usize,
    vectors: usize,
) {
    assert!(pix.max + reach <= xp.len(), "tile inside the map");
    assert!(
        dz.len() >= pix.offs.len() * cout && cout >= vectors * LANES * (g + 1),
        "output gradients"
    );
}

/// One tile of the direct convolution: `acc[j][v][l] = Σ x[offs[j] + ky·row_stride + kx·cin +
/// c] · w[(ky·k + kx)·cin + c][16·(G·g + v) + l]`, on AVX-512: `8·G` accumulator registers, each
/// weight vector loaded once per tile and each input value broadcast once for its `G` vectors
/// (8 FMAs per 9 loads at `G = 1`, 16 per 10 at `G = 2`).
///
/// # Safety
/// The CPU must have AVX-512F. Every `offs[j] + (k − 1)·row_stride + k·cin` must be within
/// `xp`, and `w` must hold `k·k·cin` rows of `cout ≥ 16·G·(g + 1)` weights (asserted).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn direct_tile_avx512<const G: usize, const T: usize>(
    xp: &[f32],
    offs: &[usize; T],
    w: &[f32],
    g: usize,
    geo: &Geometry,
    acc: &mut [[[f32; LANES]; G]; T],
) {
    use std::arch::x86_64::*;
    geo.check_tile(xp, offs, w, g, G);
    let (k, cin, cout) = (geo.k, geo.cin, geo.cout);
    let mut a = [[_mm512_setzero_ps(); G]; T];
    let xp = xp.as_ptr();
    let wg = unsafe { w.as_ptr().add(g * G * LANES) };
    // A kernel row's taps and channels are `k·cin` consecutive floats of the channels-last
    // input and `k·cin` consecutive rows of the weights: one loop over them (`q = kx·cin + c`,
    // the order of a loop over kx, then c).
    let run = k * cin;
    for ky in 0..k {
        let xo = ky * geo.row_stride;
        let wr = unsafe { wg.add(ky * run * cout) };
        let xs: [*const f32; T] = std::array::from_fn(|j| unsafe { xp.add(offs[j] + xo) });
        for q in 0..run {
            // SAFETY: within `w` and the tile's reach in `xp` (asserted above).
            let mut wv = [_mm512_setzero_ps(); G];
            for (v, wv) in wv.iter_mut().enumerate() {
                *wv = unsafe { load16(wr.add(q * cout + v * LANES)) };
            }
            for j in 0..T {
                let x = _mm512_set1_ps(unsafe { *xs[j].add(q) });
                for v in 0..G {
                    a[j][v] = _mm512_fmadd_ps(x, wv[v], a[j][v]);
                }
            }
        }
    }
    for j in 0..T {
        for v in 0..G {
            // SAFETY: `acc[j][v]` holds 16 floats.
            unsafe { store16(acc[j][v].as_mut_ptr(), a[j][v]) };
        }
    }
}

/// Output pixels per block of [`HostConv::weight_grad_direct`]: their `dz` rows (4 KB per 16
/// channels) stay in L1 while every tile of weight rows reads them.
const DW_PIXELS: usize = 256;

/// One tile of the direct weight gradient: `acc[i][v][l] = Σ_j xp[pix[j] + xo + i] ·
/// dz[j][16·(G·g + v) + l]` for `i < Q`, on AVX-512: `Q·G` accumulator registers, each pixel's
/// `G` gradient vectors loaded once and each input value broadcast once for them.
///
/// # Safety
/// The CPU must have AVX-512F. Every `pix[j] + xo + Q` must be within `xp`, and `dz` must hold
/// `pix.len()` rows of `cout ≥ 16·G·(g + 1)` values (asserted).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn weight_grad_tile_avx512<const G: usize, const Q: usize>(
    xp: &[f32],
    pix: &PixelBlock,
    xo: usize,
    dz: &[f32],
    cout: usize,
    g: usize,
    acc: &mut [[[f32; LANES]; G]; Q],
) {
    use std::arch::x86_64::*;
    check_weight_grad_tile(xp, pix, xo + Q, dz, cout, g, G);
    let mut a = [[_mm512_setzero_ps(); G]; Q];
    let (xp, dz) = (xp.as_ptr(), unsafe { dz.as_ptr().add(g * G * LANES) });
    for (j, &o) in pix.offs.iter().enumerate() {
        // SAFETY: within `dz` and the tile's reach in `xp` (asserted above).
        let mut d = [_mm512_setzero_ps(); G];
        for (v, d) in d.iter_mut().enumerate() {
            *d = unsafe { load16(dz.add(j * cout + v * LANES)) };
        }
        let xr = unsafe { xp.add(o + xo) };
        for (i, a) in a.iter_mut().enumerate() {
            let x = _mm512_set1_ps(unsafe { *xr.add(i) });
            for v in 0..G {
                a[v] = _mm512_fmadd_ps(x, d[v], a[v]);
            }
        }
    }
    for i in 0..Q {
        for v in 0..G {
            // SAFETY: `acc[i][v]` holds 16 floats.
            unsafe { store16(acc[i][v].as_mut_ptr(), a[i][v]) };
        }
    }
}

/// Elsewhere [`Simd::available`] is empty and the direct kernels never run.
#[cfg(not(target_arch = "x86_64"))]
unsafe fn weight_grad_tile_avx512<const G: usize, const Q: usize>(
    _: &[f32],
    _: &PixelBlock,
    _: usize,
    _: &[f32],
    _: usize,
    _: usize,
    _: &mut [[[f32; LANES]; G]; Q],
) {
    unreachable!("the direct kernels are x86-64's")
}

/// Elsewhere [`Simd::available`] is empty and the direct kernels never run.
#[cfg(not(target_arch = "x86_64"))]
unsafe fn direct_tile_avx512<const G: usize, const T: usize>(
    _: &[f32],
    _: &[usize; T],
    _: &[f32],
    _: usize,
    _: &Geometry,
    _: &mut [[[f32; LANES]; G]; T],
) {
    unreachable!("the direct kernels are x86-64's")
}

/// [`direct_tile_avx512`] on AVX2 + FMA: each vector of 16 output channels as two registers of
/// 8, the tile's `T` pixels × 2 registers accumulated at once (12 at `T = 6`, as it runs: 2
/// weight loads and 6 broadcasts per input value for 12 FMAs), one pass over the weights per
/// vector.
///
/// # Safety
/// The CPU must have AVX2 and FMA. The bounds of [`direct_tile_avx512`] (asserted).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn direct_tile_avx2<const G: usize, const T: usize>(
    xp: &[f32],
    offs: &[usize; T],
    w: &[f32],
    g: usize,
    geo: &Geometry,
    acc: &mut [[[f32; LANES]; G]; T],
) {
    use std::arch::x86_64::*;
    geo.check_tile(xp, offs, w, g, G);
    let (k, cin, cout) = (geo.k, geo.cin, geo.cout);
    let xp = xp.as_ptr();
    let run = k * cin;
    for v in 0..G {
        let wg = unsafe { w.as_ptr().add((g * G + v) * LANES) };
        let mut a = [[_mm256_setzero_ps(); 2]; T];
        for ky in 0..k {
            let xo = ky * geo.row_stride;
            // The weights of input `q` of this kernel row start `q·cout` after `wr`: one pointer
            // stepped by `cout` (the indexed form, with the test build's overflow check of each
            // `q·cout`, spilled the accumulators to the stack).
            let mut wq = unsafe { wg.add(ky * run * cout) };
            let xs: [*const f32; T] = std::array::from_fn(|j| unsafe { xp.add(offs[j] + xo) });
            for q in 0..run {
                // SAFETY: within `w` and the tile's reach in `xp` (asserted above).
                let (w0, w1) = unsafe { (load8(wq), load8(wq.add(8))) };
                for (a, x) in a.iter_mut().zip(&xs) {
                    let x = _mm256_set1_ps(unsafe { *x.add(q) });
                    a[0] = _mm256_fmadd_ps(x, w0, a[0]);
                    a[1] = _mm256_fmadd_ps(x, w1, a[1]);
                }
                wq = wq.wrapping_add(cout);
            }
        }
        for (out, a) in acc.iter_mut().zip(&a) {
            let out = &mut out[v];
            // SAFETY: `out` holds 16 floats.
            unsafe {
                store8(out.as_mut_ptr(), a[0]);
                store8(out.as_mut_ptr().add(8), a[1]);
            }
        }
    }
}

/// [`weight_grad_tile_avx512`] on AVX2 + FMA, each vector of 16 output channels as two
/// registers of 8: `2·G·Q` accumulators (12 at `G = 1`, `Q = 6`, as it runs), per pixel `2·G`
/// gradient loads and `Q` broadcasts for `2·G·Q` FMAs.
///
/// # Safety
/// The CPU must have AVX2 and FMA. The bounds of [`weight_grad_tile_avx512`] (asserted).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn weight_grad_tile_avx2<const G: usize, const Q: usize>(
    xp: &[f32],
    pix: &PixelBlock,
    xo: usize,
    dz: &[f32],
    cout: usize,
    g: usize,
    acc: &mut [[[f32; LANES]; G]; Q],
) {
    use std::arch::x86_64::*;
    check_weight_grad_tile(xp, pix, xo + Q, dz, cout, g, G);
    let mut a = [[[_mm256_setzero_ps(); 2]; G]; Q];
    let (xp, dz) = (xp.as_ptr(), unsafe { dz.as_ptr().add(g * G * LANES) });
    for (j, &o) in pix.offs.iter().enumerate() {
        // SAFETY: within `dz` and the tile's reach in `xp` (asserted above).
        let mut d = [[_mm256_setzero_ps(); 2]; G];
        for (v, d) in d.iter_mut().enumerate() {
            for (half, d) in d.iter_mut().enumerate() {
                *d = unsafe { load8(dz.add(j * cout + v * LANES + half * 8)) };
            }
        }
        let xr = unsafe { xp.add(o + xo) };
        for (i, a) in a.iter_mut().enumerate() {
            let x = _mm256_set1_ps(unsafe { *xr.add(i) });
            for v in 0..G {
                a[v][0] = _mm256_fmadd_ps(x, d[v][0], a[v][0]);
                a[v][1] = _mm256_fmadd_ps(x, d[v][1], a[v][1]);
            }
        }
    }
    for i in 0..Q {
        for v in 0..G {
            // SAFETY: `acc[i][v]` holds 16 floats.
            unsafe {
                store8(acc[i][v].as_mut_ptr(), a[i][v][0]);
                store8(acc[i][v].as_mut_ptr().add(8), a[i][v][1]);
            }
        }
    }
}

/// Elsewhere [`Simd::available`] is empty and the direct kernels never run.
#[cfg(not(target_arch = "x86_64"))]
unsafe fn weight_grad_tile_avx2<const G: usize, const Q: usize>(
    _: &[f32],
    _: &PixelBlock,
    _: usize,
    _: &[f32],
    _: usize,
    _: usize,
    _: &mut [[[f32; LANES]; G]; Q],
) {
    unreachable!("the direct kernels are x86-64's")
}

/// Elsewhere [`Simd::available`] is empty and the direct kernels never run.
#[cfg(not(target_arch = "x86_64"))]
unsafe fn direct_tile_avx2<const G: usize, const T: usize>(
    _: &[f32],
    _: &[usize; T],
    _: &[f32],
    _: usize,
    _: &Geometry,
    _: &mut [[[f32; LANES]; G]; T],
) {
    unreachable!("the direct kernels are x86-64's")
}

/// How conv6_1's map becomes the feature.
#[derive(Debug, Clone)]
enum Reduce {
    /// A 1 × 1 convolution and LeakyReLU, flattened channel-major (`model.reduce > 0`).
    Conv(HostConv),
    /// The mean over the map's cells.
    Pool,
}

/// One convolution's time in [`HostMdn::layer_times`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct LayerTime {
    /// FlowNetS's name of the layer.
    pub layer: &'static str,
    /// Weights `k·k·C_in·C_out`.
    pub weights: usize,
    /// Milliseconds by im2col and `gemm`.
    pub gemm_ms: f64,
    /// Milliseconds by the direct kernel (None: not computable, or neither AVX-512 nor AVX2).
    pub direct_ms: Option<f64>,
    /// Milliseconds by the per-tap products (None where [`HostConv::taps`] does not use them:
    /// larger maps, or most taps inside the map).
    pub taps_ms: Option<f64>,
    /// Milliseconds by Winograd's F(2 × 2, 3 × 3) (None: not a 3 × 3 convolution of stride 1
    /// and padding 1).
    pub winograd_ms: Option<f64>,
    /// What [`HostMdn::features`] runs: `taps`, `winograd`, `direct` or `gemm`.
    pub used: &'static str,
}

/// MDN-VO at inference on the host: the encoder (FlowNetS conv1 … conv6_1 and the reduction to
/// the feature) and, where this module computes it as burn does, the recurrent part.
#[derive(Debug, Clone)]
pub struct HostMdn {
    convs: Vec<HostConv>,
    reduce: Reduce,
    /// The input size `[width, height]`.
    input: [usize; 2],
    /// The LSTM and the mixture head (None: burn computes them).
    pub recurrent: Option<HostRecurrent>,
}

impl HostMdn {
    /// The host copy of `model`'s encoder at the configuration's input size, or `None` where
    /// burn computes the features: FlowNetC's correlation, the flow head fed to the LSTM,
    /// convolutions this module does not compute.
    pub fn new(model: &MdnVo, cfg: &MdnConfig) -> Result<Option<HostMdn>> {
        if model.encoder.correlation > 0 || cfg.model.flow_feed {
            return Ok(None);
        }
        // The layers' weights copied in parallel, after burn has drawn any lazy parameter's
        // initial value in the module's order.
        burn::module::Module::visit(model, &mut super::train::Materialise);
        let Some(convs) = model
            .encoder
            .blocks()
            .into_par_iter()
            .map(|b| Ok(HostConv::block(b)?.map(HostConv::with_winograd)))
            .collect::<Result<Option<Vec<HostConv>>>>()?
        else {
            return Ok(None);
        };
        let reduce = match &model.reduce {
            Some(conv) => match HostConv::new(conv, None, true)? {
                Some(c) => Reduce::Conv(c),
                None => return Ok(None),
            },
            None => Reduce::Pool,
        };
        let [w, h] = cfg.model.input;
        Ok(Some(HostMdn {
            convs,
            reduce,
            input: [w as usize, h as usize],
            recurrent: HostRecurrent::new(model)?,
        }))
    }

    /// [`HostMdn::new`] where the model runs on burn's CPU backend (`flex`); `None` on
    /// other devices (a GPU and LibTorch keep their own kernels).
    pub fn for_device(model: &MdnVo, cfg: &MdnConfig, device: &Device) -> Result<Option<HostMdn>> {
        if *device != Device::flex() {
            return Ok(None);
        }
        HostMdn::new(model, cfg)
    }

    /// The feature's length (as [`MdnVo::features`]'s).
    pub fn feature_dim(&self) -> usize {
        let [mut w, mut h] = self.input;
        for c in &self.convs {
            (h, w) = c.out_size(h, w);
        }
        match &self.reduce {
            Reduce::Conv(c) => c.cout * h * w,
            Reduce::Pool => self.convs.last().map_or(0, |c| c.cout),
        }
    }

    /// Each convolution's time on `n` stacked pairs (as [`HostMdn::features`]'s input) by both
    /// methods, best of `reps`, on the calling thread (`aftvo bench mdn`).
    pub fn layer_times(&self, pairs: &[f32], n: usize, reps: usize) -> Vec<LayerTime> {
        let [w, h] = self.input;
        let c0 = self.convs.first().map_or(6, |c| c.cin);
        let mut x = transpose_images(pairs, n, c0, h * w);
        let (mut h, mut w) = (h, w);
        let mut out = Vec::with_capacity(self.convs.len());
        for (conv, layer) in self.convs.iter().zip(FLOWNETS_LAYERS) {
            let (ho, wo) = conv.out_size(h, w);
            let len = n * ho * wo * conv.cout;
            let gemm_ms = best_ms(reps, &mut || {
                let mut y = scratch(len);
                conv.forward_gemm(&x, n, h, w, ho, wo, &mut y);
                recycle(std::hint::black_box(y));
            });
            let direct_ms = Simd::best()
                .filter(|_| conv.cout.is_multiple_of(LANES))
                .map(|simd| {
                    best_ms(reps, &mut || {
                        let mut y = scratch(len);
                        conv.forward_direct(simd, &x, n, h, w, ho, wo, &mut y);
                        recycle(std::hint::black_box(y));
                    })
                });
            let taps = conv.taps(h, w);
            let taps_ms = taps.as_ref().map(|taps| {
                best_ms(reps, &mut || {
                    let mut y = scratch(len);
                    conv.forward_taps(taps, &x, n, (h, w), (ho, wo), &mut y);
                    recycle(std::hint::black_box(y));
                })
            });
            // `HostMdn::new` gave every 3 × 3 convolution of stride 1 its Winograd weights.
            let winograd_ms = conv.winograd.is_some().then(|| {
                best_ms(reps, &mut || {
                    let mut y = scratch(len);
                    conv.forward_winograd(&x, n, (h, w), &mut y);
                    recycle(std::hint::black_box(y));
                })
            });
            let used = conv.kernel(h, w).name();
            out.push(LayerTime {
                layer: layer.0,
                weights: conv.w.len(),
                gemm_ms,
                direct_ms,
                taps_ms,
                winograd_ms,
                used,
            });
            (x, h, w) = conv.forward(&x, n, h, w);
        }
        out
    }

    /// The features `[n][F]` (row-major, as [`MdnVo::features`]) of `n` stacked pairs `pairs`
    /// (`[n][6][H][W]`, as burn's input), on the calling thread.
    pub fn features(&self, pairs: &[f32], n: usize) -> Vec<f32> {
        let [w, h] = self.input;
        let c0 = self.convs.first().map_or(6, |c| c.cin);
        assert_eq!(pairs.len(), n * c0 * h * w, "stacked pairs [n, 6, H, W]");
        let mut convs = self.convs.iter();
        // The first convolution reads the channels-first pairs where it can.
        let first = self
            .convs
            .first()
            .and_then(|c| c.forward_planes(pairs, n, h, w));
        let (mut x, mut h, mut w) = match first {
            Some(y) => {
                convs.next();
                y
            }
            None => (transpose_images(pairs, n, c0, h * w), h, w),
        };
        for conv in convs {
            let y;
            (y, h, w) = conv.forward(&x, n, h, w);
            recycle(std::mem::replace(&mut x, y));
        }
        let f = match &self.reduce {
            Reduce::Conv(conv) => {
                let (r, h, w) = conv.forward(&x, n, h, w);
                let c = conv.cout;
                let r = Recycled(r);
                // Flattened channel-major, as burn's `[N, C, H, W]` reshape, in a buffer of
                // its own ([`transpose_images_owned`]: the features leave this thread).
                transpose_images_owned(&r, n, h * w, c)
            }
            Reduce::Pool => {
                let c = self.convs.last().map_or(0, |c| c.cout);
                let cells = (h * w) as f32;
                let mut f = vec![0.0f32; n * c];
                for i in 0..n {
                    for p in 0..h * w {
                        for ch in 0..c {
                            f[i * c + ch] += x[(i * h * w + p) * c + ch];
                        }
                    }
                }
                f.iter_mut().for_each(|v| *v /= cells);
                f
            }
        };
        recycle(x);
        f
    }
}

/// `dst.copy_from_slice(&src[..dst.len()])` for the short runs of im2col (42–2304 floats) in
/// fixed blocks of 8, which the compiler inlines as vector moves: a `memmove` call per run was
/// a tenth of the encoder's time.
fn copy_short(dst: &mut [f32], src: &[f32]) {
    let src = &src[..dst.len()];
    let mut d = dst.chunks_exact_mut(8);
    let mut s = src.chunks_exact(8);
    for (a, b) in (&mut d).zip(&mut s) {
        let b: &[f32; 8] = b.try_into().expect("8 floats");
        a.copy_from_slice(b);
    }
    for (a, b) in d.into_remainder().iter_mut().zip(s.remainder()) {
        *a = *b;
    }
}

/// One LSTM layer on the host: the four gates' input weights `[d_in][4h]` and hidden weights
/// `[h][4h]` side by side (input, forget, output, cell), their two biases summed.
#[derive(Debug, Clone)]
struct HostLstm {
    d_in: usize,
    h: usize,
    wx: Vec<f32>,
    wh: Vec<f32>,
    b: Vec<f32>,
}

impl HostLstm {
    /// The host copy of `lstm`, or `None` for an LSTM this module does not compute as burn
    /// does (reversed, clipped, coupled gates, other activations, sequence-first).
    fn new(lstm: &burn::nn::Lstm) -> Result<Option<HostLstm>> {
        use burn::nn::activation::Activation;
        let standard = lstm.batch_first
            && !lstm.reverse
            && lstm.clip.is_none()
            && !lstm.input_forget
            && matches!(lstm.gate_activation, Activation::Sigmoid(_))
            && matches!(lstm.cell_activation, Activation::Tanh(_))
            && matches!(lstm.hidden_activation, Activation::Tanh(_));
        let Some(forget) = lstm.forget_gate.as_ref().filter(|_| standard) else {
            return Ok(None);
        };
        let gates = [&lstm.input_gate, forget, &lstm.output_gate, &lstm.cell_gate];
        let h = lstm.d_hidden;
        let [d_in, _] = lstm.input_gate.input_transform.weight.val().dims();
        let (mut wx, mut wh, mut b) = (
            vec![0.0f32; d_in * 4 * h],
            vec![0.0f32; h * 4 * h],
            vec![0.0f32; 4 * h],
        );
        for (q, gate) in gates.iter().enumerate() {
            // burn's Linear stores [in][out].
            let gx = floats(gate.input_transform.weight.val())?;
            let gh = floats(gate.hidden_transform.weight.val())?;
            for i in 0..d_in {
                wx[i * 4 * h + q * h..i * 4 * h + (q + 1) * h]
                    .copy_from_slice(&gx[i * h..(i + 1) * h]);
            }
            for i in 0..h {
                wh[i * 4 * h + q * h..i * 4 * h + (q + 1) * h]
                    .copy_from_slice(&gh[i * h..(i + 1) * h]);
            }
            for lin in [&gate.input_transform, &gate.hidden_transform] {
                if let Some(bias) = &lin.bias {
                    for (a, v) in b[q * h..(q + 1) * h].iter_mut().zip(floats(bias.val())?) {
                        *a += v;
                    }
                }
            }
        }
        Ok(Some(HostLstm { d_in, h, wx, wh, b }))
    }

    /// The hidden states `[l][h]` of the sequence `x` (`[l][d_in]`) from `state` (cell, hidden;
    /// zeros if None), and the last state.
    fn forward(&self, x: &[f32], state: Option<HostState>) -> (Vec<f32>, HostState) {
        let (h, g4) = (self.h, 4 * self.h);
        let l = x.len() / self.d_in;
        // Every step's input projection in one product.
        let mut gates = vec![0.0f32; l * g4];
        product_rows(x, &self.wx, &mut gates, l, self.d_in, g4);
        let (mut c, mut hid) = state.unwrap_or_else(|| (vec![0.0; h], vec![0.0; h]));
        let mut out = vec![0.0f32; l * h];
        for t in 0..l {
            let g = &mut gates[t * g4..(t + 1) * g4];
            for (a, b) in g.iter_mut().zip(&self.b) {
                *a += b;
            }
            for (i, &hv) in hid.iter().enumerate() {
                for (a, w) in g.iter_mut().zip(&self.wh[i * g4..(i + 1) * g4]) {
                    *a += hv * w;
                }
            }
            for j in 0..h {
                let i = sigmoid(g[j]);
                let f = sigmoid(g[h + j]);
                let o = sigmoid(g[2 * h + j]);
                let cand = g[3 * h + j].tanh();
                c[j] = f * c[j] + i * cand;
                hid[j] = o * c[j].tanh();
            }
            out[t * h..(t + 1) * h].copy_from_slice(&hid);
        }
        (out, (c, hid))
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// `dst (+)= lhs · rhs` (`m × k` by `k × n`), each matrix by its row and column strides: the
/// one `gemm` call of the host's convolutions, their backward passes and the LSTM.
#[allow(clippy::too_many_arguments)]
pub(super) fn product(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    (drs, dcs): (usize, usize),
    accumulate: bool,
    lhs: &[f32],
    (lrs, lcs): (usize, usize),
    rhs: &[f32],
    (rrs, rcs): (usize, usize),
    parallelism: gemm::Parallelism,
) {
    if m == 0 || n == 0 {
        return;
    }
    let last = |rs: usize, cs: usize, r: usize, c: usize| (r - 1) * rs + (c - 1) * cs;
    assert!(last(drs, dcs, m, n) < dst.len(), "product: destination");
    if k > 0 {
        assert!(last(lrs, lcs, m, k) < lhs.len(), "product: left");
        assert!(last(rrs, rcs, k, n) < rhs.len(), "product: right");
    }
    // SAFETY: every index gemm reads or writes is within its slice (asserted above).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            dcs as isize,
            drs as isize,
            accumulate,
            lhs.as_ptr(),
            lcs as isize,
            lrs as isize,
            rhs.as_ptr(),
            rcs as isize,
            rrs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// `y = x W` for row-major `x` `[m][k]`, `W` `[k][n]`, `y` `[m][n]`, on rayon's pool when large.
fn product_rows(x: &[f32], w: &[f32], y: &mut [f32], m: usize, k: usize, n: usize) {
    let parallelism = if m * k * n >= 192 * 192 * 192 {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    };
    product(m, n, k, y, (n, 1), false, x, (k, 1), w, (n, 1), parallelism);
}

/// An LSTM layer's state on the host: cell and hidden, `h` values each.
pub type HostState = (Vec<f32>, Vec<f32>);

/// MDN-VO's recurrent part on the host: the stacked LSTM and the mixture head.
#[derive(Debug, Clone)]
pub struct HostRecurrent {
    layers: Vec<HostLstm>,
    head_w: Vec<f32>,
    head_b: Vec<f32>,
    components: usize,
    sigma_floor: f32,
    code_slots: usize,
}

/// A mixture per pair on the host, standardised, row-major as [`super::model::MixtureOut`]'s
/// tensors: log-weights `[l][X]`, means and sigmas `[l][X][6]`.
#[derive(Debug, Clone)]
pub struct HostMixture {
    /// Log mixture weights (log-softmax).
    pub log_w: Vec<f32>,
    /// Means.
    pub mu: Vec<f32>,
    /// Standard deviations (`softplus + floor`).
    pub sigma: Vec<f32>,
}

impl HostRecurrent {
    /// The host copy of `model`'s LSTM and head, `None` where burn computes them (an LSTM this
    /// module does not compute as burn does).
    pub fn new(model: &MdnVo) -> Result<Option<HostRecurrent>> {
        let mut layers = Vec::with_capacity(model.lstm.len());
        for l in &model.lstm {
            match HostLstm::new(l)? {
                Some(h) => layers.push(h),
                None => return Ok(None),
            }
        }
        Ok(Some(HostRecurrent {
            layers,
            head_w: floats(model.head.weight.val())?,
            head_b: match &model.head.bias {
                Some(b) => floats(b.val())?,
                None => vec![0.0; 13 * model.components()],
            },
            components: model.components(),
            sigma_floor: model.sigma_floor() as f32,
            code_slots: model.code_slots(),
        }))
    }

    /// The mixtures of one sequence's features `[l][F]` of the camera `code` (not mirrored) from
    /// `states` (zeros if None), as [`MdnVo::recurrent`]; and the new states.
    pub fn forward(
        &self,
        features: &[f32],
        l: usize,
        code: super::model::CameraCode,
        states: Option<Vec<HostState>>,
    ) -> (HostMixture, Vec<HostState>) {
        let d = features.len() / l.max(1);
        let mut x = if self.code_slots > 0 {
            let dc = d + self.code_slots + 1;
            let mut x = vec![0.0f32; l * dc];
            for t in 0..l {
                x[t * dc..t * dc + d].copy_from_slice(&features[t * d..(t + 1) * d]);
                x[t * dc + d + code.slot] = 1.0;
                if code.mirrored {
                    x[t * dc + d + self.code_slots] = 1.0;
                }
            }
            x
        } else {
            features.to_vec()
        };
        let mut states = states.map(|s| s.into_iter());
        let mut out_states = Vec::with_capacity(self.layers.len());
        for layer in &self.layers {
            let (y, s) = layer.forward(&x, states.as_mut().and_then(|s| s.next()));
            out_states.push(s);
            x = y;
        }
        let xn = self.components;
        let width = 13 * xn;
        let hidden = self.layers.last().map_or(d, |l| l.h);
        let mut out = vec![0.0f32; l * width];
        product_rows(&x, &self.head_w, &mut out, l, hidden, width);
        let mut mix = HostMixture {
            log_w: Vec::with_capacity(l * xn),
            mu: Vec::with_capacity(l * xn * 6),
            sigma: Vec::with_capacity(l * xn * 6),
        };
        for row in out.chunks_exact_mut(width) {
            for (v, b) in row.iter_mut().zip(&self.head_b) {
                *v += b;
            }
            let logits = &row[..xn];
            let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let lse = m + logits.iter().map(|v| (v - m).exp()).sum::<f32>().ln();
            mix.log_w.extend(logits.iter().map(|v| v - lse));
            mix.mu.extend_from_slice(&row[xn..7 * xn]);
            mix.sigma.extend(row[7 * xn..].iter().map(|&v| {
                let sp = if v > 20.0 { v } else { v.exp().ln_1p() };
                sp + self.sigma_floor
            }));
        }
        (mix, out_states)
    }
}

/// The largest difference of `got` from `want` (a NaN counts as infinitely far: an output
/// left unwritten) and `want`'s largest magnitude: the tests' comparison of a kernel with the
/// im2col product, and of the training forward's folded linear layers with burn's.
#[cfg(test)]
pub(crate) fn largest_difference(want: &[f32], got: &[f32]) -> (f32, f32) {
    assert_eq!(want.len(), got.len(), "as many outputs");
    let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let worst = want
        .iter()
        .zip(got)
        .map(|(a, b)| (a - b).abs())
        .fold(
            0.0f32,
            |m, d| if d.is_nan() { f32::INFINITY } else { m.max(d) },
        );
    (worst, scale)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A convolution of random weights (`[k·k·cin][cout]`) and biases.
    fn conv(k: usize, stride: usize, pad: usize, cin: usize, cout: usize) -> HostConv {
        let r = |i: usize, f: f32| (i as f32 * f).sin() * 0.3;
        HostConv {
            k,
            stride,
            pad,
            cin,
            cout,
            w: (0..k * k * cin * cout).map(|i| r(i, 0.37)).collect(),
            b: (0..cout).map(|i| r(i, 1.3)).collect(),
            leaky: true,
            winograd: None,
        }
    }

    /// The direct kernel (one and two vectors of output channels per tile) computes im2col and
    /// `gemm`'s convolution, on each instruction set this CPU has: kernels of 3, 5 and 7,
    /// strides 1 and 2, pixel counts no tile of 8 divides.
    #[test]
    fn the_direct_kernel_is_the_im2col_product() {
        if Simd::available().is_empty() {
            eprintln!("skipped: this CPU has neither AVX-512 nor AVX2 (no direct kernel runs)");
            return;
        }
        for &simd in Simd::available() {
            for (k, s, p, cin, cout, h, w) in [
                (7, 2, 3, 6, 16, 19, 23),
                (5, 2, 2, 16, 32, 13, 17),
                (3, 1, 1, 32, 64, 7, 9),
                (3, 2, 1, 24, 48, 6, 11),
                (3, 1, 1, 8, 16, 5, 3),
            ] {
                let c = conv(k, s, p, cin, cout);
                let n = 2;
                let x: Vec<f32> = (0..n * h * w * cin)
                    .map(|i| ((i as f32) * 0.011).cos())
                    .collect();
                let (ho, wo) = c.out_size(h, w);
                let mut by_gemm = vec![f32::NAN; n * ho * wo * cout];
                let mut direct = vec![f32::NAN; n * ho * wo * cout];
                c.forward_gemm(&x, n, h, w, ho, wo, &mut by_gemm);
                // The padded copy comes from the pool: its border must be zeroed, whatever an
                // earlier map left there.
                dirty_pool();
                c.forward_direct(simd, &x, n, h, w, ho, wo, &mut direct);
                assert!(
                    direct.iter().all(|v| v.is_finite()),
                    "{simd:?} k {k} stride {s}: every output written"
                );
                // From the same images channels-first (as the pairs come), padded as they are
                // transposed: the same padded map, so the same outputs to the bit.
                let planes = transpose_images(&x, n, h * w, cin);
                let mut from_planes = vec![f32::NAN; direct.len()];
                dirty_pool();
                c.forward_direct_from(simd, &planes, true, n, (h, w), (ho, wo), &mut from_planes);
                assert_eq!(
                    from_planes, direct,
                    "{simd:?} k {k} stride {s}: from the planes"
                );
                let (worst, scale) = largest_difference(&by_gemm, &direct);
                assert!(
                    scale > 0.1 && worst <= 1e-5 * scale,
                    "{simd:?} k {k} stride {s} cin {cin} cout {cout}: {worst} off (outputs up to {scale})"
                );
            }
        }
    }

    /// The taps inside the map, against the definition (an input coordinate `o·s + k − pad`
    /// inside the map), and where the per-tap products are used: conv6_1 and conv6 at 80 × 45
    /// (2 × 1 outputs), conv5_1 there (3 × 2), not conv4_1 (5 × 3: 15 positions), not a 1 × 1.
    #[test]
    fn the_taps_inside_the_map_are_those_the_kernel_reads() {
        let c = conv(3, 1, 1, 4, 8);
        let taps = c.tap_list(2, 1);
        // Output (0, 0) reads input rows 0 and 1 through kernel rows 1 and 2, column 0
        // through kernel column 1; output (1, 0) rows 0 and 1 through kernel rows 0 and 1.
        let want = [(0, 4, 0), (0, 7, 1), (1, 1, 0), (1, 4, 1)];
        let got: Vec<_> = taps.iter().map(|t| (t.pos, t.tap, t.pixel)).collect();
        assert_eq!(got, want);
        for (k, s, p, h, w) in [
            (3, 1, 1, 3, 2),
            (3, 2, 1, 5, 3),
            (5, 2, 2, 4, 3),
            (7, 2, 3, 9, 6),
        ] {
            let c = conv(k, s, p, 2, 16);
            let (ho, wo) = c.out_size(h, w);
            let mut want = Vec::new();
            for oy in 0..ho {
                for ox in 0..wo {
                    for ky in 0..k {
                        for kx in 0..k {
                            let iy = (oy * s + ky) as isize - p as isize;
                            let ix = (ox * s + kx) as isize - p as isize;
                            if (0..h as isize).contains(&iy) && (0..w as isize).contains(&ix) {
                                let pixel = iy as usize * w + ix as usize;
                                want.push((oy * wo + ox, ky * k + kx, pixel));
                            }
                        }
                    }
                }
            }
            let got: Vec<_> = c
                .tap_list(h, w)
                .iter()
                .map(|t| (t.pos, t.tap, t.pixel))
                .collect();
            assert_eq!(got, want, "k {k} stride {s} pad {p} on {h} × {w}");
        }
        let c3 = conv(3, 1, 1, 2, 16);
        assert!(c3.taps(2, 1).is_some(), "conv6_1 at 80 × 45");
        assert!(
            conv(3, 2, 1, 2, 16).taps(3, 2).is_some(),
            "conv6 at 80 × 45"
        );
        assert!(c3.taps(3, 2).is_some(), "conv5_1 at 80 × 45");
        assert!(c3.taps(5, 3).is_none(), "conv4_1 at 80 × 45");
        assert!(conv(1, 1, 0, 2, 16).taps(2, 1).is_none(), "a 1 × 1");
    }

    /// The per-tap products compute im2col and `gemm`'s convolution (bias and LeakyReLU
    /// included), every output written: maps of one to eight output positions, kernels of 3
    /// and 5, strides 1 and 2, a position whose taps are all inside and some with two.
    #[test]
    fn the_per_tap_products_are_the_im2col_product() {
        for (k, s, p, cin, cout, h, w) in [
            (3, 1, 1, 24, 16, 2, 1),
            (3, 2, 1, 16, 32, 3, 2),
            (3, 1, 1, 8, 12, 3, 2),
            (5, 2, 2, 6, 16, 3, 3),
            (3, 1, 1, 5, 7, 1, 1),
            (3, 2, 1, 4, 16, 5, 3),
        ] {
            let c = conv(k, s, p, cin, cout);
            let n = 3;
            let x: Vec<f32> = (0..n * h * w * cin)
                .map(|i| ((i as f32) * 0.013).cos())
                .collect();
            let (ho, wo) = c.out_size(h, w);
            let mut by_gemm = vec![f32::NAN; n * ho * wo * cout];
            let mut by_taps = vec![f32::NAN; by_gemm.len()];
            c.forward_gemm(&x, n, h, w, ho, wo, &mut by_gemm);
            c.forward_taps(&c.tap_list(h, w), &x, n, (h, w), (ho, wo), &mut by_taps);
            let (worst, scale) = largest_difference(&by_gemm, &by_taps);
            assert!(
                scale > 0.1 && worst <= 1e-5 * scale,
                "k {k} stride {s} on {h} × {w}: {worst} off (outputs up to {scale})"
            );
        }
    }

    /// Winograd's F(2 × 2, 3 × 3) computes im2col and `gemm`'s 3 × 3 convolution (bias and
    /// LeakyReLU included), every output written: maps of odd and even sizes (partial tiles),
    /// more tiles than a block and fewer, channels that no vector divides; and only 3 × 3
    /// convolutions of stride 1 and padding 1 take it.
    #[test]
    fn winograd_is_the_im2col_product() {
        for (cin, cout, h, w, n) in [
            (64, 64, 12, 20, 3),
            (5, 7, 5, 3, 2),
            (16, 32, 1, 1, 1),
            (24, 16, 6, 10, 1),
            (8, 8, 2, 2, 70),
        ] {
            let plain = conv(3, 1, 1, cin, cout);
            let c = plain.clone().with_winograd();
            assert!(c.winograd.is_some(), "3 × 3, stride 1, padding 1");
            let x: Vec<f32> = (0..n * h * w * cin)
                .map(|i| ((i as f32) * 0.013).cos())
                .collect();
            let mut by_gemm = vec![f32::NAN; n * h * w * cout];
            let mut wino = vec![f32::NAN; by_gemm.len()];
            plain.forward_gemm(&x, n, h, w, h, w, &mut by_gemm);
            dirty_pool();
            c.forward_winograd(&x, n, (h, w), &mut wino);
            let (worst, scale) = largest_difference(&by_gemm, &wino);
            assert!(
                scale > 0.1 && worst <= 1e-5 * scale,
                "{cin} → {cout} on {n} × {h} × {w}: {worst} off (outputs up to {scale})"
            );
        }
        for (k, s, p) in [(3, 2, 1), (5, 1, 2), (3, 1, 0), (1, 1, 0)] {
            assert!(
                conv(k, s, p, 4, 8).with_winograd().winograd.is_none(),
                "k {k} s {s} p {p}"
            );
        }
    }

    /// The thread's pool filled with buffers of NaN, as stale maps that a buffer which is not
    /// fully written would show.
    fn dirty_pool() {
        for _ in 0..4 {
            recycle(vec![f32::NAN; 1 << 16]);
        }
    }

    /// Each image transposed, against the definition: channels-first to channels-last and
    /// back, square and not, from a pool of stale buffers.
    #[test]
    fn transposed_images_are_each_images_transpose() {
        for (n, a, b) in [(2, 6, 37), (3, 19, 5), (1, 16, 16), (2, 33, 47), (1, 1, 9)] {
            let x: Vec<f32> = (0..n * a * b).map(|i| i as f32).collect();
            dirty_pool();
            let y = transpose_images(&x, n, a, b);
            for img in 0..n {
                for i in 0..a {
                    for j in 0..b {
                        assert_eq!(
                            y[img * a * b + j * a + i],
                            x[img * a * b + i * b + j],
                            "{n} × {a} × {b}: image {img}, ({i}, {j})"
                        );
                    }
                }
            }
            assert_eq!(transpose_images(&y, n, b, a), x, "{n} × {a} × {b} and back");
        }
    }

    /// The direct weight gradient (one and two vectors of output channels per tile) is im2col's
    /// `colᵀ dz`, on each instruction set this CPU has: kernel rows that the tiles of 21, 10
    /// and 6 do and do not divide, several blocks of pixels and a partial one, strides 1 and 2.
    #[test]
    fn the_direct_weight_gradient_is_the_im2col_product() {
        if Simd::available().is_empty() {
            eprintln!("skipped: this CPU has neither AVX-512 nor AVX2 (no direct kernel runs)");
            return;
        }
        for &simd in Simd::available() {
            for (k, s, p, cin, cout, h, w) in [
                (7, 2, 3, 6, 16, 41, 47),
                (5, 2, 2, 16, 32, 23, 27),
                (3, 1, 1, 8, 16, 5, 3),
                (3, 2, 1, 24, 48, 16, 21),
                (5, 1, 2, 3, 64, 9, 31),
            ] {
                let c = conv(k, s, p, cin, cout);
                let n = 3;
                let x: Vec<f32> = (0..n * h * w * cin)
                    .map(|i| ((i as f32) * 0.011).cos())
                    .collect();
                let (ho, wo) = c.out_size(h, w);
                let rows = n * ho * wo;
                let dz: Vec<f32> = (0..rows * cout)
                    .map(|i| ((i as f32) * 0.029).sin())
                    .collect();
                let kk = k * k * cin;
                let mut col = vec![0.0f32; rows * kk];
                c.im2col(&x, h, w, ho, wo, 0, &mut col);
                let mut by_gemm = vec![0.0f32; kk * cout];
                product(
                    kk,
                    cout,
                    rows,
                    &mut by_gemm,
                    (cout, 1),
                    false,
                    &col,
                    (1, kk),
                    &dz,
                    (cout, 1),
                    gemm::Parallelism::None,
                );
                let mut direct = vec![f32::NAN; kk * cout];
                dirty_pool();
                c.weight_grad_direct_on(simd, &x, n, (h, w), &dz, &mut direct);
                let (worst, scale) = largest_difference(&by_gemm, &direct);
                assert!(
                    scale > 0.1 && worst <= 1e-5 * scale,
                    "{simd:?} k {k} stride {s} cin {cin} cout {cout} ({rows} pixels): {worst} off (dW up to {scale})"
                );
            }
        }
    }
}
