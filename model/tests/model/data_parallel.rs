//! Data parallelism: a batch split into shards trains the same model as the whole batch, up to
//! the order of float sums.

use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::TensorData;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use sentinel_model::cpu_device;
use sentinel_model::data::{SampleWindows, Windows};
use sentinel_model::data_parallel::{replica, sum_gradients};
use sentinel_model::export::to_weights;
use sentinel_model::model::ModelConfig;
use sentinel_model::training::{train, TrainOutcome, TrainingConfig};

const WINDOW: usize = 30;
// Summation order alone moves them by about 1e-6 here; a mis-weighted BCE term by 1e-4 and 7e-4.
const LOSS_TOLERANCE: f64 = 2e-5;
const WEIGHT_TOLERANCE: f32 = 2e-5;

/// Context channels of the model trained here: sharding must split the context with the
/// windows it belongs to.
const CONTEXT: usize = 4;

/// Six samples of five random windows each.
fn data() -> SampleWindows {
    let mut rng = StdRng::seed_from_u64(3);
    let samples = 6;
    let per_sample = 5;
    let n = samples * per_sample;
    let mut values =
        |k: usize| -> Vec<f32> { (0..k).map(|_| rng.gen_range(-2.0f32..2.0)).collect() };
    SampleWindows {
        windows: Windows {
            data: values(n * WINDOW * 12),
            context: values(n * WINDOW * CONTEXT),
            ..Windows::empty(WINDOW, 12, CONTEXT)
        },
        offsets: (0..=samples).map(|i| i * per_sample).collect(),
    }
}

fn trained(shards: usize) -> TrainOutcome {
    let config = TrainingConfig::paper_preset(
        sentinel_protocol::Rate::Hz10,
        ModelConfig::new().with_window(WINDOW).with_context(CONTEXT),
    )
    .with_epochs(3)
    .with_batch_samples(2)
    .with_shards(shards);
    train(
        &config,
        &cpu_device(),
        &data(),
        &sentinel_model::training::no_progress,
    )
}

fn relative_gap(a: f64, b: f64) -> f64 {
    (a - b).abs() / a.abs().max(b.abs()).max(1e-12)
}

#[test]
fn sharded_batches_train_the_same_model_as_whole_batches() {
    let whole = trained(1);
    for shards in [2, 3] {
        let sharded = trained(shards);
        assert_eq!(sharded.history.len(), whole.history.len());
        let mut worst_loss = (0.0, String::new());
        for (a, b) in whole.history.iter().zip(&sharded.history) {
            for (name, x, y) in [
                ("loss_g", a.loss_g, b.loss_g),
                ("reconstruction", a.reconstruction, b.reconstruction),
                ("loss_d", a.loss_d, b.loss_d),
            ] {
                let gap = relative_gap(x, y);
                if gap >= worst_loss.0 {
                    worst_loss = (gap, format!("epoch {} {name}: {y} vs {x} whole", a.epoch));
                }
            }
        }
        // The weights after nine AdamW steps: the gradients were the batch's.
        let (a, b) = (to_weights(&whole.generator), to_weights(&sharded.generator));
        assert_eq!(a.len(), b.len());
        let mut worst_weight = (0f32, String::new());
        for ((name, x), (_, y)) in a.iter().zip(b.iter()) {
            for (p, q) in x.data.iter().zip(&y.data) {
                if (p - q).abs() >= worst_weight.0 {
                    worst_weight = ((p - q).abs(), format!("{name}: {q} vs {p} whole"));
                }
            }
        }
        assert!(
            worst_loss.0 < LOSS_TOLERANCE && worst_weight.0 < WEIGHT_TOLERANCE,
            "{shards} shards: worst loss gap {:.2e} ({}), worst weight gap {:.2e} ({})",
            worst_loss.0,
            worst_loss.1,
            worst_weight.0,
            worst_weight.1
        );
    }
}

#[test]
fn the_gradients_of_two_replicas_add_up_to_the_whole_batch_gradient() {
    let device = cpu_device().autodiff();
    let generator = ModelConfig::new()
        .with_window(WINDOW)
        .init_generator(&device, 5);
    let mut rng = StdRng::seed_from_u64(8);
    let x: Vec<f32> = (0..4 * WINDOW * 12)
        .map(|_| rng.gen_range(-1.0..1.0))
        .collect();
    let x = Tensor::<3>::from_data(TensorData::new(x, [4, WINDOW, 12]), &device);
    let loss = |g: &sentinel_model::model::Generator, x: Tensor<3>| {
        g.decoder
            .forward(g.encoder.encode(x.clone(), None).mean, None)
            .sub(x)
            .abs()
            .sum()
    };

    let whole = GradientsParams::from_grads(loss(&generator, x.clone()).backward(), &generator);
    let halves = [0, 2].map(|half| {
        let part = replica(&generator);
        let grads = loss(&part, x.clone().narrow(0, half, 2)).backward();
        GradientsParams::from_grads(grads, &part)
    });
    let summed = sum_gradients(&generator, halves);
    assert_eq!(summed.len(), whole.len());
    let weight = generator.decoder.reconstruction.weight.clone();
    let (a, b): (Tensor<2>, Tensor<2>) = (
        whole.get(weight.id).unwrap(),
        summed.get(weight.id).unwrap(),
    );
    let gap = (a.clone() - b).abs().max().into_scalar::<f32>();
    let size = a.abs().max().into_scalar::<f32>();
    assert!(size > 0.0);
    assert!(gap <= 1e-4 * size, "gap {gap} against {size}");
}
