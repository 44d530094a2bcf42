//! The Sparse MAF-AAE modules of `docs/model-spec.md` ("Architecture") and their forward passes.
//!
//! Every layer keeps PyTorch's parameter layout (`weight` is `(out, in)`, an LSTM layer has
//! `weight_ih`, `weight_hh`, `bias_ih`, `bias_hh`), so export to the original state_dict names
//! is a rename, never a transpose of the stored values.
//!
//! An LSTM layer computes its input projection for all steps as one matrix product and runs the
//! step-by-step part as [`crate::fused::lstm_recurrence`], one fused op with a hand-written
//! backward on burn's `flex` backend. Elsewhere it falls back to the composed path,
//! [`LstmLayer::forward_steps`]: `Vec`s of per-step `[batch, features]` tensors ([`Steps`]),
//! because burn's backward of a slice writes a zero tensor of the whole source, so cutting a
//! `[batch, T, features]` tensor into steps costs O(T²) in the backward pass; keeping the steps
//! apart costs O(T). The heads, the MAF and the output layer work on whole `[batch, T, _]`
//! tensors, one matrix product each.

use burn::module::{Module, Param};
use burn::prelude::*;
use burn::tensor::TensorData;
use rand::rngs::StdRng;

use crate::fused::{gelu, has_fused_ops, lstm_cell, lstm_recurrence};
use rand::{Rng, SeedableRng};

/// A sequence as one `[batch, features]` tensor per time step.
pub type Steps = Vec<Tensor<2>>;

/// The model's sizes (spec: N = 12, H = L = 2N, 2 LSTM layers, 4 flows; context C = 0).
#[derive(Config, Debug, PartialEq)]
pub struct ModelConfig {
    /// Reconstructed channels N.
    #[config(default = 12)]
    pub channels: usize,
    /// Context channels C: read by the encoder's and the decoder's first LSTM layer at every
    /// step, never reconstructed (0 = the paper's model).
    #[config(default = 0)]
    pub context: usize,
    /// LSTM hidden size H.
    #[config(default = 24)]
    pub hidden: usize,
    /// Latent size L.
    #[config(default = 24)]
    pub latent: usize,
    /// LSTM layers in the encoder and in the decoder.
    #[config(default = 2)]
    pub lstm_layers: usize,
    /// MAF flows along the time axis (0 = the "no MAF" ablation).
    #[config(default = 4)]
    pub flows: usize,
    /// Window length T: the MAF's dimension.
    #[config(default = 150)]
    pub window: usize,
}

impl ModelConfig {
    /// The generator with PyTorch's default initialization (uniform in ±1/sqrt(fan)), seeded.
    pub fn init_generator(&self, device: &Device, seed: u64) -> Generator {
        let mut init = Init::new(device, seed);
        Generator {
            encoder: Encoder {
                lstm: Lstm::new(
                    &mut init,
                    self.channels + self.context,
                    self.hidden,
                    self.lstm_layers,
                ),
                mean: Dense::new(&mut init, self.hidden, self.latent, true),
                log_var: Dense::new(&mut init, self.hidden, self.latent, true),
                maf: Maf {
                    made_layers: (0..self.flows)
                        .map(|_| Made::new(&mut init, self.window))
                        .collect(),
                },
            },
            decoder: Decoder {
                lstm: Lstm::new(
                    &mut init,
                    self.latent + self.context,
                    self.hidden,
                    self.lstm_layers,
                ),
                reconstruction: Dense::new(&mut init, self.hidden, self.channels, true),
            },
        }
    }

    /// The discriminator (training only), seeded apart from the generator.
    pub fn init_discriminator(&self, device: &Device, seed: u64) -> Discriminator {
        let mut init = Init::new(device, seed ^ 0xD15C_0000);
        let l = self.latent;
        Discriminator {
            hidden1: Dense::new(&mut init, l, 2 * l, true),
            hidden2: Dense::new(&mut init, 2 * l, l, true),
            output: Dense::new(&mut init, l, 1, true),
        }
    }
}

/// Seeded parameter initializer; drawing on the host keeps runs identical across backends.
struct Init<'a> {
    device: &'a Device,
    rng: StdRng,
}

impl<'a> Init<'a> {
    fn new(device: &'a Device, seed: u64) -> Self {
        Self {
            device,
            rng: StdRng::seed_from_u64(seed),
        }
    }

    fn uniform<const D: usize>(&mut self, shape: [usize; D], bound: f32) -> Param<Tensor<D>> {
        let n: usize = shape.iter().product();
        let values: Vec<f32> = (0..n).map(|_| self.rng.gen_range(-bound..=bound)).collect();
        Param::from_tensor(Tensor::from_data(
            TensorData::new(values, shape),
            self.device,
        ))
    }
}

/// `torch.nn.Linear`: `y = x Wᵀ + b`, weight `(out, in)`.
#[derive(Module, Debug)]
pub struct Dense {
    /// `(out, in)`.
    pub weight: Param<Tensor<2>>,
    /// `(out)`, absent for the MADE maps.
    pub bias: Option<Param<Tensor<1>>>,
}

impl Dense {
    fn new(init: &mut Init<'_>, input: usize, output: usize, bias: bool) -> Self {
        let bound = 1.0 / (input as f32).sqrt();
        Self {
            weight: init.uniform([output, input], bound),
            bias: bias.then(|| init.uniform([output], bound)),
        }
    }

    /// `[rows, in]` -> `[rows, out]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let y = x.matmul(self.weight.val().transpose());
        match &self.bias {
            Some(b) => y + b.val().unsqueeze::<2>(),
            None => y,
        }
    }

    /// `[batch, T, in]` -> `[batch, T, out]`, one matrix product for all steps.
    pub fn forward_sequence(&self, x: Tensor<3>) -> Tensor<3> {
        let [b, t, i] = x.dims();
        let y = self.forward(x.reshape([b * t, i]));
        let out = y.dims()[1];
        y.reshape([b, t, out])
    }
}

/// One `torch.nn.LSTM` layer: gates i, f, g, o; two bias vectors; zero initial state.
#[derive(Module, Debug)]
pub struct LstmLayer {
    /// `(4H, in)`.
    pub weight_ih: Param<Tensor<2>>,
    /// `(4H, H)`.
    pub weight_hh: Param<Tensor<2>>,
    /// `(4H)`.
    pub bias_ih: Param<Tensor<1>>,
    /// `(4H)`.
    pub bias_hh: Param<Tensor<1>>,
}

impl LstmLayer {
    fn new(init: &mut Init<'_>, input: usize, hidden: usize) -> Self {
        let bound = 1.0 / (hidden as f32).sqrt();
        Self {
            weight_ih: init.uniform([4 * hidden, input], bound),
            weight_hh: init.uniform([4 * hidden, hidden], bound),
            bias_ih: init.uniform([4 * hidden], bound),
            bias_hh: init.uniform([4 * hidden], bound),
        }
    }

    /// Hidden size H.
    pub fn hidden(&self) -> usize {
        self.weight_hh.val().dims()[1]
    }

    /// `[batch, T, in]` -> `h` of every step, `[batch, T, H]`: the input projection of all steps
    /// in one product, then the recurrence (fused where the backend has it).
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        if !has_fused_ops(&x.device()) {
            return stack_steps(self.forward_steps(split_steps(x)));
        }
        let [batch, steps, input] = x.dims();
        let bias = (self.bias_ih.val() + self.bias_hh.val()).unsqueeze::<2>();
        let projection = x
            .reshape([batch * steps, input])
            .matmul(self.weight_ih.val().transpose())
            + bias;
        let gates = projection.dims()[1];
        lstm_recurrence(
            projection.reshape([batch, steps, gates]),
            self.weight_hh.val(),
        )
    }

    /// The composed path: runs the recurrence over `xs` (each `[batch, in]`) from tensor ops;
    /// returns `h` per step (`[batch, H]`).
    pub fn forward_steps(&self, xs: Steps) -> Steps {
        let Some(first) = xs.first() else {
            return Vec::new();
        };
        let batch = first.dims()[0];
        let device = first.device();
        let hidden = self.hidden();
        // One product per step for input and recurrent parts: [x, h] · [W_ih | W_hh]ᵀ.
        let weight = Tensor::cat(vec![self.weight_ih.val(), self.weight_hh.val()], 1).transpose();
        let bias = (self.bias_ih.val() + self.bias_hh.val()).unsqueeze::<2>();
        let mut h = Tensor::<2>::zeros([batch, hidden], &device);
        let mut c = Tensor::<2>::zeros([batch, hidden], &device);
        let mut out = Vec::with_capacity(xs.len());
        for x in xs {
            let gates = Tensor::cat(vec![x, h], 1).matmul(weight.clone()) + bias.clone();
            (h, c) = lstm_cell(gates, c);
            out.push(h.clone());
        }
        out
    }
}

/// A stack of LSTM layers (`torch.nn.LSTM(num_layers = n)`).
#[derive(Module, Debug)]
pub struct Lstm {
    /// Layer 0 first.
    pub layers: Vec<LstmLayer>,
}

impl Lstm {
    fn new(init: &mut Init<'_>, input: usize, hidden: usize, layers: usize) -> Self {
        Self {
            layers: (0..layers)
                .map(|l| LstmLayer::new(init, if l == 0 { input } else { hidden }, hidden))
                .collect(),
        }
    }

    /// `[batch, T, in]` -> `[batch, T, H]` of the last layer.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        if !has_fused_ops(&x.device()) {
            return stack_steps(self.forward_steps(split_steps(x)));
        }
        self.layers.iter().fold(x, |seq, layer| layer.forward(seq))
    }

    /// The composed path of every layer (see [`LstmLayer::forward_steps`]).
    pub fn forward_steps(&self, xs: Steps) -> Steps {
        self.layers
            .iter()
            .fold(xs, |seq, layer| layer.forward_steps(seq))
    }
}

/// One MADE of the time-axis MAF: two bias-free T x T maps with GELU between them.
///
/// Masks in PyTorch's `(out, in)` layout: `encoder[o][i]` only where `o < i`, `decoder[o][i]`
/// only where `o <= i`, so output step `t` sees only latent steps after `t`. They are applied
/// on every forward (as the original does), so the raw parameters may hold anything there.
#[derive(Module, Debug)]
pub struct Made {
    /// `E`, `(T, T)`, strictly upper triangular after masking.
    pub encoder: Dense,
    /// `D`, `(T, T)`, upper triangular after masking.
    pub decoder: Dense,
}

impl Made {
    fn new(init: &mut Init<'_>, window: usize) -> Self {
        Self {
            encoder: Dense::new(init, window, window, false),
            decoder: Dense::new(init, window, window, false),
        }
    }

    /// `E` with its mask applied.
    pub fn masked_encoder(&self) -> Tensor<2> {
        self.encoder.weight.val().triu(1)
    }

    /// `D` with its mask applied.
    pub fn masked_decoder(&self) -> Tensor<2> {
        self.decoder.weight.val().triu(0)
    }

    /// `u` is `[rows, T]`, each row one latent channel over time; returns `D · gelu(E · u)` per row.
    pub fn forward(&self, u: Tensor<2>) -> Tensor<2> {
        let hidden = gelu(u.matmul(self.masked_encoder().transpose()));
        hidden.matmul(self.masked_decoder().transpose())
    }
}

/// The masked autoregressive flow over the time axis: `z <- z + (MADE(zᵀ))ᵀ`, flow by flow.
#[derive(Module, Debug)]
pub struct Maf {
    /// Flow 0 first.
    pub made_layers: Vec<Made>,
}

impl Maf {
    /// `[batch, T, L]` -> `[batch, T, L]`.
    pub fn forward(&self, z: Tensor<3>) -> Tensor<3> {
        if self.made_layers.is_empty() {
            return z;
        }
        let [b, t, l] = z.dims();
        let mut u = z.swap_dims(1, 2).reshape([b * l, t]);
        for made in &self.made_layers {
            u = u.clone() + made.forward(u);
        }
        u.reshape([b, l, t]).swap_dims(1, 2)
    }
}

/// Encoder LSTM, the two heads and the MAF.
#[derive(Module, Debug)]
pub struct Encoder {
    /// Input N -> hidden H.
    pub lstm: Lstm,
    /// H -> L.
    pub mean: Dense,
    /// H -> L.
    pub log_var: Dense,
    /// The time-axis flow.
    pub maf: Maf,
}

/// The posterior's parameters per step, `[batch, T, L]` each.
#[derive(Debug, Clone)]
pub struct Posterior {
    /// Mean.
    pub mean: Tensor<3>,
    /// Log variance.
    pub log_var: Tensor<3>,
}

impl Posterior {
    /// `mean + eps * exp(log_var / 2)`; `eps = None` is the deterministic `eps = 0`.
    pub fn sample(&self, eps: Option<Tensor<3>>) -> Tensor<3> {
        match eps {
            Some(eps) => self.mean.clone() + eps * self.log_var.clone().div_scalar(2.0).exp(),
            None => self.mean.clone(),
        }
    }
}

/// `[batch, T, A]` and the context `[batch, T, C]` side by side, `[batch, T, A + C]`: what a
/// conditioned LSTM reads at every step.
pub fn with_context(x: Tensor<3>, context: Option<&Tensor<3>>) -> Tensor<3> {
    match context {
        Some(c) => Tensor::cat(vec![x, c.clone()], 2),
        None => x,
    }
}

impl Encoder {
    /// `[batch, T, N]` and its context `[batch, T, C]` -> the posterior per step.
    pub fn encode(&self, x: Tensor<3>, context: Option<&Tensor<3>>) -> Posterior {
        let h = self.lstm.forward(with_context(x, context));
        Posterior {
            mean: self.mean.forward_sequence(h.clone()),
            log_var: self.log_var.forward_sequence(h),
        }
    }
}

/// Decoder LSTM and the output layer.
#[derive(Module, Debug)]
pub struct Decoder {
    /// Latent L -> hidden H.
    pub lstm: Lstm,
    /// H -> N.
    pub reconstruction: Dense,
}

impl Decoder {
    /// `[batch, T, L]` and the context `[batch, T, C]` -> `[batch, T, N]`.
    pub fn forward(&self, z: Tensor<3>, context: Option<&Tensor<3>>) -> Tensor<3> {
        let h = self.lstm.forward(with_context(z, context));
        self.reconstruction.forward_sequence(h)
    }
}

/// The generator G = encoder + decoder: what a bundle carries and the agent runs.
#[derive(Module, Debug)]
pub struct Generator {
    /// Encoder.
    pub encoder: Encoder,
    /// Decoder.
    pub decoder: Decoder,
}

/// What one generator pass produces.
#[derive(Debug, Clone)]
pub struct Reconstruction {
    /// `[batch, T, N]`.
    pub x_hat: Tensor<3>,
    /// The posterior the latent was drawn from.
    pub posterior: Posterior,
}

impl Generator {
    /// `[batch, T, N]` with its context `[batch, T, C]` (`None` for a torque-only model) ->
    /// reconstruction; `eps = None` scores deterministically.
    pub fn forward(
        &self,
        x: Tensor<3>,
        context: Option<&Tensor<3>>,
        eps: Option<Tensor<3>>,
    ) -> Reconstruction {
        let posterior = self.encoder.encode(x, context);
        let z = self.encoder.maf.forward(posterior.sample(eps));
        Reconstruction {
            x_hat: self.decoder.forward(z, context),
            posterior,
        }
    }

    /// The generator with its encoder blind to the reconstructed channels: the first LSTM
    /// layer's input weights on them are zero, so the posterior, and the reconstruction, come
    /// from the context alone ([`crate::training::TrainingConfig::torque_masking`]). A bundle
    /// of it is an ordinary bundle: every scorer computes the same thing.
    pub fn reading_context_only(mut self) -> Generator {
        let n = self.channels();
        let layer = &mut self.encoder.lstm.layers[0];
        let w = layer.weight_ih.val();
        let [gates, inputs] = w.dims();
        let mask: Vec<f32> = (0..gates * inputs)
            .map(|k| if k % inputs < n { 0.0 } else { 1.0 })
            .collect();
        let mask = Tensor::<2>::from_data(TensorData::new(mask, [gates, inputs]), &w.device());
        layer.weight_ih = Param::from_tensor(w * mask);
        self
    }

    /// Reconstructed channels N (the output layer's width).
    pub fn channels(&self) -> usize {
        self.decoder.reconstruction.weight.val().dims()[0]
    }

    /// Context channels C (what the encoder reads beyond N).
    pub fn context_channels(&self) -> usize {
        let read = self.encoder.lstm.layers[0].weight_ih.val().dims()[1];
        read.saturating_sub(self.channels())
    }

    /// Window length T the MAF was built for (`None` without flows).
    pub fn window(&self) -> Option<usize> {
        self.encoder
            .maf
            .made_layers
            .first()
            .map(|m| m.encoder.weight.val().dims()[0])
    }
}

/// The discriminator D on latent vectors, per step: L -> 2L -> L -> 1, GELU between.
#[derive(Module, Debug)]
pub struct Discriminator {
    /// L -> 2L.
    pub hidden1: Dense,
    /// 2L -> L.
    pub hidden2: Dense,
    /// L -> 1.
    pub output: Dense,
}

impl Discriminator {
    /// `[batch, T, L]` -> logits `[batch * T, 1]`; `sigmoid` of them is D's probability.
    /// Losses use the logits directly (`log_sigmoid`), which is exact where `log(sigmoid)`
    /// would underflow.
    pub fn logits(&self, z: Tensor<3>) -> Tensor<2> {
        let [b, t, l] = z.dims();
        let x = z.reshape([b * t, l]);
        let x = gelu(self.hidden1.forward(x));
        let x = gelu(self.hidden2.forward(x));
        self.output.forward(x)
    }
}

/// `[batch, T, F]` -> T tensors `[batch, F]`.
pub fn split_steps(x: Tensor<3>) -> Steps {
    let [b, t, f] = x.dims();
    let time_major = x.swap_dims(0, 1);
    (0..t)
        .map(|s| time_major.clone().narrow(0, s, 1).reshape([b, f]))
        .collect()
}

/// T tensors `[batch, F]` -> `[batch, T, F]`.
pub fn stack_steps(steps: Steps) -> Tensor<3> {
    Tensor::stack(steps, 1)
}
