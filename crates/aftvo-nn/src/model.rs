//! The Asynchronous Fusion Transformer (the paper's Section III-B).
//!
//! tokens `P` → Linear → + PositionalEncoding(Discretiser(t)) → + SourceEncoding(one-hot camera)
//! → transformer encoder; decoder inputs (zero start token, then previous relative poses) →
//! Linear → + PositionalEncoding(Discretiser(query t)) → causal transformer decoder with
//! cross-attention to the encoder output → Linear → 6-DoF relative pose.

use crate::batch::Batch;
use crate::config::{AftConfig, Feedback, Prior, TimeEncoding};
use crate::dropout;
use aftvo_core::rng::Rng;
use burn::module::Module;
use burn::nn::activation::ActivationConfig;
use burn::nn::attention::generate_autoregressive_mask;
use burn::nn::transformer::{
    TransformerDecoder, TransformerDecoderConfig, TransformerDecoderInput, TransformerEncoder,
    TransformerEncoderConfig, TransformerEncoderInput,
};
use burn::nn::{Dropout, DropoutConfig, Initializer, Linear, LinearConfig};
use burn::tensor::{Device, Int, Tensor, TensorData};

/// Xavier (Glorot) uniform initialisation, as the paper.
pub fn xavier() -> Initializer {
    Initializer::XavierUniform { gain: 1.0 }
}

/// The sinusoidal table of Vaswani et al.: `PE[p, 2i] = sin(p / 10000^(2i/d))`,
/// `PE[p, 2i+1] = cos(…)`, as a flat row-major vector of `positions × d`.
pub fn sinusoid_table(positions: usize, d: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; positions * d];
    for p in 0..positions {
        for i in 0..d / 2 {
            let angle = p as f64 / 10000f64.powf(2.0 * i as f64 / d as f64);
            out[p * d + 2 * i] = angle.sin() as f32;
            out[p * d + 2 * i + 1] = angle.cos() as f32;
        }
    }
    out
}

/// The AFT model.
#[derive(Module, Debug)]
pub struct Aft {
    /// `f = Linear(P)`.
    pub input: Linear,
    /// Source Encoding: one-hot camera → Linear (no bias).
    pub source: Linear,
    /// Decoder input embedding of the previous relative pose.
    pub target_embed: Linear,
    /// Decoder input embedding of the step's prior (mean standardised as the targets, ln sigma);
    /// absent for the paper's AFT ([`crate::config::Prior::None`]).
    pub prior_embed: Option<Linear>,
    /// Fusion encoder.
    pub encoder: TransformerEncoder,
    /// Fusion decoder.
    pub decoder: TransformerDecoder,
    /// Output: d_model → 6.
    pub output: Linear,
    /// Dropout after the embeddings.
    pub dropout: Dropout,
    /// Positional-encoding table `[positions, d_model]` (a constant, not trained).
    pub pe: Tensor<2>,
    /// Per-dimension mean of the training targets (a constant): poses are modelled standardised,
    /// `ŷ = mean + std ⊙ Linear(h)`, and fed back standardised. Identity until set.
    pub target_mean: Tensor<1>,
    /// Per-dimension std of the training targets (a constant).
    pub target_std: Tensor<1>,
    /// With a prior, the correction is modelled standardised: `ŷ = prior + mean + std ⊙
    /// Linear(h)`, with these constants fitted on the residuals `target − prior`.
    pub residual_mean: Tensor<1>,
    /// Std of the residuals (a constant).
    pub residual_std: Tensor<1>,
    #[module(skip)]
    time_encoding: TimeEncoding,
    #[module(skip)]
    source_encoding: bool,
    #[module(skip)]
    feedback: Feedback,
}

impl AftConfig {
    /// Builds the model for `n_cameras` cameras (Xavier init, ReLU, post-norm as the paper).
    pub fn init(&self, n_cameras: usize, device: &Device) -> Aft {
        let m = &self.model;
        let enc = TransformerEncoderConfig::new(m.d_model, m.d_ff, m.n_heads, m.encoder_layers)
            .with_dropout(m.dropout)
            .with_initializer(xavier())
            .with_activation(ActivationConfig::Relu)
            .init(device);
        let dec = TransformerDecoderConfig::new(m.d_model, m.d_ff, m.n_heads, m.decoder_layers)
            .with_dropout(m.dropout)
            .with_initializer(xavier())
            .with_activation(ActivationConfig::Relu)
            .init(device);
        let table = sinusoid_table(m.max_positions, m.d_model);
        let with_prior = m.prior != Prior::None;
        // With a prior, the correction starts at zero: an untrained model is the prior.
        let output_init = if with_prior {
            Initializer::Zeros
        } else {
            xavier()
        };
        Aft {
            input: LinearConfig::new(self.feature_dim(), m.d_model)
                .with_initializer(xavier())
                .init(device),
            source: LinearConfig::new(n_cameras.max(1), m.d_model)
                .with_bias(false)
                .with_initializer(xavier())
                .init(device),
            target_embed: LinearConfig::new(6, m.d_model)
                .with_initializer(xavier())
                .init(device),
            prior_embed: with_prior.then(|| {
                LinearConfig::new(12, m.d_model)
                    .with_initializer(xavier())
                    .init(device)
            }),
            encoder: enc,
            decoder: dec,
            output: LinearConfig::new(m.d_model, 6)
                .with_initializer(output_init)
                .init(device),
            dropout: DropoutConfig::new(m.dropout).init(),
            pe: Tensor::from_data(TensorData::new(table, [m.max_positions, m.d_model]), device),
            target_mean: Tensor::zeros([6], device),
            target_std: Tensor::ones([6], device),
            residual_mean: Tensor::zeros([6], device),
            residual_std: Tensor::ones([6], device),
            time_encoding: m.time_encoding,
            source_encoding: m.source_encoding,
            feedback: m.feedback,
        }
    }
}

impl Aft {
    /// Sets the target standardisation (from the training split).
    pub fn with_target_norm(mut self, mean: &[f32], std: &[f32]) -> Self {
        let device = self.pe.device();
        self.target_mean = Tensor::from_data(TensorData::new(mean.to_vec(), [6]), &device);
        self.target_std = Tensor::from_data(TensorData::new(std.to_vec(), [6]), &device);
        self
    }

    /// Sets the residual standardisation (from the training split; used with a prior).
    pub fn with_residual_norm(mut self, mean: &[f32], std: &[f32]) -> Self {
        let device = self.pe.device();
        self.residual_mean = Tensor::from_data(TensorData::new(mean.to_vec(), [6]), &device);
        self.residual_std = Tensor::from_data(TensorData::new(std.to_vec(), [6]), &device);
        self
    }

    /// What the decoder steps are fed ([`Feedback`]).
    pub fn feedback(&self) -> Feedback {
        self.feedback
    }

    /// The time encoding of tokens and queries.
    pub fn time_encoding(&self) -> TimeEncoding {
        self.time_encoding
    }

    /// Whether the model decodes a correction of the inverse-variance prior.
    pub fn has_prior(&self) -> bool {
        self.prior_embed.is_some()
    }

    fn standardise(&self, poses: Tensor<3>) -> Tensor<3> {
        let mean = self.target_mean.clone().reshape([1, 1, 6]);
        let std = self.target_std.clone().reshape([1, 1, 6]);
        (poses - mean) / std
    }

    /// The output of decoder states `h` `[B, L, d]` whose steps have priors `prior` `[B, L, 12]`.
    fn head(&self, h: Tensor<3>, prior: Tensor<3>) -> Tensor<3> {
        if self.has_prior() {
            let [b, l, _] = prior.dims();
            let mean = self.residual_mean.clone().reshape([1, 1, 6]);
            let std = self.residual_std.clone().reshape([1, 1, 6]);
            prior.slice([0..b, 0..l, 0..6]) + self.output.forward(h) * std + mean
        } else {
            let mean = self.target_mean.clone().reshape([1, 1, 6]);
            let std = self.target_std.clone().reshape([1, 1, 6]);
            self.output.forward(h) * std + mean
        }
    }

    /// Gathers PE rows for positions `[B, L]` → `[B, L, d]` (zeros without time encoding).
    fn positional(&self, pos: Tensor<2, Int>) -> Option<Tensor<3>> {
        if self.time_encoding == TimeEncoding::None {
            return None;
        }
        let [b, l] = pos.dims();
        let d = self.pe.dims()[1];
        let rows = self.pe.clone().select(0, pos.reshape([b * l]));
        Some(rows.reshape([b, l, d]))
    }

    /// The tokens' embedding `[B, N, d]` before dropout: Linear + time encoding + source
    /// encoding.
    fn token_embedding(&self, batch: &Batch) -> Tensor<3> {
        let mut x = self.input.forward(batch.features.clone());
        if let Some(pe) = self.positional(batch.token_pos.clone()) {
            x = x + pe;
        }
        if self.source_encoding {
            x = x + self.source.forward(batch.token_camera.clone());
        }
        x
    }

    /// The encoder's memory `[B, N, d]` for a batch.
    pub fn encode(&self, batch: &Batch) -> Tensor<3> {
        let x = self.embedded_tokens(batch);
        self.encoder
            .forward(TransformerEncoderInput::new(x).mask_pad(batch.token_pad.clone()))
    }

    /// The encoder's input `[B, N, d]`: the tokens' embedding after dropout (none at inference).
    pub(crate) fn embedded_tokens(&self, batch: &Batch) -> Tensor<3> {
        self.dropout.forward(self.token_embedding(batch))
    }

    /// Embeds decoder inputs `[B, U, 6]` with their steps' priors `[B, U, 12]` at query
    /// positions `[B, U]` (before dropout).
    fn target_embedding(
        &self,
        decoder_in: Tensor<3>,
        prior: Tensor<3>,
        query_pos: Tensor<2, Int>,
    ) -> Tensor<3> {
        let [b, l, _] = prior.dims();
        let mut y = match self.feedback {
            Feedback::Outputs => self.target_embed.forward(self.standardise(decoder_in)),
            Feedback::None => Tensor::zeros([b, l, self.pe.dims()[1]], &prior.device()),
        };
        if let Some(embed) = &self.prior_embed {
            let mean = self.standardise(prior.clone().slice([0..b, 0..l, 0..6]));
            let sigma = prior.slice([0..b, 0..l, 6..12]);
            y = y + embed.forward(Tensor::cat(vec![mean, sigma], 2));
        }
        if let Some(pe) = self.positional(query_pos) {
            y = y + pe;
        }
        y
    }

    fn embed_targets(
        &self,
        decoder_in: Tensor<3>,
        prior: Tensor<3>,
        query_pos: Tensor<2, Int>,
    ) -> Tensor<3> {
        self.dropout
            .forward(self.target_embedding(decoder_in, prior, query_pos))
    }

    /// The teacher-forced forward pass of training: [`Aft::forward`] with every dropout drawn
    /// from `rng` by [`crate::dropout`] (fast, and reproducible whichever thread runs it).
    pub fn forward_train(&self, batch: &Batch, rng: &mut Rng) -> Tensor<3> {
        let p = self.dropout.prob;
        let x = dropout::dropout(self.token_embedding(batch), p, rng);
        let memory = dropout::encoder(&self.encoder, x, batch.token_pad.clone(), rng);
        let y = self.target_embedding(
            batch.decoder_in.clone(),
            batch.prior.clone(),
            batch.query_pos.clone(),
        );
        let y = dropout::dropout(y, p, rng);
        let [b, u, _] = y.dims();
        let masks = dropout::DecoderMasks {
            target_pad: batch.query_pad.clone(),
            target_attn: generate_autoregressive_mask(b, u, &y.device()),
            memory_pad: batch.token_pad.clone(),
        };
        let h = dropout::decoder(&self.decoder, y, memory, &masks, rng);
        self.head(h, batch.prior.clone())
    }

    /// Teacher-forced forward pass: the relative poses `[B, U, 6]` of every query step.
    pub fn forward(&self, batch: &Batch) -> Tensor<3> {
        let memory = self.encode(batch);
        let y = self.embed_targets(
            batch.decoder_in.clone(),
            batch.prior.clone(),
            batch.query_pos.clone(),
        );
        let [b, u, _] = y.dims();
        let causal = generate_autoregressive_mask(b, u, &y.device());
        let input = TransformerDecoderInput::new(y, memory)
            .memory_mask_pad(batch.token_pad.clone())
            .target_mask_pad(batch.query_pad.clone())
            .target_mask_attn(causal);
        self.head(self.decoder.forward(input), batch.prior.clone())
    }

    /// The paper's loss: mean over valid steps of `‖t − t̂‖² + Ω ‖r − r̂‖²`.
    pub fn loss(&self, pred: Tensor<3>, batch: &Batch, omega: f64) -> Tensor<1> {
        let err = (pred - batch.targets.clone()).powf_scalar(2.0);
        let [b, u, _] = err.dims();
        let trans = err
            .clone()
            .slice([0..b, 0..u, 0..3])
            .sum_dim(2)
            .reshape([b, u]);
        let rot = err.slice([0..b, 0..u, 3..6]).sum_dim(2).reshape([b, u]);
        let per_step = (trans + rot.mul_scalar(omega)) * batch.target_mask.clone();
        let valid = batch.target_mask.clone().sum();
        per_step.sum() / valid
    }

    /// The drift term: per window, the squared sum of the step errors over its U valid steps
    /// divided by U (translation + Ω rotation), averaged over windows. Independent step errors
    /// score as in [`Aft::loss`], a constant bias b scores U·b² instead of b², so a small bias
    /// that the per-step loss barely sees dominates it.
    pub fn drift_loss(&self, pred: Tensor<3>, batch: &Batch, omega: f64) -> Tensor<1> {
        let [b, u, _] = pred.dims();
        let mask = batch.target_mask.clone().reshape([b, u, 1]);
        let err = (pred - batch.targets.clone()) * mask;
        let summed = err.sum_dim(1).reshape([b, 6]).powf_scalar(2.0);
        let trans = summed.clone().slice([0..b, 0..3]).sum_dim(1).reshape([b]);
        let rot = summed.slice([0..b, 3..6]).sum_dim(1).reshape([b]);
        let steps = batch
            .target_mask
            .clone()
            .sum_dim(1)
            .reshape([b])
            .clamp_min(1.0);
        ((trans + rot.mul_scalar(omega)) / steps).mean()
    }

    /// Autoregressive decoding of every window of the batch from its own predictions (no
    /// targets needed), with burn's key/value cache when `cached`; returns `[B, U, 6]`.
    pub fn decode(&self, batch: &Batch, cached: bool) -> Tensor<3> {
        if self.feedback == Feedback::None {
            // Nothing is fed back: one pass decodes every step.
            return self.forward(batch);
        }
        let memory = self.encode(batch);
        let [b, u] = batch.query_pos.dims();
        let device = memory.device();
        let mut inputs: Tensor<3> = Tensor::zeros([b, 1, 6], &device);
        let mut cache = self.decoder.new_autoregressive_cache();
        let mut outputs: Vec<Tensor<3>> = Vec::with_capacity(u);
        for step in 0..u {
            let len = step + 1;
            let pos = batch.query_pos.clone().slice([0..b, 0..len]);
            let prior = batch.prior.clone().slice([0..b, 0..len, 0..12]);
            let y = self.embed_targets(inputs.clone(), prior, pos);
            let causal = generate_autoregressive_mask(b, len, &device);
            let input = TransformerDecoderInput::new(y, memory.clone())
                .memory_mask_pad(batch.token_pad.clone())
                .target_mask_attn(causal);
            let h = if cached {
                self.decoder
                    .forward_autoregressive_inference(input, &mut cache)
            } else {
                self.decoder.forward(input)
            };
            let [_, l, d] = h.dims();
            let last = h.slice([0..b, (l - 1)..l, 0..d]);
            let out = self.head(last, batch.prior.clone().slice([0..b, step..len, 0..12]));
            outputs.push(out.clone());
            inputs = Tensor::cat(vec![inputs, out], 1);
        }
        Tensor::cat(outputs, 1)
    }
}
