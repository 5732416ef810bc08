//! Adam in one pass over each parameter on burn's CPU backend.
//!
//! burn 0.22's `Adam` composes its update from thirteen tensor operations per parameter (the two
//! moments' scalings and sums, the square, the square root, the division, the learning rate),
//! each a pass over the parameter's values with a buffer of its own: 8 ms of each MDN-VO
//! `camera` training step (1.6 M parameters, 9 % of the step) on this project's 2-core machine.
//! [`FusedAdam`] computes the same update, operation by operation in the same order and in f32,
//! in one pass on rayon's pool where the parameter lives on `flex`; elsewhere (a GPU, LibTorch)
//! it hands the step to burn's `Adam`. Its state is burn's [`AdamState`], so its checkpoints are
//! burn's Adam's and either loads the other's (`tests/adam.rs`).

use crate::reference::floats;
use burn::optim::{
    Adam, AdamConfig, AdamState, AdaptiveMomentumState, LearningRate, ModuleOptimizer, Optimizer,
};
use burn::tensor::{DType, Device, Tensor, TensorData};
use rayon::prelude::*;

/// Values per task of the fused update.
const CHUNK: usize = 16 * 1024;

/// One task's values: the parameters, the gradient, the two moments.
type Chunks<'a> = (((&'a mut [f32], &'a [f32]), &'a mut [f32]), &'a mut [f32]);

/// Adam (no weight decay, no AMSGrad) with burn's arithmetic, fused on `flex`.
#[derive(Clone)]
pub struct FusedAdam {
    beta_1: f32,
    beta_2: f32,
    epsilon: f32,
    burn: Adam,
}

impl FusedAdam {
    /// Adam with these moments' decay rates and epsilon (burn's defaults: 0.9, 0.999, 1e-5).
    pub fn new(beta_1: f32, beta_2: f32, epsilon: f32) -> FusedAdam {
        FusedAdam {
            beta_1,
            beta_2,
            epsilon,
            burn: AdamConfig::new()
                .with_beta_1(beta_1)
                .with_beta_2(beta_2)
                .with_epsilon(epsilon)
                .build(),
        }
    }

    /// The optimizer of a whole module (as `AdamConfig::init`).
    pub fn init(self) -> ModuleOptimizer {
        ModuleOptimizer::from(self)
    }

    /// Whether the update of an f32 parameter on `device` runs fused. burn hands an optimizer
    /// a parameter without its autodiff wrapper (`Tensor::inner`), so a model trained on
    /// `Device::flex().autodiff()` has its parameters on `Device::flex()`.
    pub fn fuses(device: &Device) -> bool {
        *device == Device::flex()
    }

    /// burn's `AdaptiveMomentum::transform` and `Adam::step` on the values, in their order of
    /// operations. On the first step burn sets the moments to `(1 − β) g` and `(1 − β) g²`:
    /// the same floats as the update from zero moments (`0 · β + x = x` exactly).
    fn update(
        &self,
        lr: LearningRate,
        time: usize,
        p: &mut [f32],
        g: &[f32],
        m: &mut [f32],
        v: &mut [f32],
    ) {
        let (b1, b2) = (self.beta_1, self.beta_2);
        let (f1, f2) = (1.0 - b1, 1.0 - b2);
        let t = time as i32;
        let bias_correction2_sqrt = (1.0 - b2.powi(t)).sqrt();
        let combined = bias_correction2_sqrt / (1.0 - b1.powi(t));
        let eps = self.epsilon * bias_correction2_sqrt;
        let lr = lr as f32;
        let run = |(((p, g), m), v): Chunks<'_>| {
            for (((p, g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                let g = *g;
                *m = *m * b1 + g * f1;
                *v = *v * b2 + (g * g) * f2;
                let u = (*m * combined) / (v.sqrt() + eps);
                *p -= u * lr;
            }
        };
        if p.len() <= CHUNK {
            run((((p, g), m), v));
        } else {
            p.par_chunks_mut(CHUNK)
                .zip(g.par_chunks(CHUNK))
                .zip(m.par_chunks_mut(CHUNK))
                .zip(v.par_chunks_mut(CHUNK))
                .for_each(run);
        }
    }
}

impl std::fmt::Debug for FusedAdam {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FusedAdam")
            .field("beta_1", &self.beta_1)
            .field("beta_2", &self.beta_2)
            .field("epsilon", &self.epsilon)
            .finish()
    }
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let device = tensor.device();
        let host = FusedAdam::fuses(&device)
            && tensor.dtype() == DType::F32
            && grad.dtype() == DType::F32
            && state.as_ref().is_none_or(|s| {
                s.momentum.max_moment_2.is_none()
                    && s.momentum.moment_1.dtype() == DType::F32
                    && s.momentum.moment_2.dtype() == DType::F32
            });
        if !host {
            return self.burn.step(lr, tensor, grad, state);
        }
        let shape = tensor.shape();
        let read = |t: Tensor<D>| floats(t).expect("an f32 tensor on the CPU");
        let mut p = read(tensor);
        let g = read(grad);
        let (time, mut m, mut v) = match state {
            Some(s) => (
                s.momentum.time + 1,
                read(s.momentum.moment_1),
                read(s.momentum.moment_2),
            ),
            None => (1, vec![0.0f32; p.len()], vec![0.0f32; p.len()]),
        };
        self.update(lr, time, &mut p, &g, &mut m, &mut v);
        let tensor = |values: Vec<f32>| {
            Tensor::<D>::from_data(TensorData::new(values, shape.clone()), &device)
        };
        let momentum = AdaptiveMomentumState::new(time, tensor(m), tensor(v));
        (tensor(p), Some(AdamState::new(momentum)))
    }

    fn to_device<const D: usize>(state: Self::State<D>, device: &Device) -> Self::State<D> {
        <Adam as Optimizer>::to_device(state, device)
    }
}
