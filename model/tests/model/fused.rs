//! The fused LSTM recurrence against the composed one: the same hidden states and the same
//! gradients for every parameter and for the input, through a two-layer stack, so the
//! hand-written backpropagation through time is checked against burn's own autodiff.

use burn::module::Param;
use burn::prelude::*;
use burn::tensor::TensorData;
use sentinel_model::cpu_device;
use sentinel_model::export::host;
use sentinel_model::fused::{composed_recurrence, has_fused_ops};
use sentinel_model::model::{split_steps, stack_steps, Lstm, LstmLayer};

/// Deterministic values in about ±`scale`, different per `salt`.
fn values(n: usize, salt: usize, scale: f32) -> Vec<f32> {
    (0..n)
        .map(|i| {
            let k = (i * 7919 + salt * 104_729) % 2003;
            (k as f32 / 1001.0 - 1.0) * scale
        })
        .collect()
}

fn param<const D: usize>(shape: [usize; D], salt: usize, device: &Device) -> Param<Tensor<D>> {
    let n = shape.iter().product();
    Param::from_tensor(Tensor::from_data(
        TensorData::new(values(n, salt, 0.6), shape),
        device,
    ))
}

fn layer(input: usize, hidden: usize, salt: usize, device: &Device) -> LstmLayer {
    LstmLayer {
        weight_ih: param([4 * hidden, input], salt, device),
        weight_hh: param([4 * hidden, hidden], salt + 1, device),
        bias_ih: param([4 * hidden], salt + 2, device),
        bias_hh: param([4 * hidden], salt + 3, device),
    }
}

fn assert_close(what: &str, got: &[f32], want: &[f32]) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let worst = got
        .iter()
        .zip(want)
        .map(|(g, w)| (g - w).abs() / (1.0 + w.abs()))
        .fold(0f32, f32::max);
    assert!(worst < 2e-5, "{what}: worst relative difference {worst}");
}

#[test]
fn fused_recurrence_matches_the_composed_one_in_values_and_every_gradient() {
    // 4H = 16 fills the backward's dot products exactly; 4H = 20 leaves them a tail.
    for hidden in [4, 5] {
        recurrence_matches_the_composed_one(hidden);
    }
}

fn recurrence_matches_the_composed_one(hidden: usize) {
    let device = cpu_device().autodiff();
    assert!(has_fused_ops(&device));
    let (batch, steps, input) = (3, 11, 5);
    let lstm = Lstm {
        layers: vec![
            layer(input, hidden, 1, &device),
            layer(hidden, hidden, 5, &device),
        ],
    };
    let x_values = values(batch * steps * input, 9, 1.5);
    let weights = Tensor::<3>::from_data(
        TensorData::new(
            values(batch * steps * hidden, 10, 1.0),
            [batch, steps, hidden],
        ),
        &device,
    );

    // The same loss, sum(h ⊙ weights), through each path.
    let run = |fused: bool| {
        let x = Tensor::<3>::from_data(
            TensorData::new(x_values.clone(), [batch, steps, input]),
            &device,
        )
        .require_grad();
        let h = if fused {
            lstm.forward(x.clone())
        } else {
            stack_steps(lstm.forward_steps(split_steps(x.clone())))
        };
        let loss = (h.clone() * weights.clone()).sum();
        let grads = loss.backward();
        let mut out = vec![("h".to_string(), host(h.inner()))];
        out.push(("x".into(), host(x.grad(&grads).unwrap())));
        for (l, layer) in lstm.layers.iter().enumerate() {
            out.push((
                format!("layer {l} weight_ih"),
                host(layer.weight_ih.val().grad(&grads).unwrap()),
            ));
            out.push((
                format!("layer {l} weight_hh"),
                host(layer.weight_hh.val().grad(&grads).unwrap()),
            ));
            out.push((
                format!("layer {l} bias_ih"),
                host(layer.bias_ih.val().grad(&grads).unwrap()),
            ));
            out.push((
                format!("layer {l} bias_hh"),
                host(layer.bias_hh.val().grad(&grads).unwrap()),
            ));
        }
        out
    };
    let fused = run(true);
    let composed = run(false);
    assert_eq!(fused.len(), 10);
    for ((what, got), (_, want)) in fused.iter().zip(&composed) {
        assert!(
            want.iter().any(|v| v.abs() > 1e-3),
            "{what}: the reference is all but zero"
        );
        assert_close(&format!("H = {hidden}, {what}"), got, want);
    }
}

#[test]
fn fused_recurrence_runs_without_autodiff_and_matches() {
    let device = cpu_device();
    let (batch, steps, input, hidden) = (2, 7, 3, 6);
    let layer = layer(input, hidden, 20, &device);
    let x = Tensor::<3>::from_data(
        TensorData::new(
            values(batch * steps * input, 30, 2.0),
            [batch, steps, input],
        ),
        &device,
    );
    let fused = host(layer.forward(x.clone()));
    let composed = host(stack_steps(layer.forward_steps(split_steps(x.clone()))));
    assert_close("h", &fused, &composed);
    // The fallback other backends take, from the same input projection.
    let projection = x
        .reshape([batch * steps, input])
        .matmul(layer.weight_ih.val().transpose())
        + (layer.bias_ih.val() + layer.bias_hh.val()).unsqueeze::<2>();
    let projection = projection.reshape([batch, steps, 4 * hidden]);
    let fallback = host(composed_recurrence(projection, layer.weight_hh.val()));
    assert_close("h (composed_recurrence)", &fallback, &composed);
}

#[test]
fn fused_gelu_matches_burns_in_value_and_gradient() {
    let device = cpu_device().autodiff();
    let n = 3 * 1000;
    // Spans both tails (saturation at ±9) and the curved middle.
    let x_values: Vec<f32> = (0..n).map(|i| (i as f32 / n as f32 - 0.5) * 18.0).collect();
    let weights = Tensor::<2>::from_data(TensorData::new(values(n, 3, 1.0), [3, 1000]), &device);
    let run = |fused: bool| {
        let x = Tensor::<2>::from_data(TensorData::new(x_values.clone(), [3, 1000]), &device)
            .require_grad();
        let y = if fused {
            sentinel_model::fused::gelu(x.clone())
        } else {
            burn::tensor::activation::gelu(x.clone())
        };
        let grads = (y.clone() * weights.clone()).sum().backward();
        (host(y.inner()), host(x.grad(&grads).unwrap()))
    };
    let (y, dx) = run(true);
    let (y_ref, dx_ref) = run(false);
    for (what, got, want) in [("gelu", &y, &y_ref), ("d gelu", &dx, &dx_ref)] {
        let worst = got
            .iter()
            .zip(want)
            .map(|(g, w)| (g - w).abs())
            .fold(0f32, f32::max);
        assert!(worst < 2e-6, "{what}: worst absolute difference {worst}");
    }
}

#[test]
#[should_panic(expected = "lstm_recurrence: projection has 8 gate values per step")]
fn mismatched_recurrence_shapes_are_refused_with_both_shapes_named() {
    let device = cpu_device();
    let projection = Tensor::<3>::zeros([1, 3, 8], &device);
    let weight_hh = Tensor::<2>::zeros([12, 3], &device);
    let _ = sentinel_model::fused::lstm_recurrence(projection, weight_hh);
}
