//! Network weights as safetensors bytes: what travels on `weights/<kind>` and what a
//! checkpoint holds.
//!
//! Every variable of a [`VarStore`] (trainable or not: normalizer statistics and the
//! learnable log-std bounds are variables too) is written as an f32 tensor under its
//! VarStore name (`gru.weight_ih_l0`, `obs_head.out.bias`, ...), names sorted. Loading
//! is strict: the file must hold exactly the store's variables with the same shapes, so
//! a network rebuilt from a different architecture JSON fails loudly instead of running
//! with half its weights at their initial values.
//!
//! [`tensors_to_safetensors`] and [`safetensors_to_tensors`] do the same for any list of
//! named tensors (the learner uses them for the optimizer's moment estimates).

use std::collections::BTreeSet;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

/// What can go wrong between a [`VarStore`] and safetensors bytes.
#[derive(Debug, thiserror::Error)]
pub(crate) enum WeightsError {
    /// The bytes are not a safetensors file.
    #[error("the weights are not valid safetensors ({len} bytes): {source}")]
    Format {
        /// Size of the buffer.
        len: usize,
        /// The parser's complaint.
        source: safetensors::SafeTensorError,
    },
    /// A variable of the network has no tensor in the file.
    #[error("the weights have no tensor `{name}` (the network expects shape {expected:?}); the file holds {present:?}: was it saved from another architecture?")]
    Missing {
        /// Variable name.
        name: String,
        /// Shape the network expects.
        expected: Vec<i64>,
        /// Names in the file.
        present: Vec<String>,
    },
    /// A tensor has another shape than the variable.
    #[error("tensor `{name}` has shape {found:?} in the weights but the network expects {expected:?}: the architecture JSON and the weights disagree")]
    Shape {
        /// Variable name.
        name: String,
        /// Shape the network expects.
        expected: Vec<i64>,
        /// Shape in the file.
        found: Vec<usize>,
    },
    /// A tensor is not f32.
    #[error("tensor `{name}` is {found:?} in the weights; rwm stores f32 only")]
    Dtype {
        /// Tensor name.
        name: String,
        /// Its dtype.
        found: Dtype,
    },
    /// The file holds tensors the network does not have.
    #[error("the weights hold tensors the network does not have: {names:?} (saved from another architecture?)")]
    Unexpected {
        /// Names in the file but not in the network.
        names: Vec<String>,
    },
    /// libtorch failed while copying.
    #[error("libtorch failed on tensor `{name}`: {source}")]
    Torch {
        /// Tensor name.
        name: String,
        /// The error.
        source: tch::TchError,
    },
}

/// All variables of `vs` as safetensors bytes (f32, names sorted).
pub fn to_safetensors(vs: &VarStore) -> anyhow::Result<Vec<u8>> {
    let named: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    tensors_to_safetensors(&named)
}

/// Copies the tensors of `bytes` into the variables of `vs`, by name. Fails, naming the
/// tensor and both shapes, when the file does not hold exactly the store's variables.
pub fn load_safetensors(vs: &mut VarStore, bytes: &[u8]) -> anyhow::Result<()> {
    let file = SafeTensors::deserialize(bytes).map_err(|source| WeightsError::Format { len: bytes.len(), source })?;
    let variables = vs.variables();
    let in_file: BTreeSet<String> = file.names().into_iter().map(str::to_string).collect();
    let unexpected: Vec<String> = in_file.iter().filter(|n| !variables.contains_key(*n)).cloned().collect();
    if !unexpected.is_empty() {
        return Err(WeightsError::Unexpected { names: unexpected }.into());
    }
    // Check everything before touching any variable, so a failed load leaves `vs` as it was.
    let mut sources = Vec::with_capacity(variables.len());
    for (name, var) in &variables {
        let view = file.tensor(name).map_err(|_| WeightsError::Missing {
            name: name.clone(),
            expected: var.size(),
            present: in_file.iter().cloned().collect(),
        })?;
        let source = view_to_tensor(name, &view)?;
        if source.size() != var.size() {
            return Err(
                WeightsError::Shape { name: name.clone(), expected: var.size(), found: view.shape().to_vec() }.into()
            );
        }
        sources.push((name, var, source));
    }
    tch::no_grad(|| {
        for (name, var, source) in sources {
            let mut var = var.shallow_clone();
            var.f_copy_(&source).map_err(|source| WeightsError::Torch { name: name.clone(), source })?;
        }
        Ok::<(), WeightsError>(())
    })?;
    Ok(())
}

/// Named tensors as safetensors bytes (converted to f32 on the CPU; names sorted).
pub fn tensors_to_safetensors(named: &[(String, Tensor)]) -> anyhow::Result<Vec<u8>> {
    let mut encoded: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::with_capacity(named.len());
    for (name, tensor) in named {
        let torch = |source| WeightsError::Torch { name: name.clone(), source };
        let flat = tensor
            .f_detach()
            .and_then(|t| t.f_to_device(Device::Cpu))
            .and_then(|t| t.f_to_kind(Kind::Float))
            .and_then(|t| t.f_contiguous())
            .and_then(|t| t.f_reshape([-1]))
            .map_err(torch)?;
        let values = Vec::<f32>::try_from(&flat).map_err(torch)?;
        let shape = tensor.size().iter().map(|&d| d as usize).collect();
        encoded.push((name.clone(), shape, values.iter().flat_map(|v| v.to_le_bytes()).collect()));
    }
    encoded.sort_by(|a, b| a.0.cmp(&b.0));
    let mut views = Vec::with_capacity(encoded.len());
    for (name, shape, data) in &encoded {
        let view = TensorView::new(Dtype::F32, shape.clone(), data)
            .map_err(|source| WeightsError::Format { len: data.len(), source })?;
        views.push((name.as_str(), view));
    }
    Ok(safetensors::serialize(views, None).map_err(|source| WeightsError::Format { len: 0, source })?)
}

/// The tensors of safetensors bytes (f32, on the CPU), names sorted.
pub fn safetensors_to_tensors(bytes: &[u8]) -> anyhow::Result<Vec<(String, Tensor)>> {
    let file = SafeTensors::deserialize(bytes).map_err(|source| WeightsError::Format { len: bytes.len(), source })?;
    let mut out: Vec<(String, Tensor)> = Vec::new();
    for (name, view) in file.tensors() {
        let tensor = view_to_tensor(&name, &view)?;
        out.push((name, tensor));
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(out)
}

/// One f32 safetensors view as a CPU tensor.
fn view_to_tensor(name: &str, view: &TensorView<'_>) -> Result<Tensor, WeightsError> {
    if view.dtype() != Dtype::F32 {
        return Err(WeightsError::Dtype { name: name.to_string(), found: view.dtype() });
    }
    let values: Vec<f32> = view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    let shape: Vec<i64> = view.shape().iter().map(|&d| d as i64).collect();
    Tensor::from_slice(&values)
        .f_reshape(&shape)
        .map_err(|source| WeightsError::Torch { name: name.to_string(), source })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use tch::nn;

    fn store(hidden: i64) -> VarStore {
        let vs = VarStore::new(Device::Cpu);
        let root = vs.root();
        let _ = nn::linear(&root / "layer", 3, hidden, Default::default());
        let stats = root.zeros_no_train("obs_mean", &[3]);
        tch::no_grad(|| {
            let _ = stats.shallow_clone().fill_(0.0);
        });
        vs
    }

    #[test]
    fn round_trip_copies_every_variable_including_buffers() {
        let a = store(4);
        tch::no_grad(|| {
            let mut mean = a.variables()["obs_mean"].shallow_clone();
            mean.copy_(&Tensor::from_slice(&[1.0f32, 2.0, 3.0]));
        });
        let bytes = to_safetensors(&a).unwrap();
        let mut b = store(4);
        load_safetensors(&mut b, &bytes).unwrap();
        let (va, vb) = (a.variables(), b.variables());
        assert_eq!(va.len(), 3);
        for (name, t) in &va {
            assert!(t.allclose(&vb[name], 0.0, 0.0, false), "{name} differs");
        }
        assert!(!vb["obs_mean"].requires_grad());
        assert_eq!(Vec::<f32>::try_from(&vb["obs_mean"]).unwrap(), vec![1.0, 2.0, 3.0]);
        assert_eq!(to_safetensors(&b).unwrap(), bytes, "encoding is deterministic");
    }

    #[test]
    fn mismatched_shape_names_the_tensor_and_both_shapes() {
        let bytes = to_safetensors(&store(4)).unwrap();
        let mut other = store(5);
        let err = load_safetensors(&mut other, &bytes).unwrap_err().to_string();
        assert!(err.contains("layer.weight") || err.contains("layer.bias"), "{err}");
        assert!(err.contains("[5") && err.contains("[4"), "{err}");
    }

    #[test]
    fn missing_and_unexpected_tensors_are_errors() {
        let bytes = to_safetensors(&store(4)).unwrap();
        let mut bigger = store(4);
        let _ = bigger.root().zeros_no_train("act_mean", &[2]);
        let err = load_safetensors(&mut bigger, &bytes).unwrap_err().to_string();
        assert!(err.contains("act_mean") && err.contains("[2]"), "{err}");
        let mut smaller = VarStore::new(Device::Cpu);
        let _ = nn::linear(smaller.root() / "layer", 3, 4, Default::default());
        let err = load_safetensors(&mut smaller, &bytes).unwrap_err().to_string();
        assert!(err.contains("obs_mean"), "{err}");
        assert!(load_safetensors(&mut smaller, b"not safetensors").is_err());
    }

    #[test]
    fn named_tensors_round_trip() {
        let named = vec![("m/w".to_string(), Tensor::from_slice(&[1.0f32, -2.0]).reshape([1, 2]))];
        let back = safetensors_to_tensors(&tensors_to_safetensors(&named).unwrap()).unwrap();
        assert_eq!(back[0].0, "m/w");
        assert_eq!(back[0].1.size(), vec![1, 2]);
        assert!(back[0].1.allclose(&named[0].1, 0.0, 0.0, false));
    }
}
