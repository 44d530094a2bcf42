//! The model commands on voraus-AD-format parquet files: `sentinel train`, `eval`,
//! `import-torch` and `score`, and `long-run` on a simulated robot's stream, one module each;
//! the flags and helpers they share are here.

mod eval;
mod import_torch;
mod long_run;
mod score;
mod train;

pub use eval::{eval, EvalCmd};
pub use import_torch::{import_torch, ImportTorchCmd};
pub use long_run::{long_run, LongRunCmd};
pub use score::{score, ScoreCmd};
pub use train::{train, TrainCmd};

use sentinel_protocol::clock::unix_now_ns;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use sentinel_dataset::Frames;
use sentinel_dataset::{baseline, voraus, VorausSample};
use sentinel_model::calibration::{ErrorRule, FamilyScale, HoldOut, ScoringOptions, ThresholdRule};
use sentinel_model::data::Windowing;
use sentinel_model::evaluation::{evaluate, EvalReport};
use sentinel_model::inference::Sampling;
use sentinel_model::pipeline::{fit, FitOptions, TrainedModel};
use sentinel_model::training::{StepProgress, TrainingConfig};
use sentinel_protocol::bundle::VerifyPolicy;
use sentinel_protocol::ids::{FleetId, RobotId};
use sentinel_protocol::signing::{PublicKey, TrustedKeys};
use sentinel_protocol::{InputChannels, InputSet, Rate};

/// Data to read.
#[derive(clap::Args, Debug, Clone)]
pub struct DataArgs {
    /// A voraus-AD-format parquet file (the real dataset or `sentinel sim` output), a ROS 2
    /// robot's rosbag2 MCAP recording (`.mcap`: its JointState topic, all normal training
    /// samples), or a labelled set of recordings (`.toml`: each recording's split and label;
    /// see the dataset crate's `rosbag` module). Recordings train `--inputs joint-state`.
    #[arg(long, value_name = "PARQUET|MCAP|TOML")]
    data: PathBuf,
    /// The JointState topic of a rosbag2 recording.
    #[arg(long, value_name = "TOPIC", default_value = sentinel_dataset::rosbag::DEFAULT_TOPIC)]
    topic: String,
    /// A recording's joint names in axis order, comma-separated (default: its first
    /// message's order).
    #[arg(long, value_name = "NAMES", value_delimiter = ',')]
    joints: Option<Vec<String>>,
    /// A recording is cut into samples (task cycles) of this many seconds; none spans a gap.
    #[arg(long, value_name = "S", default_value_t = sentinel_dataset::rosbag::DEFAULT_SEGMENT_S)]
    segment_s: f64,
    /// Rate to train and score at, Hz (every n-th frame of the 100 Hz file).
    #[arg(long, value_enum, default_value_t = Rate::Hz100)]
    rate: Rate,
    /// Measurement only (bundles do not record it yet): take each torque sensor's offset,
    /// measured against the target torque at the latest rest, off the frames that follow
    /// (needs torques+kinematics+target).
    #[arg(long)]
    rest_reference: bool,
}

/// Hyper-parameters; unset ones take the paper's preset for the rate, except the defaults chosen
/// on a validation set (the torques with kinematics and target torques as context, every
/// window's torques hidden from the encoder, 2 samples per batch, worst-channel+ripple+band+shape
/// scoring); `--paper` restores the paper exactly.
#[derive(clap::Args, Debug, Clone)]
pub struct TrainArgs {
    /// The paper-faithful configuration: the torques alone, its batch of 8 samples and its
    /// total-error score, with a random calibration hold-out (overrides --inputs,
    /// --batch-samples, --error, --smooth, --holdout).
    #[arg(long)]
    paper: bool,
    /// What the model reads: the channels it reconstructs and scores, and the context that
    /// conditions it [default: torques+kinematics+target; with --paper: torques]
    #[arg(long, value_enum, value_name = "SET")]
    inputs: Option<InputSet>,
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
    /// Share of training windows whose torques the encoder does not see; with any, the model
    /// scores from the context alone (what the motion explains) [default: the recommended
    /// options' share; with --paper: 0]
    #[arg(long, value_name = "SHARE")]
    torque_masking: Option<f64>,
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
    #[arg(long, value_enum, default_value_t = HoldOut::Random)]
    holdout: HoldOut,
    /// Threshold rule: `tail:RATE` (per-window false-alarm rate extrapolated from the tail of
    /// the calibration windows' scores; the default), `far:RATE` (read off the calibration
    /// windows directly) or `fixed:AS`.
    #[arg(long, default_value_t = ThresholdRule::default())]
    threshold: ThresholdRule,
    /// Measurement: window length and stride in frames, `LENGTH:STRIDE` (agents cut the
    /// rate's windows and refuse a bundle with others) [default: the rate's, 150:50 at 100
    /// and 50 Hz, 75:25 at 25 Hz, 30:10 at 10 Hz]
    #[arg(long, value_name = "LENGTH:STRIDE", value_parser = parse_windowing)]
    window: Option<Windowing>,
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
    /// channel's L1 error against its own calibration), `worst-channel+ripple` (also each
    /// channel's high-frequency residual energy), `worst-channel+ripple+bias` (also each
    /// channel's window-mean residual), `worst-channel+ripple+band` (also each channel's
    /// energy of a few Hz) or `worst-channel+ripple+band+shape` (also each channel's L1 error
    /// less its window mean, blind to drifting sensor offsets; the default, chosen on two
    /// validation sets)
    #[arg(long, value_name = "RULE", value_enum, default_value_t = ScoringOptions::RECOMMENDED.error)]
    error: ErrorRule,
    /// Scoring option: average the scores of N consecutive windows before the threshold and
    /// the per-sample maximum (1 = off, the paper).
    #[arg(long, default_value_t = 1, value_name = "N",
          value_parser = clap::value_parser!(u32).range(1..=16))]
    smooth: u32,
    /// Scoring option: how a rule's statistics are put on one scale before the worst is taken:
    /// `tail` (each one's worst channel matched to the L1 error's at the alarm rate's tail; the
    /// default, chosen on two validation sets) or `spread` (by calibration standard deviation
    /// alone, as before)
    #[arg(long, value_name = "SCALE", value_enum,
          default_value_t = ScoringOptions::RECOMMENDED.family_scale)]
    family_scale: FamilyScale,
}

impl ScoringArgs {
    fn options(&self) -> ScoringOptions {
        ScoringOptions {
            error: self.error,
            smoothing_windows: self.smooth,
            family_scale: self.family_scale,
        }
    }
}

impl TrainArgs {
    /// The fit options these flags describe: [`FitOptions::paper`] under `--paper`, else
    /// [`FitOptions::recommended`], with the flags given applied on top.
    fn options(&self, rate: Rate) -> FitOptions {
        let base = if self.paper {
            FitOptions::paper(rate)
        } else {
            FitOptions::recommended(rate)
        };
        let mut t = base
            .training
            .clone()
            .with_seed(self.seed)
            .with_shards(self.shards);
        if self.no_maf {
            t.model = t.model.with_flows(0);
        }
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
        t.torque_masking = self
            .torque_masking
            .unwrap_or(t.torque_masking)
            .clamp(0.0, 1.0);
        if self.no_l1 {
            t.l1_weight = 0.0;
        }
        if self.no_adversarial {
            t.adversarial = false;
        }
        let base = match self.window {
            Some(windowing) => base.with_windowing(windowing),
            None => base,
        };
        t.model = t.model.with_window(base.windowing.length);
        base.with_training(t)
            .with_inputs(self.inputs())
            .with_calibration_fraction(self.calibration_fraction)
            .with_holdout(self.holdout())
            .with_threshold(self.threshold)
            .with_scoring(self.scoring())
    }

    /// Data of a ROS 2 robot reads the `joint-state` inputs unless `--inputs` says otherwise.
    fn for_data(mut self, data: &DataArgs) -> TrainArgs {
        if data.reads_joint_states() && self.inputs.is_none() && !self.paper {
            self.inputs = Some(InputSet::JointState);
        }
        self
    }

    /// The inputs: `--inputs`, the torques under `--paper`, else the recommended set.
    fn inputs(&self) -> InputChannels {
        match (self.paper, self.inputs) {
            (true, _) => InputSet::Torques,
            (false, Some(set)) => set,
            (false, None) => FitOptions::RECOMMENDED_INPUTS,
        }
        .channels()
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

/// `LENGTH:STRIDE`, both at least 1 and the stride at most the length.
fn parse_windowing(text: &str) -> Result<Windowing, String> {
    let (length, stride) = text
        .split_once(':')
        .ok_or_else(|| format!("{text:?}: expected LENGTH:STRIDE, e.g. 300:100"))?;
    let number = |part: &str| {
        part.trim()
            .parse::<usize>()
            .map_err(|e| format!("{part:?} in {text:?}: {e}"))
    };
    let (length, stride) = (number(length)?, number(stride)?);
    if length == 0 || stride == 0 || stride > length {
        return Err(format!(
            "{text:?}: length and stride must be at least 1, the stride at most the length"
        ));
    }
    Ok(Windowing { length, stride })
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
    /// Fleet the model is for (agents refuse another fleet's bundles).
    #[arg(long, default_value = "demo")]
    fleet: FleetId,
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
            .to_bundle(
                self.fleet.clone(),
                self.robot.clone(),
                self.version,
                unix_now_ns(),
            )?
            .sign(&key);
        Ok(sentinel_telemetry::durable::write_atomic(
            &self.out,
            &bundle.to_bytes(),
        )?)
    }
}

impl DataArgs {
    /// Whether the data is a ROS 2 robot's (a rosbag2 recording or a labelled set of them).
    fn reads_joint_states(&self) -> bool {
        matches!(
            self.data.extension().and_then(|e| e.to_str()),
            Some("mcap" | "toml")
        )
    }
}

/// What a data file holds: its samples, and the robot's joint names in axis order where it
/// names them (ROS 2 recordings; empty otherwise).
struct Data {
    samples: Vec<VorausSample>,
    joints: Vec<String>,
}

/// Reads `inputs` (reconstructed, then context) of every sample of the data file.
fn read_data(args: &DataArgs, inputs: &InputChannels) -> anyhow::Result<Data> {
    let started = Instant::now();
    let reading = || format!("reading {}", args.data.display());
    let (samples, joints) = if args.reads_joint_states() {
        if *inputs != InputSet::JointState.channels() {
            bail!(
                "{} is a ROS 2 recording: its frames are the `joint-state` inputs (efforts, positions, velocities); pass --inputs joint-state",
                args.data.display()
            );
        }
        let read = if args.data.extension().is_some_and(|e| e == "toml") {
            sentinel_dataset::rosbag::read_labelled_set(&args.data, args.rate)
        } else {
            sentinel_dataset::rosbag::read_recording(
                &args.data,
                &args.topic,
                args.rate,
                args.joints.clone(),
                args.segment_s,
                sentinel_dataset::Category::Normal,
                voraus::TRAIN_SETTING,
                0,
            )
        }
        .with_context(reading)?;
        tracing::info!(joints = ?read.joints, "the recording's joints, axis 1 first");
        (read.samples, read.joints)
    } else {
        let samples = voraus::read_inputs(&args.data, args.rate, inputs).with_context(reading)?;
        (samples, Vec::new())
    };
    let samples = if args.rest_reference {
        let columns = sentinel_dataset::reference::ReferenceColumns::new(inputs)?;
        samples
            .into_iter()
            .map(|s| VorausSample {
                frames: sentinel_dataset::reference::RestReference::referenced(&columns, &s.frames),
                ..s
            })
            .collect()
    } else {
        samples
    };
    tracing::info!(
        samples = samples.len(),
        rate_hz = args.rate.hz(),
        inputs = inputs.width(),
        seconds = started.elapsed().as_secs_f64(),
        "read {}",
        args.data.display()
    );
    Ok(Data { samples, joints })
}

fn training_normals(samples: &[VorausSample]) -> Vec<&Frames> {
    samples
        .iter()
        .filter(|s| s.is_train() && !s.anomaly)
        .map(|s| &s.frames)
        .collect()
}

fn progress_bar() -> ProgressBar {
    progress_bar_of("steps")
}

/// A bar counting `unit`s (its length set by the caller).
fn progress_bar_of(unit: &str) -> ProgressBar {
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{{elapsed_precise}} [{{bar:30}}] {{pos}}/{{len}} {unit}, ETA {{eta}} {{msg}}"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar
}

/// The model library's step reports drawn on `bar`.
fn on_bar(bar: &ProgressBar) -> impl Fn(StepProgress) + Sync + '_ {
    move |step| {
        bar.set_length(step.total_steps);
        bar.set_position(step.step);
        bar.set_message(step.to_string());
    }
}

fn train_model(
    samples: &[VorausSample],
    args: &TrainArgs,
    rate: Rate,
) -> anyhow::Result<TrainedModel> {
    let normal = training_normals(samples);
    let options = args.options(rate);
    let bar = progress_bar();
    let started = Instant::now();
    let model = fit(
        &normal,
        &options,
        &sentinel_model::cpu_device(),
        &on_bar(&bar),
    )?;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windowing_flags_parse_or_say_what_is_expected() {
        assert_eq!(
            parse_windowing("300:100"),
            Ok(Windowing {
                length: 300,
                stride: 100
            })
        );
        for bad in ["300", "0:1", "10:0", "10:20", "a:1", "10:-1"] {
            let error = parse_windowing(bad).unwrap_err();
            assert!(error.contains(bad), "{bad}: {error}");
        }
    }
}
