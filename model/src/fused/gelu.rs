//! GELU in its erf form (PyTorch's default `nn.GELU()`), as one op.
//!
//! burn's `flex` GELU calls the scalar `libm` `erff` per element and its backward composes
//! several more element-wise ops with `exp`. Every MADE and the discriminator apply GELU, so in
//! training it ran about 10 % of a step in those calls. Here the forward uses the scorer's
//! vectorizable `erf` (absolute error below 1.5e-7) and the backward is one pass:
//! `d gelu / dx = Φ(x) + x φ(x)`, with `Φ` kept from the forward.

use std::sync::Arc;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex, TensorMetadata};
use burn::prelude::*;
use rayon::prelude::*;
use sentinel_scorer::activations;
use sentinel_scorer::arith::{self, Kernel, MulAdd};

use super::{flex_tensor, has_fused_ops, host};

/// Elements per parallel task: large enough that scheduling stays negligible.
const CHUNK: usize = 8192;

/// GELU as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait GeluOps: Backend {
    /// `x/2 · (1 + erf(x/√2))`, element-wise.
    fn gelu(tensor: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// GELU (erf form), fused where the backend has the extension, burn's own elsewhere.
pub fn gelu<const D: usize>(tensor: Tensor<D>) -> Tensor<D> {
    if has_fused_ops(&tensor.device()) {
        Tensor::from_dispatch(<Dispatch as GeluOps>::gelu(tensor.into_dispatch()))
    } else {
        burn::tensor::activation::gelu(tensor)
    }
}

impl GeluOps for Flex {
    fn gelu(tensor: FloatTensor<Self>) -> FloatTensor<Self> {
        let shape = tensor.shape().to_vec();
        let (values, _) = forward(host(tensor), false);
        flex_tensor(values, shape)
    }
}

impl<C: CheckpointStrategy> GeluOps for Autodiff<Flex, C> {
    fn gelu(tensor: FloatTensor<Self>) -> FloatTensor<Self> {
        let guards = [tensor.node()];
        let tensor = tensor.into_primitive();
        let shape = tensor.shape().to_vec();
        let x = host(tensor);
        match GeluBackward.prepare::<C>(guards).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (y, cdf) = forward(x.clone(), true);
                let state = Arc::new(GeluState {
                    shape: shape.clone(),
                    x,
                    cdf,
                });
                prep.finish(state, flex_tensor(y, shape))
            }
            OpsKind::UnTracked(prep) => prep.finish(flex_tensor(forward(x, false).0, shape)),
        }
    }
}

/// What the backward needs: the input and `Φ(x)`.
#[derive(Debug)]
struct GeluState {
    shape: Vec<usize>,
    x: Vec<f32>,
    cdf: Vec<f32>,
}

/// The graph node of one fused GELU.
#[derive(Debug)]
struct GeluBackward;

impl Backward<Flex, 1> for GeluBackward {
    type State = Arc<GeluState>;

    fn backward(
        self,
        ops: Ops<Self::State, 1>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let [parent] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let Some(parent) = parent else {
            return;
        };
        let state = ops.state;
        let mut grad = host(grad);
        grad.par_chunks_mut(CHUNK)
            .zip(state.x.par_chunks(CHUNK))
            .zip(state.cdf.par_chunks(CHUNK))
            .for_each(|((grad, x), cdf)| arith::run(Derivative { grad, x, cdf }, true));
        grads.register::<Flex>(parent.id, flex_tensor(grad, state.shape.clone()));
    }
}

/// GELU of `values` in place; with `keep_cdf`, also `Φ(x)` per element for the backward.
fn forward(mut values: Vec<f32>, keep_cdf: bool) -> (Vec<f32>, Vec<f32>) {
    let mut cdf = vec![0f32; if keep_cdf { values.len() } else { 0 }];
    if keep_cdf {
        values
            .par_chunks_mut(CHUNK)
            .zip(cdf.par_chunks_mut(CHUNK))
            .for_each(|(values, cdf)| arith::run(Forward { values, cdf }, true));
    } else {
        values.par_chunks_mut(CHUNK).for_each(|values| {
            arith::run(
                Forward {
                    values,
                    cdf: &mut [],
                },
                true,
            )
        });
    }
    (values, cdf)
}

/// GELU over one chunk, keeping `Φ(x)` in `cdf` unless it is empty (a kernel, so it runs in
/// the AVX2+FMA build where the CPU has one).
struct Forward<'a> {
    values: &'a mut [f32],
    cdf: &'a mut [f32],
}

impl Kernel for Forward<'_> {
    type Output = ();

    #[inline(always)]
    fn run<M: MulAdd>(self) {
        let cdf_of =
            |x: f32| 0.5 * (1.0 + activations::erf::<M>(x * std::f32::consts::FRAC_1_SQRT_2));
        if self.cdf.is_empty() {
            for v in self.values {
                *v *= cdf_of(*v);
            }
        } else {
            for (v, c) in self.values.iter_mut().zip(self.cdf) {
                *c = cdf_of(*v);
                *v *= *c;
            }
        }
    }
}

/// `grad *= Φ(x) + x φ(x)` over one chunk, with `φ(x) = exp(-x²/2) / √(2π)`.
struct Derivative<'a> {
    grad: &'a mut [f32],
    x: &'a [f32],
    cdf: &'a [f32],
}

impl Kernel for Derivative<'_> {
    type Output = ();

    #[inline(always)]
    fn run<M: MulAdd>(self) {
        let inv_sqrt_2pi = 0.5 * std::f32::consts::FRAC_2_SQRT_PI * std::f32::consts::FRAC_1_SQRT_2;
        for ((g, x), cdf) in self.grad.iter_mut().zip(self.x).zip(self.cdf) {
            let density = inv_sqrt_2pi * activations::exp::<M>(-0.5 * x * x);
            *g *= M::mul_add(*cdf, *x, density);
        }
    }
}
