//! `sentinel bench scorer`: per-window latency of the agent's scorer (single thread) for the four
//! rate configurations, the streaming cost, and batch throughput.
//!
//! Side by side (`--burn`, `--torch`, or scripts/bench-scorer.sh): burn's CPU forward and a
//! PyTorch forward of the same weights at batch 1, on random PyTorch-initialized weights (or
//! `--model`), with the ratios.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use sentinel_model::calibration::ScoringOptions;
use sentinel_protocol::{
    test_util, InputSet, ModelBundle, RobotId, TrainerKey, TrustedKeys, UnsignedBundle,
    VerifiedBundle,
};
use sentinel_scorer::Scorer;
use serde::Serialize;

/// Benchmarks.
#[derive(clap::Subcommand, Debug)]
pub enum BenchCommand {
    /// Scorer latency per window and throughput.
    Scorer(Box<ScorerBenchArgs>),
    /// Training throughput of the burn model (forward + backward + both AdamW steps) on random
    /// windows of the paper's shapes.
    Training(TrainingBenchArgs),
}

/// Options of `sentinel bench training`.
#[derive(clap::Args, Debug)]
pub struct TrainingBenchArgs {
    /// Windows per step (8 samples of about 20 windows at 100 Hz).
    #[arg(long, default_value_t = 160)]
    batch: usize,
    /// Window length T.
    #[arg(long, default_value_t = 150)]
    window: usize,
    /// Timed steps (after one warm-up step).
    #[arg(long, default_value_t = 6)]
    steps: usize,
    /// Windows per epoch, to print the epoch time (default: the 300-sample simulator set).
    #[arg(long, default_value_t = 4670)]
    epoch_windows: usize,
    /// Shards each step is split into, on parallel threads (default: the training default).
    #[arg(long)]
    shards: Option<usize>,
    /// Context channels conditioning the model (12 = joint positions and velocities; 0 = the
    /// paper's torque-only model).
    #[arg(long, default_value_t = 0)]
    context: usize,
}

fn bench_training(args: TrainingBenchArgs) -> anyhow::Result<()> {
    use rand::Rng;
    use sentinel_model::data::{SampleWindows, Windows};
    use sentinel_model::model::ModelConfig;
    use sentinel_model::training::TrainingConfig;
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let n = args.batch * (args.steps + 1);
    let mut values =
        |k: usize| -> Vec<f32> { (0..k).map(|_| rng.gen_range(-2.0f32..2.0)).collect() };
    let windows = Windows {
        data: values(n * args.window * 12),
        context: values(n * args.window * args.context),
        ..Windows::empty(args.window, 12, args.context)
    };
    // One "sample" per step's worth of windows, one sample per batch.
    let data = SampleWindows {
        windows,
        offsets: (0..=args.steps + 1).map(|i| i * args.batch).collect(),
    };
    let model = ModelConfig::new()
        .with_window(args.window)
        .with_context(args.context);
    let mut config = TrainingConfig::paper_100hz(model)
        .with_epochs(1)
        .with_batch_samples(1);
    if let Some(shards) = args.shards {
        config.shards = shards;
    }
    let started = std::time::Instant::now();
    let outcome = sentinel_model::training::train(
        &config,
        &sentinel_model::cpu_device(),
        &data,
        &sentinel_model::training::no_progress,
    );
    let total = started.elapsed().as_secs_f64();
    anyhow::ensure!(outcome.history[0].loss_g.is_finite(), "training diverged");
    // Includes the warm-up step: (steps + 1) steps in `total`.
    let per_step = total / (args.steps + 1) as f64;
    let per_window = per_step / args.batch as f64;
    println!(
        "burn flex: {:.0} ms per step of {} windows (T={}, {} context channels, {} shards), {:.0} windows/s, epoch of {} windows ~ {:.1} s",
        per_step * 1e3,
        args.batch,
        args.window,
        args.context,
        config.shards,
        1.0 / per_window,
        args.epoch_windows,
        per_window * args.epoch_windows as f64
    );
    Ok(())
}

/// Options of `sentinel bench scorer`.
#[derive(clap::Args, Debug)]
pub struct ScorerBenchArgs {
    /// Windows scored per configuration (after 200 warm-up windows).
    #[arg(long, default_value_t = 10_000)]
    windows: usize,
    /// Score this bundle (its own window length) instead of random weights at T = 150/150/75/30.
    #[arg(long, value_name = "BUNDLE")]
    model: Option<PathBuf>,
    /// Public key that signed `--model` (required with it).
    #[arg(long, value_name = "PUBLIC_KEY", requires = "model")]
    trust: Option<sentinel_protocol::PublicKey>,
    /// Write the figures as JSON here.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// Also time burn's CPU forward (the model crate's default backend) of the same weights at
    /// batch 1.
    #[arg(long)]
    burn: bool,
    /// Windows timed for burn (it is far slower than the scorer).
    #[arg(long, default_value_t = 300)]
    burn_windows: usize,
    /// Also time a PyTorch CPU forward of the same weights (one thread, inference mode) with
    /// scripts/torch_forward_bench.py; needs python3 with torch and safetensors
    /// (scripts/bench-scorer.sh installs them).
    #[arg(long)]
    torch: bool,
}

/// Another engine's latency on the same weights, batch 1.
#[derive(Debug, Serialize)]
struct EngineLatency {
    engine: String,
    windows: usize,
    mean_ms: f64,
    median_ms: f64,
    p99_ms: f64,
    /// Its median over the scorer's median.
    slower_than_scorer: f64,
}

fn burn_latency(bundle: &VerifiedBundle, n: usize) -> anyhow::Result<(f64, f64, f64)> {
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
fn summarize(ms: &mut [f64]) -> (f64, f64, f64) {
    ms.sort_by(f64::total_cmp);
    let pick = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
    (
        ms.iter().sum::<f64>() / ms.len() as f64,
        pick(0.5),
        pick(0.99),
    )
}

fn torch_latency(bundle: &VerifiedBundle, n: usize) -> anyhow::Result<(String, f64, f64, f64)> {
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

#[derive(Debug, Serialize)]
struct LatencyReport {
    config: String,
    window_steps: usize,
    windows: usize,
    mean_ms: f64,
    median_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    /// Share of one core needed to score one window per stride in real time.
    streaming_core_share: f64,
    /// Windows per second scoring back to back on one thread (many robots' windows).
    batch_windows_per_s: f64,
    /// burn and PyTorch on the same weights, when asked for.
    side_by_side: Vec<EngineLatency>,
}

/// A bundle with random weights reading `inputs`, scored as that configuration ships: the
/// torques alone with the paper's total error, a conditioned model with the recommended rule
/// (whose per-channel statistics cost time per window too).
fn random_bundle(steps: u32, seed: u64, inputs: InputSet) -> VerifiedBundle {
    let mut rng = StdRng::seed_from_u64(seed);
    let channels = inputs.channels();
    let mut manifest = test_util::with_inputs(
        test_util::manifest(RobotId::new("bench").expect("valid id"), 1, steps),
        &channels,
    );
    if inputs != InputSet::Torques {
        let n = channels.n_reconstructed();
        manifest.calibration.error_score = sentinel_protocol::ErrorScore::uniform(
            ScoringOptions::RECOMMENDED.error,
            sentinel_protocol::ChannelStats {
                mu: vec![1.0; n],
                sigma: vec![0.5; n],
            },
        );
    }
    let weights = test_util::random_weights(&manifest, &mut rng);
    let key = TrainerKey::from_seed([1; 32]);
    UnsignedBundle::new(manifest, weights)
        .expect("random weights match the architecture")
        .sign(&key)
        .verify(&TrustedKeys::new([key.public_key()]), &Default::default())
        .expect("a freshly signed bundle verifies")
}

fn measure(
    config: &str,
    bundle: &VerifiedBundle,
    n: usize,
    stride_s: f64,
) -> anyhow::Result<LatencyReport> {
    let mut scorer = Scorer::from_bundle(bundle)?;
    let len = scorer.steps() * scorer.inputs();
    let mut rng = StdRng::seed_from_u64(7);
    // A pool of distinct windows, so caches see realistic, changing inputs.
    let pool: Vec<Vec<f32>> = (0..64)
        .map(|_| (0..len).map(|_| rng.gen_range(-40.0..40.0)).collect())
        .collect();
    let mut sink = 0.0f32;
    for w in pool.iter().cycle().take(200) {
        sink += scorer.score(w)?.score;
    }
    let mut ms = Vec::with_capacity(n);
    let batch_start = Instant::now();
    for w in pool.iter().cycle().take(n) {
        let t = Instant::now();
        sink += scorer.score(w)?.score;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let batch_s = batch_start.elapsed().as_secs_f64();
    anyhow::ensure!(sink.is_finite(), "scores must be finite");
    ms.sort_by(f64::total_cmp);
    let pick = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
    let mean = ms.iter().sum::<f64>() / ms.len() as f64;
    Ok(LatencyReport {
        config: config.to_owned(),
        window_steps: scorer.steps(),
        windows: n,
        mean_ms: mean,
        median_ms: pick(0.5),
        p99_ms: pick(0.99),
        max_ms: pick(1.0),
        streaming_core_share: pick(0.5) / 1e3 / stride_s,
        batch_windows_per_s: n as f64 / batch_s,
        side_by_side: Vec::new(),
    })
}

fn side_by_side(
    r: &mut LatencyReport,
    bundle: &VerifiedBundle,
    args: &ScorerBenchArgs,
) -> anyhow::Result<()> {
    if args.burn {
        let (mean, median, p99) = burn_latency(bundle, args.burn_windows)?;
        r.side_by_side.push(EngineLatency {
            engine: "burn flex".into(),
            windows: args.burn_windows,
            mean_ms: mean,
            median_ms: median,
            p99_ms: p99,
            slower_than_scorer: median / r.median_ms,
        });
    }
    // The PyTorch script builds the paper's torque-only module.
    if args.torch && bundle.manifest.context_channels.is_empty() {
        let (engine, mean, median, p99) = torch_latency(bundle, args.windows.min(5000))?;
        r.side_by_side.push(EngineLatency {
            engine,
            windows: args.windows.min(5000),
            mean_ms: mean,
            median_ms: median,
            p99_ms: p99,
            slower_than_scorer: median / r.median_ms,
        });
    }
    Ok(())
}

/// The default conditioned model's cost against the torque-only one at T = 150, measured side
/// by side:
/// blocks of 250 windows alternate between the two scorers, so both see the same machine state.
fn conditioned_cost(args: &ScorerBenchArgs) -> anyhow::Result<()> {
    let t = sentinel_protocol::Rate::Hz100.paper_window().length;
    let mut scorers = [
        Scorer::from_bundle(&random_bundle(t, 0, InputSet::Torques))?,
        Scorer::from_bundle(&random_bundle(t, 0, InputSet::default()))?,
    ];
    let mut rng = StdRng::seed_from_u64(9);
    let pools: Vec<Vec<Vec<f32>>> = scorers
        .iter()
        .map(|s| {
            let len = s.steps() * s.inputs();
            (0..64)
                .map(|_| (0..len).map(|_| rng.gen_range(-40.0..40.0)).collect())
                .collect()
        })
        .collect();
    let mut ms = [Vec::new(), Vec::new()];
    let mut sink = 0.0f32;
    for block in 0..(2 * args.windows).div_ceil(250) {
        let k = block % 2;
        for w in pools[k].iter().cycle().skip(block).take(250) {
            let t0 = Instant::now();
            sink += scorers[k].score(w)?.score;
            ms[k].push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    anyhow::ensure!(sink.is_finite(), "scores must be finite");
    let [(_, torques, _), (_, conditioned, p99)] = ms.map(|mut m| summarize(&mut m));
    println!(
        "\nT = {t}, alternating blocks: {} ({} context channels, scored by {}) {conditioned:.3} ms median ({p99:.3} ms p99) vs torque-only (total error) {torques:.3} ms: {:.2}x",
        InputSet::default(),
        scorers[1].context_channels(),
        ScoringOptions::RECOMMENDED.error,
        conditioned / torques
    );
    Ok(())
}

/// What a candidate in shadow costs production (issue 20): at T = 150 with the default
/// conditioned model, blocks of 250 windows alternate between production alone and production
/// followed by a candidate (a second model of the same shape, as the agent's scoring thread runs
/// it), so both see the same machine state. Production's verdict comes before the candidate
/// runs, so its latency should not move; the window's whole cost doubles.
fn shadow_cost(args: &ScorerBenchArgs) -> anyhow::Result<()> {
    let t = sentinel_protocol::Rate::Hz100.paper_window().length;
    let mut production = Scorer::from_bundle(&random_bundle(t, 0, InputSet::default()))?;
    let mut candidate = Scorer::from_bundle(&random_bundle(t, 1, InputSet::default()))?;
    let mut rng = StdRng::seed_from_u64(11);
    let len = production.steps() * production.inputs();
    let pool: Vec<Vec<f32>> = (0..64)
        .map(|_| (0..len).map(|_| rng.gen_range(-40.0..40.0)).collect())
        .collect();
    // [production alone, production with a candidate, the whole window with a candidate]
    let mut ms = [Vec::new(), Vec::new(), Vec::new()];
    let mut sink = 0.0f32;
    for block in 0..(2 * args.windows).div_ceil(250) {
        let shadowed = block % 2 == 1;
        for w in pool.iter().cycle().skip(block).take(250) {
            let t0 = Instant::now();
            sink += production.score(w)?.score;
            let verdict = t0.elapsed().as_secs_f64() * 1e3;
            if shadowed {
                sink += candidate.score(w)?.score;
                ms[1].push(verdict);
                ms[2].push(t0.elapsed().as_secs_f64() * 1e3);
            } else {
                ms[0].push(verdict);
            }
        }
    }
    anyhow::ensure!(sink.is_finite(), "scores must be finite");
    let [(_, alone, alone_p99), (_, with, with_p99), (_, whole, whole_p99)] =
        ms.map(|mut m| summarize(&mut m));
    println!(
        "
T = {t}, alternating blocks, a candidate in shadow: production's verdict {with:.3} ms median ({with_p99:.3} ms p99) against {alone:.3} ms ({alone_p99:.3} ms p99) alone: {:.2}x median, {:.2}x p99; the whole window with the candidate {whole:.3} ms median ({whole_p99:.3} ms p99)",
        with / alone,
        with_p99 / alone_p99,
    );
    Ok(())
}

pub fn run(cmd: BenchCommand) -> anyhow::Result<()> {
    let args = match cmd {
        BenchCommand::Scorer(args) => *args,
        BenchCommand::Training(args) => return bench_training(args),
    };
    anyhow::ensure!(args.windows >= 100, "--windows must be at least 100");
    let mut reports = Vec::new();
    if let Some(path) = &args.model {
        let key = args
            .trust
            .context("--trust <PUBLIC_KEY> is required with --model")?;
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let bundle = ModelBundle::from_bytes(&bytes)?
            .verify(&TrustedKeys::new([key]), &Default::default())?;
        let w = bundle.manifest.window;
        let mut r = measure(
            &path.display().to_string(),
            &bundle,
            args.windows,
            w.stride as f64 / w.rate_hz as f64,
        )?;
        side_by_side(&mut r, &bundle, &args)?;
        reports.push(r);
    } else {
        // The four published configurations: the paper's window at each rate.
        for (i, rate) in sentinel_protocol::Rate::ALL.into_iter().enumerate() {
            let w = rate.paper_window();
            let stride_s = w.stride as f64 / w.rate_hz as f64;
            for inputs in [InputSet::Torques, InputSet::default()] {
                let bundle = random_bundle(w.length, i as u64, inputs);
                let name = match inputs {
                    InputSet::Torques => format!("{rate} Hz"),
                    _ => format!("{rate} Hz+c"),
                };
                let mut r = measure(&name, &bundle, args.windows, stride_s)?;
                side_by_side(&mut r, &bundle, &args)?;
                reports.push(r);
            }
        }
        conditioned_cost(&args)?;
        shadow_cost(&args)?;
    }
    println!(
        "{:<11} {:>4} {:>9} {:>10} {:>8} {:>8} {:>10} {:>12}",
        "config", "T", "mean ms", "median ms", "p99 ms", "max ms", "core/robot", "windows/s"
    );
    for r in &reports {
        println!(
            "{:<11} {:>4} {:>9.3} {:>10.3} {:>8.3} {:>8.3} {:>9.3}% {:>12.0}",
            r.config,
            r.window_steps,
            r.mean_ms,
            r.median_ms,
            r.p99_ms,
            r.max_ms,
            100.0 * r.streaming_core_share,
            r.batch_windows_per_s
        );
    }
    println!(
        "single thread, {} windows each; core/robot = median latency / stride; +c = conditioned on the default context (joint positions, velocities, target torques)",
        args.windows
    );
    if args.burn || args.torch {
        println!("\nsame weights, batch 1, one thread (PyTorch's reconstruction of a probe window matches the scorer's within 1e-4 relative):");
        println!(
            "{:<8} {:<22} {:>9} {:>10} {:>8} {:>14}",
            "config", "engine", "mean ms", "median ms", "p99 ms", "vs scorer"
        );
        for r in &reports {
            for e in &r.side_by_side {
                println!(
                    "{:<8} {:<22} {:>9.3} {:>10.3} {:>8.3} {:>13.1}x",
                    r.config, e.engine, e.mean_ms, e.median_ms, e.p99_ms, e.slower_than_scorer
                );
            }
        }
    }
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&reports)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
