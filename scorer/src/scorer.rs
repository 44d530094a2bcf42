//! Scoring one window: normalize, encoder LSTM, mean head (eps = 0), MAF over time, decoder
//! LSTM, reconstruction, L1 error, anomaly score and per-channel attribution. Every buffer is
//! allocated in [`Scorer::new`]; [`Scorer::score`] allocates nothing.

use sentinel_protocol::{Calibration, Normalization, VerifiedBundle};

use crate::activations::{apply, gelu, sigmoid, tanh};
use crate::layout::{Generator, Linear, LstmLayer, ScorerError};

/// How the kernels multiply-add: `acc + a * b` rounded twice ([`Plain`], the portable build) or
/// once ([`Fused`], the AVX2+FMA build, where `mul_add` is one instruction).
trait MulAdd {
    fn mul_add(acc: f32, a: f32, b: f32) -> f32;
}

/// Separate multiply and add (any CPU).
struct Plain;

impl MulAdd for Plain {
    #[inline(always)]
    fn mul_add(acc: f32, a: f32, b: f32) -> f32 {
        acc + a * b
    }
}

/// Fused multiply-add (only used where the CPU has FMA; elsewhere `f32::mul_add` is a slow call).
#[cfg(target_arch = "x86_64")]
struct Fused;

#[cfg(target_arch = "x86_64")]
impl MulAdd for Fused {
    #[inline(always)]
    fn mul_add(acc: f32, a: f32, b: f32) -> f32 {
        a.mul_add(b, acc)
    }
}

/// `y += a * x`, the one kernel everything reduces to (vectorizes over the contiguous outputs).
#[inline(always)]
fn axpy<M: MulAdd>(y: &mut [f32], a: f32, x: &[f32]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y = M::mul_add(*y, a, *x);
    }
}

/// One MADE flow for latent width `L` known at compile time.
#[inline(always)]
fn made_flow<M: MulAdd, const L: usize>(
    t: usize,
    e: &[f32],
    d: &[f32],
    z: &mut [f32],
    a: &mut [f32],
) {
    let (zc, _) = z.as_chunks_mut::<L>();
    let (ac, _) = a.as_chunks_mut::<L>();
    for o in 0..t {
        let mut acc = [0.0f32; L];
        // Only the strictly upper triangle: E[o][i], i > o.
        for (w, zi) in e[o * t + o + 1..(o + 1) * t].iter().zip(&zc[o + 1..t]) {
            for k in 0..L {
                acc[k] = M::mul_add(acc[k], *w, zi[k]);
            }
        }
        for v in &mut acc {
            *v = gelu(*v);
        }
        ac[o] = acc;
    }
    for o in 0..t {
        let mut acc = zc[o];
        // Only the upper triangle: D[o][i], i >= o.
        for (w, ai) in d[o * t + o..(o + 1) * t].iter().zip(&ac[o..t]) {
            for k in 0..L {
                acc[k] = M::mul_add(acc[k], *w, ai[k]);
            }
        }
        zc[o] = acc;
    }
}

/// The same for any latent width (slower: the accumulators live in memory).
#[inline(always)]
fn made_flow_any<M: MulAdd>(
    t: usize,
    l: usize,
    e: &[f32],
    d: &[f32],
    z: &mut [f32],
    a: &mut [f32],
) {
    a.fill(0.0);
    for o in 0..t {
        let (row_e, acc) = (&e[o * t..(o + 1) * t], &mut a[o * l..(o + 1) * l]);
        for (w, zi) in row_e[o + 1..].iter().zip(z[(o + 1) * l..].chunks_exact(l)) {
            axpy::<M>(acc, *w, zi);
        }
    }
    apply(a, gelu);
    for o in 0..t {
        let row_d = &d[o * t..(o + 1) * t];
        let zo = &mut z[o * l..(o + 1) * l];
        for (w, ai) in row_d[o..].iter().zip(a[o * l..].chunks_exact(l)) {
            axpy::<M>(zo, *w, ai);
        }
    }
}

fn cpu_has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The result for one window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowScore {
    /// L1 reconstruction error `e = Σ |x - x̂|` over all steps and channels (normalized units).
    pub error: f32,
    /// Anomaly score `(e - mu) / sigma`.
    pub score: f32,
    /// Whether `score > threshold`.
    pub is_anomalous: bool,
}

/// What an LSTM layer needs besides its input and output: projections, state and gates.
#[derive(Debug, Clone)]
struct LstmScratch {
    proj: Vec<f32>,
    h: Vec<f32>,
    c: Vec<f32>,
    gates: Vec<f32>,
}

/// Scratch buffers, sized once.
#[derive(Debug, Clone)]
struct Scratch {
    x: Vec<f32>,
    seq_a: Vec<f32>,
    seq_b: Vec<f32>,
    z: Vec<f32>,
    a: Vec<f32>,
    lstm: LstmScratch,
    x_hat: Vec<f32>,
    contributions: Vec<f32>,
}

/// A loaded model that scores windows without allocating.
#[derive(Debug, Clone)]
pub struct Scorer {
    generator: Generator,
    mean: Vec<f32>,
    inv_std: Vec<f32>,
    mu: f32,
    sigma: f32,
    threshold: f32,
    version: u64,
    /// Whether the CPU runs the AVX2 build of the kernels (checked once, at load).
    avx2: bool,
    s: Scratch,
}

#[inline(always)]
fn run_lstm<M: MulAdd>(
    layer: &LstmLayer,
    steps: usize,
    input: &[f32],
    out: &mut [f32],
    scratch: &mut LstmScratch,
) {
    let LstmScratch {
        proj: s_proj,
        h,
        c,
        gates,
    } = scratch;
    let (n_in, hid) = (layer.input, layer.hidden);
    let g4 = 4 * hid;
    // Input projections of all steps at once, before the sequential part.
    if g4 == 96 {
        project::<M, 96>(layer, steps, input, s_proj);
    } else {
        for t in 0..steps {
            let row = &mut s_proj[t * g4..(t + 1) * g4];
            row.copy_from_slice(&layer.bias);
            for k in 0..n_in {
                axpy::<M>(
                    row,
                    input[t * n_in + k],
                    &layer.w_ih_t[k * g4..(k + 1) * g4],
                );
            }
        }
    }
    h.fill(0.0);
    c.fill(0.0);
    if hid == 24 {
        // The published model: gates kept in a fixed-size local the compiler holds in registers.
        return recur::<M, 24, 96>(layer, steps, s_proj, out, c);
    }
    for t in 0..steps {
        gates.copy_from_slice(&s_proj[t * g4..(t + 1) * g4]);
        for (hk, w) in h.iter().zip(layer.w_hh_t.chunks_exact(g4)) {
            axpy::<M>(gates, *hk, w);
        }
        let (i, rest) = gates.split_at_mut(hid);
        let (f, rest) = rest.split_at_mut(hid);
        let (g, o) = rest.split_at_mut(hid);
        apply(i, sigmoid);
        apply(f, sigmoid);
        apply(g, tanh);
        apply(o, sigmoid);
        for k in 0..hid {
            c[k] = f[k] * c[k] + i[k] * g[k];
        }
        let h_out = &mut out[t * hid..(t + 1) * hid];
        h_out.copy_from_slice(c);
        apply(h_out, tanh);
        for k in 0..hid {
            h_out[k] *= o[k];
        }
        h.copy_from_slice(h_out);
    }
}

/// Runs stacked LSTM layers over `input`; the last layer's outputs end in `out` (`seq_b` is the
/// ping-pong buffer between layers).
#[inline(always)]
fn run_stack<M: MulAdd>(
    layers: &[LstmLayer],
    steps: usize,
    input: &[f32],
    out: &mut [f32],
    between: &mut [f32],
    scratch: &mut LstmScratch,
) {
    for (k, layer) in layers.iter().enumerate() {
        let n = steps * layer.hidden;
        if k == 0 {
            run_lstm::<M>(layer, steps, input, &mut out[..n], scratch);
        } else {
            between[..n].copy_from_slice(&out[..n]);
            run_lstm::<M>(layer, steps, &between[..n], &mut out[..n], scratch);
        }
    }
}

/// Input projections `x_t W_ih^T + b` for `G = 4H` known at compile time: one step's gates
/// accumulate in a local array instead of memory.
#[inline(always)]
fn project<M: MulAdd, const G: usize>(
    layer: &LstmLayer,
    steps: usize,
    input: &[f32],
    proj: &mut [f32],
) {
    let n_in = layer.input;
    let (w_ih, _) = layer.w_ih_t.as_chunks::<G>();
    let (proj, _) = proj.as_chunks_mut::<G>();
    let bias: &[f32; G] = layer
        .bias
        .as_slice()
        .try_into()
        .expect("bias has 4H entries");
    for t in 0..steps {
        let mut acc = *bias;
        for (x, w) in input[t * n_in..(t + 1) * n_in].iter().zip(w_ih) {
            for j in 0..G {
                acc[j] = M::mul_add(acc[j], *x, w[j]);
            }
        }
        proj[t] = acc;
    }
}

/// The LSTM recurrence for hidden size `H` (`G = 4H`) known at compile time.
#[inline(always)]
fn recur<M: MulAdd, const H: usize, const G: usize>(
    layer: &LstmLayer,
    steps: usize,
    proj: &[f32],
    out: &mut [f32],
    c: &mut [f32],
) {
    let (w_hh, _) = layer.w_hh_t.as_chunks::<G>();
    let (proj, _) = proj.as_chunks::<G>();
    let (out, _) = out.as_chunks_mut::<H>();
    let mut h = [0.0f32; H];
    let mut cell = [0.0f32; H];
    for t in 0..steps {
        let mut g = proj[t];
        for (hk, w) in h.iter().zip(w_hh) {
            for j in 0..G {
                g[j] = M::mul_add(g[j], *hk, w[j]);
            }
        }
        for j in 0..H {
            let i = sigmoid(g[j]);
            let f = sigmoid(g[H + j]);
            let gg = tanh(g[2 * H + j]);
            let o = sigmoid(g[3 * H + j]);
            cell[j] = f * cell[j] + i * gg;
            h[j] = o * tanh(cell[j]);
        }
        out[t] = h;
    }
    c[..H].copy_from_slice(&cell);
}

#[inline(always)]
fn run_linear<M: MulAdd>(l: &Linear, steps: usize, input: &[f32], out: &mut [f32]) {
    for t in 0..steps {
        let row = &mut out[t * l.output..(t + 1) * l.output];
        row.copy_from_slice(&l.bias);
        for k in 0..l.input {
            axpy::<M>(
                row,
                input[t * l.input + k],
                &l.w_t[k * l.output..(k + 1) * l.output],
            );
        }
    }
}

impl Scorer {
    /// Builds a scorer for a verified bundle (the only way an agent gets weights).
    pub fn from_bundle(bundle: &VerifiedBundle) -> Result<Scorer, ScorerError> {
        let m = &bundle.manifest;
        Ok(Self::new(
            Generator::from_bundle(bundle)?,
            &m.normalization,
            &m.calibration,
            m.version,
        ))
    }

    /// Builds a scorer from laid-out weights, normalization and calibration.
    pub fn new(
        generator: Generator,
        norm: &Normalization,
        cal: &Calibration,
        version: u64,
    ) -> Scorer {
        let (t, n, h, l) = (
            generator.steps,
            generator.channels,
            generator.hidden,
            generator.latent,
        );
        let wide = h.max(l);
        let s = Scratch {
            x: vec![0.0; t * n],
            seq_a: vec![0.0; t * wide],
            seq_b: vec![0.0; t * wide],
            z: vec![0.0; t * l],
            a: vec![0.0; t * l],
            lstm: LstmScratch {
                proj: vec![0.0; t * 4 * wide],
                h: vec![0.0; h],
                c: vec![0.0; h],
                gates: vec![0.0; 4 * h],
            },
            x_hat: vec![0.0; t * n],
            contributions: vec![0.0; n],
        };
        Scorer {
            mean: norm.mean.clone(),
            inv_std: norm.std.iter().map(|s| 1.0 / s).collect(),
            mu: cal.mu,
            sigma: cal.sigma,
            threshold: cal.threshold,
            version,
            generator,
            avx2: cpu_has_avx2(),
            s,
        }
    }

    /// Window length in steps.
    pub fn steps(&self) -> usize {
        self.generator.steps
    }

    /// Channels per step.
    pub fn channels(&self) -> usize {
        self.generator.channels
    }

    /// The bundle version it runs.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// The alarm threshold on the score.
    pub fn threshold(&self) -> f32 {
        self.threshold
    }

    /// Changes the threshold without reloading (operators tune it; the model stays).
    pub fn set_threshold(&mut self, threshold: f32) {
        self.threshold = threshold;
    }

    fn check(&self, window: &[f32]) -> Result<(), ScorerError> {
        let expected = self.steps() * self.channels();
        if window.len() == expected {
            Ok(())
        } else {
            Err(ScorerError::WindowShape {
                found: window.len(),
                expected,
                steps: self.steps(),
                channels: self.channels(),
            })
        }
    }

    /// Reconstructs an already normalized window (`T x N`, step-major); returns `x̂`.
    pub fn reconstruct_normalized(&mut self, x: &[f32]) -> Result<&[f32], ScorerError> {
        self.check(x)?;
        self.s.x.copy_from_slice(x);
        self.forward();
        Ok(&self.s.x_hat)
    }

    /// Scores a raw window (`T x N` torques, step-major, channel order of the manifest).
    pub fn score(&mut self, window: &[f32]) -> Result<WindowScore, ScorerError> {
        self.check(window)?;
        let n = self.channels();
        for (k, (x, raw)) in self.s.x.iter_mut().zip(window).enumerate() {
            let c = k % n;
            *x = (raw - self.mean[c]) * self.inv_std[c];
        }
        self.forward();
        self.s.contributions.fill(0.0);
        for (k, (x, y)) in self.s.x.iter().zip(&self.s.x_hat).enumerate() {
            self.s.contributions[k % n] += (x - y).abs();
        }
        let error: f32 = self.s.contributions.iter().sum();
        if error > 0.0 {
            for c in &mut self.s.contributions {
                *c /= error;
            }
        }
        let score = (error - self.mu) / self.sigma;
        Ok(WindowScore {
            error,
            score,
            is_anomalous: score > self.threshold,
        })
    }

    /// Uses the portable kernels even where AVX2 is available (to compare the two builds).
    pub fn use_portable_kernels(&mut self) {
        self.avx2 = false;
    }

    /// Whether the AVX2 build of the kernels is in use.
    pub fn uses_avx2(&self) -> bool {
        self.avx2
    }

    /// Each channel's share of the last window's L1 error (sums to 1 unless the error is 0).
    pub fn contributions(&self) -> &[f32] {
        &self.s.contributions
    }

    /// The last reconstruction, normalized units.
    pub fn reconstruction(&self) -> &[f32] {
        &self.s.x_hat
    }

    fn forward(&mut self) {
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: `avx2` is set in `new` only when `is_x86_feature_detected!("avx2")`
            // reported that the running CPU supports AVX2, the one precondition for calling a
            // function compiled with `#[target_feature(enable = "avx2,fma")]`.
            #[allow(unsafe_code)]
            unsafe {
                forward_avx2(&self.generator, &mut self.s)
            };
            return;
        }
        forward_impl::<Plain>(&self.generator, &mut self.s);
    }
}

/// The whole forward pass; `#[inline(always)]` helpers make every kernel compile into each of
/// its two callers, portable and AVX2.
#[inline(always)]
fn forward_impl<M: MulAdd>(g: &Generator, s: &mut Scratch) {
    let (t, h, l) = (g.steps, g.hidden, g.latent);
    // Encoder: x -> seq_a.
    run_stack::<M>(&g.encoder, t, &s.x, &mut s.seq_a, &mut s.seq_b, &mut s.lstm);
    // Deterministic scoring: z0 = mean (eps = 0).
    run_linear::<M>(&g.mean, t, &s.seq_a[..t * h], &mut s.z);
    // MAF over time: z <- z + D · gelu(E · z), E strictly upper, D upper triangular.
    for flow in &g.flows {
        match l {
            // The published model: a fixed-width kernel whose 24 accumulators stay in
            // registers across the whole triangle.
            24 => made_flow::<M, 24>(t, &flow.e, &flow.d, &mut s.z, &mut s.a),
            _ => made_flow_any::<M>(t, l, &flow.e, &flow.d, &mut s.z, &mut s.a),
        }
    }
    // Decoder: z -> seq_a.
    run_stack::<M>(&g.decoder, t, &s.z, &mut s.seq_a, &mut s.seq_b, &mut s.lstm);
    run_linear::<M>(&g.reconstruction, t, &s.seq_a[..t * h], &mut s.x_hat);
}

/// The forward pass compiled for AVX2 (8 lanes instead of SSE2's 4); same operations in the
/// same order, so results are bit-identical to the portable path.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn forward_avx2(g: &Generator, s: &mut Scratch) {
    forward_impl::<Fused>(g, s)
}
