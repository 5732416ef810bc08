//! Training forward passes of burn's transformer modules with a fast, seeded dropout.
//!
//! burn 0.22's `Dropout` draws every mask element through a generic Bernoulli sampler from the
//! device's one ChaCha generator behind a global lock: on the `flex` CPU backend that is about
//! half of the small AFT's training step (`aftvo bench aft` with and without dropout), and it
//! makes the masks depend on the order in which threads draw. Here a mask is a wyrand
//! stream per chunk of elements seeded by `(seed, chunk)`, filled in parallel, and every micro-batch gets its own seed from
//! the training's generator, so concurrent micro-batches are reproducible for any thread count.
//!
//! The forward passes mirror `TransformerEncoderLayer::forward`,
//! `TransformerDecoderLayer::forward` and `MultiHeadAttention::forward` of burn-nn 0.22 operation
//! for operation on the same modules (the same parameters and checkpoints), with the dropouts
//! drawn here: attention weights after the softmax, the feed-forward's hidden layer, and each
//! sub-layer's output before its residual addition, and with each linear layer's batch of
//! windows folded into the rows of one product ([`linear_rows`]). Without dropout they compute
//! what burn's do (tested); inference keeps burn's own passes and its key/value cache.

use aftvo_core::rng::Rng;
use burn::nn::LayerNorm;
use burn::nn::attention::MultiHeadAttention;
use burn::nn::transformer::{
    PositionWiseFeedForward, TransformerDecoder, TransformerDecoderLayer, TransformerEncoder,
    TransformerEncoderLayer,
};
use burn::tensor::activation::{quiet_softmax, softmax};
use burn::tensor::{Bool, Tensor, TensorData};
use rayon::prelude::*;

/// Elements per parallel chunk of a mask.
const CHUNK: usize = 1 << 14;

/// SplitMix64's finaliser: a 64-bit hash with full avalanche.
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The inverted-dropout mask of `n` elements for drop probability `p`: each element is
/// `1 / (1 − p)` with probability `1 − p`, else 0. Each chunk of [`CHUNK`] elements is a wyrand
/// stream (two elements per 64-bit draw) seeded by the hash of `(seed, chunk)`, so the mask is
/// the same for any number of threads.
pub fn mask(n: usize, p: f64, seed: u64) -> Vec<f32> {
    let keep = 1.0 - p;
    let scale = (1.0 / keep) as f32;
    // An element is kept when its 32 random bits fall below keep · 2³².
    let threshold = (keep * 4_294_967_296.0).min(4_294_967_295.0) as u64;
    let mut out = vec![0.0f32; n];
    out.par_chunks_mut(CHUNK)
        .enumerate()
        .for_each(|(c, chunk)| {
            let mut state = mix(seed ^ mix(c as u64 ^ 0x9e37_79b9_7f4a_7c15));
            for pair in chunk.chunks_mut(2) {
                state = state.wrapping_add(0xa076_1d64_78bd_642f);
                let t = (state as u128) * ((state ^ 0xe703_7ed1_a0b4_28db) as u128);
                let h = ((t >> 64) as u64) ^ (t as u64);
                for (k, v) in pair.iter_mut().enumerate() {
                    let bits = (h >> (32 * k)) & 0xffff_ffff;
                    *v = if bits < threshold { scale } else { 0.0 };
                }
            }
        });
    out
}

/// Inverted dropout of `x` with probability `p` (nothing when `p` is 0), its mask seeded from
/// `rng`.
pub fn dropout<const D: usize>(x: Tensor<D>, p: f64, rng: &mut Rng) -> Tensor<D> {
    if p <= 0.0 {
        return x;
    }
    let shape = x.shape();
    let m = mask(shape.num_elements(), p, rng.next_u64());
    let m = Tensor::<D>::from_data(TensorData::new(m, shape), &x.device());
    x * m
}

/// `Linear::forward` of a `[B, L, d_in]` input as one `[B·L, d_in] · [d_in, d_out]` product.
///
/// burn 0.22 folds a linear layer's batches into rows only when that makes the product's
/// output squarer (`MatmulTransformPolicy::BetterTiling`). For the AFT's 138-token windows
/// and outputs of 512 or fewer columns it keeps the batched form, where burn-flex runs one
/// `gemm` per window and packs the shared weights again for each. Folded, the product and
/// its input's gradient are one `gemm` each (the weights' gradient is one product either
/// way): measured forward and backward on `flex`, a `[16, 138, 512]` input through a
/// 512 × 512 layer takes 0.85 of the batched time and a `[16, 138, 2048]` one through
/// 2048 × 512 0.78 (docs/performance.md, stop 48). The same products, summed in `gemm`'s order
/// for the folded shape: within 1e-6 of burn's (tested), not always bit for bit.
pub fn linear_rows(linear: &burn::nn::Linear, x: Tensor<3>) -> Tensor<3> {
    let [b, l, d] = x.dims();
    let y = linear.forward(x.reshape([b * l, d]));
    let d_out = y.dims()[1];
    y.reshape([b, l, d_out])
}

/// `MultiHeadAttention::forward`'s context with the attention weights' dropout drawn here.
#[allow(clippy::too_many_arguments)]
fn mha(
    m: &MultiHeadAttention,
    query: Tensor<3>,
    key: Tensor<3>,
    value: Tensor<3>,
    mask_pad: Option<Tensor<2, Bool>>,
    mask_attn: Option<Tensor<3, Bool>>,
    rng: &mut Rng,
) -> Tensor<3> {
    let [b, l1, d] = query.dims();
    let [_, l2, _] = key.dims();
    let heads = |x: Tensor<3>, linear: &burn::nn::Linear| {
        let [b, l, _] = x.dims();
        linear_rows(linear, x)
            .reshape([b, l, m.n_heads, m.d_k])
            .swap_dims(1, 2)
    };
    let q = heads(query, &m.query);
    let k = heads(key, &m.key);
    let v = heads(value, &m.value);
    let mut scores = q.matmul(k.transpose()).div_scalar((m.d_k as f32).sqrt());
    if let Some(pad) = mask_pad {
        scores = scores.mask_fill(pad.reshape([b, 1, 1, l2]), m.min_float);
    }
    if let Some(attn) = mask_attn {
        scores = scores.mask_fill(attn.reshape([b, 1, l1, l2]), m.min_float);
    }
    let weights = if m.quiet_softmax {
        quiet_softmax(scores, 3)
    } else {
        softmax(scores, 3)
    };
    let weights = dropout(weights, m.dropout.prob, rng);
    let context = weights.matmul(v).swap_dims(1, 2).reshape([b, l1, d]);
    linear_rows(&m.output, context)
}

/// `PositionWiseFeedForward::forward` with its hidden layer's dropout drawn here.
fn pwff(f: &PositionWiseFeedForward, x: Tensor<3>, rng: &mut Rng) -> Tensor<3> {
    let h = f.activation.forward(linear_rows(&f.linear_inner, x));
    linear_rows(&f.linear_outer, dropout(h, f.dropout.prob, rng))
}

/// One residual sub-layer as burn writes it: post-norm `post(x + drop(f(x)))`, or pre-norm
/// `x + drop(f(pre(x)))` (burn's layers use different norms in the two orders).
fn sublayer(
    x: Tensor<3>,
    norms: (&LayerNorm, &LayerNorm, bool),
    p: f64,
    rng: &mut Rng,
    f: impl FnOnce(Tensor<3>, &mut Rng) -> Tensor<3>,
) -> Tensor<3> {
    let (pre, post, norm_first) = norms;
    if norm_first {
        let y = f(pre.forward(x.clone()), rng);
        x + dropout(y, p, rng)
    } else {
        let y = f(x.clone(), rng);
        post.forward(x + dropout(y, p, rng))
    }
}

/// `TransformerEncoderLayer::forward` with seeded dropouts.
fn encoder_layer(
    layer: &TransformerEncoderLayer,
    x: Tensor<3>,
    mask_pad: Option<Tensor<2, Bool>>,
    rng: &mut Rng,
) -> Tensor<3> {
    let (p, nf) = (layer.dropout.prob, layer.norm_first);
    let x = sublayer(x, (&layer.norm_2, &layer.norm_1, nf), p, rng, |h, rng| {
        mha(&layer.mha, h.clone(), h.clone(), h, mask_pad, None, rng)
    });
    sublayer(x, (&layer.norm_1, &layer.norm_2, nf), p, rng, |h, rng| {
        pwff(&layer.pwff, h, rng)
    })
}

/// `TransformerEncoder::forward` (padding mask only) with seeded dropouts.
pub fn encoder(
    enc: &TransformerEncoder,
    mut x: Tensor<3>,
    mask_pad: Tensor<2, Bool>,
    rng: &mut Rng,
) -> Tensor<3> {
    for layer in &enc.layers {
        x = encoder_layer(layer, x, Some(mask_pad.clone()), rng);
    }
    x
}

/// What a decoder layer attends to.
pub struct DecoderMasks {
    /// Padded decoder steps `[B, U]`.
    pub target_pad: Tensor<2, Bool>,
    /// The causal mask `[B, U, U]`.
    pub target_attn: Tensor<3, Bool>,
    /// Padded memory tokens `[B, N]`.
    pub memory_pad: Tensor<2, Bool>,
}

/// `TransformerDecoderLayer::forward` with seeded dropouts.
fn decoder_layer(
    layer: &TransformerDecoderLayer,
    x: Tensor<3>,
    memory: &Tensor<3>,
    masks: &DecoderMasks,
    rng: &mut Rng,
) -> Tensor<3> {
    let (p, nf) = (layer.dropout.prob, layer.norm_first);
    let x = sublayer(x, (&layer.norm_3, &layer.norm_1, nf), p, rng, |h, rng| {
        let (pad, causal) = (masks.target_pad.clone(), masks.target_attn.clone());
        mha(
            &layer.self_attn,
            h.clone(),
            h.clone(),
            h,
            Some(pad),
            Some(causal),
            rng,
        )
    });
    let x = sublayer(x, (&layer.norm_1, &layer.norm_2, nf), p, rng, |h, rng| {
        let pad = masks.memory_pad.clone();
        mha(
            &layer.cross_attn,
            h,
            memory.clone(),
            memory.clone(),
            Some(pad),
            None,
            rng,
        )
    });
    sublayer(x, (&layer.norm_2, &layer.norm_3, nf), p, rng, |h, rng| {
        pwff(&layer.pwff, h, rng)
    })
}

/// `TransformerDecoder::forward` with seeded dropouts.
pub fn decoder(
    dec: &TransformerDecoder,
    mut x: Tensor<3>,
    memory: Tensor<3>,
    masks: &DecoderMasks,
    rng: &mut Rng,
) -> Tensor<3> {
    for layer in &dec.layers {
        x = decoder_layer(layer, x, &memory, masks, rng);
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::LinearConfig;
    use burn::tensor::{Device, Distribution};

    use crate::mdn::host::largest_difference;
    use crate::reference::floats;

    fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        floats(t).expect("f32 tensor")
    }

    #[test]
    fn linear_rows_is_burns_linear_forward_and_backward() {
        let device = Device::flex().autodiff();
        device.seed(5);
        // 37 rows a batch (not a multiple of burn's row tile of 32) and outputs narrower than
        // the folded rows: the shapes burn keeps batched.
        for (b, l, d_in, d_out) in [(3, 37, 24, 16), (2, 5, 8, 40), (1, 7, 6, 6)] {
            let linear = LinearConfig::new(d_in, d_out).init(&device);
            let x: Tensor<3> =
                Tensor::random([b, l, d_in], Distribution::Uniform(-1.0, 1.0), &device)
                    .require_grad();
            let target: Tensor<3> =
                Tensor::random([b, l, d_out], Distribution::Uniform(-1.0, 1.0), &device);
            let run = |folded: bool| {
                let y = if folded {
                    linear_rows(&linear, x.clone())
                } else {
                    linear.forward(x.clone())
                };
                assert_eq!(y.dims(), [b, l, d_out]);
                let loss = (y.clone() * target.clone()).sum();
                let grads = loss.backward();
                let weight = linear.weight.grad(&grads).expect("weight gradient");
                let bias = linear.bias.as_ref().expect("bias").grad(&grads);
                let input = x.grad(&grads).expect("input gradient");
                (
                    values(y.inner()),
                    values(weight),
                    values(bias.expect("bias gradient")),
                    values(input),
                )
            };
            let (ours, burns) = (run(true), run(false));
            for (what, a, c) in [
                ("outputs", &ours.0, &burns.0),
                ("weight gradients", &ours.1, &burns.1),
                ("bias gradients", &ours.2, &burns.2),
                ("input gradients", &ours.3, &burns.3),
            ] {
                let (worst, scale) = largest_difference(c, a);
                assert!(
                    worst <= 1e-6 * scale.max(1.0),
                    "[{b}, {l}, {d_in}] → {d_out}: {what} differ by {worst}"
                );
            }
        }
    }

    #[test]
    fn masks_drop_the_asked_share_scale_the_rest_and_depend_only_on_the_seed() {
        let n = 200_001;
        let m = mask(n, 0.1, 7);
        let dropped = m.iter().filter(|&&v| v == 0.0).count() as f64 / n as f64;
        // Binomial(200001, 0.1): std of the share 6.7e-4; 5 std.
        assert!((dropped - 0.1).abs() < 3.4e-3, "dropped {dropped}");
        let scale = (1.0 / 0.9) as f32;
        assert!(m.iter().all(|&v| v == 0.0 || v == scale));
        let mean = m.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
        assert!((mean - 1.0).abs() < 4e-3, "mean {mean}");
        assert_eq!(m, mask(n, 0.1, 7));
        let other = mask(n, 0.1, 8);
        let same = m.iter().zip(&other).filter(|(a, b)| a == b).count() as f64 / n as f64;
        // Independent masks agree on 0.9² + 0.1² = 82 % of the elements.
        assert!((same - 0.82).abs() < 0.01, "agreement {same}");
        // Neighbouring elements are not correlated (two per hash, chunks of 2¹⁴).
        let both =
            m.windows(2).filter(|w| w[0] == 0.0 && w[1] == 0.0).count() as f64 / (n - 1) as f64;
        assert!((both - 0.01).abs() < 1.5e-3, "adjacent drops {both}");
        assert!(mask(1000, 0.0, 1).iter().all(|&v| v == 1.0));
    }
}
