//! `sentinel train` and `sentinel eval`: the model crate on voraus-AD-format parquet files.

use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use sentinel_model::calibration::ThresholdRule;
use sentinel_model::data::{Frame, Windowing};
use sentinel_model::evaluation::{evaluate, EvalReport};
use sentinel_model::inference::Sampling;
use sentinel_model::model::ModelConfig;
use sentinel_model::pipeline::{fit, FitOptions, TrainedModel};
use sentinel_model::training::TrainingConfig;
use sentinel_protocol::bundle::VerifyPolicy;
use sentinel_protocol::ids::RobotId;
use sentinel_protocol::signing::{PublicKey, TrustedKeys};
use sentinel_sim::baseline::ZScoreBaseline;
use sentinel_sim::voraus::{self, VorausSample};

/// Data to read.
#[derive(clap::Args, Debug, Clone)]
pub struct DataArgs {
    /// A voraus-AD-format parquet file (the real dataset or `sentinel sim` output).
    #[arg(long, value_name = "PARQUET")]
    data: PathBuf,
    /// Rate to train and score at: 100, 50, 25 or 10 Hz (every n-th frame of the 100 Hz file).
    #[arg(long, default_value_t = 100)]
    rate: u32,
}

/// Hyper-parameters; unset ones take the paper's preset for the rate.
#[derive(clap::Args, Debug, Clone)]
pub struct TrainArgs {
    /// Epochs (paper: 15).
    #[arg(long)]
    epochs: Option<usize>,
    /// Samples per batch; all their windows form one step (paper: 8).
    #[arg(long)]
    batch_samples: Option<usize>,
    /// Learning rate of both AdamW optimizers.
    #[arg(long)]
    lr: Option<f64>,
    /// Final weight of the adversarial term.
    #[arg(long)]
    max_beta: Option<f64>,
    /// Weight of the L1 penalty on the encoder.
    #[arg(long)]
    l1_weight: Option<f64>,
    /// MultiStepLR factor.
    #[arg(long)]
    gamma: Option<f64>,
    /// Seed of initialization, shuffling, noise and the calibration split.
    #[arg(long, default_value_t = 42)]
    seed: u64,
    /// Share of the training normals held out for calibration.
    #[arg(long, default_value_t = 0.2)]
    calibration_fraction: f64,
    /// Threshold rule: `far:RATE` (per-window false-alarm rate on calibration windows) or
    /// `fixed:AS`.
    #[arg(long, default_value = "far:0.001", value_parser = parse_rule)]
    threshold: ThresholdRule,
    /// Ablation: no MAF (the latent goes straight to the decoder).
    #[arg(long)]
    no_maf: bool,
    /// Ablation: no L1 sparsity penalty.
    #[arg(long)]
    no_l1: bool,
    /// Ablation: no adversarial term (the discriminator is not trained).
    #[arg(long)]
    no_adversarial: bool,
}

fn parse_rule(text: &str) -> Result<ThresholdRule, String> {
    ThresholdRule::parse(text)
        .ok_or_else(|| format!("`{text}`: expected far:RATE (0 <= RATE < 1) or fixed:VALUE"))
}

impl TrainArgs {
    fn options(&self, rate_hz: u32) -> anyhow::Result<FitOptions> {
        let Some(windowing) = Windowing::for_rate(rate_hz) else {
            bail!("--rate {rate_hz}: use 100, 50, 25 or 10");
        };
        let mut model = ModelConfig::new().with_window(windowing.length);
        if self.no_maf {
            model = model.with_flows(0);
        }
        let mut t = TrainingConfig::paper_preset(rate_hz, model).with_seed(self.seed);
        if let Some(v) = self.epochs {
            t = t.with_epochs(v);
        }
        if let Some(v) = self.batch_samples {
            t = t.with_batch_samples(v.max(1));
        }
        t.learning_rate = self.lr.unwrap_or(t.learning_rate);
        t.max_beta = self.max_beta.unwrap_or(t.max_beta);
        t.l1_weight = self.l1_weight.unwrap_or(t.l1_weight);
        t.gamma = self.gamma.unwrap_or(t.gamma);
        if self.no_l1 {
            t.l1_weight = 0.0;
        }
        if self.no_adversarial {
            t.adversarial = false;
        }
        Ok(FitOptions {
            rate_hz,
            windowing,
            training: t,
            calibration_fraction: self.calibration_fraction,
            threshold: self.threshold,
            backend: "flex".into(),
        })
    }

    fn variant(&self) -> &'static str {
        match (self.no_maf, self.no_l1, self.no_adversarial) {
            (false, false, false) => "faithful",
            (true, false, false) => "no MAF",
            (false, true, false) => "no L1",
            (false, false, true) => "no adversarial",
            _ => "custom ablation",
        }
    }
}

/// Options of `sentinel train`.
#[derive(clap::Args, Debug)]
pub struct TrainCmd {
    #[command(flatten)]
    data: DataArgs,
    #[command(flatten)]
    train: TrainArgs,
    /// Where to write the signed bundle.
    #[arg(long, value_name = "BUNDLE")]
    out: PathBuf,
    /// Trainer secret key (from `sentinel keygen`) that signs the bundle.
    #[arg(long, value_name = "KEY_FILE")]
    key: PathBuf,
    /// Robot the model is for.
    #[arg(long, default_value = "arm-00")]
    robot: RobotId,
    /// Bundle version (agents refuse versions older than the one they run).
    #[arg(long, default_value_t = 1)]
    version: u64,
}

/// Options of `sentinel eval`.
#[derive(clap::Args, Debug)]
pub struct EvalCmd {
    #[command(flatten)]
    data: DataArgs,
    #[command(flatten)]
    train: TrainArgs,
    /// Evaluate this bundle instead of training one.
    #[arg(long, value_name = "BUNDLE")]
    model: Option<PathBuf>,
    /// Trusted trainer public key for `--model` (without it the bundle's own signer is used,
    /// with a warning).
    #[arg(long, value_name = "PUBLIC_KEY")]
    trust: Option<PublicKey>,
    /// Also train and report the three ablations (no MAF, no L1, no adversarial).
    #[arg(long)]
    ablations: bool,
    /// Score with a random latent per window, as the original evaluation does.
    #[arg(long)]
    stochastic: bool,
    /// Where to write the JSON report.
    #[arg(long, default_value = "eval-report.json")]
    report: PathBuf,
}

fn read_data(args: &DataArgs) -> anyhow::Result<Vec<VorausSample>> {
    let started = Instant::now();
    let samples = voraus::read(&args.data, args.rate)
        .with_context(|| format!("reading {}", args.data.display()))?;
    tracing::info!(
        samples = samples.len(),
        rate_hz = args.rate,
        seconds = started.elapsed().as_secs_f64(),
        "read {}",
        args.data.display()
    );
    Ok(samples)
}

fn training_normals(samples: &[VorausSample]) -> Vec<&[Frame]> {
    samples
        .iter()
        .filter(|s| s.is_train() && !s.anomaly)
        .map(|s| s.torques.as_slice())
        .collect()
}

fn progress_bar() -> ProgressBar {
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} steps, ETA {eta} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar
}

fn train_model(
    samples: &[VorausSample],
    args: &TrainArgs,
    rate: u32,
) -> anyhow::Result<TrainedModel> {
    let normal = training_normals(samples);
    let options = args.options(rate)?;
    let bar = progress_bar();
    let started = Instant::now();
    let model = fit(&normal, &options, &sentinel_model::cpu_device(), &bar)?;
    bar.finish_and_clear();
    let windows = model.training.windows as f64 * model.history.len() as f64;
    tracing::info!(
        variant = args.variant(),
        seconds = started.elapsed().as_secs_f64(),
        windows_per_s = windows
            / model
                .history
                .iter()
                .map(|e| e.seconds)
                .sum::<f64>()
                .max(1e-9),
        mu = model.calibration.mu,
        sigma = model.calibration.sigma,
        threshold = model.calibration.threshold,
        "trained"
    );
    Ok(model)
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

pub fn train(cmd: TrainCmd) -> anyhow::Result<()> {
    let key = crate::keys_cmd::read_key(&cmd.key)?;
    let samples = read_data(&cmd.data)?;
    let model = train_model(&samples, &cmd.train, cmd.data.rate)?;
    let bundle = model
        .to_bundle(cmd.robot, cmd.version, now_ns())?
        .sign(&key);
    write_atomically(&cmd.out, &bundle.to_bytes())?;
    println!(
        "wrote {} (robot {}, version {}, {} training windows, threshold AS > {:.3} [{}])",
        cmd.out.display(),
        bundle.unverified_manifest()?.robot,
        cmd.version,
        model.training.windows,
        model.calibration.threshold,
        model.calibration.threshold_rule
    );
    Ok(())
}

fn write_atomically(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    use std::io::Write;
    let tmp = path.with_extension("tmp");
    let mut f =
        std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    f.write_all(bytes)?;
    f.sync_all()?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(())
}

fn load_model(path: &PathBuf, trust: Option<PublicKey>) -> anyhow::Result<TrainedModel> {
    let bundle = crate::bundle_cmd::read(path)?;
    let key = match trust {
        Some(k) => k,
        None => {
            let signer = bundle.signer()?;
            tracing::warn!(%signer, "no --trust given: trusting the bundle's own signer");
            signer
        }
    };
    let verified = bundle.verify(&TrustedKeys::new([key]), &VerifyPolicy::default())?;
    Ok(TrainedModel::from_bundle(
        &verified,
        &sentinel_model::cpu_device(),
    )?)
}

/// The z-score baseline on the same split, for the side-by-side line.
fn baseline_mean_auroc(samples: &[VorausSample]) -> f64 {
    let baseline = ZScoreBaseline::fit(training_normals(samples));
    let test: Vec<&VorausSample> = samples.iter().filter(|s| !s.is_train()).collect();
    let normal: Vec<f64> = test
        .iter()
        .filter(|s| !s.anomaly)
        .map(|s| baseline.score(&s.torques))
        .collect();
    let mut aurocs = Vec::new();
    for c in sentinel_sim::Category::ANOMALIES {
        let a: Vec<f64> = test
            .iter()
            .filter(|s| s.anomaly && s.category == c as i64)
            .map(|s| baseline.score(&s.torques))
            .collect();
        if !a.is_empty() && !normal.is_empty() {
            aurocs.push(sentinel_sim::baseline::auroc(&normal, &a));
        }
    }
    aurocs.iter().sum::<f64>() / aurocs.len().max(1) as f64
}

pub fn eval(cmd: EvalCmd) -> anyhow::Result<()> {
    let samples = read_data(&cmd.data)?;
    let test: Vec<&VorausSample> = samples.iter().filter(|s| !s.is_train()).collect();
    if test.is_empty() {
        bail!(
            "{} has no test samples (setting != 72)",
            cmd.data.data.display()
        );
    }
    let sampling = if cmd.stochastic {
        Sampling::Stochastic {
            seed: cmd.train.seed,
        }
    } else {
        Sampling::Deterministic
    };
    let device = sentinel_model::cpu_device();
    let mut variants: Vec<(
        String,
        EvalReport,
        Vec<sentinel_model::training::EpochStats>,
    )> = Vec::new();
    if let Some(path) = &cmd.model {
        let model = load_model(path, cmd.trust)?;
        variants.push((
            format!("bundle {}", path.display()),
            evaluate(&model, &test, &device, sampling),
            Vec::new(),
        ));
    } else {
        let mut runs = vec![cmd.train.clone()];
        if cmd.ablations {
            for k in 0..3 {
                let mut a = cmd.train.clone();
                a.no_maf = k == 0;
                a.no_l1 = k == 1;
                a.no_adversarial = k == 2;
                runs.push(a);
            }
        }
        for args in runs {
            let model = train_model(&samples, &args, cmd.data.rate)?;
            let report = evaluate(&model, &test, &device, sampling);
            variants.push((args.variant().to_string(), report, model.history));
        }
    }
    let baseline = baseline_mean_auroc(&samples);
    for (name, report, _) in &variants {
        println!(
            "== {name} ({} Hz, {} test samples)\n{}",
            cmd.data.rate,
            test.len(),
            report.table()
        );
    }
    println!(
        "z-score baseline (same split): mean AUROC {:.2} %",
        100.0 * baseline
    );
    if variants.len() > 1 {
        println!("\n{:<16} {:>10}", "variant", "mean AUROC %");
        for (name, report, _) in &variants {
            println!("{name:<16} {:>10.2}", 100.0 * report.mean_auroc);
        }
    }
    let json = serde_json::json!({
        "data": cmd.data.data.display().to_string(),
        "rate_hz": cmd.data.rate,
        "stochastic": cmd.stochastic,
        "baseline_mean_auroc": baseline,
        "variants": variants.iter().map(|(name, report, history)| serde_json::json!({
            "variant": name, "report": report, "history": history,
        })).collect::<Vec<_>>(),
    });
    std::fs::write(&cmd.report, serde_json::to_vec_pretty(&json)?)
        .with_context(|| format!("writing {}", cmd.report.display()))?;
    println!("report: {}", cmd.report.display());
    Ok(())
}
