//! The modules against the spec: MADE masks, LSTM semantics, shapes, export round trip.

use burn::module::Param;
use burn::prelude::*;
use burn::tensor::TensorData;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use sentinel_model::cpu_device;
use sentinel_model::export::{architecture, from_weights, host, to_weights};
use sentinel_model::model::{Generator, LstmLayer, ModelConfig};
use sentinel_protocol::bundle::expected_tensors;

fn tensor2(values: Vec<f32>, shape: [usize; 2], device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values, shape), device)
}

fn generator(window: usize, seed: u64) -> (Generator, Device) {
    let device = cpu_device();
    let g = ModelConfig::new()
        .with_window(window)
        .init_generator(&device, seed);
    (g, device)
}

#[test]
fn made_output_at_a_step_ignores_that_step_and_all_earlier_ones() {
    let (g, device) = generator(30, 1);
    let made = &g.encoder.maf.made_layers[0];
    let t = 30;
    let base: Vec<f32> = (0..3 * t)
        .map(|i| ((i * 37 % 17) as f32 - 8.0) / 4.0)
        .collect();
    let out0 = host(made.forward(tensor2(base.clone(), [3, t], &device)));
    for k in [0, 1, 14, 28, 29] {
        let mut perturbed = base.clone();
        for row in 0..3 {
            perturbed[row * t + k] += 5.0;
        }
        let out = host(made.forward(tensor2(perturbed, [3, t], &device)));
        for row in 0..3 {
            for step in k..t {
                assert_eq!(
                    out[row * t + step],
                    out0[row * t + step],
                    "perturbing step {k} changed output step {step}"
                );
            }
            if k > 0 {
                let changed = (0..k).any(|s| out[row * t + s] != out0[row * t + s]);
                assert!(changed, "step {k} must influence some earlier output step");
            }
        }
    }
    // The exported weights carry the masks.
    let w = to_weights(&g);
    let e = w.get("encoder.maf.made_layers.0.encoder.weight").unwrap();
    let d = w.get("encoder.maf.made_layers.0.decoder.weight").unwrap();
    for o in 0..t {
        for i in 0..t {
            if o >= i {
                assert_eq!(e.data[o * t + i], 0.0);
            }
            if o > i {
                assert_eq!(d.data[o * t + i], 0.0);
            }
        }
    }
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

#[test]
fn lstm_steps_match_hand_computed_values() {
    // One input, one hidden unit; gate order i, f, g, o as in torch.nn.LSTM.
    let device = cpu_device();
    let w_ih = [0.5f32, -0.25, 0.75, 1.0];
    let w_hh = [0.1f32, 0.2, -0.3, 0.4];
    let b_ih = [0.05f32, 0.1, -0.05, 0.0];
    let b_hh = [0.0f32, 0.3, 0.02, -0.1];
    let layer = LstmLayer {
        weight_ih: Param::from_tensor(tensor2(w_ih.to_vec(), [4, 1], &device)),
        weight_hh: Param::from_tensor(tensor2(w_hh.to_vec(), [4, 1], &device)),
        bias_ih: Param::from_tensor(Tensor::from_data(
            TensorData::new(b_ih.to_vec(), [4]),
            &device,
        )),
        bias_hh: Param::from_tensor(Tensor::from_data(
            TensorData::new(b_hh.to_vec(), [4]),
            &device,
        )),
    };
    let xs = [0.8f32, -1.2, 0.3];
    // The composed path (per-step tensors) and the fused one (`[batch, T, in]`) must both match.
    let composed: Vec<f32> = layer
        .forward_steps(
            xs.iter()
                .map(|x| tensor2(vec![*x], [1, 1], &device))
                .collect(),
        )
        .into_iter()
        .map(|h| host(h)[0])
        .collect();
    let fused = host(layer.forward(Tensor::from_data(
        TensorData::new(xs.to_vec(), [1, 3, 1]),
        &device,
    )));
    assert!(sentinel_model::fused::has_fused_ops(&device));
    let (mut h, mut c) = (0f64, 0f64);
    for (step, x) in xs.iter().enumerate() {
        let gate = |k: usize| {
            f64::from(w_ih[k]) * f64::from(*x)
                + f64::from(w_hh[k]) * h
                + f64::from(b_ih[k])
                + f64::from(b_hh[k])
        };
        let (i, f, g, o) = (
            sigmoid(gate(0)),
            sigmoid(gate(1)),
            gate(2).tanh(),
            sigmoid(gate(3)),
        );
        c = f * c + i * g;
        h = o * c.tanh();
        for (path, out) in [("composed", &composed), ("fused", &fused)] {
            let got = f64::from(out[step]);
            assert!((got - h).abs() < 1e-6, "{path} step {step}: {got} vs {h}");
        }
    }
    // The first step written out: i = σ(0.45), g = tanh(0.57), o = σ(0.7), c = i·g, h = o·tanh(c).
    let c1 = sigmoid(0.45) * 0.57f64.tanh();
    let h1 = sigmoid(0.7) * c1.tanh();
    assert!((f64::from(fused[0]) - h1).abs() < 1e-6);
    assert!((h1 - 0.2036).abs() < 1e-3, "{h1}");
}

#[test]
fn shapes_and_exported_tensors_for_every_window_length() {
    for t in [30, 75, 150] {
        let (g, device) = generator(t, 2);
        let x = Tensor::<3>::zeros([2, t, 12], &device);
        let r = g.forward(x, None, None);
        assert_eq!(r.x_hat.dims(), [2, t, 12]);
        assert_eq!(r.posterior.mean.dims(), [2, t, 24]);
        assert_eq!(r.posterior.log_var.dims(), [2, t, 24]);
        let arch = architecture(&g);
        let w = to_weights(&g);
        w.check(&arch, 12, 0, t).unwrap();
        assert_eq!(w.len(), expected_tensors(&arch, 12, 0, t).len());
        let d = ModelConfig::new()
            .with_window(t)
            .init_discriminator(&device, 2);
        assert_eq!(d.logits(r.posterior.mean).dims(), [2 * t, 1]);
    }
}

#[test]
fn export_then_import_gives_the_same_weights_and_outputs() {
    let (g, device) = generator(30, 3);
    let w = to_weights(&g);
    let back = from_weights(&w, &architecture(&g), 12, 0, 30, &device).unwrap();
    assert_eq!(to_weights(&back), w);
    let x = Tensor::<3>::from_data(
        TensorData::new(
            (0..2 * 30 * 12)
                .map(|i| (i as f32 * 0.37).sin())
                .collect::<Vec<f32>>(),
            [2, 30, 12],
        ),
        &device,
    );
    assert_eq!(
        host(g.forward(x.clone(), None, None).x_hat),
        host(back.forward(x, None, None).x_hat)
    );
    // A window length the MAF was not built for is refused with both numbers.
    let err = from_weights(&w, &architecture(&g), 12, 0, 75, &device).unwrap_err();
    assert!(err.to_string().contains("75"), "{err}");
}

#[test]
fn unmasked_torch_weights_are_masked_on_import() {
    let (g, device) = generator(30, 4);
    let mut w = to_weights(&g);
    // A PyTorch state_dict holds the raw parameters: fill the masked-out triangle.
    let e = w
        .get_mut("encoder.maf.made_layers.1.encoder.weight")
        .unwrap();
    for v in e.data.iter_mut() {
        if *v == 0.0 {
            *v = 0.7;
        }
    }
    let imported = from_weights(&w, &architecture(&g), 12, 0, 30, &device).unwrap();
    assert_eq!(to_weights(&imported), to_weights(&g));
}

#[test]
fn bad_torch_state_dicts_and_too_little_data_get_typed_errors() {
    use sentinel_model::export::{read_torch_state_dict, ImportError};
    use sentinel_model::pipeline::{fit, FitError, FitOptions};
    use sentinel_protocol::bundle::{Architecture, BundleError};
    let arch = Architecture::sparse_maf_aae(12);
    let err = read_torch_state_dict(b"not safetensors", &arch, 12).unwrap_err();
    assert!(
        matches!(err, ImportError::Weights(BundleError::Malformed { .. })),
        "{err}"
    );

    // A required tensor stored as f16 is refused by name.
    let (g, _) = generator(30, 5);
    let mut w = to_weights(&g);
    w.remove("decoder.reconstruction.bias");
    let mut views: Vec<(String, safetensors::tensor::TensorView<'_>)> = Vec::new();
    let half = [0u8; 24];
    views.push((
        "decoder.reconstruction.bias".into(),
        safetensors::tensor::TensorView::new(safetensors::Dtype::F16, vec![12], &half).unwrap(),
    ));
    let f16_file = {
        let owned: Vec<(String, Vec<usize>, Vec<u8>)> = w
            .iter()
            .map(|(n, t)| {
                (
                    n.to_string(),
                    t.shape.clone(),
                    t.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
                )
            })
            .collect();
        for (n, shape, bytes) in &owned {
            views.push((
                n.clone(),
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), bytes)
                    .unwrap(),
            ));
        }
        safetensors::serialize(views, None).unwrap()
    };
    let err = read_torch_state_dict(&f16_file, &arch, 12).unwrap_err();
    assert!(
        err.to_string().contains("decoder.reconstruction.bias"),
        "{err}"
    );

    // A missing tensor is named when the generator is built.
    let dict = read_torch_state_dict(&w.to_safetensors(), &arch, 12).unwrap();
    let err = from_weights(&dict.weights, &arch, 12, 0, dict.window, &cpu_device()).unwrap_err();
    assert!(
        err.to_string().contains("decoder.reconstruction.bias"),
        "{err}"
    );

    // One normal sample cannot be both trained and calibrated on.
    let options = FitOptions::recommended(sentinel_protocol::Rate::Hz10);
    let one = sentinel_dataset::Frames::from_rows(&[[0f32; 30]; 40]);
    let no_progress = &sentinel_model::training::no_progress;
    let err = fit(&[&one], &options, &cpu_device(), no_progress).unwrap_err();
    assert!(matches!(err, FitError::TooFewSamples(1)), "{err}");
    // Frames that are not the model's inputs are refused by shape, before any training.
    let torques = sentinel_dataset::Frames::from_rows(&[[0f32; 12]; 40]);
    let err = fit(&[&torques, &torques], &options, &cpu_device(), no_progress).unwrap_err();
    assert!(
        matches!(
            err,
            FitError::InputShape {
                expected_context: 1..,
                found_context: 0,
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn a_generator_reading_context_only_ignores_the_reconstructed_channels() {
    let device = cpu_device();
    let config = ModelConfig::new().with_window(30).with_context(6);
    let g = config.init_generator(&device, 3).reading_context_only();
    let mut rng = StdRng::seed_from_u64(4);
    let mut values = |k: usize| -> Vec<f32> { (0..k).map(|_| rng.gen_range(-2.0..2.0)).collect() };
    let context = Tensor::<3>::from_data(TensorData::new(values(2 * 30 * 6), [2, 30, 6]), &device);
    let x = Tensor::<3>::from_data(TensorData::new(values(2 * 30 * 12), [2, 30, 12]), &device);
    let other = Tensor::<3>::from_data(TensorData::new(values(2 * 30 * 12), [2, 30, 12]), &device);
    let a = host(g.forward(x, Some(&context), None).x_hat);
    let b = host(g.forward(other, Some(&context), None).x_hat);
    assert_eq!(a, b, "the torques never reach the reconstruction");
    // The context does.
    let shifted = context.add_scalar(1.0);
    let c = host(
        g.forward(Tensor::zeros([2, 30, 12], &device), Some(&shifted), None)
            .x_hat,
    );
    assert_ne!(a, c);
    // Only the torques' columns of the first encoder layer are zero.
    let w = host(g.encoder.lstm.layers[0].weight_ih.val());
    assert!(w
        .chunks(18)
        .all(|row| row[..12].iter().all(|v| *v == 0.0) && row[12..].iter().any(|v| *v != 0.0)));
}
