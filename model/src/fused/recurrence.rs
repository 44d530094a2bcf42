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
//! - on any other backend (wgpu) [`lstm_recurrence`] falls back to [`composed_recurrence`].
//!
//! The composed path stays the reference: `model/tests/model/fused.rs` checks values and every
//! gradient of the fused path against it.

use std::sync::Arc;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::ops::FloatTensorOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex, TensorMetadata};
use burn::prelude::*;
use burn::tensor::activation::{sigmoid, tanh};
use rayon::prelude::*;
use sentinel_scorer::activations;
use sentinel_scorer::arith::{self, Kernel, MulAdd};

use super::{flex_tensor, has_fused_ops, host};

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
///
/// # Panics
/// When the shapes disagree (`projection`'s last dimension must be `4H` for a `(4H, H)`
/// `weight_hh`), as burn's own ops do: a caller's bug, not bad input.
pub fn lstm_recurrence(projection: Tensor<3>, weight_hh: Tensor<2>) -> Tensor<3> {
    let ([.., gates], [rows, hidden]) = (projection.dims(), weight_hh.dims());
    assert!(
        gates == rows && rows == 4 * hidden,
        "lstm_recurrence: projection has {gates} gate values per step, weight_hh is ({rows}, {hidden})"
    );
    if has_fused_ops(&projection.device()) {
        Tensor::from_dispatch(<Dispatch as RecurrenceOps>::lstm_recurrence(
            projection.into_dispatch(),
            weight_hh.into_dispatch(),
        ))
    } else {
        composed_recurrence(projection, weight_hh)
    }
}

/// The same recurrence from tensor ops, step by step (the reference, and the path of backends
/// without the extension). Each step's projection is cut from the whole: the backward of those
/// slices is what makes this path O(T²) in memory traffic, which the fused path avoids.
pub fn composed_recurrence(projection: Tensor<3>, weight_hh: Tensor<2>) -> Tensor<3> {
    let [batch, steps, gates] = projection.dims();
    let device = projection.device();
    let recurrent = weight_hh.transpose();
    let mut h = Tensor::<2>::zeros([batch, gates / 4], &device);
    let mut c = Tensor::<2>::zeros([batch, gates / 4], &device);
    let mut out = Vec::with_capacity(steps);
    for step in 0..steps {
        let input = projection
            .clone()
            .narrow(1, step, 1)
            .reshape([batch, gates]);
        (h, c) = lstm_cell(input + h.matmul(recurrent.clone()), c);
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
                let trace = forward(sizes, &projection, &weight_hh, Record::Trace);
                let hidden = flex_tensor(trace.hidden.clone(), sizes.hidden_shape());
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
        let sizes = trace.sizes;
        let (rows, hidden) = (sizes.batch * sizes.steps, sizes.hidden);
        let d_projection = flex_tensor(backward(&trace, &host(grad)), vec![rows, 4 * hidden]);
        if let Some(node) = weight_node {
            // dW_hh = Σ over rows and steps of d_preᵀ ⊗ h_{t-1}: one product for all of them.
            let previous = flex_tensor(previous_hidden(&trace), vec![rows, hidden]);
            let d_weight_hh =
                Flex::float_matmul(Flex::float_transpose(d_projection.clone()), previous);
            grads.register::<Flex>(node.id, d_weight_hh);
        }
        if let Some(node) = projection_node {
            let shape = Shape::from(sizes.gates_shape());
            grads.register::<Flex>(node.id, Flex::float_reshape(d_projection, shape));
        }
    }
}

/// `h_{t-1}` for every row and step, `[batch, T, H]`: the hidden states shifted one step, zero
/// before the first.
fn previous_hidden(trace: &Trace) -> Vec<f32> {
    let Sizes { steps, hidden, .. } = trace.sizes;
    let mut previous = vec![0f32; trace.hidden.len()];
    if steps == 0 || hidden == 0 {
        return previous;
    }
    for (out, row) in previous
        .chunks_exact_mut(steps * hidden)
        .zip(trace.hidden.chunks_exact(steps * hidden))
    {
        out[hidden..].copy_from_slice(&row[..(steps - 1) * hidden]);
    }
    previous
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

/// What the forward keeps: the hidden states and, per step, what the backward needs (the
/// activated gates i, f, g, o, the cell state and its tanh).
#[derive(Debug)]
struct Trace {
    sizes: Sizes,
    /// `[batch, T, H]`.
    hidden: Vec<f32>,
    /// `[batch, T, 4H]`.
    gates: Vec<f32>,
    /// `[batch, T, H]`.
    cells: Vec<f32>,
    /// `tanh(cells)`.
    cell_tanh: Vec<f32>,
    /// `W_hhᵀ`, `(H, 4H)`, kept with the trace for the backward (empty otherwise).
    recurrent: Vec<f32>,
}

/// Whether the forward keeps the per-step state for a backward pass.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Record {
    HiddenOnly,
    Trace,
}

/// The recurrence over host slices. Batch rows are independent, so they run in parallel.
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
    let kept = |per_step: usize| match record {
        Record::Trace => vec![0f32; batch * steps * per_step],
        Record::HiddenOnly => Vec::new(),
    };
    let mut trace = Trace {
        sizes,
        hidden: vec![0f32; batch * steps * n],
        gates: kept(width),
        cells: kept(n),
        cell_tanh: kept(n),
        recurrent: Vec::new(),
    };
    if steps == 0 || n == 0 {
        return trace;
    }
    let rows = projection
        .par_chunks(steps * width)
        .zip(trace.hidden.par_chunks_mut(steps * n));
    let run_row = |projection: &[f32], row: [&mut [f32]; 4]| {
        let recurrent = &recurrent;
        arith::run(
            ForwardRow {
                n,
                projection,
                recurrent,
                row,
            },
            true,
        );
    };
    match record {
        Record::Trace => rows
            .zip(trace.gates.par_chunks_mut(steps * width))
            .zip(trace.cells.par_chunks_mut(steps * n))
            .zip(trace.cell_tanh.par_chunks_mut(steps * n))
            .for_each(|((((projection, hidden), gates), cells), cell_tanh)| {
                run_row(projection, [hidden, gates, cells, cell_tanh]);
            }),
        // Without a backward the per-step state goes to one scratch row per task.
        Record::HiddenOnly => rows.for_each_init(
            || (vec![0f32; steps * width], vec![0f32; 2 * steps * n]),
            |(gates, cells), (projection, hidden)| {
                let (cells, cell_tanh) = cells.split_at_mut(steps * n);
                run_row(projection, [hidden, gates, cells, cell_tanh]);
            },
        ),
    }
    if record == Record::Trace {
        trace.recurrent = recurrent;
    }
    trace
}

/// All steps of one batch row; `recurrent` is `W_hhᵀ`, `(H, 4H)`. Writes the row's slices of
/// a [`Trace`]: hidden states, activated gates, cells and their tanh. A kernel, so it runs in
/// the AVX2+FMA build where the CPU has one.
struct ForwardRow<'a> {
    n: usize,
    projection: &'a [f32],
    recurrent: &'a [f32],
    row: [&'a mut [f32]; 4],
}

impl Kernel for ForwardRow<'_> {
    type Output = ();

    #[inline(always)]
    fn run<M: MulAdd>(self) {
        let Self {
            n,
            projection,
            recurrent,
            row: [hidden, gates, cells, cell_tanh],
        } = self;
        let width = 4 * n;
        let steps = projection
            .chunks_exact(width)
            .zip(hidden.chunks_exact_mut(n))
            .zip(gates.chunks_exact_mut(width))
            .zip(cells.chunks_exact_mut(n))
            .zip(cell_tanh.chunks_exact_mut(n));
        // (h, c) of the step before; none before the first (the zero initial state).
        let mut previous: Option<(&[f32], &[f32])> = None;
        for ((((projection, h), gates), cells), cell_tanh) in steps {
            gates.copy_from_slice(projection);
            if let Some((h_prev, _)) = previous {
                for (hk, weights) in h_prev.iter().zip(recurrent.chunks_exact(width)) {
                    for (p, w) in gates.iter_mut().zip(weights) {
                        *p = M::mul_add(*p, *hk, *w);
                    }
                }
            }
            let (ifg, o) = gates.split_at_mut(3 * n);
            let (i_f, g) = ifg.split_at_mut(2 * n);
            activations::apply(i_f, activations::sigmoid::<M>);
            activations::apply(g, activations::tanh::<M>);
            activations::apply(o, activations::sigmoid::<M>);
            let (i, f) = i_f.split_at(n);
            match previous {
                Some((_, c_prev)) => {
                    for j in 0..n {
                        cells[j] = M::mul_add(i[j] * g[j], f[j], c_prev[j]);
                    }
                }
                None => {
                    for j in 0..n {
                        cells[j] = i[j] * g[j];
                    }
                }
            }
            cell_tanh.copy_from_slice(cells);
            activations::apply(cell_tanh, activations::tanh::<M>);
            for ((h, o), tc) in h.iter_mut().zip(o.iter()).zip(cell_tanh.iter()) {
                *h = o * tc;
            }
            previous = Some((h, cells));
        }
    }
}

/// Backpropagation through time: the gradient of the loss with respect to the hidden states
/// (`grad_hidden`, `[batch, T, H]`) -> the gradients of the pre-activation gates, which are the
/// projection's, `[batch, T, 4H]`. Rows run in parallel.
fn backward(trace: &Trace, grad_hidden: &[f32]) -> Vec<f32> {
    let Sizes {
        batch,
        steps,
        hidden: n,
    } = trace.sizes;
    let width = 4 * n;
    let mut d_projection = vec![0f32; batch * steps * width];
    if steps == 0 || n == 0 {
        return d_projection;
    }
    d_projection
        .par_chunks_mut(steps * width)
        .enumerate()
        .for_each(|(b, d_projection)| {
            let (h0, h1) = (b * steps * n, (b + 1) * steps * n);
            let (g0, g1) = (b * steps * width, (b + 1) * steps * width);
            let row = RowState {
                gates: &trace.gates[g0..g1],
                cells: &trace.cells[h0..h1],
                cell_tanh: &trace.cell_tanh[h0..h1],
            };
            let kernel = BackwardRow {
                n,
                row,
                grad_hidden: &grad_hidden[h0..h1],
                recurrent: &trace.recurrent,
                d_projection,
            };
            arith::run(kernel, true);
        });
    d_projection
}

/// One batch row's forward state, read by its backward.
struct RowState<'a> {
    gates: &'a [f32],
    cells: &'a [f32],
    cell_tanh: &'a [f32],
}

/// All steps of one batch row, last first (a kernel, like [`ForwardRow`]).
struct BackwardRow<'a> {
    n: usize,
    row: RowState<'a>,
    grad_hidden: &'a [f32],
    /// `W_hhᵀ`, `(H, 4H)`.
    recurrent: &'a [f32],
    d_projection: &'a mut [f32],
}

impl Kernel for BackwardRow<'_> {
    type Output = ();

    #[inline(always)]
    fn run<M: MulAdd>(self) {
        let Self {
            n,
            row,
            grad_hidden,
            recurrent,
            d_projection,
        } = self;
        let width = 4 * n;
        let steps = grad_hidden.len() / n.max(1);
        let mut dh_next = vec![0f32; n];
        let mut dc_next = vec![0f32; n];
        for s in (0..steps).rev() {
            let gates = &row.gates[s * width..(s + 1) * width];
            let (i, rest) = gates.split_at(n);
            let (f, rest) = rest.split_at(n);
            let (g, o) = rest.split_at(n);
            let tc = &row.cell_tanh[s * n..(s + 1) * n];
            let d_pre = &mut d_projection[s * width..(s + 1) * width];
            for j in 0..n {
                let c_prev = if s > 0 {
                    row.cells[(s - 1) * n + j]
                } else {
                    0.0
                };
                let dh = grad_hidden[s * n + j] + dh_next[j];
                let dc = M::mul_add(dc_next[j], dh * o[j], 1.0 - tc[j] * tc[j]);
                dc_next[j] = dc * f[j];
                d_pre[j] = dc * g[j] * i[j] * (1.0 - i[j]);
                d_pre[n + j] = dc * c_prev * f[j] * (1.0 - f[j]);
                d_pre[2 * n + j] = dc * i[j] * (1.0 - g[j] * g[j]);
                d_pre[3 * n + j] = dh * tc[j] * o[j] * (1.0 - o[j]);
            }
            // dh_{t-1} = d_pre · W_hh: element k is a dot product with row k of W_hhᵀ, summed in
            // registers. Accumulating into dh row by row of W_hh stored and reloaded dh for
            // every one of the 4H rows, which made this loop the costliest in a training step.
            for (dh, column) in dh_next.iter_mut().zip(recurrent.chunks_exact(width)) {
                *dh = dot::<M>(d_pre, column);
            }
        }
    }
}

/// `Σ a_i b_i` in [`DOT_LANES`] independent partial sums (vector registers once compiled), so
/// the multiply-adds do not wait on each other; the tail past the last full chunk is added
/// last.
#[inline(always)]
fn dot<M: MulAdd>(a: &[f32], b: &[f32]) -> f32 {
    let (a_chunks, b_chunks) = (a.chunks_exact(DOT_LANES), b.chunks_exact(DOT_LANES));
    let tail: f32 = a_chunks
        .remainder()
        .iter()
        .zip(b_chunks.remainder())
        .map(|(x, y)| x * y)
        .sum();
    let mut partial = [0f32; DOT_LANES];
    for (x, y) in a_chunks.zip(b_chunks) {
        for l in 0..DOT_LANES {
            partial[l] = M::mul_add(partial[l], x[l], y[l]);
        }
    }
    partial.iter().sum::<f32>() + tail
}

/// Two AVX2 registers of partial sums.
const DOT_LANES: usize = 16;

/// One LSTM step from its pre-activation gates `[batch, 4H]` (order i, f, g, o) and the cell
/// state `[batch, H]`: returns the new `(h, c)`.
pub fn lstm_cell(gates: Tensor<2>, c: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
    let hidden = gates.dims()[1] / 4;
    let sig = sigmoid(gates.clone());
    let input_gate = sig.clone().narrow(1, 0, hidden);
    let forget_gate = sig.clone().narrow(1, hidden, hidden);
    let output_gate = sig.narrow(1, 3 * hidden, hidden);
    let candidate = tanh(gates.narrow(1, 2 * hidden, hidden));
    let c = forget_gate * c + input_gate * candidate;
    (output_gate * tanh(c.clone()), c)
}
