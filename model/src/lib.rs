//! Sparse MAF-AAE in burn: the model of `docs/model-spec.md`, its training loop, calibration,
//! evaluation and export to the protocol's model bundle.
//!
//! Model code takes a `&Device` and never names a backend: the CPU default is burn's `flex`
//! ([`cpu_device`]); the `wgpu` feature adds `gpu_device()`.
//!
//! - [`model`]: the modules (LSTMs with PyTorch semantics, heads, time-axis MAF, discriminator).
//! - [`fused`]: the LSTM recurrence and GELU as single ops with their own backward (flex).
//! - [`data`]: windowing and input normalization.
//! - [`data_parallel`]: a batch's shards on parallel threads, their gradients summed.
//! - [`training`]: Algorithm 1 (our own loop, AdamW, MultiStepLR, β annealing, updated prior).
//! - [`calibration`]: held-out `mu`/`sigma`, the scoring options (worst channel, ripple,
//!   smoothing; the defaults chosen on a validation set) and the label-free threshold.
//! - [`inference`]: batched reconstruction and window errors.
//! - [`export`]: the generator to and from PyTorch-named weights.
//! - [`pipeline`]: [`pipeline::fit`] (train + calibrate) and bundles.
//! - [`evaluation`]: the paper's per-category AUROC protocol, AUPRC and false alarms per hour.

pub mod calibration;
pub mod data;
pub mod data_parallel;
pub mod evaluation;
pub mod export;
pub mod fused;
pub mod inference;
pub mod model;
pub mod pipeline;
pub mod training;

/// The device type model code takes (re-exported so callers need not depend on burn).
pub use burn::prelude::Device;

/// The default CPU device (burn's `flex` backend).
pub fn cpu_device() -> Device {
    Device::flex()
}

/// The first wgpu adapter (GPU, or a software Vulkan driver).
#[cfg(feature = "wgpu")]
pub fn gpu_device() -> Device {
    Device::wgpu(Default::default())
}
