//! The model a long run streams through: a signed bundle read from a file, or one trained as
//! the trainer trains one, with what an agent checks it against.

use sentinel_agent::scoring::ScoringCore;
use sentinel_agent::update::{self, Compatibility, LoadedModel};
use sentinel_dataset::{FrameSelector, Frames};
use sentinel_protocol::alarm::AlarmPolicy;
use sentinel_protocol::ChannelLayout;
use sentinel_sim::{FrameStream, Pacing, RobotProfile, RobotSim, SimOptions};

use super::super::*;
use super::SOURCE_HZ;

/// The model and what an agent checks it against, loaded afresh for every stream.
pub(super) struct Model {
    bytes: Vec<u8>,
    trusted: TrustedKeys,
    compat: Compatibility,
    pub(super) selector: FrameSelector,
    layout: ChannelLayout,
    pub(super) rate: Rate,
    pub(super) threshold: f32,
    pub(super) version: u64,
}

impl Model {
    pub(super) fn read(path: &PathBuf, trust: Option<PublicKey>) -> anyhow::Result<Model> {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let key = match trust {
            Some(k) => k,
            None => {
                let signer = sentinel_protocol::ModelBundle::from_bytes(&bytes)?.signer()?;
                tracing::warn!(%signer, "no --trust given: trusting the bundle's own signer");
                signer
            }
        };
        Model::open(bytes, key)
    }

    fn open(bytes: Vec<u8>, key: PublicKey) -> anyhow::Result<Model> {
        let trusted = TrustedKeys::new([key]);
        let m = sentinel_protocol::ModelBundle::from_bytes(&bytes)?
            .verify(&trusted, &VerifyPolicy::default())?
            .manifest;
        let inputs = m.inputs();
        let channels: Vec<String> = inputs.all().map(str::to_owned).collect();
        let rate = Rate::from_hz_f32(m.window.rate_hz)?;
        Ok(Model {
            bytes,
            selector: FrameSelector::new(&inputs)?,
            layout: ChannelLayout::Named(channels.clone()),
            compat: Compatibility {
                fleet: m.fleet.clone(),
                robot: m.robot.clone(),
                window: (m.window.length as usize, m.window.stride as usize),
                rate,
                channels,
                joints: Default::default(),
            },
            trusted,
            rate,
            threshold: m.calibration.threshold,
            version: m.version,
        })
    }

    pub(super) fn load(&self) -> anyhow::Result<LoadedModel> {
        Ok(update::load(
            &self.bytes,
            &self.trusted,
            &self.compat,
            None,
        )?)
    }

    pub(super) fn core(&self, stream: u64) -> ScoringCore {
        ScoringCore::new(
            self.compat.robot.clone(),
            stream,
            self.rate.hz_f32(),
            self.layout.clone(),
            self.compat.window,
            AlarmPolicy::default(),
        )
    }
}

/// Trains `profile`'s model as the trainer does: its training run (`cycles` task cycles from
/// `seed`, the `sentinel sim` set's training recording) streamed, cut into the trainer's
/// cycles and trained with its default settings. Returns the model and the robot's operating
/// hours at the end of the run.
pub(super) fn train_as_the_trainer(
    profile: &RobotProfile,
    seed: u64,
    cycles: usize,
) -> anyhow::Result<(Model, f64)> {
    use sentinel_trainer::TrainerConfig;
    anyhow::ensure!(cycles >= 10, "--train-cycles must be at least 10");
    let config = TrainerConfig::default();
    let inputs = config.inputs_of(&profile.id).channels();
    let selector = FrameSelector::new(&inputs)?;
    let divider = config.rate_hz.divider();
    let mut stream = FrameStream::normal(
        RobotSim::new(profile.clone(), seed, SimOptions::default()),
        SOURCE_HZ,
        0,
        Pacing::AsFastAsPossible,
    );
    let mut recorded = Frames::new(inputs.n_reconstructed(), inputs.n_context());
    let mut values = Vec::new();
    while let Some(frame) = stream.next() {
        if stream.cycles_begun() > cycles as u64 {
            break;
        }
        if frame.index.is_multiple_of(divider) {
            selector.fill(&frame, 1.0, &mut values)?;
            recorded.push(&values);
        }
    }
    let cycle_frames = config.cycle_frames();
    let pieces: Vec<Frames> = (0..recorded.len() / cycle_frames)
        .map(|i| {
            let mut piece = Frames::new(inputs.n_reconstructed(), inputs.n_context());
            for f in i * cycle_frames..(i + 1) * cycle_frames {
                piece.push(recorded.frame(f));
            }
            piece
        })
        .collect();
    let key = sentinel_protocol::TrainerKey::generate()?;
    let spinner = ProgressBar::new_spinner();
    spinner.set_message(format!(
        "training as the trainer does on {} cycles of {} frames",
        pieces.len(),
        cycle_frames
    ));
    spinner.enable_steady_tick(std::time::Duration::from_millis(200));
    let published = sentinel_trainer::jobs::train_version(
        &profile.id,
        1,
        sentinel_trainer::trigger::Trigger::First,
        &pieces,
        None,
        &config,
        &key,
        &sentinel_model::cpu_device(),
    )?;
    spinner.finish_and_clear();
    let hours = stream.sim().operating_hours();
    Ok((Model::open(published.bundle, key.public_key())?, hours))
}
