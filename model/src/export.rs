//! The generator to and from the protocol's weights, under the original PyTorch state_dict
//! names (`docs/model-spec.md`, "Tensor names"), and the bundle manifest around them.

use burn::module::Param;
use burn::prelude::*;
use burn::tensor::TensorData;
use sentinel_protocol::bundle::{Architecture, BundleError, MadeMask, Weights};

use crate::model::{Decoder, Dense, Encoder, Generator, Lstm, LstmLayer, Made, Maf};

/// Why weights could not become a generator.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    /// A tensor is missing, misshapen, non-finite or violates its mask.
    #[error("weights do not match the architecture: {0}")]
    Weights(#[from] BundleError),
    /// The manifest's rate is not one Sentinel trains or scores at.
    #[error("the manifest's rate: {0}")]
    Rate(#[from] sentinel_protocol::RateError),
    /// The window length is not what the weights were built for.
    #[error("the MAF weights are {found} x {found} but the window is {expected} steps")]
    Window {
        /// From the manifest.
        expected: usize,
        /// From the weights.
        found: usize,
    },
}

/// The architecture of a generator.
pub fn architecture(generator: &Generator) -> Architecture {
    Architecture {
        hidden_size: generator.decoder.lstm.layers[0].hidden() as u32,
        latent_size: generator.encoder.mean.weight.val().dims()[0] as u32,
        flows: generator.encoder.maf.made_layers.len() as u32,
        lstm_layers: generator.encoder.lstm.layers.len() as u32,
    }
}

/// Exports the generator's tensors under their PyTorch names, MADE masks applied.
pub fn to_weights(generator: &Generator) -> Weights {
    let mut out = Named::new();
    lstm_tensors(&mut out, "encoder.lstm", &generator.encoder.lstm);
    lstm_tensors(&mut out, "decoder.lstm", &generator.decoder.lstm);
    dense_tensors(&mut out, "encoder.mean", &generator.encoder.mean);
    dense_tensors(&mut out, "encoder.log_var", &generator.encoder.log_var);
    dense_tensors(
        &mut out,
        "decoder.reconstruction",
        &generator.decoder.reconstruction,
    );
    for (k, made) in generator.encoder.maf.made_layers.iter().enumerate() {
        let prefix = format!("encoder.maf.made_layers.{k}");
        out.push(format!("{prefix}.encoder.weight"), made.masked_encoder());
        out.push(format!("{prefix}.decoder.weight"), made.masked_decoder());
    }
    out.0
}

/// Weights being collected from tensors.
struct Named(Weights);

impl Named {
    fn new() -> Self {
        Self(Weights::new())
    }

    fn push<const D: usize>(&mut self, name: String, tensor: Tensor<D>) {
        let shape = tensor.dims().to_vec();
        // The shape comes from the tensor itself, so insert cannot disagree with the data.
        if let Err(e) = self.0.insert(name, shape, host(tensor)) {
            unreachable!("a tensor's data matches its own shape: {e}");
        }
    }
}

/// Builds a generator from checked weights; the MADE masks are applied on the way in, so a
/// PyTorch state_dict of unmasked parameters loads correctly.
pub fn from_weights(
    weights: &Weights,
    architecture: &Architecture,
    channels: usize,
    context: usize,
    window: usize,
    device: &Device,
) -> Result<Generator, ImportError> {
    let mut masked = weights.clone();
    for k in 0..architecture.flows as usize {
        for (part, mask) in [
            ("encoder", MadeMask::StrictlyUpper),
            ("decoder", MadeMask::Upper),
        ] {
            let name = format!("encoder.maf.made_layers.{k}.{part}.weight");
            if let Some(t) = masked.get_mut(&name) {
                if t.shape.len() == 2 && t.shape[0] != window {
                    return Err(ImportError::Window {
                        expected: window,
                        found: t.shape[0],
                    });
                }
                let n = t.shape.last().copied().unwrap_or(0);
                for (i, v) in t.data.iter_mut().enumerate() {
                    if !mask.allows(i / n.max(1), i % n.max(1)) {
                        *v = 0.0;
                    }
                }
            }
        }
    }
    masked.check(architecture, channels, context, window)?;
    let get = |name: &str| -> Result<&sentinel_protocol::bundle::Tensor, ImportError> {
        masked
            .get(name)
            .ok_or_else(|| ImportError::Weights(BundleError::MissingTensor { name: name.into() }))
    };
    let p2 = |name: &str| -> Result<Param<Tensor<2>>, ImportError> {
        let t = get(name)?;
        Ok(Param::from_tensor(Tensor::from_data(
            TensorData::new(t.data.clone(), [t.shape[0], t.shape[1]]),
            device,
        )))
    };
    let p1 = |name: &str| -> Result<Param<Tensor<1>>, ImportError> {
        let t = get(name)?;
        Ok(Param::from_tensor(Tensor::from_data(
            TensorData::new(t.data.clone(), [t.shape[0]]),
            device,
        )))
    };
    let lstm = |prefix: &str| -> Result<Lstm, ImportError> {
        let layers = (0..architecture.lstm_layers as usize)
            .map(|l| {
                Ok(LstmLayer {
                    weight_ih: p2(&format!("{prefix}.weight_ih_l{l}"))?,
                    weight_hh: p2(&format!("{prefix}.weight_hh_l{l}"))?,
                    bias_ih: p1(&format!("{prefix}.bias_ih_l{l}"))?,
                    bias_hh: p1(&format!("{prefix}.bias_hh_l{l}"))?,
                })
            })
            .collect::<Result<_, ImportError>>()?;
        Ok(Lstm { layers })
    };
    let dense = |prefix: &str, bias: bool| -> Result<Dense, ImportError> {
        Ok(Dense {
            weight: p2(&format!("{prefix}.weight"))?,
            bias: if bias {
                Some(p1(&format!("{prefix}.bias"))?)
            } else {
                None
            },
        })
    };
    let made_layers = (0..architecture.flows as usize)
        .map(|k| {
            let prefix = format!("encoder.maf.made_layers.{k}");
            Ok(Made {
                encoder: dense(&format!("{prefix}.encoder"), false)?,
                decoder: dense(&format!("{prefix}.decoder"), false)?,
            })
        })
        .collect::<Result<_, ImportError>>()?;
    Ok(Generator {
        encoder: Encoder {
            lstm: lstm("encoder.lstm")?,
            mean: dense("encoder.mean", true)?,
            log_var: dense("encoder.log_var", true)?,
            maf: Maf { made_layers },
        },
        decoder: Decoder {
            lstm: lstm("decoder.lstm")?,
            reconstruction: dense("decoder.reconstruction", true)?,
        },
    })
}

fn lstm_tensors(out: &mut Named, prefix: &str, lstm: &Lstm) {
    for (l, layer) in lstm.layers.iter().enumerate() {
        out.push(format!("{prefix}.weight_ih_l{l}"), layer.weight_ih.val());
        out.push(format!("{prefix}.weight_hh_l{l}"), layer.weight_hh.val());
        out.push(format!("{prefix}.bias_ih_l{l}"), layer.bias_ih.val());
        out.push(format!("{prefix}.bias_hh_l{l}"), layer.bias_hh.val());
    }
}

fn dense_tensors(out: &mut Named, prefix: &str, dense: &Dense) {
    out.push(format!("{prefix}.weight"), dense.weight.val());
    if let Some(b) = &dense.bias {
        out.push(format!("{prefix}.bias"), b.val());
    }
}

/// Reads a tensor back to the host.
pub fn host<const D: usize>(tensor: Tensor<D>) -> Vec<f32> {
    match tensor.into_data().try_to_vec::<f32>() {
        Ok(v) => v,
        Err(e) => unreachable!("a float tensor reads back as f32: {e:?}"),
    }
}

/// A state_dict saved by the original PyTorch code (`safetensors.torch.save_file(
/// generator.state_dict(), ...)`), reduced to the generator's tensors.
#[derive(Debug, Clone)]
pub struct TorchStateDict {
    /// The generator's tensors (unmasked as PyTorch stores them; [`from_weights`] masks them).
    pub weights: Weights,
    /// The window length read off the MAF weights.
    pub window: usize,
    /// Names in the file that are not generator parameters (mask buffers, discriminator, ...).
    pub ignored: Vec<String>,
}

/// Reads a PyTorch generator state_dict (torque-only, as the original trains) in safetensors
/// form, checking that every tensor the
/// architecture needs is there as f32.
pub fn read_torch_state_dict(
    bytes: &[u8],
    architecture: &Architecture,
    channels: usize,
) -> Result<TorchStateDict, ImportError> {
    use safetensors::SafeTensors;
    let file = SafeTensors::deserialize(bytes).map_err(|e| BundleError::Malformed {
        detail: format!("not a safetensors file: {e}"),
    })?;
    let probe = "encoder.maf.made_layers.0.encoder.weight";
    let window = if architecture.flows == 0 {
        0
    } else {
        file.tensor(probe)
            .map_err(|_| BundleError::MissingTensor { name: probe.into() })?
            .shape()
            .first()
            .copied()
            .unwrap_or(0)
    };
    let wanted: std::collections::BTreeSet<String> =
        sentinel_protocol::bundle::expected_tensors(architecture, channels, 0, window)
            .into_iter()
            .map(|s| s.name)
            .collect();
    let (weights, ignored) =
        Weights::from_safetensors_selected(bytes, |name| wanted.contains(name))?;
    Ok(TorchStateDict {
        weights,
        window,
        ignored,
    })
}
