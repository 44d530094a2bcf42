//! `sentinel long-run`: the operating point as a plant lives it. A voraus-AD file's test
//! normals are about 20 minutes, far too few to see one false alarm a day; this streams many
//! hours of a simulated robot's normal operation, from recording runs not in training, through
//! the agent's own scoring core (its scorer, window cutter and alarm hysteresis), then faults
//! of every category one at a time, and reports false alarms per robot-day and, per category,
//! the share of faults alarmed and the time from onset to alarm.
//!
//! The robot is the one `sentinel sim --seed S --preset P` writes as `arm-NN` (same build).
//! Its model is trained as the trainer trains one: on the robot's streamed training run (the
//! cycles of that set's training split), cut into the trainer's fixed-length cycles, with the
//! trainer's default settings, so it has seen windows that span two task cycles as a
//! streaming agent cuts them (`--model` runs any bundle instead; one trained on whole
//! voraus-AD cycles by `sentinel train` has not). Each normal run is a fresh recording of that
//! build (new plans, noise and sensor offsets) from the operating hours where training left
//! the robot; ageing far past that is what the trainer's drift retrain serves.

use std::collections::BTreeMap;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use sentinel_agent::scoring::{FrameOutcome, ScoringCore};
use sentinel_agent::update::{self, Compatibility, LoadedModel};
use sentinel_dataset::{Category, FrameSelector, Frames};
use sentinel_protocol::alarm::{AlarmPolicy, Hysteresis, Transition};
use sentinel_protocol::{AlarmState, ChannelLayout};
use sentinel_sim::{
    fleet_robot, Anomaly, FrameStream, Pacing, Preset, RobotProfile, RobotSim, SimOptions,
};

use super::*;

/// Options of `sentinel long-run`.
#[derive(clap::Args, Debug)]
pub struct LongRunCmd {
    /// Run this signed bundle instead of training one as the trainer does.
    #[arg(long, value_name = "BUNDLE")]
    model: Option<PathBuf>,
    /// Task cycles of the training run the model is trained on (the `sentinel sim` set's
    /// training split is 300).
    #[arg(long, default_value_t = 300)]
    train_cycles: usize,
    /// Trusted trainer public key (without it the bundle's own signer is used, with a warning).
    #[arg(long, value_name = "PUBLIC_KEY")]
    trust: Option<PublicKey>,
    /// Fleet seed of the `sentinel sim` set the robot comes from.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Preset of that set.
    #[arg(long, value_enum, default_value_t = Preset::Home)]
    preset: Preset,
    /// Which robot of it, 1 for arm-01.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    robot: u32,
    /// Hours of normal operation in all, split into recording runs.
    #[arg(long, default_value_t = 100.0)]
    hours: f64,
    /// Hours of one recording run (each starts a new stream: the agent restarted).
    #[arg(long, default_value_t = 1.0)]
    run_hours: f64,
    /// Operating hours of the robot when each run starts [default: where the training run
    /// left it; with --model, 1.7 h, where a default `sentinel sim` set leaves it].
    #[arg(long)]
    start_hours: Option<f64>,
    /// Faults per category, each in its own short stream (two normal cycles, then the fault).
    #[arg(long, default_value_t = 20)]
    per_category: usize,
    /// Where to write the JSON report.
    #[arg(long, default_value = "long-run-report.json")]
    report: PathBuf,
}

/// One fault's stream of windows: each one's score, and its seconds after the fault's onset
/// when it belongs to the fault's cycle.
pub type FaultWindows = Vec<(f32, Option<f64>)>;

/// What normal operation produced.
#[derive(Debug, Default, Clone, PartialEq, serde::Serialize)]
pub struct NormalTally {
    /// Hours streamed.
    pub hours: f64,
    /// Windows scored.
    pub windows: u64,
    /// Single-window onsets: a window above the threshold after one below (or a run's first).
    pub window_onsets: u64,
    /// Alarms raised (the agent's hysteresis): each one a false alarm.
    pub alarms: u64,
    #[serde(skip)]
    above: bool,
    /// Every run's window scores, for [`operating_curve`].
    #[serde(skip)]
    pub scores: Vec<Vec<f32>>,
}

impl NormalTally {
    /// Counts one frame's outcome.
    pub fn observe(&mut self, out: &FrameOutcome) {
        if let Some(w) = out.scored {
            self.windows += 1;
            if let Some(run) = self.scores.last_mut() {
                run.push(w.score);
            }
            let above = w.score > w.threshold;
            if above && !self.above {
                self.window_onsets += 1;
            }
            self.above = above;
        }
        if out
            .alarm
            .as_ref()
            .is_some_and(|a| a.state == AlarmState::Raised)
        {
            self.alarms += 1;
        }
    }

    /// A new run: its first window above the threshold is an onset.
    pub fn restart(&mut self) {
        self.above = false;
        self.scores.push(Vec::new());
    }

    /// Per robot-day (24 h).
    pub fn per_day(&self, count: u64) -> f64 {
        if self.hours > 0.0 {
            count as f64 * 24.0 / self.hours
        } else {
            f64::NAN
        }
    }
}

/// One category's faults.
#[derive(Debug, Default, Clone, PartialEq, serde::Serialize)]
pub struct FaultTally {
    /// Faults run.
    pub samples: usize,
    /// Seconds from each alarmed fault's onset to the first window end in alarm.
    pub delays_s: Vec<f64>,
    /// Each fault's windows: score, and seconds after the onset for windows of its cycle.
    #[serde(skip)]
    pub windows: Vec<FaultWindows>,
}

impl FaultTally {
    /// Share of its faults alarmed.
    pub fn alarmed_share(&self) -> f64 {
        if self.samples == 0 {
            return f64::NAN;
        }
        self.delays_s.len() as f64 / self.samples as f64
    }

    /// Median time to alarm, seconds (NaN when none was alarmed).
    pub fn median_delay_s(&self) -> f64 {
        let mut d = self.delays_s.clone();
        if d.is_empty() {
            return f64::NAN;
        }
        d.sort_by(f64::total_cmp);
        let mid = d.len() / 2;
        if d.len() % 2 == 1 {
            d[mid]
        } else {
            0.5 * (d[mid - 1] + d[mid])
        }
    }
}

/// Whether the fault in a stream was alarmed and when: the alarm state at each window end
/// of the fault's cycle (a fault is alarmed when the alarm is up at any window during its
/// sample), timed from its onset.
#[derive(Debug, Default)]
pub struct FaultWatch {
    raised: bool,
    /// Seconds from onset to the first window end in alarm, once seen.
    pub delay_s: Option<f64>,
    /// The stream's windows: score, and seconds after the onset within the fault's cycle.
    pub windows: FaultWindows,
}

impl FaultWatch {
    /// Counts one frame's outcome; `since_onset_s` is the frame's time after the fault's onset
    /// (`None` outside the fault's cycle).
    pub fn observe(&mut self, out: &FrameOutcome, since_onset_s: Option<f64>) {
        if let Some(alarm) = &out.alarm {
            self.raised = alarm.state == AlarmState::Raised;
        }
        if let Some(w) = out.scored {
            self.windows.push((w.score, since_onset_s));
        }
        if let (true, Some(t), None, Some(_)) =
            (self.raised, since_onset_s, self.delay_s, out.scored)
        {
            self.delay_s = Some(t.max(0.0));
        }
    }
}

/// The model and what an agent checks it against, loaded afresh for every stream.
struct Model {
    bytes: Vec<u8>,
    trusted: TrustedKeys,
    compat: Compatibility,
    selector: FrameSelector,
    layout: ChannelLayout,
    rate: Rate,
    threshold: f32,
    version: u64,
}

impl Model {
    fn read(path: &PathBuf, trust: Option<PublicKey>) -> anyhow::Result<Model> {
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

    fn load(&self) -> anyhow::Result<LoadedModel> {
        Ok(update::load(
            &self.bytes,
            &self.trusted,
            &self.compat,
            None,
        )?)
    }

    fn core(&self, stream: u64) -> ScoringCore {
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
fn train_as_the_trainer(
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

/// Streams `frames` source frames of `stream` through a fresh core running `model`, handing
/// each frame's outcome (with the stream, for the frame's cycle) to `observe`.
fn run_stream(
    model: &Model,
    stream: &mut FrameStream,
    frames: u64,
    mut observe: impl FnMut(&FrameStream, u64, &FrameOutcome),
) -> anyhow::Result<()> {
    let mut core = model.core(0);
    let mut loaded = Some(model.load()?);
    let mut values = Vec::new();
    let divider = model.rate.divider();
    for _ in 0..frames {
        let Some(frame) = stream.next() else { break };
        if !frame.index.is_multiple_of(divider) {
            continue;
        }
        model.selector.fill(&frame, 1.0, &mut values)?;
        let out = core.push(&values, frame.timestamp_ns, || loaded.take());
        observe(stream, frame.index, &out);
    }
    Ok(())
}

const SOURCE_HZ: f64 = 100.0;

pub fn long_run(cmd: LongRunCmd) -> anyhow::Result<()> {
    anyhow::ensure!(
        cmd.hours > 0.0 && cmd.run_hours > 0.0 && cmd.hours.is_finite(),
        "--hours and --run-hours must be positive"
    );
    let fleet = fleet_robot(cmd.seed, cmd.robot as usize - 1);
    let profile = RobotProfile::draw(
        fleet.id.clone(),
        cmd.preset,
        &mut StdRng::seed_from_u64(fleet.seed),
    );
    let started = Instant::now();
    let (model, trained_until_h) = match &cmd.model {
        Some(path) => (Model::read(path, cmd.trust)?, 1.7),
        None => train_as_the_trainer(&profile, fleet.seed, cmd.train_cycles)?,
    };
    let start_hours = cmd.start_hours.unwrap_or(trained_until_h);
    anyhow::ensure!(start_hours >= 0.0, "--start-hours cannot be negative");
    let runs = (cmd.hours / cmd.run_hours).ceil() as u64;
    let bar = progress_bar_of("runs");
    bar.set_length(runs + Category::ANOMALIES.len() as u64);

    let mut normal = NormalTally::default();
    for run in 0..runs {
        let hours = cmd.run_hours.min(cmd.hours - run as f64 * cmd.run_hours);
        let mut sim = RobotSim::new(
            profile.clone(),
            fleet.seed ^ 0x10c6_0000 ^ run.wrapping_mul(0x9e37_79b9),
            SimOptions::default(),
        );
        sim.set_operating_hours(start_hours);
        let mut stream = FrameStream::normal(sim, SOURCE_HZ, 0, Pacing::AsFastAsPossible);
        normal.restart();
        run_stream(
            &model,
            &mut stream,
            (hours * 3600.0 * SOURCE_HZ) as u64,
            |_, _, out| normal.observe(out),
        )?;
        normal.hours += hours;
        bar.inc(1);
    }

    let mut faults: BTreeMap<&'static str, FaultTally> = BTreeMap::new();
    for (c, category) in Category::ANOMALIES.into_iter().enumerate() {
        let tally = faults.entry(category.name()).or_default();
        for k in 0..cmd.per_category {
            let seed = fleet.seed ^ 0xfa17_0000 ^ ((c as u64) << 20) ^ k as u64;
            tally.samples += 1;
            let (delay, windows) = one_fault(&model, &profile, start_hours, category, seed)?;
            tally.delays_s.extend(delay);
            tally.windows.push(windows);
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let per_category: Vec<&[FaultWindows]> =
        faults.values().map(|t| t.windows.as_slice()).collect();
    let curve = operating_curve(
        &normal.scores,
        normal.hours,
        &per_category,
        model.threshold,
        &FACTORS,
    );

    let mut report = long_run_report(
        &cmd,
        &model,
        start_hours,
        &normal,
        &faults,
        started.elapsed().as_secs_f64(),
    );
    report["operating_curve"] = serde_json::to_value(&curve)?;
    println!("{}", long_run_table(&normal, &faults));
    println!("the threshold moved (the agent's hysteresis replayed over the same scores):");
    for p in &curve {
        println!(
            "  x{:<5} {:>8.2} false alarms per robot-day, {:>5.1} % of faults alarmed",
            p.factor,
            p.false_alarms_per_day,
            100.0 * p.alarmed_share
        );
    }
    std::fs::write(&cmd.report, serde_json::to_vec_pretty(&report)?)
        .with_context(|| format!("writing {}", cmd.report.display()))?;
    println!("report: {}", cmd.report.display());
    Ok(())
}

/// Runs one fault of `category` after two normal cycles; the seconds from its onset to the
/// alarm, or `None` when no alarm was up during its cycle.
fn one_fault(
    model: &Model,
    profile: &RobotProfile,
    start_hours: f64,
    category: Category,
    seed: u64,
) -> anyhow::Result<(Option<f64>, FaultWindows)> {
    const FAULT_CYCLE: u64 = 2;
    let mut sim = RobotSim::new(profile.clone(), seed, SimOptions::default());
    sim.set_operating_hours(start_hours);
    let mut draws = StdRng::seed_from_u64(seed ^ 0x5eed);
    let schedule = Box::new(move |cycle: u64, _: &RobotSim, plan: &_| {
        if cycle != FAULT_CYCLE {
            return None;
        }
        // Severities as the data sets draw them.
        let severity = draws.gen_range(0.05..=1.0);
        let carry =
            sentinel_sim::trajectory::CyclePlan::window_of(plan, sentinel_dataset::Action::Carry)?;
        Anomaly::draw(category, severity, carry, &mut draws)
    });
    let mut stream = FrameStream::new(sim, SOURCE_HZ, 0, Pacing::AsFastAsPossible, schedule);
    let mut watch = FaultWatch::default();
    // Three cycles of at most ~13 s each at 100 Hz.
    run_stream(model, &mut stream, 4_000, |stream, index, out| {
        let since_onset = stream.current_cycle().and_then(|cycle| {
            cycle.anomaly?;
            let onset = cycle.first_index as f64 + cycle.onset_s * SOURCE_HZ;
            Some((index as f64 - onset) / SOURCE_HZ)
        });
        watch.observe(out, since_onset);
    })?;
    Ok((watch.delay_s, watch.windows))
}

/// One threshold's operating point, replayed with the agent's hysteresis over the recorded
/// window scores.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct OperatingPoint {
    /// The threshold, as a multiple of the model's.
    pub factor: f32,
    /// False alarms per robot-day.
    pub false_alarms_per_day: f64,
    /// Mean over categories of the share of faults alarmed.
    pub alarmed_share: f64,
}

/// The operating point at each `factor` times `threshold`: false alarms per robot-day over
/// the normal runs (`hours` in all) and the mean alarmed share over the categories' faults (a
/// fault is alarmed when the alarm is up at a window of its cycle).
pub fn operating_curve(
    runs: &[Vec<f32>],
    hours: f64,
    faults: &[&[FaultWindows]],
    threshold: f32,
    factors: &[f32],
) -> Vec<OperatingPoint> {
    factors
        .iter()
        .map(|&factor| {
            let t = threshold * factor;
            let alarms: usize = runs
                .iter()
                .map(|run| {
                    let mut h = Hysteresis::new(AlarmPolicy::default());
                    run.iter()
                        .filter(|&&s| h.update(s > t) == Some(Transition::Raised))
                        .count()
                })
                .sum();
            let shares: Vec<f64> = faults
                .iter()
                .map(|category| {
                    let alarmed = category
                        .iter()
                        .filter(|windows| {
                            let mut h = Hysteresis::new(AlarmPolicy::default());
                            windows.iter().any(|&(s, in_fault)| {
                                h.update(s > t);
                                h.active() && in_fault.is_some()
                            })
                        })
                        .count();
                    alarmed as f64 / category.len().max(1) as f64
                })
                .collect();
            OperatingPoint {
                factor,
                false_alarms_per_day: alarms as f64 * 24.0 / hours,
                alarmed_share: shares.iter().sum::<f64>() / shares.len().max(1) as f64,
            }
        })
        .collect()
}

/// Threshold factors the report sweeps.
const FACTORS: [f32; 9] = [0.8, 0.9, 1.0, 1.1, 1.25, 1.5, 2.0, 2.5, 3.0];

fn long_run_table(normal: &NormalTally, faults: &BTreeMap<&'static str, FaultTally>) -> String {
    let mut out = format!(
        "normal operation: {:.1} h, {} windows, {} false alarms ({:.2} per robot-day), {} single-window onsets ({:.2} per robot-day)\n",
        normal.hours,
        normal.windows,
        normal.alarms,
        normal.per_day(normal.alarms),
        normal.window_onsets,
        normal.per_day(normal.window_onsets)
    );
    out.push_str(&format!(
        "{:<28} {:>7} {:>9} {:>16}\n",
        "category", "faults", "alarmed", "median to alarm"
    ));
    for (name, t) in faults {
        out.push_str(&format!(
            "{:<28} {:>7} {:>8.0}% {:>14.1} s\n",
            name,
            t.samples,
            100.0 * t.alarmed_share(),
            t.median_delay_s()
        ));
    }
    out.push_str(&format!(
        "{:<28} {:>7} {:>8.1}%",
        "mean over categories",
        "",
        100.0 * mean_alarmed(faults)
    ));
    out
}

fn mean_alarmed(faults: &BTreeMap<&'static str, FaultTally>) -> f64 {
    let shares: Vec<f64> = faults.values().map(FaultTally::alarmed_share).collect();
    shares.iter().sum::<f64>() / shares.len().max(1) as f64
}

fn long_run_report(
    cmd: &LongRunCmd,
    model: &Model,
    start_hours: f64,
    normal: &NormalTally,
    faults: &BTreeMap<&'static str, FaultTally>,
    elapsed_s: f64,
) -> serde_json::Value {
    serde_json::json!({
        "model": cmd.model.as_ref().map_or_else(
            || format!("trained as the trainer does on {} cycles", cmd.train_cycles),
            |p| p.display().to_string(),
        ),
        "model_version": model.version,
        "threshold": model.threshold,
        "seed": cmd.seed,
        "preset": cmd.preset.name(),
        "robot": cmd.robot,
        "start_hours": start_hours,
        "run_hours": cmd.run_hours,
        "normal": normal,
        "false_alarms_per_day": normal.per_day(normal.alarms),
        "window_onsets_per_day": normal.per_day(normal.window_onsets),
        "faults": faults.iter().map(|(name, t)| serde_json::json!({
            "category": name,
            "samples": t.samples,
            "alarmed_share": t.alarmed_share(),
            "median_delay_s": t.median_delay_s(),
            "delays_s": t.delays_s,
        })).collect::<Vec<_>>(),
        "mean_alarmed_share": mean_alarmed(faults),
        "elapsed_s": elapsed_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use sentinel_agent::scoring::ScoredWindow;
    use sentinel_protocol::{AlarmEvent, RobotId};

    fn window(score: f32) -> FrameOutcome {
        FrameOutcome {
            scored: Some(ScoredWindow {
                index: 0,
                version: 1,
                start_ns: 0,
                end_ns: 0,
                score,
                threshold: 1.0,
                latency_s: 0.0,
                joint_shares: [0.0; 6],
            }),
            ..FrameOutcome::default()
        }
    }

    fn alarm(state: AlarmState, score: f32) -> FrameOutcome {
        FrameOutcome {
            alarm: Some(AlarmEvent {
                robot: RobotId::new("arm-01").unwrap(),
                state,
                window_start_ns: 0,
                window_end_ns: 0,
                score,
                threshold: 1.0,
                channel_contributions: Vec::new(),
                model_version: 1,
            }),
            ..window(score)
        }
    }

    #[test]
    fn normal_operation_counts_onsets_and_alarms_per_day() {
        let mut t = NormalTally::default();
        for out in [
            window(0.5),
            window(2.0),
            alarm(AlarmState::Raised, 2.0),
            window(0.1),
        ] {
            t.observe(&out);
        }
        t.restart();
        t.observe(&window(3.0));
        t.hours = 12.0;
        assert_eq!((t.windows, t.window_onsets, t.alarms), (5, 2, 1));
        assert_eq!(t.per_day(t.alarms), 2.0);
    }

    #[test]
    fn a_fault_is_alarmed_from_the_first_window_in_alarm_during_it() {
        let mut w = FaultWatch::default();
        w.observe(&window(0.1), None);
        w.observe(&window(2.0), Some(-1.0));
        assert_eq!(w.delay_s, None, "no alarm yet");
        w.observe(&alarm(AlarmState::Raised, 2.0), Some(0.5));
        w.observe(&window(2.0), Some(1.0));
        assert_eq!(w.delay_s, Some(0.5));

        let mut missed = FaultWatch::default();
        missed.observe(&alarm(AlarmState::Raised, 2.0), None);
        missed.observe(&alarm(AlarmState::Cleared, 0.1), None);
        missed.observe(&window(0.1), Some(3.0));
        assert_eq!(
            missed.delay_s, None,
            "an alarm before the fault, cleared, is not its alarm"
        );
    }

    #[test]
    fn the_curve_replays_the_hysteresis_at_each_threshold() {
        // One hour of normal windows with one pair above 1.5 and a lone one above 3.
        let mut run = vec![1.0_f32; 100];
        run[10] = 1.6;
        run[11] = 1.7;
        run[50] = 3.5;
        // A fault whose two windows in its cycle score 2.5.
        let fault = vec![(1.0, None), (2.5, Some(0.0)), (2.5, Some(0.5)), (1.0, None)];
        let faults = [std::slice::from_ref(&fault)];
        let curve = operating_curve(&[run], 1.0, &faults, 1.0, &[1.2, 2.0, 3.0]);
        assert_eq!(
            curve[0].false_alarms_per_day, 24.0,
            "the pair raises one alarm"
        );
        assert_eq!(curve[1].false_alarms_per_day, 0.0, "a lone window does not");
        assert_eq!(curve[0].alarmed_share, 1.0);
        assert_eq!(curve[1].alarmed_share, 1.0);
        assert_eq!(curve[2].alarmed_share, 0.0);
    }

    #[test]
    fn medians_and_shares() {
        let t = FaultTally {
            samples: 4,
            delays_s: vec![3.0, 1.0, 2.0],
            windows: Vec::new(),
        };
        assert_eq!((t.alarmed_share(), t.median_delay_s()), (0.75, 2.0));
        assert!(FaultTally::default().median_delay_s().is_nan());
    }
}
