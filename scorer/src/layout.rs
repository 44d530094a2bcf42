//! Weights laid out once, at load time, for the hot loops: every matrix transposed to
//! `(in, out)` so the inner loops run over contiguous outputs and vectorize, LSTM biases summed,
//! MAF matrices stored as blocks of rows over their allowed triangle.

use sentinel_protocol::bundle::MadeMask;
use sentinel_protocol::{Architecture, Tensor, VerifiedBundle, Weights};

/// Why a verified bundle cannot be run by this scorer.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ScorerError {
    /// A tensor is missing (cannot happen for a verified bundle; kept for hand-built weights).
    #[error("tensor {0} is missing")]
    MissingTensor(String),
    /// A window of the wrong shape was passed.
    #[error("window has {found} values, expected {expected} ({steps} steps x {channels} inputs)")]
    WindowShape {
        /// Values passed.
        found: usize,
        /// Values expected.
        expected: usize,
        /// Window length.
        steps: usize,
        /// Inputs per step (reconstructed and context channels).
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

/// How many rows of a MADE map the kernel computes at once (3 divides every published window
/// length; each latent step read then feeds `3 x L / 8` independent FMA chains).
pub const MADE_ROWS: usize = 3;

/// A masked `T x T` map laid out for the kernel: rows in blocks of [`MADE_ROWS`], and within a
/// block, column by column from the block's first allowed column, the block's weights side by
/// side. The zero triangle is not stored, except the few masked entries inside a block (stored
/// as 0.0, so they add nothing); rows past `T` in the last block are zero too.
#[derive(Debug, Clone)]
pub struct TriangularBlocks {
    /// `T`.
    pub steps: usize,
    /// First column stored for each block.
    pub first_column: Vec<usize>,
    /// Where each block starts in `data`.
    pub offset: Vec<usize>,
    /// The weights, `(T - first_column) x MADE_ROWS` per block.
    pub data: Vec<f32>,
}

impl TriangularBlocks {
    /// Lays out a `(out, in)` row-major map whose row `o` may be non-zero from column
    /// `o + skip` on (`skip` = 1 for a strictly upper mask, 0 for upper); the mask is applied.
    fn new(t: &Tensor, mask: MadeMask) -> TriangularBlocks {
        let steps = t.shape[0];
        let skip = usize::from(mask == MadeMask::StrictlyUpper);
        let blocks = steps.div_ceil(MADE_ROWS);
        let (mut first_column, mut offset, mut data) = (vec![], vec![], vec![]);
        for b in 0..blocks {
            let row0 = b * MADE_ROWS;
            let first = (row0 + skip).min(steps);
            first_column.push(first);
            offset.push(data.len());
            for i in first..steps {
                for o in row0..row0 + MADE_ROWS {
                    let allowed = o < steps && mask.allows(o, i);
                    data.push(if allowed { t.data[o * steps + i] } else { 0.0 });
                }
            }
        }
        TriangularBlocks {
            steps,
            first_column,
            offset,
            data,
        }
    }

    /// Block `b`: its first column and its weights.
    #[inline(always)]
    pub fn block(&self, b: usize) -> (usize, &[f32]) {
        let first = self.first_column[b];
        let start = self.offset[b];
        (
            first,
            &self.data[start..start + (self.steps - first) * MADE_ROWS],
        )
    }

    /// Number of row blocks.
    pub fn blocks(&self) -> usize {
        self.first_column.len()
    }
}

/// One MADE flow over the time axis: two `T x T` maps (PyTorch `(out, in)` weights).
#[derive(Debug, Clone)]
pub struct MadeFlow {
    /// First map, non-zero only where `out < in`.
    pub e: TriangularBlocks,
    /// Second map, non-zero only where `out <= in`.
    pub d: TriangularBlocks,
}

/// The generator, ready to run.
#[derive(Debug, Clone)]
pub struct Generator {
    /// Window length `T`.
    pub steps: usize,
    /// Reconstructed channels `N`.
    pub channels: usize,
    /// Context channels `C`: read by both LSTMs' first layer next to `x_t` and `z_t`, never
    /// reconstructed (0 for a torque-only model).
    pub context: usize,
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

impl Generator {
    /// Lays out the weights of a verified bundle.
    pub fn from_bundle(bundle: &VerifiedBundle) -> Result<Generator, ScorerError> {
        let m = &bundle.manifest;
        Self::from_weights(
            &m.architecture,
            m.channels.len(),
            m.context_channels.len(),
            m.window.length as usize,
            &bundle.weights,
        )
    }

    /// Lays out weights with the protocol's tensor names (masks applied here) for `channels`
    /// reconstructed and `context` context channels.
    pub fn from_weights(
        a: &Architecture,
        channels: usize,
        context: usize,
        steps: usize,
        w: &Weights,
    ) -> Result<Generator, ScorerError> {
        let flows = (0..a.flows as usize)
            .map(|k| {
                let e = tensor(w, &format!("encoder.maf.made_layers.{k}.encoder.weight"))?;
                let d = tensor(w, &format!("encoder.maf.made_layers.{k}.decoder.weight"))?;
                Ok(MadeFlow {
                    e: TriangularBlocks::new(e, MadeMask::StrictlyUpper),
                    d: TriangularBlocks::new(d, MadeMask::Upper),
                })
            })
            .collect::<Result<_, ScorerError>>()?;
        Ok(Generator {
            steps,
            channels,
            context,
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
