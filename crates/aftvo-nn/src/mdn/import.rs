//! A PyTorch FlowNetS checkpoint into MDN-VO's encoder (`aftvo train mdn --init flownets.pth`).
//!
//! The layout of the FlowNetS implementations people have weights for (ClementPinard's
//! FlowNetPytorch, `flownets_EPE1.951.pth.tar` and its BN variant): a dict whose `state_dict`
//! holds `convX.0.weight` / `convX.0.bias` (the convolution) and, with batch norm,
//! `convX.1.{weight,bias,running_mean,running_var}`; the decoder's keys (`deconv*`,
//! `predict_flow*`, `upsampled_flow*`) are ignored. A file that is a bare state dict (no
//! `state_dict` key) is read as well. Every encoder tensor must be there with the encoder's shape
//! (the width multiplier must match the checkpoint's): a missing or mis-shaped key is an error
//! that names it.

use super::model::FlowNetS;
use crate::error::{NnError, Result};
use burn_store::{ModuleSnapshot, PytorchStore};
use std::path::Path;

fn store(path: &Path, top: bool) -> PytorchStore {
    let s = PytorchStore::from_file(path);
    let s = if top {
        s.with_top_level_key("state_dict")
    } else {
        s
    };
    s.with_regex(r"^conv[0-9](_1)?\.")
        .with_key_remapping(r"^(conv[0-9](?:_1)?)\.0\.", "$1.conv.")
        .with_key_remapping(r"^(conv[0-9](?:_1)?)\.1\.", "$1.bn.")
        .allow_partial(true)
}

/// Loads the checkpoint's encoder weights into `encoder`.
pub fn load_flownets(mut encoder: FlowNetS, path: &Path) -> Result<FlowNetS> {
    let err = |message: String| NnError::Store {
        path: path.to_path_buf(),
        message,
    };
    if !path.exists() {
        return Err(err("no such file".into()));
    }
    let mut result = None;
    let mut first_error = None;
    for top in [true, false] {
        let mut s = store(path, top);
        match encoder.load_from(&mut s) {
            Ok(r) if !r.applied.is_empty() => {
                result = Some(r);
                break;
            }
            Ok(_) => {}
            Err(e) => {
                first_error.get_or_insert(format!("{e:?}"));
            }
        }
    }
    let Some(r) = result else {
        return Err(err(format!(
            "no FlowNetS encoder tensor (conv1.0.weight, …) found{}",
            first_error.map(|e| format!(": {e}")).unwrap_or_default()
        )));
    };
    if let Some(e) = r.errors.first() {
        return Err(err(format!("{e:?}")));
    }
    if let Some((key, _)) = r.missing.first() {
        let torch_key = key
            .replacen(".conv.", ".0.", 1)
            .replacen(".bn.", ".1.", 1)
            .replace(".gamma", ".weight")
            .replace(".beta", ".bias");
        return Err(err(format!(
            "missing {torch_key} (the encoder's {key}); {} of the encoder's tensors were found",
            r.applied.len()
        )));
    }
    Ok(encoder)
}
