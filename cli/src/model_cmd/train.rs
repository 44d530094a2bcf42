//! `sentinel train`: train, calibrate and sign a bundle.

use super::*;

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

pub fn train(cmd: TrainCmd) -> anyhow::Result<()> {
    // Fail on a bad key before training, not after.
    crate::keys_cmd::read_key(&cmd.bundle.key)?;
    let args = cmd.train.for_data(&cmd.data);
    let data = read_data(&cmd.data, &args.inputs())?;
    let mut model = train_model(&data.samples, &args, cmd.data.rate)?;
    model.joints = data.joints;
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
