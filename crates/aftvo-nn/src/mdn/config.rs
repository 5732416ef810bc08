//! MDN-VO's configuration: the network and its training, TOML on disk
//! (`configs/mdn-small.toml`, `configs/mdn-paper.toml`).

use serde::{Deserialize, Serialize};

/// The network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MdnModelConfig {
    /// Width multiplier of FlowNetS's channels (1.0 = the original 64…1024).
    pub width: f64,
    /// Batch norm after every convolution (FlowNetS-BN); without it the convolutions have biases.
    pub batch_norm: bool,
    /// Network input, pixels `[width, height]`; frames of another size are resized (bilinear).
    pub input: [u32; 2],
    /// The reduction of conv6_1's map to the LSTM's input: `reduce` > 0 is a 1×1 convolution to
    /// that many channels, flattened (where in the image the flow is stays visible: forward
    /// motion expands, a turn shifts); 0 is global average pooling (translation-invariant: it
    /// cannot tell the left half's flow from the right half's).
    pub reduce: usize,
    /// Slots of the camera code: the LSTM reads, beside the CNN feature, a one-hot of the
    /// stream's camera (its place in the run's camera list) and a bit set for mirrored training
    /// clips, so one network shared by every camera knows which way it looks (each camera's
    /// motion is in its own frame: forward is +z for the front camera, −z for the back one).
    /// 0: camera-agnostic. A run can train at most this many cameras.
    pub camera_code: usize,
    /// Hidden units of each LSTM layer.
    pub lstm_hidden: usize,
    /// LSTM layers (stacked; dropout between them).
    pub lstm_layers: usize,
    /// Dropout on the CNN feature and between LSTM layers.
    pub dropout: f64,
    /// Mixture components X.
    pub components: usize,
    /// Smallest sigma, in standardised units (`softplus(s) + floor`).
    pub sigma_floor: f64,
    /// Inference: 0 carries the LSTM state along a camera's whole stream; k > 0 gives each
    /// pair the LSTM run from a zero state over its last k pairs (as the clips of training).
    pub context: usize,
    /// FlowNetC's correlation: `d > 0` applies conv1 to each frame (3 input channels, shared
    /// weights) and feeds conv2 the mean product of the two frames' conv1 features at every
    /// displacement of up to ±d cells (`(2d + 1)²` channels) beside the earlier frame's
    /// features — a layer that compares the frames where FlowNetS must learn to. 0: FlowNetS
    /// (the two frames stacked as 6 channels).
    pub correlation: usize,
    /// A 3 × 3 convolution on conv3_1's map predicting each cell's optical flow (in units of
    /// 4 pixels of the network's input), trained against the flow the rendered depth implies
    /// (`train.flow_weight`).
    pub flow_head: bool,
    /// The flow head's prediction, flattened, joins the CNN feature the LSTM reads (needs
    /// `flow_head`): a measured flow field gives the motion almost linearly.
    pub flow_feed: bool,
}

impl Default for MdnModelConfig {
    fn default() -> Self {
        MdnModelConfig {
            width: 0.25,
            batch_norm: true,
            input: [160, 90],
            reduce: 64,
            camera_code: 8,
            lstm_hidden: 128,
            lstm_layers: 2,
            dropout: 0.1,
            components: 3,
            sigma_floor: 0.01,
            context: 0,
            correlation: 0,
            flow_head: false,
            flow_feed: false,
        }
    }
}

/// Training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MdnTrainConfig {
    /// Epochs.
    pub epochs: usize,
    /// Clips per batch.
    pub batch_size: usize,
    /// Frame pairs per clip (the LSTM's training horizon).
    pub clip_len: usize,
    /// Clips drawn per epoch (random camera, random start).
    pub clips_per_epoch: usize,
    /// Adam's learning rate.
    pub lr: f64,
    /// The learning rate at the last step as a fraction of `lr`, reached along a cosine over
    /// all the epochs' steps (1: constant).
    pub lr_decay: f64,
    /// Adam β₁.
    pub beta1: f64,
    /// Adam β₂.
    pub beta2: f64,
    /// Seed of initialisation, clip sampling and dropout.
    pub seed: u64,
    /// Cameras to train on (empty: every camera with a frame index).
    pub cameras: Vec<String>,
    /// Random brightness gain and offset per clip (photometric augmentation), fraction of ±.
    pub photometric: f64,
    /// Probability that a clip is mirrored left–right (with its motion mirrored accordingly).
    pub flip: f64,
    /// Weight λ of a squared error of the mixture's mean added to the NLL (standardised units,
    /// summed over the 6 dimensions): `loss = NLL + λ ‖E[y] − y‖²`. The NLL alone weights each
    /// dimension's error by 1/σ², so the dimensions the network can model with a small σ soon
    /// drive the shared encoder and the motion the pixels carry is not learnt (measured; README
    /// "MDN-VO"). 0: the NLL alone, as the paper; default 5.
    pub mean_weight: f64,
    /// Weight of the flow head's loss (squared error to the flow of the rendered depth, per
    /// cell and component, over the cells whose pixels mostly see a point in front of the
    /// later camera); needs `model.flow_head` and a dataset rendered with `aftvo synth --images
    /// --depth`. 0: no flow supervision.
    pub flow_weight: f64,
    /// Each batch is split into this many micro-batches of whole clips whose forward and
    /// backward passes run in parallel on rayon's pool, their gradients summed before one Adam
    /// step ([`train_step`](super::train::train_step)): both cores of a CPU where burn's
    /// kernels keep one busy. Batch norm then normalises each micro-batch by its own statistics.
    /// Each micro-batch's dropout has its own seed, so a run is reproducible for a given value
    /// whatever the thread count. 1: the whole batch at once.
    pub micro_batches: usize,
    /// The validation split is predicted (and the best weights kept) after every this many
    /// epochs and after the last; 1: every epoch. A long training saves the time of the others
    /// (a third of a `flow` epoch's on 15 validation drives).
    pub validate_every: usize,
    /// On burn's CPU backend, the encoder's forward and backward passes run on the host
    /// ([`host_train`](super::host_train): channels-last maps, whole-batch `gemm` products),
    /// burn the LSTM, the head and the loss. false: burn's own passes throughout (as before
    /// 2026-12-21). The two agree within float rounding (`tests/mdn.rs`). Other devices, and
    /// networks the host does not compute (FlowNetC's correlation, the flow head, pooling),
    /// always use burn's.
    pub host_encoder: bool,
}

impl Default for MdnTrainConfig {
    fn default() -> Self {
        MdnTrainConfig {
            epochs: 6,
            batch_size: 8,
            clip_len: 6,
            clips_per_epoch: 320,
            lr: 1e-3,
            lr_decay: 1.0,
            beta1: 0.9,
            beta2: 0.999,
            seed: 1,
            cameras: Vec::new(),
            photometric: 0.2,
            flip: 0.5,
            mean_weight: 5.0,
            flow_weight: 0.0,
            micro_batches: 2,
            validate_every: 1,
            host_encoder: true,
        }
    }
}

/// MDN-VO's whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct MdnConfig {
    /// The network.
    pub model: MdnModelConfig,
    /// Training.
    pub train: MdnTrainConfig,
}

/// FlowNetS's convolutions: name, input and output channels at width 1, kernel, stride.
pub const FLOWNETS_LAYERS: [(&str, usize, usize, usize, usize); 10] = [
    ("conv1", 6, 64, 7, 2),
    ("conv2", 64, 128, 5, 2),
    ("conv3", 128, 256, 5, 2),
    ("conv3_1", 256, 256, 3, 1),
    ("conv4", 256, 512, 3, 2),
    ("conv4_1", 512, 512, 3, 1),
    ("conv5", 512, 512, 3, 2),
    ("conv5_1", 512, 512, 3, 1),
    ("conv6", 512, 1024, 3, 2),
    ("conv6_1", 1024, 1024, 3, 1),
];

impl MdnConfig {
    /// The CPU configuration (the default): FlowNetS-BN at width ×0.25 on 160×90 frames, conv6_1
    /// reduced to 64 channels by a 1×1 convolution and flattened (3 × 2 × 64), a 2 × 128 LSTM,
    /// 3 components.
    pub fn small() -> Self {
        MdnConfig::default()
    }

    /// One camera's network (`train mdn --per-camera`) on a CPU: the small network at 80 × 45
    /// (2.9× the training pairs per second of 160 × 90), 15 epochs at lr 3e-4 (steady where
    /// 1e-3 oscillates) decayed along a cosine to 2 % of it (at 6 epochs: translation 0.261 /
    /// 0.290 m on two test cameras against 0.362 / 0.294 at a constant rate), the mean's
    /// squared error beside the NLL.
    pub fn per_camera() -> Self {
        let mut c = MdnConfig::small();
        c.model.input = [80, 45];
        c.train.epochs = 15;
        c.train.lr = 3e-4;
        c.train.lr_decay = 0.02;
        c
    }

    /// One camera's network with flow supervision (`configs/mdn-flow.toml`; frames rendered
    /// with `aftvo synth --images --depth`): the `camera` configuration with FlowNetC's
    /// correlation of the two frames' conv1 features (±4 cells), a flow head on conv3_1 trained
    /// against the rendered depth's flow (weight 10) and fed to the LSTM.
    pub fn flow() -> Self {
        let mut c = MdnConfig::per_camera();
        c.model.correlation = 4;
        c.model.flow_head = true;
        c.model.flow_feed = true;
        c.train.flow_weight = 10.0;
        // Its trainings are long (60 epochs: 26 min here, a third of it validating).
        c.train.validate_every = 5;
        c
    }

    /// Full-width FlowNetS on DeepVO-size input (608 × 184 … here 640 × 192), 2 × 1000 LSTM,
    /// batch norm: for GPU users.
    pub fn paper() -> Self {
        MdnConfig {
            model: MdnModelConfig {
                width: 1.0,
                batch_norm: true,
                input: [640, 192],
                reduce: 64,
                camera_code: 8,
                lstm_hidden: 1000,
                lstm_layers: 2,
                dropout: 0.5,
                components: 5,
                sigma_floor: 0.01,
                context: 0,
                correlation: 0,
                flow_head: false,
                flow_feed: false,
            },
            train: MdnTrainConfig {
                epochs: 50,
                batch_size: 8,
                clip_len: 7,
                clips_per_epoch: 4000,
                lr: 1e-4,
                // A GPU's kernels fill it from one batch.
                micro_batches: 1,
                ..MdnTrainConfig::default()
            },
        }
    }

    /// Whether training supervises the flow head with the rendered depth's flow
    /// (`train.flow_weight` > 0): the dataset then needs `aftvo synth --images --depth`.
    pub fn learns_flow(&self) -> bool {
        self.train.flow_weight > 0.0
    }

    /// Channels of a layer at this width (at least 4).
    pub fn channels(&self, full: usize) -> usize {
        if full == 6 {
            return 6;
        }
        ((full as f64 * self.model.width).round() as usize).max(4)
    }

    /// conv6_1's map size `[width, height]` for the input size (each stride-2 layer rounds up).
    pub fn map_size(&self) -> [usize; 2] {
        let mut s = [self.model.input[0] as usize, self.model.input[1] as usize];
        for &(_, _, _, _, stride) in &FLOWNETS_LAYERS {
            if stride == 2 {
                s = s.map(|v| v.div_ceil(2));
            }
        }
        s
    }

    /// conv3_1's map size `[width, height]` (the flow head's cells).
    pub fn flow_cells(&self) -> [usize; 2] {
        [self.model.input[0] as usize, self.model.input[1] as usize]
            .map(|v| v.div_ceil(2).div_ceil(2).div_ceil(2))
    }

    /// Size of the CNN feature the LSTM reads (with `flow_feed`, the flow head's 2 values per
    /// cell after it).
    pub fn feature_dim(&self) -> usize {
        let cnn = if self.model.reduce == 0 {
            self.channels(1024)
        } else {
            let [w, h] = self.map_size();
            self.model.reduce * w * h
        };
        let [fw, fh] = self.flow_cells();
        cnn + if self.model.flow_feed { 2 * fw * fh } else { 0 }
    }

    /// Input channels of conv1 and conv2 (FlowNetS: 6 and conv1's; with the correlation: 3
    /// and its `(2d + 1)²` channels beside conv1's).
    pub fn conv12_inputs(&self) -> (usize, usize) {
        let c1 = self.channels(64);
        match self.model.correlation {
            0 => (6, c1),
            d => (3, (2 * d + 1).pow(2) + c1),
        }
    }

    /// Size of the camera code (slots + the mirrored bit; 0 without one).
    pub fn code_dim(&self) -> usize {
        match self.model.camera_code {
            0 => 0,
            n => n + 1,
        }
    }

    /// Parses and validates TOML.
    pub fn from_toml(text: &str) -> Result<Self, String> {
        let cfg: MdnConfig = toml::from_str(text).map_err(|e| e.to_string())?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The TOML text.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// Checks every value's range; the message names the key.
    pub fn validate(&self) -> Result<(), String> {
        self.check().map_err(|e| e.to_string())
    }

    fn check(&self) -> aftvo_core::Result<()> {
        use aftvo_core::validate::{count, in_range, positive};
        let m = &self.model;
        in_range("model.width", m.width, 1.0 / 64.0, 4.0)?;
        count("model.input[0] (width)", m.input[0] as usize, 16, 4096)?;
        count("model.input[1] (height)", m.input[1] as usize, 16, 4096)?;
        count("model.reduce", m.reduce, 0, 4096)?;
        count("model.camera_code", m.camera_code, 0, 4096)?;
        count("model.lstm_hidden", m.lstm_hidden, 1, 8192)?;
        count("model.lstm_layers", m.lstm_layers, 1, 8)?;
        in_range("model.dropout", m.dropout, 0.0, 0.95)?;
        count("model.components", m.components, 1, 64)?;
        in_range("model.sigma_floor", m.sigma_floor, 1e-6, 10.0)?;
        count("model.context", m.context, 0, 10_000)?;
        count("model.correlation", m.correlation, 0, 16)?;
        if m.flow_feed && !m.flow_head {
            return Err(aftvo_core::Error::invalid(
                "model.flow_feed",
                "true needs model.flow_head = true (the prediction it feeds)",
            ));
        }
        let t = &self.train;
        count("train.epochs", t.epochs, 1, 1_000_000)?;
        count("train.batch_size", t.batch_size, 1, 4096)?;
        count("train.clip_len", t.clip_len, 1, 1000)?;
        count("train.clips_per_epoch", t.clips_per_epoch, 1, 10_000_000)?;
        count("train.micro_batches", t.micro_batches, 1, 64)?;
        count("train.validate_every", t.validate_every, 1, 1_000_000)?;
        positive("train.lr", t.lr, 1.0)?;
        in_range("train.lr_decay", t.lr_decay, 0.0, 1.0)?;
        in_range("train.beta1", t.beta1, 0.0, 0.999_999)?;
        in_range("train.beta2", t.beta2, 0.0, 0.999_999_999)?;
        in_range("train.photometric", t.photometric, 0.0, 0.9)?;
        in_range("train.flip", t.flip, 0.0, 1.0)?;
        in_range("train.mean_weight", t.mean_weight, 0.0, 1e6)?;
        in_range("train.flow_weight", t.flow_weight, 0.0, 1e6)?;
        if t.flow_weight > 0.0 && !m.flow_head {
            return Err(aftvo_core::Error::invalid(
                "train.flow_weight",
                "> 0 needs model.flow_head = true (the prediction it trains)",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_round_trip() {
        for cfg in [MdnConfig::small(), MdnConfig::paper(), MdnConfig::flow()] {
            cfg.validate().unwrap();
            assert_eq!(MdnConfig::from_toml(&cfg.to_toml()).unwrap(), cfg);
        }
        // 160×90 → conv6 map 3×2; 640×192 → 10×3.
        assert_eq!(MdnConfig::small().map_size(), [3, 2]);
        assert_eq!(MdnConfig::small().feature_dim(), 64 * 6);
        assert_eq!(MdnConfig::paper().feature_dim(), 64 * 30);
        let mut pooled = MdnConfig::small();
        pooled.model.reduce = 0;
        assert_eq!(pooled.feature_dim(), 256);
    }

    #[test]
    fn the_config_files_are_the_presets() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/");
        for (file, preset) in [
            ("mdn-small.toml", MdnConfig::small()),
            ("mdn-paper.toml", MdnConfig::paper()),
            ("mdn-camera.toml", MdnConfig::per_camera()),
            ("mdn-flow.toml", MdnConfig::flow()),
        ] {
            let text = std::fs::read_to_string(format!("{dir}{file}")).unwrap();
            assert_eq!(MdnConfig::from_toml(&text).unwrap(), preset, "{file}");
        }
    }

    #[test]
    fn the_learning_rate_decays_along_a_cosine_to_its_final_fraction() {
        use crate::mdn::train::scheduled_lr;
        let mut t = MdnTrainConfig {
            lr: 1e-3,
            lr_decay: 0.1,
            ..MdnTrainConfig::default()
        };
        let lrs: Vec<f64> = (0..101).map(|s| scheduled_lr(&t, s, 101)).collect();
        assert!((lrs[0] - 1e-3).abs() < 1e-15);
        assert!((lrs[100] - 1e-4).abs() < 1e-15);
        // Half-way: the mean of the two ends.
        assert!((lrs[50] - 5.5e-4).abs() < 1e-12, "{}", lrs[50]);
        assert!(lrs.windows(2).all(|w| w[1] < w[0]));
        // Beyond the planned steps: the final rate.
        assert!((scheduled_lr(&t, 500, 101) - 1e-4).abs() < 1e-15);
        t.lr_decay = 1.0;
        assert!((0..101).all(|s| scheduled_lr(&t, s, 101) == 1e-3));
    }

    #[test]
    fn bad_values_name_their_key() {
        let e = MdnConfig::from_toml("[model]\ncomponents = 0\n").unwrap_err();
        assert!(e.contains("model.components"), "{e}");
        let e = MdnConfig::from_toml("[train]\nlr = -1.0\n").unwrap_err();
        assert!(e.contains("train.lr"), "{e}");
        let e = MdnConfig::from_toml("[model]\nwidht = 1.0\n").unwrap_err();
        assert!(e.contains("widht"), "{e}");
    }
}
