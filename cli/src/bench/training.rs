//! `sentinel bench training`: the burn model's training throughput (forward, backward and both
//! AdamW steps) on random windows of the paper's shapes.

use rand::SeedableRng;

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

pub(super) fn bench_training(args: TrainingBenchArgs) -> anyhow::Result<()> {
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
