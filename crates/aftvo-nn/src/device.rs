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
        }
    }
}
