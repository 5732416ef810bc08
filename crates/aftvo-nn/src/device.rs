//! Where the model runs: the one place outside the model code that names burn's backends.

use crate::error::{NnError, Result};
pub use burn::tensor::Device;

/// A backend choice.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Default)]
pub enum DeviceKind {
    /// burn's pure-Rust CPU backend (flex), all cores.
    #[default]
    Cpu,
    /// An NVIDIA GPU (the `cuda` feature).
    Cuda,
    /// LibTorch on the CPU through burn's `tch` backend (the `tch` feature): PyTorch's own
    /// kernels, from an installed PyTorch (`LIBTORCH_USE_PYTORCH=1` at build time).
    Torch,
}

impl DeviceKind {
    /// The burn device, or why this build cannot use it.
    pub fn device(self) -> Result<Device> {
        match self {
            DeviceKind::Cpu => Ok(Device::flex()),
            #[cfg(feature = "cuda")]
            DeviceKind::Cuda => Ok(Device::cuda(0)),
            #[cfg(not(feature = "cuda"))]
            DeviceKind::Cuda => Err(NnError::Device(
                "this aftvo was built without CUDA; rebuild with `cargo build --release --features cuda`"
                    .into(),
            )),
            #[cfg(feature = "tch")]
            DeviceKind::Torch => Ok(Device::libtorch()),
            #[cfg(not(feature = "tch"))]
            DeviceKind::Torch => Err(NnError::Device(
                "this aftvo was built without LibTorch; rebuild with `LIBTORCH_USE_PYTORCH=1 cargo build --release --features tch` in a Python environment with PyTorch 2.9.0 (docs/performance.md)"
                    .into(),
            )),
        }
    }
}
