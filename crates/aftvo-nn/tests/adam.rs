//! `FusedAdam` against burn's `Adam`: the same parameters step by step, and checkpoints that
//! either optimizer loads.

use aftvo_nn::adam::FusedAdam;
use burn::nn::{Linear, LinearConfig};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};

/// A linear layer large enough (300 × 70 weights) for the fused update's parallel chunks, drawn
/// with seed 7. The device's generator is shared by the tests' threads, and burn draws a
/// parameter at its first use: both happen under one lock.
fn layer(device: &Device) -> Linear {
    static RNG_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _g = RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    device.seed(7);
    let layer = LinearConfig::new(300, 70).init(device);
    burn::module::Module::visit(&layer, &mut aftvo_nn::mdn::train::Materialise);
    layer
}

/// The gradients of a loss of `model` that changes with `step` (so that the moments move).
fn grads(model: &Linear, step: usize, device: &Device) -> GradientsParams {
    let x: Vec<f32> = (0..4 * 300)
        .map(|i| (((i * 37 + step * 11) % 101) as f32 / 50.0 - 1.0) * (1.0 + step as f32))
        .collect();
    let x = Tensor::<2>::from_data(TensorData::new(x, [4, 300]), device);
    let y = model.forward(x);
    let loss = y.clone().mul(y).mean() + model.weight.val().abs().sum().mul_scalar(1e-3);
    GradientsParams::from_grads(loss.backward(), model)
}

fn values(model: &Linear) -> Vec<f32> {
    let mut v = model
        .weight
        .val()
        .into_data()
        .try_to_vec::<f32>()
        .expect("f32");
    v.extend(
        model
            .bias
            .as_ref()
            .expect("bias")
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32"),
    );
    v
}

/// Steps `model` `steps` times from step `from` with `optim`.
fn run(
    mut model: Linear,
    optim: &mut ModuleOptimizer,
    from: usize,
    steps: usize,
    device: &Device,
) -> Linear {
    for s in from..from + steps {
        let g = grads(&model, s, device);
        model = optim.step(2e-3, model, g);
    }
    model
}

fn max_rel_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() / x.abs().max(y.abs()).max(1e-3))
        .fold(0.0, f32::max)
}

#[test]
fn fused_adam_steps_as_burns_adam() {
    let device = Device::flex().autodiff();
    // The parameters reach the optimizer on the device where the update runs fused.
    let inner = layer(&device).weight.val().inner().device();
    assert!(FusedAdam::fuses(&inner), "{inner:?}");
    let start = values(&layer(&device));
    let burn_adam = || AdamConfig::new().with_beta_1(0.8).with_beta_2(0.99).init();
    let fused = || FusedAdam::new(0.8, 0.99, 1e-5).init();
    let a = values(&run(layer(&device), &mut burn_adam(), 0, 6, &device));
    let b = values(&run(layer(&device), &mut fused(), 0, 6, &device));
    // The parameters moved (by up to six steps of 2e-3), and moved alike.
    let moved = max_rel_diff(&start, &a);
    assert!(moved > 1e-3, "the steps moved the parameters by {moved}");
    let diff = max_rel_diff(&a, &b);
    assert!(diff < 1e-5, "fused and burn's Adam differ by {diff}");
    // A different learning rate or betas would not pass for the same.
    let c = values(&run(
        layer(&device),
        &mut FusedAdam::new(0.9, 0.99, 1e-5).init(),
        0,
        6,
        &device,
    ));
    assert!(max_rel_diff(&a, &c) > 1e-3);
}

#[test]
fn fused_adam_checkpoints_are_burns() {
    let device = Device::flex().autodiff();
    // Three steps with one optimizer, its record loaded into the other, three more steps.
    let mut fused = FusedAdam::new(0.9, 0.999, 1e-5).init();
    let m = run(layer(&device), &mut fused, 0, 3, &device);
    let bytes = fused.into_bytes().expect("the record");
    let mut burn_adam = AdamConfig::new()
        .init()
        .from_bytes(bytes.clone())
        .expect("burn loads it");
    let mut fused_again = FusedAdam::new(0.9, 0.999, 1e-5)
        .init()
        .from_bytes(bytes)
        .expect("FusedAdam loads it");
    let a = values(&run(m.clone(), &mut burn_adam, 3, 3, &device));
    let b = values(&run(m.clone(), &mut fused_again, 3, 3, &device));
    let diff = max_rel_diff(&a, &b);
    assert!(diff < 1e-5, "after the loaded record: {diff}");
    // A fresh optimizer (its moments lost) steps elsewhere: the record carried them.
    let fresh = values(&run(
        m,
        &mut FusedAdam::new(0.9, 0.999, 1e-5).init(),
        3,
        3,
        &device,
    ));
    assert!(max_rel_diff(&a, &fresh) > 1e-3);
}
