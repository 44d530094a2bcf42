//! `sentinel train` and `sentinel eval`: the model crate on voraus-AD-format parquet files.

use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use sentinel_model::calibration::{ErrorRule, HoldOut, ScoringOptions, ThresholdRule};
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

/// Hyper-parameters; unset ones take the paper's preset for the rate, except the two defaults
/// chosen on a validation set (2 samples per batch, worst-channel+ripple scoring); `--paper`
/// restores the paper exactly.
#[derive(clap::Args, Debug, Clone)]
pub struct TrainArgs {
    /// The paper-faithful configuration: its batch of 8 samples and its total-error score, with
    /// a random calibration hold-out (overrides --batch-samples, --error, --smooth, --holdout).
    #[arg(long)]
    paper: bool,
    /// Epochs (paper: 15).
    #[arg(long)]
    epochs: Option<usize>,
    /// Samples per batch; all their windows form one step (default 2; paper: 8).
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
    /// Threads each batch is split over (data parallelism: the same step up to the order of
    /// float sums; results depend on it, not on the machine's core count).
    #[arg(long, default_value_t = TrainingConfig::DEFAULT_SHARDS,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=64))]
    shards: usize,
    /// Share of the training normals held out for calibration.
    #[arg(long, default_value_t = 0.2)]
    calibration_fraction: f64,
    /// Which training normals are held out: `random` (seeded, spread over the period) or
    /// `newest` (the last ones in the file: the robot's latest state, as the data to come)
    #[arg(long, default_value = "random", value_parser = parse_holdout)]
    holdout: HoldOut,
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
    #[command(flatten)]
    scoring: ScoringArgs,
}

/// How window errors become anomaly scores (stored in the bundle's calibration; the agent
/// scores the same way).
#[derive(clap::Args, Debug, Clone)]
pub struct ScoringArgs {
    /// Scoring option: `total` (the paper: the window's L1 error), `worst-channel` (each
    /// channel's L1 error against its own calibration) or `worst-channel+ripple` (also each
    /// channel's high-frequency residual energy; chosen on a validation set)
    #[arg(long, value_name = "RULE", default_value = "worst-channel+ripple",
          value_parser = parse_error_rule)]
    error: ErrorRule,
    /// Scoring option: average the scores of N consecutive windows before the threshold and
    /// the per-sample maximum (1 = off, the paper).
    #[arg(long, default_value_t = 1, value_name = "N",
          value_parser = clap::value_parser!(u32).range(1..=16))]
    smooth: u32,
}

fn parse_holdout(text: &str) -> Result<HoldOut, String> {
    HoldOut::parse(text).ok_or_else(|| format!("`{text}`: expected newest or random"))
}

fn parse_error_rule(text: &str) -> Result<ErrorRule, String> {
    ErrorRule::parse(text)
        .ok_or_else(|| format!("`{text}`: expected total, worst-channel or worst-channel+ripple"))
}

impl ScoringArgs {
    fn options(&self) -> ScoringOptions {
        ScoringOptions {
            error: self.error,
            smoothing_windows: self.smooth,
        }
    }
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
        let mut t = if self.paper {
            TrainingConfig::paper_preset(rate_hz, model)
        } else {
            TrainingConfig::recommended(rate_hz, model)
        }
        .with_seed(self.seed)
        .with_shards(self.shards);
        if let Some(v) = self.epochs {
            t = t.with_epochs(v);
        }
        if let Some(v) = self.batch_samples.filter(|_| !self.paper) {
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
            holdout: self.holdout(),
            threshold: self.threshold,
            scoring: self.scoring(),
            backend: "flex".into(),
        })
    }

    /// The calibration hold-out, random under `--paper` (the paper itself calibrates on the
    /// test normals, which we never do).
    fn holdout(&self) -> HoldOut {
        if self.paper {
            HoldOut::Random
        } else {
            self.holdout
        }
    }

    /// The scoring options, the paper's under `--paper`.
    fn scoring(&self) -> ScoringOptions {
        if self.paper {
            ScoringOptions::PAPER
        } else {
            self.scoring.options()
        }
    }

    fn variant(&self) -> &'static str {
        match (self.no_maf, self.no_l1, self.no_adversarial) {
            (false, false, false) if self.paper => "faithful",
            (false, false, false) => "default",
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
    #[command(flatten)]
    bundle: BundleOut,
}

/// Where and how a new model is written: signed, for one robot, at a version.
#[derive(clap::Args, Debug)]
pub struct BundleOut {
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

impl BundleOut {
    /// Signs the model's bundle with the key file and writes it atomically.
    fn write(&self, model: &TrainedModel) -> anyhow::Result<()> {
        let key = crate::keys_cmd::read_key(&self.key)?;
        let bundle = model
            .to_bundle(self.robot.clone(), self.version, now_ns())?
            .sign(&key);
        write_atomically(&self.out, &bundle.to_bytes())
    }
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
    /// With `--model`: refit its calibration with the scoring options given here, on the
    /// training normals that training with the same `--seed` and `--calibration-fraction`
    /// held out (compare scoring options on one trained model without retraining).
    #[arg(long, requires = "model")]
    recalibrate: bool,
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
    /// Skip the PNG plots (written next to the report: `<report>-roc.png`, `-scores.png`,
    /// `-reconstruction.png`, and one set per ablation).
    #[arg(long)]
    no_plots: bool,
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
    // Fail on a bad key before training, not after.
    crate::keys_cmd::read_key(&cmd.bundle.key)?;
    let samples = read_data(&cmd.data)?;
    let model = train_model(&samples, &cmd.train, cmd.data.rate)?;
    cmd.bundle.write(&model)?;
    println!(
        "wrote {} (robot {}, version {}, {} training windows, threshold AS > {:.3} [{}])",
        cmd.bundle.out.display(),
        cmd.bundle.robot,
        cmd.bundle.version,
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
        let mut model = load_model(path, cmd.trust)?;
        let scoring = cmd.train.scoring();
        if cmd.recalibrate {
            model.recalibrate(
                &training_normals(&samples),
                &cmd.train.options(cmd.data.rate)?,
                &device,
            )?;
        }
        variants.push((
            format!(
                "bundle {}, scoring {}",
                path.display(),
                if cmd.recalibrate {
                    scoring.describe()
                } else {
                    model.calibration.error_score.name().to_string()
                }
            ),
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
    if !cmd.no_plots {
        for (i, (name, report, _)) in variants.iter().enumerate() {
            let stem = cmd.report.with_extension("");
            let prefix = if i == 0 {
                stem
            } else {
                let slug: String = name
                    .chars()
                    .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
                    .collect();
                PathBuf::from(format!("{}-{slug}", stem.display()))
            };
            match crate::plots::write_all(report, &prefix, name) {
                Ok(files) => {
                    for f in files {
                        println!("plot: {}", f.display());
                    }
                }
                // The report is written; a missing font must not throw the evaluation away.
                Err(e) => tracing::warn!(error = %format!("{e:#}"), "plots not written"),
            }
        }
    }
    Ok(())
}

/// Options of `sentinel import-torch`.
#[derive(clap::Args, Debug)]
pub struct ImportTorchCmd {
    /// The generator's state_dict saved with safetensors by the original PyTorch code.
    #[arg(long, value_name = "SAFETENSORS")]
    weights: PathBuf,
    /// Normal data (voraus-AD-format parquet) to fit normalization and calibration on: its
    /// normal training samples (setting 72), or all its normal samples when it has none.
    #[arg(long, value_name = "PARQUET")]
    calibrate: PathBuf,
    /// Rate the model was trained at.
    #[arg(long, default_value_t = 100)]
    rate: u32,
    /// Threshold rule (`far:RATE` or `fixed:AS`).
    #[arg(long, default_value = "far:0.001", value_parser = parse_rule)]
    threshold: ThresholdRule,
    #[command(flatten)]
    scoring: ScoringArgs,
    #[command(flatten)]
    bundle: BundleOut,
}

pub fn import_torch(cmd: ImportTorchCmd) -> anyhow::Result<()> {
    use sentinel_model::export::{from_weights, read_torch_state_dict};
    use sentinel_protocol::bundle::Architecture;
    use sentinel_protocol::channels::N_CHANNELS;
    crate::keys_cmd::read_key(&cmd.bundle.key)?;
    let Some(windowing) = Windowing::for_rate(cmd.rate) else {
        bail!("--rate {}: use 100, 50, 25 or 10", cmd.rate);
    };
    let bytes = std::fs::read(&cmd.weights)
        .with_context(|| format!("reading {}", cmd.weights.display()))?;
    let architecture = Architecture::sparse_maf_aae(N_CHANNELS);
    let dict = read_torch_state_dict(&bytes, &architecture, N_CHANNELS).with_context(|| {
        format!(
            "{} is not a Sparse MAF-AAE generator state_dict",
            cmd.weights.display()
        )
    })?;
    if !dict.ignored.is_empty() {
        tracing::info!(ignored = ?dict.ignored, "tensors that are not generator parameters were skipped");
    }
    let device = sentinel_model::cpu_device();
    let generator = from_weights(
        &dict.weights,
        &architecture,
        N_CHANNELS,
        dict.window,
        &device,
    )?;
    let samples = read_data(&DataArgs {
        data: cmd.calibrate.clone(),
        rate: cmd.rate,
    })?;
    let mut normal = training_normals(&samples);
    if normal.is_empty() {
        normal = samples
            .iter()
            .filter(|s| !s.anomaly)
            .map(|s| s.torques.as_slice())
            .collect();
    }
    let model = TrainedModel::from_generator(
        generator,
        &normal,
        cmd.rate,
        windowing,
        cmd.threshold,
        cmd.scoring.options(),
        &device,
    )?;
    cmd.bundle.write(&model)?;
    println!(
        "wrote {}: PyTorch generator (T = {}), calibrated on {} normal samples: mu {:.3}, sigma {:.3}, threshold AS > {:.3}",
        cmd.bundle.out.display(),
        dict.window,
        normal.len(),
        model.calibration.mu,
        model.calibration.sigma,
        model.calibration.threshold
    );
    Ok(())
}

/// Which forward computes the reconstructions in `sentinel score`.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Engine {
    /// The model crate's burn forward (CPU).
    Burn,
    /// The agent's allocation-free f32 scorer.
    Scorer,
}

/// Options of `sentinel score`.
#[derive(clap::Args, Debug)]
pub struct ScoreCmd {
    /// The signed bundle.
    #[arg(long, value_name = "BUNDLE")]
    model: PathBuf,
    /// Trusted trainer public key (without it the bundle's own signer is used, with a warning).
    #[arg(long, value_name = "PUBLIC_KEY")]
    trust: Option<PublicKey>,
    /// voraus-AD parquet (raw torques, windowed and normalized here) or safetensors with a
    /// tensor `x` of shape (n, T, 12), already normalized.
    #[arg(long, value_name = "FILE")]
    data: PathBuf,
    /// Output: `.json` (per-window records) or `.safetensors` (tensors `error`, `score`,
    /// `contributions` (n, 12), `joint_contributions` (n, 6), `reconstruction` (n, T, 12),
    /// `input` (n, T, 12, normalized), `sample` and `window` (n, ids)).
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Which forward to use.
    #[arg(long, value_enum, default_value = "scorer")]
    engine: Engine,
}

pub fn score(cmd: ScoreCmd) -> anyhow::Result<()> {
    use sentinel_model::data::Windows;
    use sentinel_protocol::channels::{joint_of_channel, N_CHANNELS, N_JOINTS};
    let model = load_model(&cmd.model, cmd.trust)?;
    let t = model.windowing.length;
    let is_safetensors = cmd.data.extension().is_some_and(|e| e == "safetensors");
    let (windows, origin): (Windows, Vec<(i64, usize)>) = if is_safetensors {
        let bytes =
            std::fs::read(&cmd.data).with_context(|| format!("reading {}", cmd.data.display()))?;
        let w = sentinel_protocol::bundle::Weights::from_safetensors(&bytes)?;
        let Some(x) = w.get("x") else {
            bail!("{} has no tensor named x", cmd.data.display())
        };
        if x.shape.len() != 3 || x.shape[1] != t || x.shape[2] != N_CHANNELS {
            bail!(
                "x has shape {:?}; the model needs (n, {t}, {N_CHANNELS})",
                x.shape
            );
        }
        let n = x.shape[0];
        (
            Windows {
                data: x.data.clone(),
                length: t,
            },
            (0..n).map(|i| (-1, i)).collect(),
        )
    } else {
        let samples = read_data(&DataArgs {
            data: cmd.data.clone(),
            rate: model.rate_hz,
        })?;
        let mut all = Windows::empty(t);
        let mut origin = Vec::new();
        for s in &samples {
            let w = model.windows_of(&s.torques);
            origin.extend((0..w.len()).map(|i| (s.id, i)));
            all.extend(&w);
        }
        (all, origin)
    };
    let device = sentinel_model::cpu_device();
    let started = Instant::now();
    let (errors, scores, contributions, reconstruction) = match cmd.engine {
        Engine::Burn => {
            let s = model.score_windows(&windows, &device, Sampling::Deterministic);
            (
                s.errors.errors,
                s.scores,
                s.errors.contributions,
                s.reconstructions.data,
            )
        }
        Engine::Scorer => {
            let verified_weights = sentinel_model::export::to_weights(&model.generator);
            let m = model.manifest(RobotId::new("offline")?, 1, 0);
            let generator = sentinel_scorer::Generator::from_weights(
                &m.architecture,
                N_CHANNELS,
                t,
                &verified_weights,
            )?;
            let mut scorer =
                sentinel_scorer::Scorer::new(generator, &m.normalization, &m.calibration, 1);
            let mut rec = Windows::empty(t);
            for i in 0..windows.len() {
                rec.data
                    .extend_from_slice(scorer.reconstruct_normalized(windows.window(i))?);
            }
            let we = sentinel_model::inference::window_errors(&windows, &rec);
            let scores =
                sentinel_model::calibration::window_scores(&model.calibration, &windows, &rec);
            (we.errors, scores, we.contributions, rec.data)
        }
    };
    let elapsed = started.elapsed().as_secs_f64();
    let joints: Vec<[f32; N_JOINTS]> = contributions
        .iter()
        .map(|c| {
            let mut j = [0f32; N_JOINTS];
            for (ch, v) in c.iter().enumerate() {
                j[joint_of_channel(ch)] += v;
            }
            j
        })
        .collect();
    let n = errors.len();
    if cmd.out.extension().is_some_and(|e| e == "safetensors") {
        let mut w = sentinel_protocol::bundle::Weights::new();
        w.insert("error", vec![n], errors.clone())?;
        w.insert("score", vec![n], scores.clone())?;
        w.insert(
            "contributions",
            vec![n, N_CHANNELS],
            contributions.iter().flatten().copied().collect(),
        )?;
        w.insert(
            "joint_contributions",
            vec![n, N_JOINTS],
            joints.iter().flatten().copied().collect(),
        )?;
        w.insert("reconstruction", vec![n, t, N_CHANNELS], reconstruction)?;
        // What was scored, so the file stands on its own: the normalized input windows and
        // where each came from (sample id, -1 for safetensors input, and window index).
        w.insert("input", vec![n, t, N_CHANNELS], windows.data.clone())?;
        w.insert(
            "sample",
            vec![n],
            origin.iter().map(|o| o.0 as f32).collect(),
        )?;
        w.insert(
            "window",
            vec![n],
            origin.iter().map(|o| o.1 as f32).collect(),
        )?;
        std::fs::write(&cmd.out, w.to_safetensors())?;
    } else {
        let records: Vec<_> = (0..n)
            .map(|i| {
                serde_json::json!({
                    "sample": origin[i].0, "window": origin[i].1, "error": errors[i], "score": scores[i],
                    "alarm": scores[i] > model.calibration.threshold, "joint_contributions": joints[i],
                    "channel_contributions": contributions[i],
                    "reconstruction": &reconstruction[i * t * N_CHANNELS..(i + 1) * t * N_CHANNELS],
                })
            })
            .collect();
        let doc = serde_json::json!({ "threshold": model.calibration.threshold, "engine": format!("{:?}", cmd.engine).to_lowercase(), "windows": records });
        std::fs::write(&cmd.out, serde_json::to_vec(&doc)?)?;
    }
    let alarms = scores
        .iter()
        .filter(|s| **s > model.calibration.threshold)
        .count();
    println!(
        "scored {n} windows with {:?} in {elapsed:.2} s ({:.3} ms/window): {alarms} above threshold {:.3}; wrote {}",
        cmd.engine,
        1e3 * elapsed / n.max(1) as f64,
        model.calibration.threshold,
        cmd.out.display()
    );
    Ok(())
}
