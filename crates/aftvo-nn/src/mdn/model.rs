//! MDN-VO (the paper's Section III-A): FlowNetS-style encoder on two stacked frames → pooled
//! feature → stacked LSTM → Mixture Density Network over the camera's 6-DoF relative motion.
//!
//! Shapes: a batch of `B` clips of `L` frame pairs enters as `[B·L, 6, H, W]` (the earlier
//! frame's RGB, then the later one's, each `rgb/255 − FLOWNET_MEAN`); the mixture comes out as
//! log-weights `[B, L, X]`, means and sigmas `[B, L, X, 6]`, standardised (`y = (v − mean) / std`
//! with the training targets' statistics, which the model carries as constants).

use super::config::{FLOWNETS_LAYERS, MdnConfig};
use crate::error::{NnError, Result};
use crate::model::xavier;
use aftvo_core::rng::Rng;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{
    BatchNorm, BatchNormConfig, Dropout, DropoutConfig, Linear, LinearConfig, Lstm, LstmConfig,
    LstmState, PaddingConfig2d,
};
use burn::tensor::activation::{leaky_relu, log_softmax, softplus};
use burn::tensor::{Device, Tensor, TensorData};

/// Per-channel mean subtracted from `rgb / 255` (FlowNetS's input normalisation, R, G, B).
pub const FLOWNET_MEAN: [f32; 3] = [0.45, 0.432, 0.411];

/// One convolution of FlowNetS: conv (padding (k−1)/2), optional batch norm, LeakyReLU(0.1).
#[derive(Module, Debug)]
pub struct ConvBlock {
    /// The convolution (PyTorch key `convX.0`).
    pub conv: Conv2d,
    /// Batch norm (PyTorch key `convX.1`), FlowNetS-BN only.
    pub bn: Option<BatchNorm>,
}

impl ConvBlock {
    fn new(cin: usize, cout: usize, k: usize, s: usize, bn: bool, device: &Device) -> Self {
        let p = (k - 1) / 2;
        ConvBlock {
            conv: Conv2dConfig::new([cin, cout], [k, k])
                .with_stride([s, s])
                .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
                .with_bias(!bn)
                .with_initializer(xavier())
                .init(device),
            bn: bn.then(|| BatchNormConfig::new(cout).init(device)),
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let mut y = self.conv.forward(x);
        if let Some(bn) = &self.bn {
            y = bn.forward(y);
        }
        leaky_relu(y, 0.1)
    }
}

/// FlowNetS's contracting part (conv1 … conv6_1), field names as PyTorch's keys; with
/// `model.correlation`, FlowNetC's front (conv1 on each frame, their correlation into conv2).
#[derive(Module, Debug)]
#[allow(missing_docs)]
pub struct FlowNetS {
    pub conv1: ConvBlock,
    pub conv2: ConvBlock,
    pub conv3: ConvBlock,
    pub conv3_1: ConvBlock,
    pub conv4: ConvBlock,
    pub conv4_1: ConvBlock,
    pub conv5: ConvBlock,
    pub conv5_1: ConvBlock,
    pub conv6: ConvBlock,
    pub conv6_1: ConvBlock,
    /// Largest displacement of the correlation, cells of conv1's map (0: none, FlowNetS).
    #[module(skip)]
    pub correlation: usize,
}

/// FlowNetC's correlation of two feature maps `[N, C, H, W]`: for every displacement
/// `(dy, dx)` of up to ±`d` cells (row-major, dy outer), the mean over channels of
/// `a(y, x) · b(y + dy, x + dx)` (zero beyond `b`'s border) — `[N, (2d + 1)², H, W]`.
///
/// As matrix products, one per row offset: each row of `a` against the whole row `dy` below
/// in padded `b` (`[W, C] × [C, W + 2d]`, batched over images and rows), of which the band
/// `x' ∈ [x, x + 2d]` is the correlation — read by flattening, padding by `W` and reshaping
/// to rows of `W + 2d + 1`, where the band is the first `2d + 1` columns. 9 products instead of
/// 81 shifted copies of `b` (whose backward passes would each scatter into a padded map).
pub fn correlation(a: Tensor<4>, b: Tensor<4>, d: usize) -> Tensor<4> {
    let [n, c, h, w] = a.dims();
    let k = 2 * d + 1;
    let wp = w + 2 * d;
    let a_rows = a.permute([0, 2, 3, 1]); // [N, H, W, C]
    let b_rows = b
        .pad((d, d, d, d), burn::tensor::ops::PadMode::Constant(0.0))
        .permute([0, 2, 1, 3]); // [N, H + 2d, C, W + 2d]
    let mut bands = Vec::with_capacity(k);
    for dy in 0..k {
        let rows = b_rows.clone().slice([0..n, dy..dy + h, 0..c, 0..wp]);
        let all = a_rows.clone().matmul(rows); // [N, H, W, W + 2d]
        let band = all
            .reshape([n, h, w * wp])
            .pad([(0, w)], burn::tensor::ops::PadMode::Constant(0.0))
            .reshape([n, h, w, wp + 1])
            .slice([0..n, 0..h, 0..w, 0..k]); // [N, H, W, dx]
        bands.push(band.reshape([n, h, w, 1, k]));
    }
    Tensor::cat(bands, 3) // [N, H, W, dy, dx]
        .reshape([n, h, w, k * k])
        .permute([0, 3, 1, 2])
        .div_scalar(c as f64)
}

impl FlowNetS {
    /// The ten convolutions, conv1 … conv6_1.
    pub fn blocks(&self) -> [&ConvBlock; 10] {
        [
            &self.conv1,
            &self.conv2,
            &self.conv3,
            &self.conv3_1,
            &self.conv4,
            &self.conv4_1,
            &self.conv5,
            &self.conv5_1,
            &self.conv6,
            &self.conv6_1,
        ]
    }

    /// The ten convolutions, conv1 … conv6_1, mutable.
    pub fn blocks_mut(&mut self) -> [&mut ConvBlock; 10] {
        [
            &mut self.conv1,
            &mut self.conv2,
            &mut self.conv3,
            &mut self.conv3_1,
            &mut self.conv4,
            &mut self.conv4_1,
            &mut self.conv5,
            &mut self.conv5_1,
            &mut self.conv6,
            &mut self.conv6_1,
        ]
    }

    /// The encoder at the configuration's width.
    pub fn new(cfg: &MdnConfig, device: &Device) -> Self {
        let bn = cfg.model.batch_norm;
        let (in1, in2) = cfg.conv12_inputs();
        let mut blocks = FLOWNETS_LAYERS
            .iter()
            .enumerate()
            .map(|(i, &(_, cin, cout, k, s))| {
                let cin = match i {
                    0 => in1,
                    1 => in2,
                    _ => cfg.channels(cin),
                };
                ConvBlock::new(cin, cfg.channels(cout), k, s, bn, device)
            });
        let mut next = || blocks.next().expect("ten layers");
        FlowNetS {
            conv1: next(),
            conv2: next(),
            conv3: next(),
            conv3_1: next(),
            conv4: next(),
            conv4_1: next(),
            conv5: next(),
            conv5_1: next(),
            conv6: next(),
            conv6_1: next(),
            correlation: cfg.model.correlation,
        }
    }

    /// conv6_1's map `[N, C, H/64, W/64]` (rounded up).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.forward_maps(x).1
    }

    /// conv3_1's map `[N, C, H/8, W/8]` and conv6_1's, of stacked pairs `[N, 6, H, W]`.
    pub fn forward_maps(&self, x: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
        let x1 = if self.correlation > 0 {
            let [n, _, h, w] = x.dims();
            let a = self
                .conv1
                .forward(x.clone().slice([0..n, 0..3, 0..h, 0..w]));
            let b = self.conv1.forward(x.slice([0..n, 3..6, 0..h, 0..w]));
            let corr = leaky_relu(correlation(a.clone(), b, self.correlation), 0.1);
            Tensor::cat(vec![corr, a], 1)
        } else {
            self.conv1.forward(x)
        };
        let x = self.conv2.forward(x1);
        let x3 = self.conv3_1.forward(self.conv3.forward(x));
        let x = self.conv4_1.forward(self.conv4.forward(x3.clone()));
        let x = self.conv5_1.forward(self.conv5.forward(x));
        (x3, self.conv6_1.forward(self.conv6.forward(x)))
    }
}

/// A mixture per frame pair, standardised.
#[derive(Debug, Clone)]
pub struct MixtureOut {
    /// Log mixture weights `[B, L, X]` (log-softmax).
    pub log_w: Tensor<3>,
    /// Means `[B, L, X, 6]`.
    pub mu: Tensor<4>,
    /// Standard deviations `[B, L, X, 6]` (`softplus + floor`).
    pub sigma: Tensor<4>,
}

fn config_error(reason: String) -> NnError {
    NnError::Config { path: None, reason }
}

/// Which camera a clip or stream comes from, as the camera code sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CameraCode {
    /// The camera's place in the network's camera list.
    pub slot: usize,
    /// A left–right mirrored training clip (the motion is the mirrored world's).
    pub mirrored: bool,
}

/// The MDN-VO network.
#[derive(Module, Debug)]
pub struct MdnVo {
    /// FlowNetS encoder.
    pub encoder: FlowNetS,
    /// 1×1 convolution reducing conv6_1's channels before flattening (`model.reduce`).
    pub reduce: Option<Conv2d>,
    /// 3×3 convolution of conv3_1's map to each cell's flow, units of 4 px (`model.flow_head`).
    pub flow_head: Option<Conv2d>,
    /// Stacked LSTM layers.
    pub lstm: Vec<Lstm>,
    /// Mixture head: hidden → X·(1 + 6 + 6).
    pub head: Linear,
    /// Dropout on the feature and between LSTM layers.
    pub dropout: Dropout,
    /// Mean of the training targets `[K, 6]` (a constant): a row per camera of the camera code
    /// (each camera's own mean motion, so the network's zero output is that camera's training
    /// mean), one row for a camera-agnostic network.
    pub target_mean: Tensor<2>,
    /// Std of the training targets `[K, 6]` (a constant), rows as `target_mean`'s.
    pub target_std: Tensor<2>,
    #[module(skip)]
    components: usize,
    #[module(skip)]
    sigma_floor: f64,
    /// Slots of the camera code (0: camera-agnostic).
    #[module(skip)]
    code_slots: usize,
    /// The flow head's prediction joins the feature (`model.flow_feed`).
    #[module(skip)]
    flow_feed: bool,
    /// The cameras the code's slots stand for (from the run's state).
    #[module(skip)]
    cameras: Vec<String>,
}

/// The LSTM states of every layer (carried along a camera's stream).
pub type LstmStates = Vec<LstmState<2>>;

impl MdnVo {
    /// A freshly initialised network (Xavier).
    pub fn new(cfg: &MdnConfig, device: &Device) -> Self {
        let m = &cfg.model;
        let lstm = (0..m.lstm_layers)
            .map(|i| {
                let d_in = if i == 0 {
                    cfg.feature_dim() + cfg.code_dim()
                } else {
                    m.lstm_hidden
                };
                LstmConfig::new(d_in, m.lstm_hidden, true)
                    .with_initializer(xavier())
                    .init(device)
            })
            .collect();
        MdnVo {
            encoder: FlowNetS::new(cfg, device),
            reduce: (m.reduce > 0).then(|| {
                Conv2dConfig::new([cfg.channels(1024), m.reduce], [1, 1])
                    .with_initializer(xavier())
                    .init(device)
            }),
            flow_head: m.flow_head.then(|| {
                Conv2dConfig::new([cfg.channels(256), 2], [3, 3])
                    .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                    .with_initializer(xavier())
                    .init(device)
            }),
            lstm,
            head: LinearConfig::new(m.lstm_hidden, m.components * 13)
                .with_initializer(xavier())
                .init(device),
            dropout: DropoutConfig::new(m.dropout).init(),
            target_mean: Tensor::zeros([1, 6], device),
            target_std: Tensor::ones([1, 6], device),
            components: m.components,
            sigma_floor: m.sigma_floor,
            code_slots: m.camera_code,
            flow_feed: m.flow_feed,
            cameras: Vec::new(),
        }
    }

    /// Sets the cameras the camera code's slots stand for (the run's camera list, in order).
    pub fn with_cameras(mut self, cameras: &[String]) -> Result<Self> {
        if self.code_slots > 0 && cameras.len() > self.code_slots {
            return Err(config_error(format!(
                "model.camera_code = {} slots, but {} cameras ({}): raise model.camera_code or train on fewer cameras (--cameras)",
                self.code_slots,
                cameras.len(),
                cameras.join(", ")
            )));
        }
        self.cameras = cameras.to_vec();
        Ok(self)
    }

    /// The code of `camera` (any camera when the network is camera-agnostic; otherwise one of
    /// its cameras).
    pub fn camera_code(&self, camera: &str, mirrored: bool) -> Result<CameraCode> {
        if self.code_slots == 0 {
            return Ok(CameraCode { slot: 0, mirrored });
        }
        match self.cameras.iter().position(|c| c == camera) {
            Some(slot) => Ok(CameraCode { slot, mirrored }),
            None => Err(config_error(format!(
                "camera {camera}: this MDN-VO network was trained on {} and knows no other camera (its camera code has a slot per training camera; train with model.camera_code = 0 for a camera-agnostic network)",
                if self.cameras.is_empty() {
                    "no camera list".to_string()
                } else {
                    self.cameras.join(", ")
                }
            ))),
        }
    }

    /// The camera code `[B, L, slots + 1]` of `codes` (one per batch row), None without one.
    fn code_tensor(&self, codes: &[CameraCode], l: usize, device: &Device) -> Option<Tensor<3>> {
        if self.code_slots == 0 {
            return None;
        }
        let d = self.code_slots + 1;
        let mut v = vec![0f32; codes.len() * l * d];
        for (b, c) in codes.iter().enumerate() {
            assert!(
                c.slot < self.code_slots,
                "camera slot {} ≥ {}",
                c.slot,
                self.code_slots
            );
            for t in 0..l {
                let o = (b * l + t) * d;
                v[o + c.slot] = 1.0;
                if c.mirrored {
                    v[o + self.code_slots] = 1.0;
                }
            }
        }
        Some(Tensor::from_data(
            TensorData::new(v, [codes.len(), l, d]),
            device,
        ))
    }

    /// Sets the target standardisation (from the training split): one row per camera of the
    /// camera list (in its order) or a single row shared by every camera.
    pub fn with_target_norm(mut self, mean: &[[f32; 6]], std: &[[f32; 6]]) -> Self {
        let device = self.head.weight.device();
        let k = mean.len();
        assert!(
            k > 0 && std.len() == k,
            "one mean and one std row per camera"
        );
        let flat = |v: &[[f32; 6]]| v.iter().flatten().copied().collect::<Vec<f32>>();
        self.target_mean = Tensor::from_data(TensorData::new(flat(mean), [k, 6]), &device);
        self.target_std = Tensor::from_data(TensorData::new(flat(std), [k, 6]), &device);
        self
    }

    /// The row of the target standardisation a camera uses.
    pub fn norm_row(&self, code: CameraCode) -> usize {
        let [k, _] = self.target_mean.dims();
        if k == 1 { 0 } else { code.slot }
    }

    /// Mixture components X.
    pub fn components(&self) -> usize {
        self.components
    }

    /// The floor added to every sigma (`model.sigma_floor`).
    pub fn sigma_floor(&self) -> f64 {
        self.sigma_floor
    }

    /// Slots of the camera code (0: camera-agnostic).
    pub fn code_slots(&self) -> usize {
        self.code_slots
    }

    /// The CNN feature `[N, F]` of stacked pairs `[N, 6, H, W]`: conv6_1's map reduced by the
    /// 1×1 convolution and flattened (channel-major), or pooled; with `model.flow_feed`, the
    /// flow head's prediction flattened after it.
    pub fn features(&self, pairs: Tensor<4>) -> Tensor<2> {
        self.features_and_flow(pairs).0
    }

    /// [`features`](Self::features) and the flow head's prediction `[N, 2, H/8, W/8]` (units of
    /// 4 px; None without a flow head).
    pub fn features_and_flow(&self, pairs: Tensor<4>) -> (Tensor<2>, Option<Tensor<4>>) {
        let (map3, map) = self.encoder.forward_maps(pairs);
        let flow = self.flow_head.as_ref().map(|h| h.forward(map3));
        let f = match &self.reduce {
            Some(conv) => {
                let r = leaky_relu(conv.forward(map), 0.1);
                let [n, c, h, w] = r.dims();
                r.reshape([n, c * h * w])
            }
            None => {
                let [n, c, _, _] = map.dims();
                map.mean_dim(3).mean_dim(2).reshape([n, c])
            }
        };
        match (&flow, self.flow_feed) {
            (Some(fl), true) => {
                let [n, c, h, w] = fl.dims();
                let f = Tensor::cat(vec![f, fl.clone().reshape([n, c * h * w])], 1);
                (f, flow)
            }
            _ => (f, flow),
        }
    }

    /// The mixtures of `[B, L, F]` features of the cameras `codes` (one per batch row), from
    /// `state` (zeros if None); returns the new state too. No dropout (inference).
    pub fn recurrent(
        &self,
        features: Tensor<3>,
        codes: &[CameraCode],
        state: Option<LstmStates>,
    ) -> (MixtureOut, LstmStates) {
        self.recurrent_dropout(features, codes, state, None)
    }

    /// Inverted dropout with masks drawn from `rng` (training: on the autodiff device, with
    /// `model.dropout > 0`; otherwise `x` as it is). Not burn's `Dropout::forward`, whose masks
    /// come from the backend's one global generator: trainings on several threads at once
    /// (`train mdn --per-camera --jobs N`) would interleave their draws and depend on timing.
    fn drop<const D: usize>(&self, x: Tensor<D>, rng: Option<&mut Rng>) -> Tensor<D> {
        let p = self.dropout.prob;
        let Some(rng) = rng else { return x };
        if p <= 0.0 || !x.device().is_autodiff() {
            return x;
        }
        let keep = 1.0 - p;
        let scale = (1.0 / keep) as f32;
        let shape = x.shape();
        let mask: Vec<f32> = (0..shape.num_elements())
            .map(|_| if rng.uniform() < keep { scale } else { 0.0 })
            .collect();
        let device = x.device();
        x * Tensor::from_data(TensorData::new(mask, shape), &device)
    }

    /// [`recurrent`](Self::recurrent) with dropout on the feature and between the LSTM layers,
    /// its masks drawn from `rng` (None: no dropout).
    pub fn recurrent_dropout(
        &self,
        features: Tensor<3>,
        codes: &[CameraCode],
        state: Option<LstmStates>,
        mut rng: Option<&mut Rng>,
    ) -> (MixtureOut, LstmStates) {
        let [b, l, _] = features.dims();
        assert_eq!(codes.len(), b, "one camera code per batch row");
        let mut x = self.drop(features, rng.as_deref_mut());
        if let Some(code) = self.code_tensor(codes, l, &x.device()) {
            x = Tensor::cat(vec![x, code], 2);
        }
        let mut states = state.map(|s| s.into_iter());
        let mut out_states = Vec::with_capacity(self.lstm.len());
        for (i, layer) in self.lstm.iter().enumerate() {
            if i > 0 {
                x = self.drop(x, rng.as_deref_mut());
            }
            let s0 = states.as_mut().and_then(|s| s.next());
            let (y, s) = layer.forward(x, s0);
            out_states.push(s);
            x = y;
        }
        (self.mixture(x), out_states)
    }

    /// The head on hidden states `[B, L, H]`.
    fn mixture(&self, h: Tensor<3>) -> MixtureOut {
        let [b, l, _] = h.dims();
        let x = self.components;
        let out = self.head.forward(h);
        let logits = out.clone().slice([0..b, 0..l, 0..x]);
        let mu = out
            .clone()
            .slice([0..b, 0..l, x..7 * x])
            .reshape([b, l, x, 6]);
        let s = out.slice([0..b, 0..l, 7 * x..13 * x]).reshape([b, l, x, 6]);
        MixtureOut {
            log_w: log_softmax(logits, 2),
            mu,
            sigma: softplus(s, 1.0).add_scalar(self.sigma_floor),
        }
    }

    /// Clips `[B·L, 6, H, W]` of the cameras `codes` (one per clip) → mixtures `[B, L, …]`
    /// from zero states (training), with dropout masks from `dropout` (None: no dropout).
    pub fn forward(
        &self,
        pairs: Tensor<4>,
        codes: &[CameraCode],
        l: usize,
        dropout: Option<&mut Rng>,
    ) -> MixtureOut {
        self.forward_with_flow(pairs, codes, l, dropout).0
    }

    /// [`forward`](Self::forward) and the flow head's prediction `[B·L, 2, H/8, W/8]`.
    pub fn forward_with_flow(
        &self,
        pairs: Tensor<4>,
        codes: &[CameraCode],
        l: usize,
        dropout: Option<&mut Rng>,
    ) -> (MixtureOut, Option<Tensor<4>>) {
        let (f, flow) = self.features_and_flow(pairs);
        let [_, d] = f.dims();
        let mix = self
            .recurrent_dropout(f.reshape([codes.len(), l, d]), codes, None, dropout)
            .0;
        (mix, flow)
    }

    /// Standardises physical targets `[B, L, 6]` of the cameras `codes` (one per batch row).
    pub fn standardise(&self, y: Tensor<3>, codes: &[CameraCode]) -> Tensor<3> {
        let b = codes.len();
        let rows: Vec<i64> = codes.iter().map(|&c| self.norm_row(c) as i64).collect();
        let idx = Tensor::<1, burn::tensor::Int>::from_data(
            TensorData::new(rows, [b]),
            &self.target_mean.device(),
        );
        let mean = self
            .target_mean
            .clone()
            .select(0, idx.clone())
            .reshape([b, 1, 6]);
        let std = self.target_std.clone().select(0, idx).reshape([b, 1, 6]);
        (y - mean) / std
    }
}

/// `ln Σ_k exp(a_k)` over dimension 2 of `[B, L, X]`, stable for any magnitude: the largest
/// term is taken out (burn 0.22 has no logsumexp).
pub fn logsumexp3(a: Tensor<3>) -> Tensor<2> {
    let [b, l, _] = a.dims();
    let m = a.clone().max_dim(2).detach();
    let s = (a - m.clone()).exp().sum_dim(2).log();
    (m + s).reshape([b, l])
}

/// Per-pair negative log-likelihood `[B, L]` of standardised targets `y` `[B, L, 6]` under the
/// mixture (diagonal Gaussians).
pub fn nll(mix: &MixtureOut, y: Tensor<3>) -> Tensor<2> {
    let [b, l, x, _] = mix.mu.dims();
    let z = (y.reshape([b, l, 1, 6]) - mix.mu.clone()) / mix.sigma.clone();
    let quad = z
        .powf_scalar(2.0)
        .sum_dim(3)
        .reshape([b, l, x])
        .mul_scalar(-0.5);
    let log_det = mix.sigma.clone().log().sum_dim(3).reshape([b, l, x]);
    let half_log_2pi_6 = 3.0 * (2.0 * std::f64::consts::PI).ln();
    let log_comp = (quad - log_det).sub_scalar(half_log_2pi_6);
    logsumexp3(mix.log_w.clone() + log_comp).neg()
}

/// The mixture's mean `Σ_i w_i μ_i` `[B, L, 6]` (standardised units).
pub fn mixture_mean(mix: &MixtureOut) -> Tensor<3> {
    let [b, l, x, _] = mix.mu.dims();
    (mix.log_w.clone().exp().reshape([b, l, x, 1]) * mix.mu.clone())
        .sum_dim(2)
        .reshape([b, l, 6])
}

/// The flow loss: squared error of the predicted flow `[N, 2, h, w]` to the target (same
/// shape, units of 4 px) per cell and component, averaged over the cells where `mask`
/// `[N, 1, h, w]` is 1.
pub fn flow_loss(pred: Tensor<4>, target: Tensor<4>, mask: Tensor<4>) -> Tensor<1> {
    let cells = mask.clone().sum().clamp_min(1.0);
    ((pred - target).powf_scalar(2.0) * mask)
        .sum()
        .div(cells)
        .div_scalar(2.0)
}

/// Squared error of the mixture's mean per pair `[B, L]`, summed over the 6 dimensions
/// (standardised units).
pub fn mean_sq_error(mix: &MixtureOut, y: Tensor<3>) -> Tensor<2> {
    let [b, l, _] = y.dims();
    (mixture_mean(mix) - y)
        .powf_scalar(2.0)
        .sum_dim(2)
        .reshape([b, l])
}
