//! The fast scorer against a deliberately naive f64 implementation of docs/model-spec.md that
//! reads the PyTorch layouts directly (no transposes, no fused biases, masks applied by index).
//! The burn-model parity test joins when the model crate lands.

#![allow(clippy::unwrap_used)] // tests fail loudly by design
#![allow(clippy::needless_range_loop)] // index loops mirror the formulas

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use sentinel_protocol::test_util;
use sentinel_protocol::InputSet;
use sentinel_protocol::{
    RobotId, TrainerKey, TrustedKeys, UnsignedBundle, VerifiedBundle, Weights,
};
use sentinel_scorer::{Scorer, ScorerError};

fn get<'a>(w: &'a Weights, name: &str) -> (&'a [usize], Vec<f64>) {
    let t = w.get(name).unwrap();
    (&t.shape, t.data.iter().map(|v| *v as f64).collect())
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

fn erf(x: f64) -> f64 {
    if x.abs() > 5.0 {
        return x.signum();
    }
    let (mut sum, mut term, mut n) = (0.0, x, 0.0);
    while term.abs() > 1e-17 {
        sum += term / (2.0 * n + 1.0);
        n += 1.0;
        term *= -x * x / n;
    }
    sum * 2.0 / std::f64::consts::PI.sqrt()
}

/// PyTorch nn.LSTM, one layer: returns the hidden sequence.
fn lstm(w: &Weights, prefix: &str, layer: usize, xs: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let (s_ih, w_ih) = get(w, &format!("{prefix}.weight_ih_l{layer}"));
    let (_, w_hh) = get(w, &format!("{prefix}.weight_hh_l{layer}"));
    let (_, b_ih) = get(w, &format!("{prefix}.bias_ih_l{layer}"));
    let (_, b_hh) = get(w, &format!("{prefix}.bias_hh_l{layer}"));
    let (g4, n_in) = (s_ih[0], s_ih[1]);
    let hid = g4 / 4;
    let (mut h, mut c) = (vec![0.0; hid], vec![0.0; hid]);
    let mut out = Vec::new();
    for x in xs {
        let gate = |r: usize| -> f64 {
            let mut v = b_ih[r] + b_hh[r];
            for k in 0..n_in {
                v += w_ih[r * n_in + k] * x[k];
            }
            for k in 0..hid {
                v += w_hh[r * hid + k] * h[k];
            }
            v
        };
        let mut h_new = vec![0.0; hid];
        for j in 0..hid {
            let i = sigmoid(gate(j));
            let f = sigmoid(gate(hid + j));
            let g = gate(2 * hid + j).tanh();
            let o = sigmoid(gate(3 * hid + j));
            c[j] = f * c[j] + i * g;
            h_new[j] = o * c[j].tanh();
        }
        h = h_new;
        out.push(h.clone());
    }
    out
}

fn linear(w: &Weights, prefix: &str, xs: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let (shape, weight) = get(w, &format!("{prefix}.weight"));
    let (_, bias) = get(w, &format!("{prefix}.bias"));
    let (n_out, n_in) = (shape[0], shape[1]);
    xs.iter()
        .map(|x| {
            (0..n_out)
                .map(|o| bias[o] + (0..n_in).map(|k| weight[o * n_in + k] * x[k]).sum::<f64>())
                .collect()
        })
        .collect()
}

/// The forward in plain f64 loops; each row of `x` holds `n` reconstructed values, then the
/// context, which the decoder reads next to `z` (docs/model-spec.md, "Context").
fn reference(w: &Weights, flows: usize, x: &[Vec<f64>], n: usize) -> Vec<Vec<f64>> {
    let t = x.len();
    let h = lstm(w, "encoder.lstm", 1, &lstm(w, "encoder.lstm", 0, x));
    let mut z = linear(w, "encoder.mean", &h); // eps = 0
    let l = z[0].len();
    for k in 0..flows {
        let (_, e) = get(w, &format!("encoder.maf.made_layers.{k}.encoder.weight"));
        let (_, d) = get(w, &format!("encoder.maf.made_layers.{k}.decoder.weight"));
        for ch in 0..l {
            let u: Vec<f64> = (0..t).map(|s| z[s][ch]).collect();
            let a: Vec<f64> = (0..t)
                .map(|o| {
                    (0..t)
                        .filter(|i| o < *i)
                        .map(|i| e[o * t + i] * u[i])
                        .sum::<f64>()
                })
                .map(|v| 0.5 * v * (1.0 + erf(v / std::f64::consts::SQRT_2)))
                .collect();
            for o in 0..t {
                z[o][ch] += (0..t)
                    .filter(|i| o <= *i)
                    .map(|i| d[o * t + i] * a[i])
                    .sum::<f64>();
            }
        }
    }
    let decoder_input: Vec<Vec<f64>> = z
        .iter()
        .zip(x)
        .map(|(z, x)| z.iter().chain(&x[n..]).copied().collect())
        .collect();
    let hd = lstm(
        w,
        "decoder.lstm",
        1,
        &lstm(w, "decoder.lstm", 0, &decoder_input),
    );
    linear(w, "decoder.reconstruction", &hd)
}

fn bundle(t: u32, seed: u64) -> VerifiedBundle {
    bundle_with(t, seed, InputSet::Torques)
}

fn bundle_with(t: u32, seed: u64, inputs: InputSet) -> VerifiedBundle {
    let mut rng = StdRng::seed_from_u64(seed);
    let m = test_util::with_inputs(
        test_util::manifest(RobotId::new("arm-01").unwrap(), 1, t),
        &inputs.channels(),
    );
    let w = test_util::random_weights(&m, &mut rng);
    let key = TrainerKey::from_seed([4; 32]);
    UnsignedBundle::new(m, w)
        .unwrap()
        .sign(&key)
        .verify(&TrustedKeys::new([key.public_key()]), &Default::default())
        .unwrap()
}

#[test]
fn reconstruction_matches_the_naive_reference_at_every_published_window_length() {
    for (t, seed) in [(30, 1), (75, 2), (150, 3)] {
        let b = bundle(t, seed);
        let mut scorer = Scorer::from_bundle(&b).unwrap();
        let mut rng = StdRng::seed_from_u64(seed + 100);
        let x: Vec<f32> = (0..t as usize * 12)
            .map(|_| rng.gen_range(-2.0..2.0))
            .collect();
        assert_matches_reference(&mut scorer, &b, &x, &format!("T={t}"));
    }
}

/// The scorer's reconstruction of `x` against the naive f64 reference, within 1e-4 of the
/// largest reconstructed value.
fn assert_matches_reference(scorer: &mut Scorer, b: &VerifiedBundle, x: &[f32], what: &str) {
    let fast = scorer.reconstruct_normalized(x).unwrap().to_vec();
    let rows: Vec<Vec<f64>> = x
        .chunks(scorer.inputs())
        .map(|r| r.iter().map(|v| *v as f64).collect())
        .collect();
    let slow: Vec<f64> = reference(&b.weights, 4, &rows, scorer.channels()).concat();
    let scale = slow.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let worst = fast
        .iter()
        .zip(&slow)
        .fold(0.0f64, |m, (a, b)| m.max((*a as f64 - b).abs()));
    assert!(
        worst / scale < 1e-4,
        "{what}: max |diff| {worst} against max |x̂| {scale}"
    );
}

#[test]
fn a_conditioned_reconstruction_matches_the_naive_reference() {
    for (t, seed) in [(30, 11), (150, 12)] {
        let b = bundle_with(t, seed, InputSet::TorquesKinematics);
        let mut scorer = Scorer::from_bundle(&b).unwrap();
        assert_eq!((scorer.channels(), scorer.context_channels()), (12, 12));
        let mut rng = StdRng::seed_from_u64(seed + 100);
        let x: Vec<f32> = (0..t as usize * 24)
            .map(|_| rng.gen_range(-2.0..2.0))
            .collect();
        assert_matches_reference(&mut scorer, &b, &x, &format!("T={t} with context"));
    }
}

#[test]
fn the_score_reads_the_reconstructed_channels_only() {
    let b = bundle_with(30, 13, InputSet::TorquesKinematics);
    let m = &b.manifest;
    let mut scorer = Scorer::from_bundle(&b).unwrap();
    let mut rng = StdRng::seed_from_u64(6);
    // Context values far outside anything the torques reach: counted, they would dominate.
    let raw: Vec<f32> = (0..30 * 24)
        .map(|k| {
            if k % 24 < 12 {
                rng.gen_range(-40.0..40.0)
            } else {
                rng.gen_range(-4000.0..4000.0)
            }
        })
        .collect();
    let s = scorer.score(&raw).unwrap();
    let x_hat = scorer.reconstruction().to_vec();
    assert_eq!(x_hat.len(), 30 * 12, "only the torques are reconstructed");
    let error: f32 = raw
        .chunks(24)
        .zip(x_hat.chunks(12))
        .flat_map(|(r, y)| {
            (0..12).map(move |c| {
                ((r[c] - m.normalization.mean[c]) / m.normalization.std[c] - y[c]).abs()
            })
        })
        .sum();
    assert!(
        (s.error - error).abs() < 1e-3 * error,
        "{} vs {error}",
        s.error
    );
    assert_eq!(scorer.contributions().len(), 12);
    assert!((scorer.contributions().iter().sum::<f32>() - 1.0).abs() < 1e-5);
}

#[test]
fn other_layer_widths_take_the_generic_kernels_and_still_match() {
    // H = L = 8: neither the 96-gate LSTM kernel nor the 24-wide MAF kernel applies.
    let mut rng = StdRng::seed_from_u64(31);
    let mut m = test_util::manifest(RobotId::new("arm-01").unwrap(), 1, 30);
    m.architecture.hidden_size = 8;
    m.architecture.latent_size = 8;
    let w = test_util::random_weights(&m, &mut rng);
    let key = TrainerKey::from_seed([4; 32]);
    let b = UnsignedBundle::new(m, w)
        .unwrap()
        .sign(&key)
        .verify(&TrustedKeys::new([key.public_key()]), &Default::default())
        .unwrap();
    let mut scorer = Scorer::from_bundle(&b).unwrap();
    let x: Vec<f32> = (0..30 * 12).map(|_| rng.gen_range(-2.0..2.0)).collect();
    assert_matches_reference(&mut scorer, &b, &x, "H = L = 8");
}

#[test]
fn score_error_and_contributions_follow_their_definitions() {
    let b = bundle(30, 9);
    let mut scorer = Scorer::from_bundle(&b).unwrap();
    let m = &b.manifest;
    let mut rng = StdRng::seed_from_u64(5);
    let raw: Vec<f32> = (0..30 * 12).map(|_| rng.gen_range(-40.0..40.0)).collect();
    let s = scorer.score(&raw).unwrap();
    let norm: Vec<f32> = raw
        .iter()
        .enumerate()
        .map(|(k, v)| (v - m.normalization.mean[k % 12]) / m.normalization.std[k % 12])
        .collect();
    let x_hat = scorer.reconstruction().to_vec();
    let error: f32 = norm.iter().zip(&x_hat).map(|(a, b)| (a - b).abs()).sum();
    assert!((s.error - error).abs() < 1e-3 * error);
    assert!((s.score - (error - m.calibration.mu) / m.calibration.sigma).abs() < 1e-3);
    assert_eq!(s.is_anomalous, s.score > m.calibration.threshold);
    let total: f32 = scorer.contributions().iter().sum();
    assert!((total - 1.0).abs() < 1e-5);
    // The reconstruction of the normalized window equals the one score() used.
    assert_eq!(scorer.reconstruct_normalized(&norm).unwrap(), &x_hat[..]);
    // Threshold changes without reloading.
    scorer.set_threshold(s.score + 1.0);
    assert!(!scorer.score(&raw).unwrap().is_anomalous);
}

#[test]
fn worst_channel_and_smoothing_score_as_the_bundle_says() {
    let mut b = bundle(30, 12);
    let stats = |mu: f32, sigma: f32| sentinel_protocol::ChannelStats {
        mu: vec![mu; 12],
        sigma: vec![sigma; 12],
    };
    let rule = sentinel_protocol::ErrorScore::WorstChannelOrRipple {
        l1: stats(2.0, 0.5),
        ripple: stats(0.01, 0.02),
    };
    b.manifest.calibration.error_score = rule.clone();
    b.manifest.calibration.smoothing_windows = 2;
    let mut scorer = Scorer::from_bundle(&b).unwrap();
    let m = b.manifest.clone();
    let mut rng = StdRng::seed_from_u64(13);
    let windows: Vec<Vec<f32>> = (0..3)
        .map(|_| (0..30 * 12).map(|_| rng.gen_range(-40.0..40.0)).collect())
        .collect();
    let mut previous = None;
    for (i, raw) in windows.iter().enumerate() {
        let s = scorer.score(raw).unwrap();
        // The rule applied by hand to the residual of the scorer's own reconstruction.
        let residual: Vec<f32> = raw
            .iter()
            .zip(scorer.reconstruction())
            .enumerate()
            .map(|(k, (v, y))| (v - m.normalization.mean[k % 12]) / m.normalization.std[k % 12] - y)
            .collect();
        let l1 = (0..12)
            .map(|c| (sentinel_protocol::scoring::channel_l1(&residual, 12, c) - 2.0) / 0.5)
            .fold(f32::NEG_INFINITY, f32::max);
        let ripple = (0..12)
            .map(|c| (sentinel_protocol::scoring::channel_ripple(&residual, 12, c) - 0.01) / 0.02)
            .fold(f32::NEG_INFINITY, f32::max);
        let want = l1.max(ripple);
        assert!((s.window_score - want).abs() < 1e-3 * want.abs().max(1.0));
        let smoothed = previous.map_or(s.window_score, |p: f32| (p + s.window_score) / 2.0);
        assert!(
            (s.score - smoothed).abs() < 1e-4 * smoothed.abs().max(1.0),
            "window {i}"
        );
        previous = Some(s.window_score);
    }
    // After a gap the stream starts over: no averaging with the window before it.
    scorer.reset_stream();
    let s = scorer.score(&windows[0]).unwrap();
    assert_eq!(s.score, s.window_score);
}

#[test]
fn a_window_of_the_wrong_shape_is_a_typed_error() {
    let mut scorer = Scorer::from_bundle(&bundle(30, 1)).unwrap();
    let err = scorer.score(&[0.0; 11 * 30]).unwrap_err();
    assert!(matches!(
        err,
        ScorerError::WindowShape {
            found: 330,
            expected: 360,
            ..
        }
    ));
    assert!(err.to_string().contains("330 values, expected 360"));
}

#[test]
fn the_fused_and_portable_kernels_agree() {
    let b = bundle(150, 21);
    let mut fast = Scorer::from_bundle(&b).unwrap();
    let mut portable = Scorer::from_bundle(&b).unwrap();
    portable.use_portable_kernels();
    assert!(!portable.uses_avx2());
    let mut rng = StdRng::seed_from_u64(22);
    let x: Vec<f32> = (0..150 * 12).map(|_| rng.gen_range(-2.0..2.0)).collect();
    let a = fast.reconstruct_normalized(&x).unwrap().to_vec();
    let p = portable.reconstruct_normalized(&x).unwrap().to_vec();
    // The AVX2 build fuses multiply-adds (one rounding instead of two): equal within f32 noise.
    let worst = a
        .iter()
        .zip(&p)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
    assert!(worst < 1e-5, "max |fused - portable| = {worst}");
}

#[test]
fn weights_without_a_required_tensor_are_refused() {
    let b = bundle(30, 3);
    let mut w = b.weights.clone();
    w.remove("decoder.reconstruction.bias").unwrap();
    let err = sentinel_scorer::Generator::from_weights(&b.manifest.architecture, 12, 0, 30, &w)
        .unwrap_err();
    assert_eq!(
        err,
        ScorerError::MissingTensor("decoder.reconstruction.bias".into())
    );
}
