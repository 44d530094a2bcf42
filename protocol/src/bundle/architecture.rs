//! The generator's sizes and windowing, and the tensors (names, shapes, MADE masks) they imply.

use serde::{Deserialize, Serialize};

/// Sizes of the Sparse MAF-AAE generator (see `docs/model-spec.md`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Architecture {
    /// LSTM hidden size `H` (the spec: 2N = 24).
    pub hidden_size: u32,
    /// Latent size `L` (the spec: 2N = 24).
    pub latent_size: u32,
    /// Number of MADE flows (the spec: 4).
    pub flows: u32,
    /// LSTM layers in the encoder and in the decoder (the spec: 2).
    pub lstm_layers: u32,
}

impl Architecture {
    /// The published architecture for `n_channels` inputs.
    pub fn sparse_maf_aae(n_channels: usize) -> Self {
        let width = 2 * n_channels as u32;
        Architecture {
            hidden_size: width,
            latent_size: width,
            flows: 4,
            lstm_layers: 2,
        }
    }
}

/// How windows are cut from the stream.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WindowSpec {
    /// Window length `T_W` in frames.
    pub length: u32,
    /// Stride `T_S` in frames.
    pub stride: u32,
    /// Frame rate the model expects, in Hz (after downsampling).
    pub rate_hz: f32,
}

/// Which triangle of a square MAF weight may be non-zero, in PyTorch `(out, in)` layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MadeMask {
    /// `w[o][i]` non-zero only where `o < i` (the MADE's first map, "encoder").
    StrictlyUpper,
    /// `w[o][i]` non-zero only where `o <= i` (the MADE's second map, "decoder").
    Upper,
}

impl MadeMask {
    /// Whether entry `(out, inp)` may be non-zero.
    pub fn allows(self, out: usize, inp: usize) -> bool {
        match self {
            MadeMask::StrictlyUpper => out < inp,
            MadeMask::Upper => out <= inp,
        }
    }
}

/// One tensor a generator must have.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorSpec {
    /// state_dict name.
    pub name: String,
    /// Shape in PyTorch layout.
    pub shape: Vec<usize>,
    /// The MADE mask, for MAF weights.
    pub mask: Option<MadeMask>,
}

/// The tensors of the Sparse MAF-AAE generator, with the original PyTorch module's state_dict
/// names and shapes, for `n_channels` reconstructed channels, `n_context` context channels and
/// windows of `window_len` steps. Context enters both LSTMs' first layer: the encoder reads
/// `[x_t, c_t]` (`N + C` inputs), the decoder `[z_t, c_t]` (`L + C`); with `n_context = 0` the
/// shapes are the original's exactly.
pub fn expected_tensors(
    architecture: &Architecture,
    n_channels: usize,
    n_context: usize,
    window_len: usize,
) -> Vec<TensorSpec> {
    let h = architecture.hidden_size as usize;
    let l = architecture.latent_size as usize;
    let spec = |name: String, shape: Vec<usize>| TensorSpec {
        name,
        shape,
        mask: None,
    };
    let mut out = Vec::new();
    let mut lstm = |prefix: &str, input: usize| {
        for layer in 0..architecture.lstm_layers as usize {
            let in_size = if layer == 0 { input } else { h };
            out.push(spec(
                format!("{prefix}.weight_ih_l{layer}"),
                vec![4 * h, in_size],
            ));
            out.push(spec(format!("{prefix}.weight_hh_l{layer}"), vec![4 * h, h]));
            out.push(spec(format!("{prefix}.bias_ih_l{layer}"), vec![4 * h]));
            out.push(spec(format!("{prefix}.bias_hh_l{layer}"), vec![4 * h]));
        }
    };
    lstm("encoder.lstm", n_channels + n_context);
    lstm("decoder.lstm", l + n_context);
    for head in ["mean", "log_var"] {
        out.push(spec(format!("encoder.{head}.weight"), vec![l, h]));
        out.push(spec(format!("encoder.{head}.bias"), vec![l]));
    }
    for flow in 0..architecture.flows as usize {
        for (part, mask) in [
            ("encoder", MadeMask::StrictlyUpper),
            ("decoder", MadeMask::Upper),
        ] {
            out.push(TensorSpec {
                name: format!("encoder.maf.made_layers.{flow}.{part}.weight"),
                shape: vec![window_len, window_len],
                mask: Some(mask),
            });
        }
    }
    out.push(spec(
        "decoder.reconstruction.weight".into(),
        vec![n_channels, h],
    ));
    out.push(spec("decoder.reconstruction.bias".into(), vec![n_channels]));
    out.sort_by(|a, b| a.name.cmp(&b.name));
    out
}
