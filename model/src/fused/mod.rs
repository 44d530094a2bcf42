//! Operations fused into one burn op each, with hand-written backward passes, where composing
//! them from tensor ops costs more in graph bookkeeping, dispatch and scalar `libm` calls than
//! in arithmetic.
//!
//! Each is a burn backend extension implemented for the `flex` CPU backend, with and without
//! autodiff; on other backends (wgpu) the public functions fall back to the same computation
//! composed from tensor ops, so the model runs everywhere and the fusion is only an acceleration.
//! The composed forms are the reference `model/tests/model/fused.rs` checks values and gradients
//! against.
//!
//! - [`recurrence`]: the step-by-step part of an LSTM layer (gates, cell, `h W_hhᵀ`).
//! - [`gelu`](mod@gelu): GELU (erf form) with the scorer's vectorizable `erf`.

pub mod gelu;
pub mod recurrence;

pub use gelu::gelu;
pub use recurrence::{composed_recurrence, lstm_cell, lstm_recurrence};

use burn::backend::ops::FloatTensorOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{DispatchDevice, Flex};
use burn::prelude::*;
use burn::tensor::TensorData;

/// Whether the fused ops run fused on `device` (burn's `flex`, with or without autodiff).
pub fn has_fused_ops(device: &Device) -> bool {
    matches!(
        device.clone().inner().as_dispatch(),
        DispatchDevice::Flex(_)
    )
}

/// A flex tensor's values in row-major order, as f32.
pub(crate) fn host(tensor: FloatTensor<Flex>) -> Vec<f32> {
    tensor
        .into_data()
        .convert::<f32>()
        .try_into_vec()
        .expect("converted to f32")
}

/// A flex tensor of `values` (flex has one device, the host).
pub(crate) fn flex_tensor(values: Vec<f32>, shape: Vec<usize>) -> FloatTensor<Flex> {
    Flex::float_from_data(TensorData::new(values, shape), &Default::default())
}
