//! The agent's scorer: allocation-free f32 inference of a verified Sparse MAF-AAE bundle, with
//! no ML framework.
//!
//! [`Scorer::from_bundle`] lays the weights out once (transposed for contiguous inner loops,
//! LSTM biases summed, MADE masks applied); [`Scorer::score`] then normalizes a raw window,
//! runs encoder LSTM → mean head (eps = 0, deterministic) → 4-flow MAF over time (only the
//! allowed triangles are read) → decoder LSTM → output layer, and returns the L1 error, the
//! anomaly score `(e - mu) / sigma` and the decision; [`Scorer::contributions`] gives each
//! channel's share of the error. All buffers are allocated at load time.
//!
//! It is its own crate because the agent runs it without an ML framework, and the model crate
//! (its fused LSTM and GELU ops share the vectorizable kernels, `activations` and `arith`),
//! the CLI (`sentinel score --engine scorer`, `sentinel bench scorer`) and the workspace parity
//! tests against burn use it too.

pub mod activations;
pub mod arith;
pub mod layout;
pub mod scorer;

pub use layout::{Generator, ScorerError};
pub use scorer::{Scorer, WindowScore};
