//! Batched reconstruction and window errors with the burn forward.

use burn::prelude::*;
use rand::rngs::StdRng;
use rand::SeedableRng;

use crate::data::Windows;
use crate::model::Generator;
use crate::training::normal;

/// How the latent is drawn at inference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Sampling {
    /// `eps = 0`: the posterior mean. Our default; the agent's scorer does the same.
    #[default]
    Deterministic,
    /// A fresh `eps ~ N(0, I)` per window, as the original's evaluation does (its scores are
    /// stochastic). For comparison with the paper only.
    Stochastic {
        /// Seed of the noise.
        seed: u64,
    },
}

/// Windows per forward when scoring: large enough to amortize per-op cost, small enough to keep
/// a batch's activations in a few MB.
pub const SCORING_BATCH: usize = 256;

/// Reconstructs every window (normalized in, normalized out).
pub fn reconstruct(
    generator: &Generator,
    windows: &Windows,
    device: &Device,
    sampling: Sampling,
) -> Windows {
    let mut out = Windows::empty(windows.length, windows.channels, 0);
    out.data.reserve(windows.data.len());
    let mut rng = match sampling {
        Sampling::Stochastic { seed } => Some(StdRng::seed_from_u64(seed)),
        Sampling::Deterministic => None,
    };
    let latent = generator.encoder.mean.weight.val().dims()[0];
    let mut start = 0;
    while start < windows.len() {
        let end = (start + SCORING_BATCH).min(windows.len());
        let x = windows.tensor(start..end, device);
        let context = windows.context_tensor(start..end, device);
        let eps = rng
            .as_mut()
            .map(|r| normal(r, [end - start, windows.length, latent], device));
        let x_hat = generator.forward(x, context.as_ref(), eps).x_hat;
        match x_hat.into_data().try_to_vec::<f32>() {
            Ok(v) => out.data.extend_from_slice(&v),
            Err(e) => unreachable!("a float tensor reads back as f32: {e:?}"),
        }
        start = end;
    }
    out
}

/// Per-window L1 error `e = Σ |x - x̂|` over the reconstructed channels (context is never
/// compared) and each channel's share of it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WindowErrors {
    /// `e` per window.
    pub errors: Vec<f32>,
    /// Per window, channel `c`'s part of `e` divided by `e` (sums to 1; 0 where `e = 0`).
    pub contributions: Vec<Vec<f32>>,
}

/// Compares windows with their reconstructions.
pub fn window_errors(windows: &Windows, reconstructions: &Windows) -> WindowErrors {
    let mut out = WindowErrors::default();
    let n = windows.channels;
    for i in 0..windows.len() {
        let mut per_channel = vec![0f64; n];
        let (x, y) = (windows.window(i), reconstructions.window(i));
        for (k, (a, b)) in x.iter().zip(y).enumerate() {
            per_channel[k % n] += f64::from((a - b).abs());
        }
        let total: f64 = per_channel.iter().sum();
        let mut share = vec![0f32; n];
        if total > 0.0 {
            for c in 0..n {
                share[c] = (per_channel[c] / total) as f32;
            }
        }
        out.errors.push(total as f32);
        out.contributions.push(share);
    }
    out
}
