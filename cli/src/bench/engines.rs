//! Other engines on the scorer's weights, batch 1: burn's CPU forward and a PyTorch forward
//! (scripts/torch_forward_bench.py), for the side-by-side ratios.

use std::time::Instant;

use anyhow::Context;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use sentinel_protocol::VerifiedBundle;
use sentinel_scorer::Scorer;
use serde::Serialize;

/// Another engine's latency on the same weights, batch 1.
#[derive(Debug, Serialize)]
pub(super) struct EngineLatency {
    pub(super) engine: String,
    pub(super) windows: usize,
    pub(super) mean_ms: f64,
    pub(super) median_ms: f64,
    pub(super) p99_ms: f64,
    /// Its median over the scorer's median.
    pub(super) slower_than_scorer: f64,
}

pub(super) fn burn_latency(bundle: &VerifiedBundle, n: usize) -> anyhow::Result<(f64, f64, f64)> {
    let device = sentinel_model::cpu_device();
    let m = &bundle.manifest;
    let t = m.window.length as usize;
    let (n_rec, n_ctx) = (m.channels.len(), m.context_channels.len());
    let generator = sentinel_model::export::from_weights(
        &bundle.weights,
        &m.architecture,
        n_rec,
        n_ctx,
        t,
        &device,
    )?;
    let mut rng = StdRng::seed_from_u64(7);
    let pool: Vec<sentinel_model::data::Windows> = (0..16)
        .map(|_| {
            let values: Vec<f32> = (0..t * (n_rec + n_ctx))
                .map(|_| rng.gen_range(-3.0..3.0))
                .collect();
            sentinel_model::data::Windows::from_interleaved(&values, t, n_rec, n_ctx)
        })
        .collect();
    let run = |w| {
        sentinel_model::inference::reconstruct(
            &generator,
            w,
            &device,
            sentinel_model::inference::Sampling::Deterministic,
        )
    };
    for w in pool.iter().take(5) {
        run(w);
    }
    let mut ms: Vec<f64> = pool
        .iter()
        .cycle()
        .take(n)
        .map(|w| {
            let t0 = Instant::now();
            let out = run(w);
            let elapsed = t0.elapsed().as_secs_f64() * 1e3;
            std::hint::black_box(out);
            elapsed
        })
        .collect();
    Ok(summarize(&mut ms))
}

/// (mean, median, p99) of latencies in ms.
pub(super) fn summarize(ms: &mut [f64]) -> (f64, f64, f64) {
    ms.sort_by(f64::total_cmp);
    let pick = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
    (
        ms.iter().sum::<f64>() / ms.len() as f64,
        pick(0.5),
        pick(0.99),
    )
}

pub(super) fn torch_latency(
    bundle: &VerifiedBundle,
    n: usize,
) -> anyhow::Result<(String, f64, f64, f64)> {
    let dir = std::env::temp_dir().join(format!("sentinel-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let weights = dir.join(format!(
        "weights-{}.safetensors",
        bundle.manifest.window.length
    ));
    std::fs::write(&weights, bundle.weights.to_safetensors())?;
    let script =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/torch_forward_bench.py");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg("--weights")
        .arg(&weights)
        .args([
            "--t",
            &bundle.manifest.window.length.to_string(),
            "--windows",
            &n.to_string(),
        ])
        .output()
        .context("running python3 (install torch with scripts/bench-scorer.sh)")?;
    std::fs::remove_dir_all(&dir).ok();
    anyhow::ensure!(
        out.status.success(),
        "{} failed: {}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)?;
    let f = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    // Parity: PyTorch's own LSTM/GELU on our exported weights reconstructs the probe window
    // as our scorer does.
    let theirs: Vec<f32> = v["probe_reconstruction"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|x| x.as_f64())
                .map(|x| x as f32)
                .collect()
        })
        .unwrap_or_default();
    let t = bundle.manifest.window.length as usize;
    let probe: Vec<f32> = (0..t)
        .flat_map(|i| (0..12).map(move |c| (0.1 * i as f32 + c as f32).sin()))
        .collect();
    let mut scorer = Scorer::from_bundle(bundle)?;
    let ours = scorer.reconstruct_normalized(&probe)?.to_vec();
    anyhow::ensure!(
        theirs.len() == ours.len(),
        "pytorch returned {} values, expected {}",
        theirs.len(),
        ours.len()
    );
    let scale = ours.iter().fold(0f32, |m, x| m.max(x.abs())).max(1e-6);
    let worst = ours
        .iter()
        .zip(&theirs)
        .fold(0f32, |m, (a, b)| m.max((a - b).abs()))
        / scale;
    anyhow::ensure!(
        worst < 1e-4,
        "the scorer and PyTorch disagree on the probe window: max relative difference {worst:e}"
    );
    Ok((
        format!("pytorch {}", v["torch"].as_str().unwrap_or("?")),
        f("mean_ms"),
        f("median_ms"),
        f("p99_ms"),
    ))
}
