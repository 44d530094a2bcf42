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

mod busy;
mod engines;
mod training;

pub use busy::BusyBenchArgs;
use engines::{burn_latency, summarize, torch_latency, EngineLatency};
pub use training::TrainingBenchArgs;

/// Benchmarks.
#[derive(clap::Subcommand, Debug)]
pub enum BenchCommand {
    /// Scorer latency per window and throughput.
    Scorer(Box<ScorerBenchArgs>),
    /// Training throughput of the burn model (forward + backward + both AdamW steps) on random
    /// windows of the paper's shapes.
    Training(TrainingBenchArgs),
    /// Scoring latency with every core busy (a CPU hog per core), under each placement of
    /// the scoring thread (`[scoring]`: core, nice, SCHED_FIFO) and without, side by side.
    Busy(BusyBenchArgs),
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

/// The machine's CPU as `/proc/cpuinfo` names it, with its core count: absolute figures
/// are only meaningful with it.
fn cpu_model() -> String {
    let cores = std::thread::available_parallelism().map_or(0, usize::from);
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|text| {
            text.lines()
                .find_map(|l| l.strip_prefix("model name"))
                .map(|rest| rest.trim_start_matches([' ', '\t', ':']).to_owned())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    format!("{model}, {cores} cores")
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
    let pool = window_pool(&scorer);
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
        BenchCommand::Training(args) => return training::bench_training(args),
        BenchCommand::Busy(args) => return busy::bench_busy(args),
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

/// 64 distinct random windows of `scorer`'s shape (seeded), so caches see realistic, changing
/// inputs.
pub(crate) fn window_pool(scorer: &Scorer) -> Vec<Vec<f32>> {
    let len = scorer.steps() * scorer.inputs();
    let mut rng = StdRng::seed_from_u64(7);
    (0..64)
        .map(|_| (0..len).map(|_| rng.gen_range(-40.0..40.0)).collect())
        .collect()
}
