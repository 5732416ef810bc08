//! The AFT configuration: every hyper-parameter of the paper as a default, TOML on disk.

use serde::{Deserialize, Serialize};

/// Longest window the model reads, s (attention is quadratic in its tokens).
pub const MAX_WINDOW_S: f64 = 60.0;

/// How timestamps are encoded (the paper's Table II ablations).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TimeEncoding {
    /// Sinusoidal table indexed by the bin `floor((t − t_min) / Z)` (the paper's Discretiser).
    Discretiser,
    /// Sinusoidal table indexed by token order within each camera (−D-Equi).
    Equidistant,
    /// No time encoding (−D-None).
    None,
}

/// In which frame measurements enter the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InputFrame {
    /// Each camera's relative motion is moved into the body frame with its known extrinsics
    /// (`T_bc · M · T_bc⁻¹`) before the Linear; the network still sees which camera it came from.
    Body,
    /// Raw per-camera motion, as the MDN reports it; the network must learn the extrinsics.
    Camera,
}

/// What the decoder starts from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Prior {
    /// Each step's motion from the fixed-lag RTS smoother over the window's measurements
    /// (calibrated sigmas, process noise fitted on the training ground truth): a fusion that
    /// already smooths over time; the decoder step gets it as an input and outputs it plus a
    /// learned correction (zero at the start).
    Smoother,
    /// Each step's inverse-variance fusion of the window's measurements (calibrated sigmas) is
    /// an input of the decoder step, and the output is that estimate plus a learned correction
    /// (its last layer starts at zero, so an untrained model is the inverse-variance fusion).
    InverseVariance,
    /// The paper's AFT: the pose is decoded from the tokens alone.
    None,
}

/// What a decoder step gets besides its query's time (and prior).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Feedback {
    /// The paper's autoregressive decoder: the previous relative pose (the ground truth in
    /// training — teacher forcing — and the model's own output in inference).
    Outputs,
    /// Nothing: every step is decoded from its query, its prior and the encoder's memory (causal
    /// self-attention kept), in one pass. Training and inference see the same inputs, so there is
    /// no exposure bias: a model that leans on the true previous pose in training cannot drift on
    /// its own outputs.
    None,
}

/// The model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelConfig {
    /// Width of every token (the paper's "512 hidden units").
    pub d_model: usize,
    /// Attention heads.
    pub n_heads: usize,
    /// Width of the feed-forward layers (the transformer convention 4 × d_model).
    pub d_ff: usize,
    /// Encoder layers.
    pub encoder_layers: usize,
    /// Decoder layers.
    pub decoder_layers: usize,
    /// Dropout (attention, residuals, feed-forward).
    pub dropout: f64,
    /// Mixture components X per input measurement (fewer are padded with weight 0).
    pub components: usize,
    /// Time encoding.
    pub time_encoding: TimeEncoding,
    /// Learned source (camera) encoding.
    pub source_encoding: bool,
    /// Discretiser bin width Z, ms.
    pub bin_ms: f64,
    /// Rows of the sinusoidal table (bins beyond it are clamped to the last row).
    pub max_positions: usize,
    /// Frame of the inputs.
    pub input_frame: InputFrame,
    /// What the decoder starts from (`smoother`, `inverse-variance`, or `none` for the paper's
    /// AFT).
    pub prior: Prior,
    /// What each decoder step is fed (`none`, or `outputs` for the paper's autoregression).
    pub feedback: Feedback,
    /// Mahalanobis gate of the smoother prior (χ², 6 dof, as the EKF's `gate`; 22.5 rejects
    /// 0.1 % of consistent measurements): a measurement whose innovation exceeds it does not
    /// enter the prior (the network still sees it as a token): a camera in a failure burst,
    /// reporting its usual small sigma, does not corrupt the estimate the decoder corrects.
    /// 0 gates nothing (runs made before this key existed).
    pub prior_gate: f64,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            d_model: 512,
            n_heads: 4,
            d_ff: 2048,
            encoder_layers: 4,
            decoder_layers: 4,
            dropout: 0.1,
            components: 3,
            time_encoding: TimeEncoding::Discretiser,
            source_encoding: true,
            bin_ms: 20.0,
            max_positions: 1024,
            input_frame: InputFrame::Body,
            prior: Prior::Smoother,
            feedback: Feedback::None,
            prior_gate: 22.5,
        }
    }
}

/// Training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Length of a training window, s.
    pub window_s: f64,
    /// Windows per batch.
    pub batch_size: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Adam β1.
    pub beta1: f32,
    /// Adam β2.
    pub beta2: f32,
    /// Adam ε (PyTorch's default).
    pub epsilon: f32,
    /// Weight Ω of the rotation term of the loss.
    pub omega: f64,
    /// Weight of the drift term ([`crate::model::Aft::drift_loss`]) added to the paper's loss;
    /// 0 is the paper's per-step loss alone.
    pub drift_weight: f64,
    /// Epochs.
    pub epochs: usize,
    /// Random training windows per epoch.
    pub windows_per_epoch: usize,
    /// Seed of initialisation, window sampling and dropout.
    pub seed: u64,
    /// Camera subset to train and fuse with (empty: all cameras of the dataset).
    pub cameras: Vec<String>,
    /// Fit per-camera variance factors on the training split ([`crate::features::Calibration`]);
    /// `false` trusts the reported sigmas.
    pub calibrate: bool,
    /// Probability that a training window loses all tokens of one camera (augmentation: the
    /// model learns to fuse whichever cameras are there).
    pub source_dropout: f64,
    /// Probability that a training window ends at its last query, as every window of causal
    /// fusion (`aftvo fuse --lag 0`) does; otherwise its end falls anywhere up to a query period
    /// after it.
    pub causal_windows: f64,
    /// Each batch is split into this many micro-batches whose forward and backward passes run in
    /// parallel (on rayon's pool), gradients summed (weighted as the whole batch's mean) before
    /// Adam's step: burn's CPU backend runs the many small operations of a step on one core.
    /// Each micro-batch's dropout has its own seed, so a run is reproducible for a given value
    /// (whatever the thread count); 1 is the whole batch at once.
    pub micro_batches: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            window_s: 2.0,
            batch_size: 32,
            lr: 5e-4,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
            omega: 100.0,
            drift_weight: 0.0,
            epochs: 20,
            windows_per_epoch: 3200,
            seed: 0,
            cameras: Vec::new(),
            calibrate: true,
            source_dropout: 0.0,
            causal_windows: 0.5,
            micro_batches: 2,
        }
    }
}

/// Everything of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct AftConfig {
    /// The model.
    pub model: ModelConfig,
    /// The training.
    pub train: TrainConfig,
}

impl AftConfig {
    /// The paper's AFT: 4 + 4 layers, d_model 512, 4 heads, and its decoder — no prior, the
    /// previous pose fed back, the reported sigmas trusted (`configs/aft-paper.toml`). The
    /// defaults differ only in the decoder (a correction of the smoother prior).
    pub fn paper() -> Self {
        let mut c = AftConfig::default();
        c.model.prior = Prior::None;
        c.model.feedback = Feedback::Outputs;
        c.train.calibrate = false;
        c.train.causal_windows = 0.0;
        c
    }

    /// A configuration that trains in minutes on 2 CPU cores (d_model 128, 2 + 2 layers).
    pub fn small() -> Self {
        AftConfig {
            model: ModelConfig {
                d_model: 128,
                d_ff: 512,
                encoder_layers: 2,
                decoder_layers: 2,
                ..ModelConfig::default()
            },
            train: TrainConfig {
                batch_size: 16,
                epochs: 8,
                windows_per_epoch: 640,
                ..TrainConfig::default()
            },
        }
    }

    /// Parses TOML (missing keys take [`AftConfig::default`]'s values) and range-checks it.
    pub fn from_toml(text: &str) -> Result<Self, String> {
        let cfg: AftConfig = toml::from_str(text).map_err(|e| e.to_string())?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// [`AftConfig::from_toml`], and the keys the text does not set with the default each
    /// took (`model.d_model = 512`), so that a partial file does not silently become the
    /// paper-size model.
    pub fn from_toml_with_defaults(text: &str) -> Result<(Self, Vec<String>), String> {
        let cfg = Self::from_toml(text)?;
        let given: toml::Table = toml::from_str(text).map_err(|e| e.to_string())?;
        let defaults = toml::Table::try_from(AftConfig::default()).map_err(|e| e.to_string())?;
        let mut taken = Vec::new();
        for (section, table) in &defaults {
            let Some(table) = table.as_table() else {
                continue;
            };
            let set = given.get(section).and_then(|v| v.as_table());
            for (key, value) in table {
                if set.is_none_or(|t| !t.contains_key(key)) {
                    taken.push(format!("{section}.{key} = {value}"));
                }
            }
        }
        Ok((cfg, taken))
    }

    /// Range-checks every field; the error names it (`model.n_heads: expected …`).
    pub fn validate(&self) -> Result<(), String> {
        self.check().map_err(|e| e.to_string())
    }

    fn check(&self) -> aftvo_core::Result<()> {
        use aftvo_core::validate::{below, count, in_range, name, positive};
        let m = &self.model;
        count("model.d_model", m.d_model, 1, 8192)?;
        count("model.n_heads", m.n_heads, 1, 128)?;
        if !m.d_model.is_multiple_of(m.n_heads) {
            return Err(aftvo_core::Error::invalid(
                "model.d_model",
                format!(
                    "{} is not divisible by model.n_heads = {}; expected a multiple of it",
                    m.d_model, m.n_heads
                ),
            ));
        }
        count("model.d_ff", m.d_ff, 1, 65536)?;
        in_range("model.prior_gate", m.prior_gate, 0.0, 1e6)?;
        count("model.encoder_layers", m.encoder_layers, 1, 48)?;
        count("model.decoder_layers", m.decoder_layers, 1, 48)?;
        below("model.dropout", m.dropout, 0.0, 1.0)?;
        count("model.components", m.components, 1, 32)?;
        positive("model.bin_ms", m.bin_ms, 1000.0)?;
        count("model.max_positions", m.max_positions, 1, 1 << 20)?;
        let t = &self.train;
        positive("train.window_s", t.window_s, MAX_WINDOW_S)?;
        if m.time_encoding == TimeEncoding::Discretiser {
            let bins = (t.window_s * 1000.0 / m.bin_ms).ceil();
            if bins > m.max_positions as f64 {
                return Err(aftvo_core::Error::invalid(
                    "model.max_positions",
                    format!(
                        "{} rows cannot index a window of {} s in bins of {} ms ({bins} bins); expected ≥ {bins}",
                        m.max_positions, t.window_s, m.bin_ms
                    ),
                ));
            }
        }
        count("train.batch_size", t.batch_size, 1, 65536)?;
        count("train.micro_batches", t.micro_batches, 1, 64)?;
        positive("train.lr", t.lr, 1.0)?;
        below("train.beta1", f64::from(t.beta1), 0.0, 1.0)?;
        below("train.beta2", f64::from(t.beta2), 0.0, 1.0)?;
        positive("train.epsilon", f64::from(t.epsilon), 1.0)?;
        in_range("train.omega", t.omega, 0.0, 1e6)?;
        in_range("train.drift_weight", t.drift_weight, 0.0, 1e6)?;
        count("train.epochs", t.epochs, 1, 1_000_000)?;
        count(
            "train.windows_per_epoch",
            t.windows_per_epoch,
            1,
            100_000_000,
        )?;
        below("train.source_dropout", t.source_dropout, 0.0, 1.0)?;
        in_range("train.causal_windows", t.causal_windows, 0.0, 1.0)?;
        for c in &t.cameras {
            name("train.cameras", c)?;
        }
        Ok(())
    }

    /// As TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// Features of one input token.
    pub fn feature_dim(&self) -> usize {
        13 * self.model.components
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_config_files_are_the_presets() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/");
        for (file, preset) in [
            ("aft-small.toml", AftConfig::small()),
            ("aft-paper.toml", AftConfig::paper()),
            ("aft-paper-size.toml", AftConfig::default()),
        ] {
            let text = std::fs::read_to_string(format!("{dir}{file}")).unwrap();
            let (cfg, defaults) = AftConfig::from_toml_with_defaults(&text).unwrap();
            assert!(defaults.is_empty(), "{file} does not set {defaults:?}");
            assert_eq!(cfg, preset, "{file}");
        }
    }

    #[test]
    fn a_run_written_before_the_prior_gate_keeps_its_ungated_prior() {
        let dir = tempfile::tempdir().unwrap();
        let run = crate::run::RunDir::new(dir.path());
        let cfg = AftConfig::small();
        assert_eq!(cfg.model.prior_gate, 22.5);
        run.write_config(&cfg).unwrap();
        assert_eq!(run.config().unwrap(), cfg);
        let old: String = cfg
            .to_toml()
            .lines()
            .filter(|l| !l.starts_with("prior_gate"))
            .map(|l| format!("{l}\n"))
            .collect();
        std::fs::write(run.config_path(), old).unwrap();
        assert_eq!(run.config().unwrap().model.prior_gate, 0.0);
        // A user's configuration without the key takes the default, like every other key.
        let (user, defaults) =
            AftConfig::from_toml_with_defaults("[model]\nd_model = 64\n").unwrap();
        assert_eq!(user.model.prior_gate, 22.5);
        assert!(
            defaults.iter().any(|d| d == "model.prior_gate = 22.5"),
            "{defaults:?}"
        );
    }
}
