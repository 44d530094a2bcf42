//! The generator's weights: named f32 tensors in safetensors, checked against the architecture.

use std::collections::BTreeMap;

use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;

use super::{expected_tensors, Architecture, BundleError};

/// A dense f32 tensor, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    /// Dimensions.
    pub shape: Vec<usize>,
    /// `shape.iter().product()` values, row-major.
    pub data: Vec<f32>,
}

/// Named tensors, sorted by name.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Weights(BTreeMap<String, Tensor>);

impl Weights {
    /// No tensors.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds (or replaces) a tensor; `data.len()` must equal the product of `shape`.
    pub fn insert(
        &mut self,
        name: impl Into<String>,
        shape: Vec<usize>,
        data: Vec<f32>,
    ) -> Result<(), BundleError> {
        let name = name.into();
        let expected: usize = shape.iter().product();
        if expected != data.len() {
            return Err(BundleError::WrongShape {
                name,
                expected: shape,
                found: vec![data.len()],
            });
        }
        self.0.insert(name, Tensor { shape, data });
        Ok(())
    }

    /// Removes a tensor.
    pub fn remove(&mut self, name: &str) -> Option<Tensor> {
        self.0.remove(name)
    }

    /// A tensor by name.
    pub fn get(&self, name: &str) -> Option<&Tensor> {
        self.0.get(name)
    }

    /// Mutable access to a tensor by name.
    pub fn get_mut(&mut self, name: &str) -> Option<&mut Tensor> {
        self.0.get_mut(name)
    }

    /// Tensors in name order.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &Tensor)> {
        self.0.iter().map(|(k, v)| (k.as_str(), v))
    }

    /// Number of tensors.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// Whether there are no tensors.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Serializes to safetensors (f32, little-endian), loadable by PyTorch's `safetensors`.
    pub fn to_safetensors(&self) -> Vec<u8> {
        let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = self
            .0
            .iter()
            .map(|(name, t)| {
                let raw = t.data.iter().flat_map(|v| v.to_le_bytes()).collect();
                (name.clone(), t.shape.clone(), raw)
            })
            .collect();
        let views = bytes.iter().map(|(name, shape, raw)| {
            let view = TensorView::new(Dtype::F32, shape.clone(), raw)
                .expect("data length equals the shape's product, checked by Weights::insert");
            (name.as_str(), view)
        });
        safetensors::serialize(views, None)
            .expect("serializing well-formed f32 views into memory cannot fail")
    }

    /// Parses safetensors bytes; every tensor must be f32.
    pub fn from_safetensors(bytes: &[u8]) -> Result<Self, BundleError> {
        Ok(Self::from_safetensors_selected(bytes, |_| true)?.0)
    }

    /// Parses the tensors of safetensors bytes whose names `keep` accepts (they must be f32);
    /// returns them and the sorted names of the others (e.g. a PyTorch state_dict's buffers).
    pub fn from_safetensors_selected(
        bytes: &[u8],
        keep: impl Fn(&str) -> bool,
    ) -> Result<(Self, Vec<String>), BundleError> {
        let file = SafeTensors::deserialize(bytes).map_err(|e| BundleError::Malformed {
            detail: format!("weights are not valid safetensors: {e}"),
        })?;
        let mut weights = Weights::new();
        let mut skipped = Vec::new();
        for (name, view) in file.iter() {
            if !keep(name) {
                skipped.push(name.to_owned());
                continue;
            }
            if view.dtype() != Dtype::F32 {
                return Err(BundleError::WrongDtype {
                    name: name.to_owned(),
                    found: format!("{:?}", view.dtype()),
                });
            }
            let data = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            weights.insert(name, view.shape().to_vec(), data)?;
        }
        skipped.sort();
        Ok((weights, skipped))
    }

    /// Checks the tensors against the architecture: names, shapes, finiteness and MADE masks.
    pub fn check(
        &self,
        architecture: &Architecture,
        n_channels: usize,
        n_context: usize,
        window_len: usize,
    ) -> Result<(), BundleError> {
        let specs = expected_tensors(architecture, n_channels, n_context, window_len);
        for spec in &specs {
            let tensor = self
                .get(&spec.name)
                .ok_or_else(|| BundleError::MissingTensor {
                    name: spec.name.clone(),
                })?;
            if tensor.shape != spec.shape {
                return Err(BundleError::WrongShape {
                    name: spec.name.clone(),
                    expected: spec.shape.clone(),
                    found: tensor.shape.clone(),
                });
            }
            if let Some(index) = tensor.data.iter().position(|v| !v.is_finite()) {
                return Err(BundleError::NonFinite {
                    name: spec.name.clone(),
                    index,
                });
            }
            if let Some(mask) = spec.mask {
                let cols = spec.shape[1];
                if let Some(pos) = tensor
                    .data
                    .iter()
                    .enumerate()
                    .position(|(k, v)| *v != 0.0 && !mask.allows(k / cols, k % cols))
                {
                    return Err(BundleError::MaskViolation {
                        name: spec.name.clone(),
                        row: pos / cols,
                        col: pos % cols,
                    });
                }
            }
        }
        if let Some((name, _)) = self.iter().find(|(name, _)| {
            specs
                .binary_search_by(|s| s.name.as_str().cmp(name))
                .is_err()
        }) {
            return Err(BundleError::UnexpectedTensor {
                name: name.to_owned(),
            });
        }
        Ok(())
    }
}
