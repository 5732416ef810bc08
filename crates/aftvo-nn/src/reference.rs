//! A model with fixed weights, fixed inputs and burn's outputs, for
//! `scripts/torch_crosscheck.py` (`aftvo export-reference`): the independent check of the
//! model's numerics against PyTorch.

use crate::RunDir;
use crate::batch::batch;
use crate::config::AftConfig;
use crate::error::{NnError, Result};
use crate::features::Window;
use burn::tensor::{Bool, Device, Int, Tensor};
use std::path::Path;

/// A tensor's values on the host.
pub(crate) fn floats<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>> {
    // Without a copy where the tensor held the only reference to its buffer.
    t.into_data()
        .try_into_vec::<f32>()
        .map_err(|e| NnError::Device(format!("reading a tensor: {e:?}")))
}

pub(crate) fn ints(t: Tensor<2, Int>) -> Result<Vec<i64>> {
    t.into_data()
        .convert::<i64>()
        .try_to_vec::<i64>()
        .map_err(|e| NnError::Device(format!("reading a tensor: {e:?}")))
}

pub(crate) fn bools(t: Tensor<2, Bool>) -> Result<Vec<bool>> {
    t.into_data()
        .try_to_vec::<bool>()
        .map_err(|e| NnError::Device(format!("reading a tensor: {e:?}")))
}

/// A window of `tokens` random tokens of `dim` features (a token every `spacing_us` plus up to
/// `jitter_us`, cameras in turn) and `queries` query times 0.1 s apart, with random targets and
/// priors (`0.2 · N(0, 1)`).
pub fn random_window(
    dim: usize,
    (tokens, queries): (usize, usize),
    (spacing_us, jitter_us): (i64, f64),
    n_cameras: usize,
    rng: &mut aftvo_core::rng::Rng,
) -> Window {
    Window {
        features: (0..tokens)
            .map(|_| (0..dim).map(|_| rng.normal() as f32).collect())
            .collect(),
        token_t_us: (0..tokens)
            .map(|i| 1_000_000 + i as i64 * spacing_us + (rng.uniform() * jitter_us) as i64)
            .collect(),
        token_camera: (0..tokens).map(|i| i % n_cameras).collect(),
        query_t_us: (0..queries)
            .map(|i| 1_000_000 + i as i64 * 100_000)
            .collect(),
        targets: Some(
            (1..queries)
                .map(|_| std::array::from_fn(|_| 0.2 * rng.normal() as f32))
                .collect(),
        ),
        prior: (1..queries)
            .map(|_| std::array::from_fn(|_| 0.2 * rng.normal() as f32))
            .collect(),
    }
}

/// Two windows of random tokens and queries (40 × 18 and 25 × 12) for `n_cameras` cameras.
fn random_windows(cfg: &AftConfig, n_cameras: usize, seed: u64) -> Vec<Window> {
    let mut rng = aftvo_core::rng::Rng::new(seed);
    [(40usize, 18usize), (25, 12)]
        .into_iter()
        .map(|size| {
            random_window(
                cfg.feature_dim(),
                size,
                (45_000, 20_000.0),
                n_cameras,
                &mut rng,
            )
        })
        .collect()
}

/// Writes `out/weights.safetensors` and `out/reference.json`: the model's weights (seeded), the
/// batch's tensors and burn's teacher-forced and autoregressive outputs.
pub fn export_reference(cfg: &AftConfig, seed: u64, out: &Path) -> Result<()> {
    let dev = Device::flex();
    dev.seed(seed);
    let n_cameras = 6;
    // A realistic, non-trivial target standardisation (metres and radians per 0.1 s).
    let (t_mean, t_std) = (
        [1.0f32, 0.0, 0.0, 0.0, 0.0, 0.005],
        [0.5f32, 0.05, 0.02, 0.002, 0.003, 0.02],
    );
    let (r_mean, r_std) = (
        [0.01f32, -0.002, 0.0, 0.0001, 0.0, -0.0003],
        [0.05f32, 0.01, 0.005, 0.0005, 0.0007, 0.002],
    );
    let mut model = cfg
        .init(n_cameras, &dev)
        .with_target_norm(&t_mean, &t_std)
        .with_residual_norm(&r_mean, &r_std);
    // With a prior the output layer starts at zero; random weights make the check see it.
    model.output = burn::nn::LinearConfig::new(cfg.model.d_model, 6)
        .with_initializer(crate::model::xavier())
        .init(&dev);
    let windows = random_windows(cfg, n_cameras, seed);
    let b = batch(&windows, cfg, n_cameras, &dev);
    let forward = floats(model.forward(&b))?;
    let decode = floats(model.decode(&b, true))?;
    std::fs::create_dir_all(out).map_err(|e| aftvo_core::Error::io(out, e))?;
    RunDir::save_safetensors(&model, &out.join("weights.safetensors"))?;
    let [bn, n, f] = b.features.dims();
    let [_, u, _] = b.decoder_in.dims();
    let doc = serde_json::json!({
        "model": cfg.model,
        "n_cameras": n_cameras,
        "target_mean": t_mean,
        "target_std": t_std,
        "residual_mean": r_mean,
        "residual_std": r_std,
        "prior": floats(b.prior.clone())?,
        "shape": {"batch": bn, "tokens": n, "features": f, "steps": u},
        "steps": b.steps,
        "features": floats(b.features.clone())?,
        "token_pos": ints(b.token_pos.clone())?,
        "token_camera": floats(b.token_camera.clone())?,
        "token_pad": bools(b.token_pad.clone())?,
        "decoder_in": floats(b.decoder_in.clone())?,
        "query_pos": ints(b.query_pos.clone())?,
        "query_pad": bools(b.query_pad.clone())?,
        "forward": forward,
        "decode": decode,
    });
    write_reference(out, &doc)
}

/// Writes `out/reference.json`.
pub(crate) fn write_reference(out: &Path, doc: &serde_json::Value) -> Result<()> {
    let path = out.join("reference.json");
    let text = serde_json::to_string(doc).map_err(|e| aftvo_core::Error::Serialise {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    std::fs::write(&path, text).map_err(|e| aftvo_core::Error::io(&path, e))?;
    Ok(())
}
