//! `sentinel eval`: the paper's protocol, with the z-score baseline and plots.

use super::*;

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
    /// Measurement: also score with the scoring rule calibrated per task phase (the `action` of
    /// a window's middle frame) on the held-out training normals, against the global statistics.
    #[arg(long)]
    phase_calibration: bool,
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

/// The per-phase measurement on the training normals that `args` hold out for calibration.
fn phase_calibrated(
    model: &TrainedModel,
    samples: &[VorausSample],
    args: &TrainArgs,
    rate: Rate,
    test: &[&VorausSample],
) -> anyhow::Result<EvalReport> {
    let normal: Vec<&VorausSample> = samples
        .iter()
        .filter(|s| s.is_train() && !s.anomaly)
        .collect();
    let options = args.options(rate);
    let (_, held) = sentinel_model::calibration::holdout_split(
        normal.len(),
        options.calibration_fraction,
        options.training.seed,
        options.holdout,
    );
    let calibration: Vec<&VorausSample> = held.iter().map(|i| normal[*i]).collect();
    Ok(sentinel_model::evaluation::evaluate_phase_calibrated(
        model,
        &calibration,
        test,
        &sentinel_model::cpu_device(),
    )?)
}

pub fn eval(mut cmd: EvalCmd) -> anyhow::Result<()> {
    cmd.train = cmd.train.for_data(&cmd.data);
    // The data is read with the inputs of the model evaluated: the bundle's, or the flags'.
    let loaded = match &cmd.model {
        Some(path) => Some(load_model(path, cmd.trust)?),
        None => None,
    };
    let inputs = loaded
        .as_ref()
        .map_or_else(|| cmd.train.inputs(), |m| m.inputs.clone());
    let samples = read_data(&cmd.data, &inputs)?.samples;
    let test: Vec<&VorausSample> = samples.iter().filter(|s| !s.is_train()).collect();
    if test.is_empty() {
        bail!(
            "{} has no test samples (setting != 72; in a labelled set, split = \"test\")",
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
    let mut variants: Vec<Variant> = Vec::new();
    if let (Some(path), Some(mut model)) = (&cmd.model, loaded) {
        let scoring = cmd.train.scoring();
        if cmd.recalibrate {
            model.recalibrate(
                &training_normals(&samples),
                &cmd.train.options(cmd.data.rate),
                &device,
            )?;
        }
        let per_phase = cmd
            .phase_calibration
            .then(|| phase_calibrated(&model, &samples, &cmd.train, cmd.data.rate, &test))
            .transpose()?;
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
            evaluate(&model, &test, &device, sampling)?,
            Vec::new(),
        ));
        if let Some(report) = per_phase {
            variants.push((
                format!("bundle {}, per-phase", path.display()),
                report,
                Vec::new(),
            ));
        }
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
            let report = evaluate(&model, &test, &device, sampling)?;
            let name = format!(
                "{} [{}]",
                args.variant(),
                InputSet::of(&model.inputs).map_or("custom inputs", InputSet::name)
            );
            let per_phase = cmd
                .phase_calibration
                .then(|| phase_calibrated(&model, &samples, &args, cmd.data.rate, &test))
                .transpose()?;
            variants.push((name.clone(), report, model.history));
            if let Some(report) = per_phase {
                variants.push((format!("{name}, per-phase"), report, Vec::new()));
            }
        }
    }
    report_variants(&cmd, &variants, test.len(), &samples)
}

/// One evaluated model: its name, its report and its training history (none for a bundle).
type Variant = (
    String,
    EvalReport,
    Vec<sentinel_model::training::EpochStats>,
);

/// Prints every variant's table against the z-score baseline, writes the JSON report and the
/// plots.
fn report_variants(
    cmd: &EvalCmd,
    variants: &[Variant],
    test_len: usize,
    samples: &[VorausSample],
) -> anyhow::Result<()> {
    let baseline_report = baseline::evaluate(samples);
    let baseline = baseline_report.mean();
    for (name, report, _) in variants {
        println!(
            "== {name} ({} Hz, {} test samples)\n{}",
            cmd.data.rate,
            test_len,
            report.table()
        );
    }
    println!(
        "z-score baseline (same split): mean AUROC {:.2} %; per category {}",
        100.0 * baseline,
        baseline_report
            .per_category
            .iter()
            .map(|(_, a)| format!("{:.1}", 100.0 * a))
            .collect::<Vec<_>>()
            .join(" / ")
    );
    if variants.len() > 1 {
        println!("\n{:<16} {:>10}", "variant", "mean AUROC %");
        for (name, report, _) in variants {
            println!("{name:<16} {:>10.2}", 100.0 * report.mean_auroc);
        }
    }
    let json = serde_json::json!({
        "data": cmd.data.data.display().to_string(),
        "rate_hz": cmd.data.rate,
        "stochastic": cmd.stochastic,
        "baseline_mean_auroc": baseline,
        "baseline_per_category": baseline_report.per_category.iter().map(|(c, a)| serde_json::json!({
            "code": *c as i64, "name": c.name(), "auroc": a,
        })).collect::<Vec<_>>(),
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
