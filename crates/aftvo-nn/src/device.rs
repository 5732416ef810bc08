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
    /// burn's `ndarray` CPU backend (the `ndarray` feature; deprecated by burn 0.22 in favour of
    /// `flex`): a second CPU device, for training on several devices without a GPU.
    NdArray,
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
            #[cfg(feature = "ndarray")]
            #[allow(deprecated)]
            DeviceKind::NdArray => Ok(Device::ndarray()),
            #[cfg(not(feature = "ndarray"))]
            DeviceKind::NdArray => Err(NnError::Device(
                "this aftvo was built without burn's ndarray backend; rebuild with `cargo build --release --features ndarray`"
                    .into(),
            )),
        }
    }
}

/// The devices of a comma-separated list (`aftvo train aft --devices`): `cpu` (flex),
/// `torch`, `ndarray`, `cuda` (the first GPU) or `cuda:N`. The first is the main device.
/// A device named twice is refused: it would hold two replicas of the same parameters, which
/// is what `train.micro_batches` does on one device.
pub fn parse_devices(list: &str) -> Result<Vec<Device>> {
    let mut out: Vec<Device> = Vec::new();
    for raw in list.split(',') {
        let name = raw.trim().to_ascii_lowercase();
        let device = match name.as_str() {
            "cpu" | "flex" => DeviceKind::Cpu.device()?,
            "torch" => DeviceKind::Torch.device()?,
            "ndarray" => DeviceKind::NdArray.device()?,
            "cuda" => DeviceKind::Cuda.device()?,
            other => match other.strip_prefix("cuda:").map(str::parse::<usize>) {
                Some(Ok(index)) => cuda(index)?,
                _ => {
                    return Err(NnError::Device(format!(
                        "unknown device `{}` in --devices `{list}`: expected a comma-separated list of cpu, torch, ndarray, cuda or cuda:N (e.g. cuda:0,cuda:1)",
                        raw.trim()
                    )));
                }
            },
        };
        if out.contains(&device) {
            return Err(NnError::Device(format!(
                "--devices `{list}` names the device of `{}` twice: one device holds one replica (for parallel micro-batches on one device set train.micro_batches)",
                raw.trim()
            )));
        }
        out.push(device);
    }
    Ok(out)
}

#[cfg(feature = "cuda")]
fn cuda(index: usize) -> Result<Device> {
    Ok(Device::cuda(index))
}

#[cfg(not(feature = "cuda"))]
fn cuda(_index: usize) -> Result<Device> {
    DeviceKind::Cuda.device()
}
