//! The batcher: the only place that pads and masks. Windows become tensors.

use crate::config::AftConfig;
use crate::features::Window;
use burn::tensor::{Bool, Device, Int, Tensor, TensorData};

/// A padded batch of windows.
#[derive(Debug, Clone)]
pub struct Batch {
    /// Token features `[B, N, F]` (zeros at padding).
    pub features: Tensor<3>,
    /// Token positions for the time encoding `[B, N]`.
    pub token_pos: Tensor<2, Int>,
    /// One-hot camera of each token `[B, N, C]`.
    pub token_camera: Tensor<3>,
    /// True at padded tokens `[B, N]`.
    pub token_pad: Tensor<2, Bool>,
    /// Decoder inputs: zero start token then the previous relative poses `[B, U, 6]`.
    pub decoder_in: Tensor<3>,
    /// Query positions of the U decoder steps `[B, U]`.
    pub query_pos: Tensor<2, Int>,
    /// True at padded decoder steps `[B, U]`.
    pub query_pad: Tensor<2, Bool>,
    /// Targets `[B, U, 6]` (zeros at padding and when unknown).
    pub targets: Tensor<3>,
    /// 1 at valid steps, 0 at padding `[B, U]`.
    pub target_mask: Tensor<2>,
    /// Each step's prior `[B, U, 12]`: raw mean (6), standardised ln sigma (6).
    pub prior: Tensor<3>,
    /// Valid decoder steps per window.
    pub steps: Vec<usize>,
}

/// Pads and stacks `windows` (each with ≥ 1 token and ≥ 1 step).
pub fn batch(windows: &[Window], cfg: &AftConfig, n_cameras: usize, device: &Device) -> Batch {
    let b = windows.len();
    let f = cfg.feature_dim();
    let n = windows
        .iter()
        .map(|w| w.features.len())
        .max()
        .unwrap_or(1)
        .max(1);
    let u = windows.iter().map(|w| w.steps()).max().unwrap_or(1).max(1);
    let mut feat = vec![0.0f32; b * n * f];
    let mut tpos = vec![0i64; b * n];
    let mut cam = vec![0.0f32; b * n * n_cameras];
    let mut tpad = vec![true; b * n];
    let mut din = vec![0.0f32; b * u * 6];
    let mut qpos = vec![0i64; b * u];
    let mut qpad = vec![true; b * u];
    let mut tgt = vec![0.0f32; b * u * 6];
    let mut tmask = vec![0.0f32; b * u];
    let mut prior = vec![0.0f32; b * u * 12];
    for (i, w) in windows.iter().enumerate() {
        let pos = w.token_positions(cfg);
        for (j, row) in w.features.iter().enumerate() {
            feat[(i * n + j) * f..(i * n + j + 1) * f].copy_from_slice(row);
            tpos[i * n + j] = pos[j] as i64;
            cam[(i * n + j) * n_cameras + w.token_camera[j]] = 1.0;
            tpad[i * n + j] = false;
        }
        let qp = w.query_positions(cfg);
        for s in 0..w.steps() {
            qpos[i * u + s] = qp[s] as i64;
            qpad[i * u + s] = false;
            tmask[i * u + s] = 1.0;
            if let Some(p) = w.prior.get(s) {
                prior[(i * u + s) * 12..(i * u + s + 1) * 12].copy_from_slice(p);
            }
            if let Some(t) = &w.targets {
                tgt[(i * u + s) * 6..(i * u + s + 1) * 6].copy_from_slice(&t[s]);
                if s + 1 < w.steps() {
                    din[(i * u + s + 1) * 6..(i * u + s + 2) * 6].copy_from_slice(&t[s]);
                }
            }
        }
    }
    Batch {
        features: Tensor::from_data(TensorData::new(feat, [b, n, f]), device),
        token_pos: Tensor::from_data(TensorData::new(tpos, [b, n]), device),
        token_camera: Tensor::from_data(TensorData::new(cam, [b, n, n_cameras]), device),
        token_pad: Tensor::from_data(TensorData::new(tpad, [b, n]), device),
        decoder_in: Tensor::from_data(TensorData::new(din, [b, u, 6]), device),
        query_pos: Tensor::from_data(TensorData::new(qpos, [b, u]), device),
        query_pad: Tensor::from_data(TensorData::new(qpad, [b, u]), device),
        targets: Tensor::from_data(TensorData::new(tgt, [b, u, 6]), device),
        target_mask: Tensor::from_data(TensorData::new(tmask, [b, u]), device),
        prior: Tensor::from_data(TensorData::new(prior, [b, u, 12]), device),
        steps: windows.iter().map(Window::steps).collect(),
    }
}
