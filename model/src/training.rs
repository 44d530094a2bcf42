//! Algorithm 1 of the paper, as our own loop (burn's `train` feature is never used).
//!
//! Per batch of `batch_samples` samples, all their windows go through the network as one
//! `[windows, T, N]` tensor:
//! - `L_G = mean_w Σ (x - x̂)² + β · BCE(D(maf(reparam)), 1) + l1_weight · Σ |p_encoder|`, where the
//!   BCE term uses a fresh reparameterization, not the latent fed to the decoder;
//! - `L_D = ½ [BCE(D(prior_maf(ε)), 1) + BCE(D(detach(maf(reparam))), 0)]`, the prior being a copy of
//!   the encoder's MAF refreshed at the start of each epoch;
//! - one AdamW step for G and one for D; MultiStepLR at `[epochs/6, 5·epochs/6]`, stepped per epoch;
//!   `β(epoch) = max_β · (1 - exp(-(2 / epochs) · epoch))`.
//!
//! A batch is cut into `shards` run on parallel threads ([`crate::data_parallel`]); each shard's
//! losses are its part of the batch means, so the summed gradients are the whole batch's.
//!
//! Noise is drawn on the host from the seeded RNG, so a seed gives the same model on any backend
//! that computes the same floats.

use sentinel_protocol::Rate;
use std::time::Instant;

use burn::optim::{AdamWConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::activation::log_sigmoid;
use burn::tensor::TensorData;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;

use crate::data::SampleWindows;
use crate::data_parallel;
use crate::model::{Discriminator, Generator, Maf, ModelConfig};

/// Everything that decides a training run. The published presets are
/// [`TrainingConfig::paper_100hz`] and [`TrainingConfig::paper_50hz`]; every field can be changed.
#[derive(Config, Debug)]
pub struct TrainingConfig {
    /// Sizes of the model.
    pub model: ModelConfig,
    /// Epochs (the paper: 15).
    #[config(default = 15)]
    pub epochs: usize,
    /// Samples per batch (the paper: 8); all their windows form one step.
    #[config(default = 8)]
    pub batch_samples: usize,
    /// AdamW learning rate, shared by G and D.
    pub learning_rate: f64,
    /// Final weight of the adversarial term.
    pub max_beta: f64,
    /// Weight of the L1 penalty on the encoder's parameters (0 = the "no L1" ablation).
    pub l1_weight: f64,
    /// MultiStepLR factor.
    pub gamma: f64,
    /// AdamW weight decay (PyTorch's default).
    #[config(default = 0.01)]
    pub weight_decay: f64,
    /// AdamW epsilon (PyTorch's default).
    #[config(default = 1e-8)]
    pub adam_epsilon: f64,
    /// Train the discriminator and use the adversarial term (false = the "no adversarial"
    /// ablation).
    #[config(default = true)]
    pub adversarial: bool,
    /// Seed of initialization, shuffling and noise.
    #[config(default = 42)]
    pub seed: u64,
    /// Shards each batch is split into, run on parallel threads, their gradients summed before
    /// one optimizer step (data parallelism; the same step up to the order of float sums). Part
    /// of the configuration, not taken from the machine, so a seed gives the same model on any
    /// machine; 1 runs the batch whole.
    #[config(default = "TrainingConfig::DEFAULT_SHARDS")]
    pub shards: usize,
    /// Share of the training windows whose reconstructed channels the encoder does not see
    /// (they read as zeros, the normalized mean); the decoder still has to reconstruct them,
    /// from the context and the latent. With any masking the trained generator reconstructs
    /// from the context alone: its encoder's weights on the reconstructed channels are zeroed
    /// after training ([`crate::model::Generator::reading_context_only`]), so a small lasting fault can no
    /// longer pass through the latent into its own reconstruction. 0 = the paper's training;
    /// ignored without context channels.
    #[config(default = 0.0)]
    pub torque_masking: f64,
}

impl TrainingConfig {
    /// The paper's 100 Hz hyper-parameters (torques, batch 8, 15 epochs).
    pub fn paper_100hz(model: ModelConfig) -> Self {
        Self::new(
            model,
            0.006521568573744361,
            0.04043009303925295,
            0.001156550601353861,
            0.4982166767495491,
        )
    }

    /// The paper's 50 Hz hyper-parameters, also used at 25 and 10 Hz (the paper publishes none).
    pub fn paper_50hz(model: ModelConfig) -> Self {
        Self::new(
            model,
            0.008813259224734665,
            0.0872951024190968,
            0.005259945893092017,
            0.355919277250694,
        )
    }

    /// Samples per batch of [`TrainingConfig::recommended`]: with a few hundred training
    /// cycles (not the paper's 948) batches of 8 give only about 450 optimizer steps in 15
    /// epochs; batches of 2 give four times as many at about the same cost per epoch, and
    /// reconstruct and detect better on the validation set (see `model/EXPERIMENTS.md`).
    pub const RECOMMENDED_BATCH_SAMPLES: usize = 2;

    /// Shards per batch unless configured: two threads, the cores of the smallest machine we
    /// train on (more shards on two cores measured no faster).
    pub const DEFAULT_SHARDS: usize = 2;

    /// Our default: the paper's hyper-parameters for the rate with
    /// [`TrainingConfig::RECOMMENDED_BATCH_SAMPLES`] samples per batch.
    pub fn recommended(rate: Rate, model: ModelConfig) -> Self {
        Self::paper_preset(rate, model).with_batch_samples(Self::RECOMMENDED_BATCH_SAMPLES)
    }

    /// The preset for a sample rate.
    pub fn paper_preset(rate: Rate, model: ModelConfig) -> Self {
        if rate == Rate::Hz100 {
            Self::paper_100hz(model)
        } else {
            Self::paper_50hz(model)
        }
    }

    /// MultiStepLR: the learning rate during `epoch` (0-based).
    pub fn learning_rate_at(&self, epoch: usize) -> f64 {
        let milestones = [self.epochs / 6, 5 * self.epochs / 6];
        let passed = milestones.iter().filter(|m| **m <= epoch).count();
        self.learning_rate * self.gamma.powi(passed as i32)
    }

    /// The annealed adversarial weight during `epoch` (0-based).
    pub fn beta_at(&self, epoch: usize) -> f64 {
        self.max_beta * (1.0 - (-(2.0 / self.epochs as f64) * epoch as f64).exp())
    }
}

/// Mean losses of one epoch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EpochStats {
    /// 0-based.
    pub epoch: usize,
    /// Learning rate used.
    pub learning_rate: f64,
    /// β used.
    pub beta: f64,
    /// Generator loss.
    pub loss_g: f64,
    /// Its reconstruction part (mean per window of the summed squared error).
    pub reconstruction: f64,
    /// Discriminator loss (0 without the adversarial term).
    pub loss_d: f64,
    /// Windows seen.
    pub windows: usize,
    /// Wall time.
    pub seconds: f64,
}

/// A trained generator (on the plain device) and how it got there.
#[derive(Debug)]
pub struct TrainOutcome {
    /// The generator, gradients off.
    pub generator: Generator,
    /// One entry per epoch.
    pub history: Vec<EpochStats>,
}

/// Where training stands after one optimizer step, for a progress bar or a log line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepProgress {
    /// Steps done, from 1.
    pub step: u64,
    /// Steps the whole training takes.
    pub total_steps: u64,
    /// Current epoch, 0-based.
    pub epoch: usize,
    /// Epochs in all.
    pub epochs: usize,
    /// Batch within the epoch, 0-based.
    pub batch: usize,
    /// Batches per epoch.
    pub batches: usize,
    /// The generator's loss on this batch.
    pub loss_g: f64,
    /// Its reconstruction part.
    pub reconstruction: f64,
    /// The discriminator's loss (0 without the adversarial term).
    pub loss_d: f64,
}

impl std::fmt::Display for StepProgress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "epoch {}/{} batch {}/{} L_G {:.2} rec {:.2} L_D {:.3}",
            self.epoch + 1,
            self.epochs,
            self.batch + 1,
            self.batches,
            self.loss_g,
            self.reconstruction,
            self.loss_d
        )
    }
}

/// Called after every optimizer step. The model library draws nothing itself: the CLI turns
/// this into a progress bar, the trainer service passes [`no_progress`].
pub type Progress<'a> = &'a (dyn Fn(StepProgress) + Sync);

/// A [`Progress`] that ignores every step.
pub fn no_progress(_: StepProgress) {}

/// Trains a generator on the windows of normal samples (`data`), following Algorithm 1.
/// `device` is the plain device of the backend to use; autodiff is added here.
pub fn train(
    config: &TrainingConfig,
    device: &Device,
    data: &SampleWindows,
    progress: Progress<'_>,
) -> TrainOutcome {
    let ad = device.clone().autodiff();
    let mut generator = config.model.init_generator(&ad, config.seed);
    let mut discriminator = config.model.init_discriminator(&ad, config.seed);
    let adamw = AdamWConfig::new()
        .with_weight_decay(config.weight_decay as f32)
        .with_epsilon(config.adam_epsilon as f32);
    let mut optim_g = adamw.init();
    let mut optim_d = adamw.init();
    let mut rng = StdRng::seed_from_u64(config.seed.wrapping_add(1));
    let (t, l) = (config.model.window, config.model.latent);
    // Without context there is nothing to reconstruct from: masking applies to conditioned
    // models only.
    let masking = if config.model.context > 0 {
        config.torque_masking
    } else {
        0.0
    };

    let batches_per_epoch = data.samples().div_ceil(config.batch_samples.max(1));
    let total_steps = (config.epochs * batches_per_epoch) as u64;
    let mut step = 0u64;
    let mut history = Vec::with_capacity(config.epochs);
    let mut order: Vec<usize> = (0..data.samples()).collect();
    for epoch in 0..config.epochs {
        let started = Instant::now();
        let lr = config.learning_rate_at(epoch);
        let beta = config.beta_at(epoch);
        // The "updated prior": this epoch's copy of the encoder's MAF, gradients off.
        let prior = generator.encoder.maf.valid();
        order.shuffle(&mut rng);
        let mut sums = [0f64; 3];
        let mut windows = 0usize;
        for (batch_index, chunk) in order.chunks(config.batch_samples.max(1)).enumerate() {
            let batch = data.gather(chunk);
            let n = batch.len();
            if n == 0 {
                continue;
            }
            let x = batch.tensor(0..n, device);
            let context = batch.context_tensor(0..n, device);
            // Drawn only when masking, so every other configuration draws the same noise as
            // before it existed.
            let keep = (masking > 0.0).then(|| keep_mask(&mut rng, n, masking, device));
            let eps_decoder = normal(&mut rng, [n, t, l], device);
            let eps_adversarial = normal(&mut rng, [n, t, l], device);
            let shards = data_parallel::shard_ranges(n, config.shards);
            let judge = config
                .adversarial
                .then(|| data_parallel::frozen(&discriminator));
            let inputs = shards.iter().enumerate().map(|(i, r)| {
                let cut = |whole: &Tensor<3>| whole.clone().narrow(0, r.start, r.len());
                let input = ShardInput {
                    x: cut(&x),
                    context: context.as_ref().map(cut),
                    keep: keep.as_ref().map(cut),
                    eps_decoder: cut(&eps_decoder),
                    eps_adversarial: cut(&eps_adversarial),
                    windows_in_batch: n,
                    carries_penalty: i == 0,
                };
                (data_parallel::replica(&generator), input)
            });
            let passes = data_parallel::run_shards(inputs.collect(), |(replica, input)| {
                generator_shard(config, replica, judge.as_ref(), input, beta)
            });
            let (mut g, mut r) = (0.0, 0.0);
            let mut grads = Vec::with_capacity(shards.len());
            let mut fakes = Vec::with_capacity(shards.len());
            for shard in passes {
                grads.push(shard.grads);
                g += shard.loss;
                r += shard.reconstruction;
                fakes.extend(shard.fake);
            }
            let grads = data_parallel::sum_gradients(&generator, grads);
            generator = optim_g.step(lr, generator, grads);

            let mut loss_d_value = 0.0;
            if config.adversarial {
                let real_noise = normal(&mut rng, [n, t, l], device);
                let inputs = shards.iter().zip(fakes).map(|(r, fake)| {
                    let noise = real_noise.clone().narrow(0, r.start, r.len());
                    (data_parallel::replica(&discriminator), noise, fake)
                });
                let passes = data_parallel::run_shards(inputs.collect(), |(d, noise, fake)| {
                    discriminator_shard(d, &prior, noise, fake, n)
                });
                let mut grads = Vec::with_capacity(shards.len());
                for (shard_grads, loss) in passes {
                    grads.push(shard_grads);
                    loss_d_value += loss;
                }
                let grads = data_parallel::sum_gradients(&discriminator, grads);
                discriminator = optim_d.step(lr, discriminator, grads);
            }
            sums[0] += g * n as f64;
            sums[1] += r * n as f64;
            sums[2] += loss_d_value * n as f64;
            windows += n;
            step += 1;
            progress(StepProgress {
                step,
                total_steps,
                epoch,
                epochs: config.epochs,
                batch: batch_index,
                batches: batches_per_epoch,
                loss_g: g,
                reconstruction: r,
                loss_d: loss_d_value,
            });
        }
        let stats = epoch_stats(epoch, lr, beta, sums, windows, started);
        history.push(stats);
    }
    let generator = generator.valid();
    TrainOutcome {
        generator: if masking > 0.0 {
            generator.reading_context_only()
        } else {
            generator
        },
        history,
    }
}

/// One epoch's figures from its sums of per-window losses (`[L_G, reconstruction, L_D]`),
/// logged as it ends.
fn epoch_stats(
    epoch: usize,
    learning_rate: f64,
    beta: f64,
    sums: [f64; 3],
    windows: usize,
    started: Instant,
) -> EpochStats {
    let w = windows.max(1) as f64;
    let stats = EpochStats {
        epoch,
        learning_rate,
        beta,
        loss_g: sums[0] / w,
        reconstruction: sums[1] / w,
        loss_d: sums[2] / w,
        windows,
        seconds: started.elapsed().as_secs_f64(),
    };
    tracing::info!(
        epoch = epoch + 1,
        loss_g = stats.loss_g,
        reconstruction = stats.reconstruction,
        loss_d = stats.loss_d,
        seconds = stats.seconds,
        "epoch done"
    );
    stats
}

/// One shard's windows and noise, cut from the batch's.
struct ShardInput {
    x: Tensor<3>,
    /// The windows' context (`None` for a torque-only model).
    context: Option<Tensor<3>>,
    /// Per window 1 (the encoder sees its reconstructed channels) or 0 (it sees zeros),
    /// `[n, 1, 1]`; `None` without [`TrainingConfig::torque_masking`].
    keep: Option<Tensor<3>>,
    eps_decoder: Tensor<3>,
    eps_adversarial: Tensor<3>,
    /// The whole batch's windows: a shard's batch means weigh its share of them.
    windows_in_batch: usize,
    /// Whether the L1 penalty (one term per batch, not per window) is added here.
    carries_penalty: bool,
}

/// What a shard's generator pass hands back.
struct GeneratorShard {
    grads: GradientsParams,
    /// This shard's part of `L_G` and of the reconstruction term: the shards' parts add up to
    /// the batch's values.
    loss: f64,
    reconstruction: f64,
    /// The shard's fresh draw through the MAF, detached, for the discriminator's step.
    fake: Option<Tensor<3>>,
}

/// The generator's loss on one shard, and its gradients on `generator` (a replica).
/// `discriminator` is frozen: it judges, it does not learn here.
fn generator_shard(
    config: &TrainingConfig,
    generator: Generator,
    discriminator: Option<&Discriminator>,
    input: ShardInput,
    beta: f64,
) -> GeneratorShard {
    let n = input.x.dims()[0];
    let share = n as f64 / input.windows_in_batch as f64;
    let seen = match &input.keep {
        Some(keep) => input.x.clone() * keep.clone(),
        None => input.x.clone(),
    };
    let posterior = generator.encoder.encode(seen, input.context.as_ref());
    let maf = &generator.encoder.maf;
    let (z, z_fake) = match discriminator {
        Some(_) => {
            // The decoder's draw and the fresh one for the BCE term go through the MAF as one
            // batch: the same weights, rows that never mix, half the graph nodes.
            let draws = Tensor::cat(
                vec![
                    posterior.sample(Some(input.eps_decoder)),
                    posterior.sample(Some(input.eps_adversarial)),
                ],
                0,
            );
            let flowed = maf.forward(draws);
            (flowed.clone().narrow(0, 0, n), Some(flowed.narrow(0, n, n)))
        }
        None => (maf.forward(posterior.sample(Some(input.eps_decoder))), None),
    };
    let x_hat = generator.decoder.forward(z, input.context.as_ref());
    let reconstruction = (input.x - x_hat)
        .square()
        .sum()
        .div_scalar(input.windows_in_batch as f64);
    let mut loss = reconstruction.clone();
    if input.carries_penalty {
        loss = loss + encoder_l1(&generator).mul_scalar(config.l1_weight);
    }
    let mut fake = None;
    if let (Some(discriminator), Some(z_fake)) = (discriminator, z_fake) {
        fake = Some(z_fake.clone().inner());
        let fooled = bce_with_logits(discriminator.logits(z_fake), true);
        loss = loss + fooled.mul_scalar(beta * share);
    }
    GeneratorShard {
        grads: GradientsParams::from_grads(loss.backward(), &generator),
        loss: scalar(loss),
        reconstruction: scalar(reconstruction),
        fake,
    }
}

/// The discriminator's loss on one shard (real draws: `noise` through the `prior`; fakes from
/// the encoder), and its gradients on `discriminator` (a replica).
fn discriminator_shard(
    discriminator: Discriminator,
    prior: &Maf,
    noise: Tensor<3>,
    fake: Tensor<3>,
    windows_in_batch: usize,
) -> (GradientsParams, f64) {
    let share = fake.dims()[0] as f64 / windows_in_batch as f64;
    let real = prior.forward(noise);
    let loss = (bce_with_logits(discriminator.logits(real), true)
        + bce_with_logits(discriminator.logits(fake), false))
    .mul_scalar(0.5 * share);
    let grads = GradientsParams::from_grads(loss.backward(), &discriminator);
    (grads, scalar(loss))
}

/// Per window, 0 with probability `p` and 1 otherwise, as a `[n, 1, 1]` tensor.
fn keep_mask(rng: &mut StdRng, n: usize, p: f64, device: &Device) -> Tensor<3> {
    let keep: Vec<f32> = (0..n)
        .map(|_| f32::from(u8::from(!rng.gen_bool(p.clamp(0.0, 1.0)))))
        .collect();
    Tensor::from_data(TensorData::new(keep, [n, 1, 1]), device)
}

/// `Σ |p|` over every encoder parameter (LSTM, heads, MAF, raw as the original sums them).
pub fn encoder_l1(generator: &Generator) -> Tensor<1> {
    let e = &generator.encoder;
    let mut parts: Vec<Tensor<1>> = Vec::new();
    for layer in &e.lstm.layers {
        parts.push(layer.weight_ih.val().abs().sum());
        parts.push(layer.weight_hh.val().abs().sum());
        parts.push(layer.bias_ih.val().abs().sum());
        parts.push(layer.bias_hh.val().abs().sum());
    }
    for head in [&e.mean, &e.log_var] {
        parts.push(head.weight.val().abs().sum());
        if let Some(b) = &head.bias {
            parts.push(b.val().abs().sum());
        }
    }
    for made in &e.maf.made_layers {
        parts.push(made.encoder.weight.val().abs().sum());
        parts.push(made.decoder.weight.val().abs().sum());
    }
    Tensor::cat(parts, 0).sum()
}

/// Mean binary cross-entropy of `sigmoid(logits)` against an all-`target` label.
fn bce_with_logits(logits: Tensor<2>, target: bool) -> Tensor<1> {
    let signed = if target { logits } else { logits.neg() };
    log_sigmoid(signed).mean().neg()
}

/// Standard normal noise drawn on the host.
pub fn normal(rng: &mut StdRng, shape: [usize; 3], device: &Device) -> Tensor<3> {
    let n: usize = shape.iter().product();
    let values: Vec<f32> = (0..n).map(|_| StandardNormal.sample(rng)).collect();
    Tensor::from_data(TensorData::new(values, shape), device)
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_data()
        .try_to_vec::<f32>()
        .ok()
        .and_then(|v| v.first().copied())
        .map_or(f64::NAN, f64::from)
}
