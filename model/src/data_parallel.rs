//! Data parallelism on one device: a batch is split into shards, each shard runs its forward
//! and backward on its own thread, and the shards' gradients are summed before one optimizer
//! step.
//!
//! Why replicas: burn's autodiff keeps graphs that share a node under one lock and holds it
//! through the whole backward pass, so shards that used the same parameter leaves would run one
//! after the other. A [`replica`] maps every parameter to a fresh leaf over the same storage (no
//! copy) under the same [`ParamId`], so each shard has its own graph and the shards' gradients
//! line up by id ([`sum_gradients`]).

use std::ops::Range;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::prelude::*;
use rayon::prelude::*;

/// `n` items cut into at most `shards` contiguous, non-empty ranges whose lengths differ by at
/// most one (the first ranges take the remainder). `shards` of 0 counts as 1.
pub fn shard_ranges(n: usize, shards: usize) -> Vec<Range<usize>> {
    let shards = shards.clamp(1, n.max(1));
    let (base, extra) = (n / shards, n % shards);
    let mut start = 0;
    (0..shards)
        .map(|i| {
            let len = base + usize::from(i < extra);
            let range = start..start + len;
            start += len;
            range
        })
        .filter(|r| !r.is_empty())
        .collect()
}

/// `work` on every shard's input, on parallel threads; the results in the inputs' order.
pub fn run_shards<I: Send, R: Send>(inputs: Vec<I>, work: impl Fn(I) -> R + Sync + Send) -> Vec<R> {
    inputs.into_par_iter().map(work).collect()
}

/// The same module with every parameter a fresh autodiff leaf (gradients on) over the same
/// values and under the same [`ParamId`]: its graph shares nothing with other replicas'.
pub fn replica<M: Module>(module: &M) -> M {
    module.clone().map(&mut Releaf { require_grad: true })
}

/// The same module with every parameter detached and gradients off: a constant in another
/// module's loss (the discriminator inside the generator's loss), which links no graphs and
/// costs no gradient.
pub fn frozen<M: Module>(module: &M) -> M {
    module.clone().map(&mut Releaf {
        require_grad: false,
    })
}

struct Releaf {
    require_grad: bool,
}

impl ModuleMapper for Releaf {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let require_grad = self.require_grad;
        let (id, tensor, mapper) = param.consume();
        let leaf = tensor.detach().set_require_grad(require_grad);
        Param::from_mapped_value(id, leaf, mapper)
    }
}

/// The shards' gradients summed, parameter by parameter of `module` (a parameter present in
/// only some of them gets the sum of those).
pub fn sum_gradients<M: Module>(
    module: &M,
    shards: impl IntoIterator<Item = GradientsParams>,
) -> GradientsParams {
    let mut sum = GradientsParams::new();
    for mut from in shards {
        module.visit(&mut GradientSum {
            into: &mut sum,
            from: &mut from,
        });
    }
    sum
}

struct GradientSum<'a> {
    into: &'a mut GradientsParams,
    from: &'a mut GradientsParams,
}

impl ModuleVisitor for GradientSum<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        add_one::<D>(self.into, self.from, param.id);
    }
}

fn add_one<const D: usize>(into: &mut GradientsParams, from: &mut GradientsParams, id: ParamId) {
    let Some(gradient) = from.remove::<D>(id) else {
        return;
    };
    let sum = match into.remove::<D>(id) {
        Some(existing) => existing + gradient,
        None => gradient,
    };
    into.register(id, sum);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shard_ranges_cover_everything_once_and_balance() {
        assert_eq!(shard_ranges(5, 2), vec![0..3, 3..5]);
        assert_eq!(shard_ranges(4, 2), vec![0..2, 2..4]);
        assert_eq!(shard_ranges(1, 2), vec![0..1]);
        assert_eq!(shard_ranges(7, 3), vec![0..3, 3..5, 5..7]);
        assert_eq!(shard_ranges(3, 0), vec![0..3]);
        assert!(shard_ranges(0, 2).is_empty());
    }
}
