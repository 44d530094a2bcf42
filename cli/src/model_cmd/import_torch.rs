//! `sentinel import-torch`: the official PyTorch weights, calibrated here, as a bundle.

use super::*;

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
    #[arg(long, value_enum, default_value_t = Rate::Hz100)]
    rate: Rate,
    /// Threshold rule (`far:RATE` or `fixed:AS`).
    #[arg(long, default_value_t = ThresholdRule::default())]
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
    let windowing = Windowing::for_rate(cmd.rate);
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
        0,
        dict.window,
        &device,
    )?;
    let samples = read_data(
        &DataArgs {
            data: cmd.calibrate.clone(),
            rate: cmd.rate,
            rest_reference: false,
            topic: sentinel_dataset::rosbag::DEFAULT_TOPIC.into(),
            joints: None,
            segment_s: sentinel_dataset::rosbag::DEFAULT_SEGMENT_S,
        },
        &InputSet::Torques.channels(),
    )?
    .samples;
    let mut normal = training_normals(&samples);
    if normal.is_empty() {
        normal = samples
            .iter()
            .filter(|s| !s.anomaly)
            .map(|s| &s.frames)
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
