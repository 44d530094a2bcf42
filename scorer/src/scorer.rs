//! Scoring one window: normalize, encoder LSTM, mean head (eps = 0), MAF over time, decoder
//! LSTM, reconstruction, L1 error, anomaly score and per-channel attribution. Every buffer is
//! allocated in [`Scorer::new`]; [`Scorer::score`] allocates nothing.
//!
//! A window is `T` steps of `N + C` values: the `N` reconstructed channels, then the `C`
//! context channels (none for a torque-only model). The encoder reads all of them; the decoder
//! reads `[z_t, c_t]`; the error and the score read the reconstructed channels only.

use sentinel_protocol::{Calibration, Normalization, ScoreSmoother, VerifiedBundle};

use crate::activations::{apply, gelu, sigmoid, tanh};
use crate::arith::{self, Kernel, MulAdd};
use crate::layout::{
    Generator, Linear, LstmLayer, MadeFlow, ScorerError, TriangularBlocks, MADE_ROWS,
};

/// `y += a * x`, the one kernel everything reduces to (vectorizes over the contiguous outputs).
#[inline(always)]
fn axpy<M: MulAdd>(y: &mut [f32], a: f32, x: &[f32]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y = M::mul_add(*y, a, *x);
    }
}

/// `acc[r] += Σ_i w[i][r] · v[i]` over one row block of a MADE map: every latent step read
/// feeds all `R` rows, so `R · L / lanes` independent FMA chains hide the FMA latency (one row
/// alone would wait on three chains).
#[inline(always)]
fn block_product<M: MulAdd, const L: usize, const R: usize>(
    w: &[f32],
    v: &[[f32; L]],
    acc: &mut [[f32; L]; R],
) {
    let (w, _) = w.as_chunks::<R>();
    let mut local = *acc;
    for (wi, vi) in w.iter().zip(v) {
        for r in 0..R {
            for k in 0..L {
                local[r][k] = M::mul_add(local[r][k], wi[r], vi[k]);
            }
        }
    }
    *acc = local;
}

/// One MADE flow for latent width `L` known at compile time:
/// `z <- z + (D · gelu(E · zᵀ))ᵀ` over the stored triangles only.
#[inline(always)]
fn made_flow<M: MulAdd, const L: usize>(t: usize, flow: &MadeFlow, z: &mut [f32], a: &mut [f32]) {
    let (zc, _) = z.as_chunks_mut::<L>();
    let (ac, _) = a.as_chunks_mut::<L>();
    let (zc, ac) = (&mut zc[..t], &mut ac[..t]);
    for b in 0..flow.e.blocks() {
        let (first, w) = flow.e.block(b);
        let mut acc = [[0.0f32; L]; MADE_ROWS];
        block_product::<M, L, MADE_ROWS>(w, &zc[first..], &mut acc);
        for (out, acc) in ac.iter_mut().skip(b * MADE_ROWS).zip(&acc) {
            *out = *acc;
        }
    }
    // GELU in its own pass: its constants would otherwise take the registers the product needs.
    apply(&mut a[..t * L], gelu::<M>);
    let (ac, _) = a.as_chunks::<L>();
    for b in 0..flow.d.blocks() {
        let (first, w) = flow.d.block(b);
        let rows = &mut zc[b * MADE_ROWS..];
        let mut acc: [[f32; L]; MADE_ROWS] = [[0.0; L]; MADE_ROWS];
        block_product::<M, L, MADE_ROWS>(w, &ac[first..t], &mut acc);
        for (z, acc) in rows.iter_mut().zip(&acc) {
            for k in 0..L {
                z[k] += acc[k];
            }
        }
    }
}

/// `dst[o] += Σ_i map[o][i] · src[i]` over a row-blocked map's stored triangle, rows of width
/// `l` in memory (the slow path for latent widths without a fixed-size kernel).
#[inline(always)]
fn triangular_axpy<M: MulAdd>(
    map: &TriangularBlocks,
    t: usize,
    l: usize,
    src: &[f32],
    dst: &mut [f32],
) {
    for b in 0..map.blocks() {
        let (first, w) = map.block(b);
        for (wi, si) in w
            .chunks_exact(MADE_ROWS)
            .zip(src[first * l..t * l].chunks_exact(l))
        {
            for (r, w) in wi.iter().enumerate() {
                let o = b * MADE_ROWS + r;
                if o < t {
                    axpy::<M>(&mut dst[o * l..(o + 1) * l], *w, si);
                }
            }
        }
    }
}

/// The same as [`made_flow`] for any latent width (slower: the accumulators live in memory).
#[inline(always)]
fn made_flow_any<M: MulAdd>(t: usize, l: usize, flow: &MadeFlow, z: &mut [f32], a: &mut [f32]) {
    a.fill(0.0);
    triangular_axpy::<M>(&flow.e, t, l, z, a);
    apply(&mut a[..t * l], gelu::<M>);
    triangular_axpy::<M>(&flow.d, t, l, a, z);
}

/// The result for one window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowScore {
    /// L1 reconstruction error `e = Σ |x - x̂|` over all steps and channels (normalized units).
    pub error: f32,
    /// This window's anomaly score under the bundle's error rule (the paper: `(e - mu) / sigma`).
    pub window_score: f32,
    /// The score the threshold applies to: `window_score` averaged over the bundle's
    /// smoothing windows of this stream (equal to `window_score` without smoothing).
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
    /// The normalized window, `T x (N + C)`: the encoder's input.
    x: Vec<f32>,
    /// `[z_t, c_t]` per step, `T x (L + C)`: the decoder's input (unused without context).
    decoder_input: Vec<f32>,
    seq_a: Vec<f32>,
    seq_b: Vec<f32>,
    z: Vec<f32>,
    a: Vec<f32>,
    lstm: LstmScratch,
    x_hat: Vec<f32>,
    /// `x - x̂`, what the bundle's error rule scores.
    residual: Vec<f32>,
    contributions: Vec<f32>,
}

/// A loaded model that scores windows without allocating.
#[derive(Debug, Clone)]
pub struct Scorer {
    generator: Generator,
    mean: Vec<f32>,
    inv_std: Vec<f32>,
    calibration: Calibration,
    smoother: ScoreSmoother,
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
        affine::<M, 96>(&layer.w_ih_t, &layer.bias, n_in, steps, input, s_proj);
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
        apply(i, sigmoid::<M>);
        apply(f, sigmoid::<M>);
        apply(g, tanh::<M>);
        apply(o, sigmoid::<M>);
        for k in 0..hid {
            c[k] = f[k] * c[k] + i[k] * g[k];
        }
        let h_out = &mut out[t * hid..(t + 1) * hid];
        h_out.copy_from_slice(c);
        apply(h_out, tanh::<M>);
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

/// `y_t = x_t W^T + b` for every step, output width `O` known at compile time: one step's
/// outputs accumulate in a local array (registers) instead of memory. `w_t` is `(n_in, O)`.
#[inline(always)]
fn affine<M: MulAdd, const O: usize>(
    w_t: &[f32],
    bias: &[f32],
    n_in: usize,
    steps: usize,
    input: &[f32],
    out: &mut [f32],
) {
    let (w, _) = w_t.as_chunks::<O>();
    let (out, _) = out.as_chunks_mut::<O>();
    let bias: &[f32; O] = bias.try_into().expect("bias has O entries");
    for (x, y) in input.chunks_exact(n_in).zip(out).take(steps) {
        let mut acc = *bias;
        for (x, w) in x.iter().zip(w) {
            for j in 0..O {
                acc[j] = M::mul_add(acc[j], *x, w[j]);
            }
        }
        *y = acc;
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
    for (p, out) in proj.iter().zip(out).take(steps) {
        // The recurrent part starts from zero (free in registers) and the input projection is
        // added with the activations: copying `p` into the accumulators first cost a memcpy.
        let mut g = [0.0f32; G];
        for (hk, w) in h.iter().zip(w_hh) {
            for j in 0..G {
                g[j] = M::mul_add(g[j], *hk, w[j]);
            }
        }
        for j in 0..H {
            let i = sigmoid::<M>(g[j] + p[j]);
            let f = sigmoid::<M>(g[H + j] + p[H + j]);
            let gg = tanh::<M>(g[2 * H + j] + p[2 * H + j]);
            let o = sigmoid::<M>(g[3 * H + j] + p[3 * H + j]);
            cell[j] = M::mul_add(f * cell[j], i, gg);
            h[j] = o * tanh::<M>(cell[j]);
        }
        *out = h;
    }
    c[..H].copy_from_slice(&cell);
}

#[inline(always)]
fn run_linear<M: MulAdd>(l: &Linear, steps: usize, input: &[f32], out: &mut [f32]) {
    match l.output {
        // The published mean head (H -> L = 24) and output layer (H -> N = 12).
        24 => affine::<M, 24>(&l.w_t, &l.bias, l.input, steps, input, out),
        12 => affine::<M, 12>(&l.w_t, &l.bias, l.input, steps, input, out),
        _ => {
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
        let (t, n, c, h, l) = (
            generator.steps,
            generator.channels,
            generator.context,
            generator.hidden,
            generator.latent,
        );
        let wide = h.max(l);
        let s = Scratch {
            x: vec![0.0; t * (n + c)],
            decoder_input: if c == 0 {
                Vec::new()
            } else {
                vec![0.0; t * (l + c)]
            },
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
            residual: vec![0.0; t * n],
            contributions: vec![0.0; n],
        };
        Scorer {
            mean: norm.mean.clone(),
            inv_std: norm.std.iter().map(|s| 1.0 / s).collect(),
            calibration: cal.clone(),
            smoother: ScoreSmoother::new(cal.smoothing_windows),
            version,
            generator,
            avx2: arith::has_avx2_fma(),
            s,
        }
    }

    /// Window length in steps.
    pub fn steps(&self) -> usize {
        self.generator.steps
    }

    /// Reconstructed channels per step `N`.
    pub fn channels(&self) -> usize {
        self.generator.channels
    }

    /// Context channels per step `C`.
    pub fn context_channels(&self) -> usize {
        self.generator.context
    }

    /// Values per step of a window, `N + C`.
    pub fn inputs(&self) -> usize {
        self.generator.channels + self.generator.context
    }

    /// The bundle version it runs.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// The alarm threshold on the score.
    pub fn threshold(&self) -> f32 {
        self.calibration.threshold
    }

    /// Changes the threshold without reloading (operators tune it; the model stays).
    pub fn set_threshold(&mut self, threshold: f32) {
        self.calibration.threshold = threshold;
    }

    /// Forgets the stream's recent scores: call it when the windows stop being consecutive
    /// (a gap, a rejected frame), so smoothing never averages across the gap.
    pub fn reset_stream(&mut self) {
        self.smoother.reset();
    }

    fn check(&self, window: &[f32]) -> Result<(), ScorerError> {
        let expected = self.steps() * self.inputs();
        if window.len() == expected {
            Ok(())
        } else {
            Err(ScorerError::WindowShape {
                found: window.len(),
                expected,
                steps: self.steps(),
                channels: self.inputs(),
            })
        }
    }

    /// Reconstructs an already normalized window (`T x (N + C)`, step-major); returns `x̂`
    /// (`T x N`).
    pub fn reconstruct_normalized(&mut self, x: &[f32]) -> Result<&[f32], ScorerError> {
        self.check(x)?;
        self.s.x.copy_from_slice(x);
        self.forward();
        Ok(&self.s.x_hat)
    }

    /// Scores a raw window (`T x (N + C)` values, step-major, the manifest's reconstructed
    /// channels then its context channels in each step).
    pub fn score(&mut self, window: &[f32]) -> Result<WindowScore, ScorerError> {
        self.check(window)?;
        let (n, width) = (self.channels(), self.inputs());
        for (x, raw) in self
            .s
            .x
            .chunks_exact_mut(width)
            .zip(window.chunks_exact(width))
        {
            for (c, (x, raw)) in x.iter_mut().zip(raw).enumerate() {
                *x = (raw - self.mean[c]) * self.inv_std[c];
            }
        }
        self.forward();
        self.s.contributions.fill(0.0);
        // Only the reconstructed channels: context is an input, never an error.
        for ((x, y), r) in self
            .s
            .x
            .chunks_exact(width)
            .zip(self.s.x_hat.chunks_exact(n))
            .zip(self.s.residual.chunks_exact_mut(n))
        {
            for c in 0..n {
                r[c] = x[c] - y[c];
                self.s.contributions[c] += r[c].abs();
            }
        }
        let error: f32 = self.s.contributions.iter().sum();
        let window_score = self.calibration.window_score(&self.s.residual, n, error);
        let score = self.smoother.push(window_score);
        if error > 0.0 {
            for c in &mut self.s.contributions {
                *c /= error;
            }
        }
        Ok(WindowScore {
            error,
            window_score,
            score,
            is_anomalous: score > self.calibration.threshold,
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
        arith::run(
            ForwardPass {
                generator: &self.generator,
                s: &mut self.s,
            },
            self.avx2,
        );
    }
}

/// The whole forward pass as an [`arith::Kernel`], built portable and AVX2+FMA (the two agree
/// within f32 noise, which a test checks).
struct ForwardPass<'a> {
    generator: &'a Generator,
    s: &'a mut Scratch,
}

impl Kernel for ForwardPass<'_> {
    type Output = ();

    #[inline(always)]
    fn run<M: MulAdd>(self) {
        forward_impl::<M>(self.generator, self.s);
    }
}

/// The whole forward pass; `#[inline(always)]` helpers make every kernel compile into each of
/// its two callers, portable and AVX2.
#[inline(always)]
fn forward_impl<M: MulAdd>(g: &Generator, s: &mut Scratch) {
    let (t, h, l, c) = (g.steps, g.hidden, g.latent, g.context);
    // Encoder: x -> seq_a.
    run_stack::<M>(&g.encoder, t, &s.x, &mut s.seq_a, &mut s.seq_b, &mut s.lstm);
    // Deterministic scoring: z0 = mean (eps = 0).
    run_linear::<M>(&g.mean, t, &s.seq_a[..t * h], &mut s.z);
    // MAF over time: z <- z + D · gelu(E · z), E strictly upper, D upper triangular.
    for flow in &g.flows {
        match l {
            // The published model: a fixed-width kernel, 3 rows x 24 latent values of
            // accumulators in registers over each row block's triangle.
            24 => made_flow::<M, 24>(t, flow, &mut s.z, &mut s.a),
            _ => made_flow_any::<M>(t, l, flow, &mut s.z, &mut s.a),
        }
    }
    // Decoder: z (with the context beside it) -> seq_a.
    if c == 0 {
        run_stack::<M>(&g.decoder, t, &s.z, &mut s.seq_a, &mut s.seq_b, &mut s.lstm);
    } else {
        let width = g.channels + c;
        for ((d, z), x) in s
            .decoder_input
            .chunks_exact_mut(l + c)
            .zip(s.z.chunks_exact(l))
            .zip(s.x.chunks_exact(width))
        {
            d[..l].copy_from_slice(z);
            d[l..].copy_from_slice(&x[g.channels..]);
        }
        run_stack::<M>(
            &g.decoder,
            t,
            &s.decoder_input,
            &mut s.seq_a,
            &mut s.seq_b,
            &mut s.lstm,
        );
    }
    run_linear::<M>(&g.reconstruction, t, &s.seq_a[..t * h], &mut s.x_hat);
}
