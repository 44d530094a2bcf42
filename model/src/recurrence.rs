//! The LSTM recurrence as one fused operation with a hand-written backward pass.
//!
//! Composed from tensor ops, one LSTM step is about a dozen tiny operations on `[batch, 4H]`
//! tensors, and training runs 600 such steps forward and back per batch (4 layers x T = 150): the
//! autodiff graph's bookkeeping and per-op dispatch cost more than the arithmetic. Here the input
//! projection `x W_ihᵀ + b_ih + b_hh` of all steps stays one matrix product (built by the caller
//! from ordinary differentiable ops), and everything that must run step by step — the recurrent
//! product `h W_hhᵀ`, the gates, the cell — is one burn backend extension, `lstm_recurrence`:
//!
//! - on burn's `flex` CPU backend it runs as plain loops over host slices;
//! - under `flex` + autodiff it records one graph node per layer whose backward is
//!   backpropagation through time written out (the gate derivatives of PyTorch's LSTM);
//! - on any other backend (wgpu) [`lstm_recurrence`] falls back to the composed tensor ops, so
//!   the model runs everywhere and the extension is only an acceleration.
//!
//! The composed path stays the reference: `model/tests/recurrence.rs` checks values and every
//! gradient of the fused path against it.

use std::sync::Arc;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::ops::FloatTensorOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{
    backend_extension, Autodiff, Backend, Dispatch, DispatchDevice, Flex, TensorMetadata,
};
use burn::prelude::*;
use burn::tensor::activation::{sigmoid, tanh};
use burn::tensor::TensorData;

/// The fused recurrence as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait RecurrenceOps: Backend {
    /// `projection` `[batch, T, 4H]` (the input part of the gates, biases included) and
    /// `weight_hh` `(4H, H)` -> the hidden state of every step, `[batch, T, H]`, from a zero
    /// initial state (PyTorch gate order i, f, g, o).
    fn lstm_recurrence(
        projection: FloatTensor<Self>,
        weight_hh: FloatTensor<Self>,
    ) -> FloatTensor<Self>;
}

/// The hidden state of every step, `[batch, T, H]`, of an LSTM layer whose input part of the
/// gates is `projection` `[batch, T, 4H]`. Fused where the backend has the extension, composed
/// from tensor ops elsewhere.
pub fn lstm_recurrence(projection: Tensor<3>, weight_hh: Tensor<2>) -> Tensor<3> {
    if has_fused_recurrence(&projection.device()) {
        Tensor::from_dispatch(<Dispatch as RecurrenceOps>::lstm_recurrence(
            projection.into_dispatch(),
            weight_hh.into_dispatch(),
        ))
    } else {
        composed_recurrence(projection, weight_hh)
    }
}

/// Whether [`lstm_recurrence`] runs fused on `device` (burn's `flex`, with or without autodiff).
pub fn has_fused_recurrence(device: &Device) -> bool {
    matches!(device.clone().inner().as_dispatch(), DispatchDevice::Flex(_))
}

/// The same recurrence from tensor ops, step by step (the reference, and the path of backends
/// without the extension). Each step's projection is cut from the whole: the backward of those
/// slices is what makes this path O(T²) in memory traffic, which the fused path avoids.
pub fn composed_recurrence(projection: Tensor<3>, weight_hh: Tensor<2>) -> Tensor<3> {
    let [batch, steps, gates] = projection.dims();
    let hidden = gates / 4;
    let device = projection.device();
    let recurrent = weight_hh.transpose();
    let mut h = Tensor::<2>::zeros([batch, hidden], &device);
    let mut c = Tensor::<2>::zeros([batch, hidden], &device);
    let mut out = Vec::with_capacity(steps);
    for step in 0..steps {
        let input = projection
            .clone()
            .narrow(1, step, 1)
            .reshape([batch, gates]);
        let pre = input + h.matmul(recurrent.clone());
        let sig = sigmoid(pre.clone());
        let input_gate = sig.clone().narrow(1, 0, hidden);
        let forget_gate = sig.clone().narrow(1, hidden, hidden);
        let output_gate = sig.narrow(1, 3 * hidden, hidden);
        let candidate = tanh(pre.narrow(1, 2 * hidden, hidden));
        c = forget_gate * c + input_gate * candidate;
        h = output_gate * tanh(c.clone());
        out.push(h.clone());
    }
    Tensor::stack(out, 1)
}

impl RecurrenceOps for Flex {
    fn lstm_recurrence(
        projection: FloatTensor<Self>,
        weight_hh: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        let sizes = Sizes::of(&projection);
        let hidden = forward(
            sizes,
            &host(projection),
            &host(weight_hh),
            Record::HiddenOnly,
        )
        .hidden;
        flex_tensor(hidden, sizes.hidden_shape())
    }
}

impl<C: CheckpointStrategy> RecurrenceOps for Autodiff<Flex, C> {
    fn lstm_recurrence(
        projection: FloatTensor<Self>,
        weight_hh: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        let guards = [projection.node(), weight_hh.node()];
        let projection = projection.into_primitive();
        let weight_hh = weight_hh.into_primitive();
        let sizes = Sizes::of(&projection);
        let (projection, weight_hh) = (host(projection), host(weight_hh));
        match RecurrenceBackward
            .prepare::<C>(guards)
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let mut trace = forward(sizes, &projection, &weight_hh, Record::Trace);
                let hidden = flex_tensor(trace.hidden.clone(), sizes.hidden_shape());
                trace.weight_hh = weight_hh;
                prep.finish(Arc::new(trace), hidden)
            }
            OpsKind::UnTracked(prep) => {
                let trace = forward(sizes, &projection, &weight_hh, Record::HiddenOnly);
                prep.finish(flex_tensor(trace.hidden, sizes.hidden_shape()))
            }
        }
    }
}

/// The graph node of one fused recurrence; its state is the forward's [`Trace`].
#[derive(Debug)]
struct RecurrenceBackward;

impl Backward<Flex, 2> for RecurrenceBackward {
    type State = Arc<Trace>;

    fn backward(
        self,
        ops: Ops<Self::State, 2>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let [projection_node, weight_node] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let trace = ops.state;
        let (d_projection, d_weight_hh) = backward(&trace, &host(grad));
        if let Some(node) = projection_node {
            let shape = trace.sizes.gates_shape();
            grads.register::<Flex>(node.id, flex_tensor(d_projection, shape));
        }
        if let Some(node) = weight_node {
            let shape = vec![4 * trace.sizes.hidden, trace.sizes.hidden];
            grads.register::<Flex>(node.id, flex_tensor(d_weight_hh, shape));
        }
    }
}

/// Batch rows, steps and hidden size of one recurrence.
#[derive(Clone, Copy, Debug)]
struct Sizes {
    batch: usize,
    steps: usize,
    hidden: usize,
}

impl Sizes {
    fn of(projection: &FloatTensor<Flex>) -> Self {
        let shape = projection.shape();
        Self {
            batch: shape[0],
            steps: shape[1],
            hidden: shape[2] / 4,
        }
    }

    fn hidden_shape(self) -> Vec<usize> {
        vec![self.batch, self.steps, self.hidden]
    }

    fn gates_shape(self) -> Vec<usize> {
        vec![self.batch, self.steps, 4 * self.hidden]
    }
}

/// What the forward keeps. With [`Record::Trace`] it also keeps, per step, what the backward
/// needs: the activated gates (i, f, g, o), the cell state and its tanh.
#[derive(Debug)]
struct Trace {
    sizes: Sizes,
    /// `[batch, T, H]`.
    hidden: Vec<f32>,
    /// `[batch, T, 4H]`, empty unless traced.
    gates: Vec<f32>,
    /// `[batch, T, H]`, empty unless traced.
    cells: Vec<f32>,
    /// `tanh(cells)`, empty unless traced.
    cell_tanh: Vec<f32>,
    /// `(4H, H)`, set by the autodiff forward for its backward.
    weight_hh: Vec<f32>,
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Record {
    HiddenOnly,
    Trace,
}

/// The recurrence over host slices, one batch row at a time (rows are independent).
fn forward(sizes: Sizes, projection: &[f32], weight_hh: &[f32], record: Record) -> Trace {
    let Sizes {
        batch,
        steps,
        hidden: n,
    } = sizes;
    let width = 4 * n;
    // W_hhᵀ: row k holds the 4H gate weights of h[k], so the recurrent product is H
    // contiguous multiply-adds of length 4H.
    let mut recurrent = vec![0f32; n * width];
    for (j, row) in weight_hh.chunks_exact(n).enumerate() {
        for (k, w) in row.iter().enumerate() {
            recurrent[k * width + j] = *w;
        }
    }
    let traced = record == Record::Trace;
    let cells_len = if traced { batch * steps * n } else { 0 };
    let mut trace = Trace {
        sizes,
        hidden: vec![0f32; batch * steps * n],
        gates: vec![0f32; if traced { batch * steps * width } else { 0 }],
        cells: vec![0f32; cells_len],
        cell_tanh: vec![0f32; cells_len],
        weight_hh: Vec::new(),
    };
    let mut h = vec![0f32; n];
    let mut c = vec![0f32; n];
    let mut pre = vec![0f32; width];
    for b in 0..batch {
        h.fill(0.0);
        c.fill(0.0);
        for s in 0..steps {
            let row = b * steps + s;
            pre.copy_from_slice(&projection[row * width..(row + 1) * width]);
            for (hk, weights) in h.iter().zip(recurrent.chunks_exact(width)) {
                for (p, w) in pre.iter_mut().zip(weights) {
                    *p += hk * w;
                }
            }
            for j in 0..n {
                let i = logistic(pre[j]);
                let f = logistic(pre[n + j]);
                let g = pre[2 * n + j].tanh();
                let o = logistic(pre[3 * n + j]);
                c[j] = f * c[j] + i * g;
                let tc = c[j].tanh();
                h[j] = o * tc;
                if traced {
                    let gates = &mut trace.gates[row * width..];
                    (gates[j], gates[n + j], gates[2 * n + j], gates[3 * n + j]) = (i, f, g, o);
                    trace.cells[row * n + j] = c[j];
                    trace.cell_tanh[row * n + j] = tc;
                }
            }
            trace.hidden[row * n..(row + 1) * n].copy_from_slice(&h);
        }
    }
    trace
}

/// Backpropagation through time: the gradient of the loss with respect to the hidden states
/// (`grad_hidden`, `[batch, T, H]`) -> the gradients of the pre-activation gates (which are the
/// projection's) and of `W_hh`.
fn backward(trace: &Trace, grad_hidden: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let Sizes {
        batch,
        steps,
        hidden: n,
    } = trace.sizes;
    let width = 4 * n;
    let weight_hh = &trace.weight_hh;
    let mut d_projection = vec![0f32; batch * steps * width];
    let mut d_weight_hh = vec![0f32; width * n];
    let mut dh_next = vec![0f32; n];
    let mut dc_next = vec![0f32; n];
    for b in 0..batch {
        dh_next.fill(0.0);
        dc_next.fill(0.0);
        for s in (0..steps).rev() {
            let row = b * steps + s;
            let gates = &trace.gates[row * width..(row + 1) * width];
            let d_pre = &mut d_projection[row * width..(row + 1) * width];
            for j in 0..n {
                let dh = grad_hidden[row * n + j] + dh_next[j];
                let (i, f, g, o) = (gates[j], gates[n + j], gates[2 * n + j], gates[3 * n + j]);
                let tc = trace.cell_tanh[row * n + j];
                let c_prev = if s > 0 {
                    trace.cells[(row - 1) * n + j]
                } else {
                    0.0
                };
                let dc = dc_next[j] + dh * o * (1.0 - tc * tc);
                dc_next[j] = dc * f;
                d_pre[j] = dc * g * i * (1.0 - i);
                d_pre[n + j] = dc * c_prev * f * (1.0 - f);
                d_pre[2 * n + j] = dc * i * (1.0 - g * g);
                d_pre[3 * n + j] = dh * tc * o * (1.0 - o);
            }
            // dh_{t-1} = d_pre · W_hh; dW_hh += d_preᵀ ⊗ h_{t-1}.
            dh_next.fill(0.0);
            let h_prev = (s > 0).then(|| &trace.hidden[(row - 1) * n..row * n]);
            for ((d, weights), d_weights) in d_pre
                .iter()
                .zip(weight_hh.chunks_exact(n))
                .zip(d_weight_hh.chunks_exact_mut(n))
            {
                for (acc, w) in dh_next.iter_mut().zip(weights) {
                    *acc += d * w;
                }
                if let Some(h_prev) = h_prev {
                    for (acc, h) in d_weights.iter_mut().zip(h_prev) {
                        *acc += d * h;
                    }
                }
            }
        }
    }
    (d_projection, d_weight_hh)
}

fn logistic(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// A flex tensor's values in row-major order, as f32.
fn host(tensor: FloatTensor<Flex>) -> Vec<f32> {
    tensor
        .into_data()
        .convert::<f32>()
        .try_into_vec()
        .expect("converted to f32")
}

/// A flex tensor of `values` (flex has one device, the host).
fn flex_tensor(values: Vec<f32>, shape: Vec<usize>) -> FloatTensor<Flex> {
    Flex::float_from_data(TensorData::new(values, shape), &Default::default())
}
