//! Weights laid out once, at load time, for the hot loops: every matrix transposed to
//! `(in, out)` so the inner loops run over contiguous outputs and vectorize, LSTM biases summed,
//! MAF matrices kept dense but only their allowed triangle is ever read.

use sentinel_protocol::bundle::MadeMask;
use sentinel_protocol::{Architecture, Tensor, VerifiedBundle, Weights};

/// Why a verified bundle cannot be run by this scorer.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ScorerError {
    /// A tensor is missing (cannot happen for a verified bundle; kept for hand-built weights).
    #[error("tensor {0} is missing")]
    MissingTensor(String),
    /// A window of the wrong shape was passed.
    #[error(
        "window has {found} values, expected {expected} ({steps} steps x {channels} channels)"
    )]
    WindowShape {
        /// Values passed.
        found: usize,
        /// Values expected.
        expected: usize,
        /// Window length.
        steps: usize,
        /// Channels.
        channels: usize,
    },
}

/// An LSTM layer, PyTorch semantics (gates i, f, g, o).
#[derive(Debug, Clone)]
pub struct LstmLayer {
    /// Input size.
    pub input: usize,
    /// Hidden size.
    pub hidden: usize,
    /// `W_ih^T`, `(input, 4H)` row-major.
    pub w_ih_t: Vec<f32>,
    /// `W_hh^T`, `(H, 4H)` row-major.
    pub w_hh_t: Vec<f32>,
    /// `b_ih + b_hh`, `4H`.
    pub bias: Vec<f32>,
}

/// A linear map `y = W x + b`.
#[derive(Debug, Clone)]
pub struct Linear {
    /// Input size.
    pub input: usize,
    /// Output size.
    pub output: usize,
    /// `W^T`, `(input, output)` row-major.
    pub w_t: Vec<f32>,
    /// Bias, `output`.
    pub bias: Vec<f32>,
}

/// One MADE flow over the time axis: two `T x T` maps in PyTorch `(out, in)` layout.
#[derive(Debug, Clone)]
pub struct MadeFlow {
    /// First map, non-zero only where `out < in`.
    pub e: Vec<f32>,
    /// Second map, non-zero only where `out <= in`.
    pub d: Vec<f32>,
}

/// The generator, ready to run.
#[derive(Debug, Clone)]
pub struct Generator {
    /// Window length `T`.
    pub steps: usize,
    /// Input channels `N`.
    pub channels: usize,
    /// Hidden size `H`.
    pub hidden: usize,
    /// Latent size `L`.
    pub latent: usize,
    /// Encoder LSTM layers.
    pub encoder: Vec<LstmLayer>,
    /// The mean head (the log-variance head is not needed: scoring is deterministic, eps = 0).
    pub mean: Linear,
    /// MAF flows in order.
    pub flows: Vec<MadeFlow>,
    /// Decoder LSTM layers.
    pub decoder: Vec<LstmLayer>,
    /// Output layer `H -> N`.
    pub reconstruction: Linear,
}

fn tensor<'a>(w: &'a Weights, name: &str) -> Result<&'a Tensor, ScorerError> {
    w.get(name)
        .ok_or_else(|| ScorerError::MissingTensor(name.to_owned()))
}

/// Transposes a row-major `(rows, cols)` matrix.
fn transpose(data: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut out = vec![0.0; data.len()];
    for r in 0..rows {
        for c in 0..cols {
            out[c * rows + r] = data[r * cols + c];
        }
    }
    out
}

fn linear(w: &Weights, prefix: &str) -> Result<Linear, ScorerError> {
    let weight = tensor(w, &format!("{prefix}.weight"))?;
    let bias = tensor(w, &format!("{prefix}.bias"))?;
    let (output, input) = (weight.shape[0], weight.shape[1]);
    Ok(Linear {
        input,
        output,
        w_t: transpose(&weight.data, output, input),
        bias: bias.data.clone(),
    })
}

fn lstm(w: &Weights, prefix: &str, layers: usize) -> Result<Vec<LstmLayer>, ScorerError> {
    (0..layers)
        .map(|l| {
            let w_ih = tensor(w, &format!("{prefix}.weight_ih_l{l}"))?;
            let w_hh = tensor(w, &format!("{prefix}.weight_hh_l{l}"))?;
            let b_ih = tensor(w, &format!("{prefix}.bias_ih_l{l}"))?;
            let b_hh = tensor(w, &format!("{prefix}.bias_hh_l{l}"))?;
            let (gates, input) = (w_ih.shape[0], w_ih.shape[1]);
            let hidden = gates / 4;
            Ok(LstmLayer {
                input,
                hidden,
                w_ih_t: transpose(&w_ih.data, gates, input),
                w_hh_t: transpose(&w_hh.data, gates, hidden),
                bias: b_ih
                    .data
                    .iter()
                    .zip(&b_hh.data)
                    .map(|(a, b)| a + b)
                    .collect(),
            })
        })
        .collect()
}

/// Zeroes what a MADE mask forbids (verified bundles already are; hand-built weights may not be).
fn masked(t: &Tensor, mask: MadeMask) -> Vec<f32> {
    let n = t.shape[1];
    t.data
        .iter()
        .enumerate()
        .map(|(k, v)| if mask.allows(k / n, k % n) { *v } else { 0.0 })
        .collect()
}

impl Generator {
    /// Lays out the weights of a verified bundle.
    pub fn from_bundle(bundle: &VerifiedBundle) -> Result<Generator, ScorerError> {
        let m = &bundle.manifest;
        Self::from_weights(
            &m.architecture,
            m.channels.len(),
            m.window.length as usize,
            &bundle.weights,
        )
    }

    /// Lays out weights with the protocol's tensor names (masks applied here).
    pub fn from_weights(
        a: &Architecture,
        channels: usize,
        steps: usize,
        w: &Weights,
    ) -> Result<Generator, ScorerError> {
        let flows = (0..a.flows as usize)
            .map(|k| {
                let e = tensor(w, &format!("encoder.maf.made_layers.{k}.encoder.weight"))?;
                let d = tensor(w, &format!("encoder.maf.made_layers.{k}.decoder.weight"))?;
                Ok(MadeFlow {
                    e: masked(e, MadeMask::StrictlyUpper),
                    d: masked(d, MadeMask::Upper),
                })
            })
            .collect::<Result<_, ScorerError>>()?;
        Ok(Generator {
            steps,
            channels,
            hidden: a.hidden_size as usize,
            latent: a.latent_size as usize,
            encoder: lstm(w, "encoder.lstm", a.lstm_layers as usize)?,
            mean: linear(w, "encoder.mean")?,
            flows,
            decoder: lstm(w, "decoder.lstm", a.lstm_layers as usize)?,
            reconstruction: linear(w, "decoder.reconstruction")?,
        })
    }
}
