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

mod model;
mod tally;

use std::collections::BTreeMap;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use sentinel_agent::scoring::FrameOutcome;
use sentinel_dataset::Category;
use sentinel_sim::{
    fleet_robot, Anomaly, FrameStream, Pacing, Preset, RobotProfile, RobotSim, SimOptions,
};

use model::{train_as_the_trainer, Model};
pub use tally::{operating_curve, FaultTally, FaultWatch, FaultWindows, NormalTally};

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
    // Every argument is checked before the training, which takes minutes.
    anyhow::ensure!(
        cmd.hours > 0.0 && cmd.run_hours > 0.0 && cmd.hours.is_finite(),
        "--hours and --run-hours must be positive"
    );
    anyhow::ensure!(
        cmd.start_hours.is_none_or(|h| h.is_finite() && h >= 0.0),
        "--start-hours cannot be negative"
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
