//! `sentinel bench scorer`: per-window latency of the agent's scorer (single thread) for the four
//! rate configurations, the streaming cost, and batch throughput.
//!
//! Side by side with burn's CPU forward and PyTorch arrives with the model issue; until then
//! this reports the scorer alone, on random PyTorch-initialized weights (or `--model`).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use sentinel_protocol::{
    test_util, ModelBundle, RobotId, TrainerKey, TrustedKeys, UnsignedBundle, VerifiedBundle,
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
}

fn bench_training(args: TrainingBenchArgs) -> anyhow::Result<()> {
    use rand::Rng;
    use sentinel_model::data::{SampleWindows, Windows};
    use sentinel_model::model::ModelConfig;
    use sentinel_model::training::TrainingConfig;
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let n = args.batch * (args.steps + 1);
    let windows = Windows {
        data: (0..n * args.window * 12)
            .map(|_| rng.gen_range(-2.0f32..2.0))
            .collect(),
        length: args.window,
    };
    // One "sample" per step's worth of windows, one sample per batch.
    let data = SampleWindows {
        windows,
        offsets: (0..=args.steps + 1).map(|i| i * args.batch).collect(),
    };
    let config = TrainingConfig::paper_100hz(ModelConfig::new().with_window(args.window))
        .with_epochs(1)
        .with_batch_samples(1);
    let started = std::time::Instant::now();
    let outcome = sentinel_model::training::train(
        &config,
        &sentinel_model::cpu_device(),
        &data,
        &indicatif::ProgressBar::hidden(),
    );
    let total = started.elapsed().as_secs_f64();
    anyhow::ensure!(outcome.history[0].loss_g.is_finite(), "training diverged");
    // Includes the warm-up step: (steps + 1) steps in `total`.
    let per_step = total / (args.steps + 1) as f64;
    let per_window = per_step / args.batch as f64;
    println!(
        "burn flex: {:.0} ms per step of {} windows (T={}), {:.0} windows/s, epoch of {} windows ~ {:.1} s",
        per_step * 1e3,
        args.batch,
        args.window,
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
}

fn random_bundle(steps: u32, seed: u64) -> VerifiedBundle {
    let mut rng = StdRng::seed_from_u64(seed);
    let manifest = test_util::manifest(RobotId::new("bench").expect("valid id"), 1, steps);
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
    let len = scorer.steps() * scorer.channels();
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
    })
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
        reports.push(measure(
            &path.display().to_string(),
            &bundle,
            args.windows,
            w.stride as f64 / w.rate_hz as f64,
        )?);
    } else {
        // The four published configurations: (name, T_W, stride in seconds).
        for (i, (name, steps, stride_s)) in [
            ("100 Hz", 150, 0.5),
            ("50 Hz", 150, 1.0),
            ("25 Hz", 75, 1.0),
            ("10 Hz", 30, 1.0),
        ]
        .into_iter()
        .enumerate()
        {
            reports.push(measure(
                name,
                &random_bundle(steps, i as u64),
                args.windows,
                stride_s,
            )?);
        }
    }
    println!(
        "{:<8} {:>4} {:>9} {:>10} {:>8} {:>8} {:>10} {:>12}",
        "config", "T", "mean ms", "median ms", "p99 ms", "max ms", "core/robot", "windows/s"
    );
    for r in &reports {
        println!(
            "{:<8} {:>4} {:>9.3} {:>10.3} {:>8.3} {:>8.3} {:>9.3}% {:>12.0}",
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
        "single thread, {} windows each; core/robot = median latency / stride",
        args.windows
    );
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&reports)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
