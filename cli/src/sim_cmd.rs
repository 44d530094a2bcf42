//! `sentinel sim`: simulate a fleet and write a voraus-AD dataset per robot.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_dataset::baseline::evaluate;
use sentinel_dataset::recording::Recorder;
use sentinel_sim::dataset::{generate_with_progress, DatasetSpec};
use sentinel_sim::{
    fleet_robot, Category, FleetRobot, FrameStream, Pacing, Preset, RobotProfile, RobotSim,
    SimOptions,
};
use serde::{Deserialize, Serialize};

/// Options of `sentinel sim`. Precedence: built-in defaults < `--config` file < flags.
#[derive(clap::Args, Debug, Default)]
pub struct SimArgs {
    /// A TOML file with any of the options below (same names, snake_case).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Number of robots; each gets its own build (friction, sensors, payload, wear) from the seed [default: 4].
    #[arg(long)]
    robots: Option<usize>,
    /// Normal training cycles per robot (voraus-AD setting 72) [default: 300].
    #[arg(long)]
    train: Option<usize>,
    /// Normal test cycles per robot [default: 120].
    #[arg(long)]
    test_normal: Option<usize>,
    /// Anomalous test cycles per robot and category (12 categories) [default: 15].
    #[arg(long)]
    test_per_category: Option<usize>,
    /// Seed of everything: the same seed and preset write the same bytes [default: 7].
    #[arg(long)]
    seed: Option<u64>,
    /// Spread the robots are drawn from: `home` is the one the defaults were designed on,
    /// the others randomize builds, sensing or both, to test choices off their home data [default: home].
    #[arg(long, value_enum)]
    preset: Option<Preset>,
    /// Operating hours the robots have when the dataset starts (wear raises friction) [default: 0].
    #[arg(long)]
    start_hours: Option<f64>,
    /// Also record this many seconds of each robot's normal stream as MCAP [default: 0 = none].
    #[arg(long)]
    record_s: Option<f64>,
    /// Skip the z-score baseline evaluation.
    #[arg(long)]
    no_baseline: bool,
    /// Output directory (created if missing) [default: data].
    #[arg(long)]
    out: Option<PathBuf>,
}

/// The resolved settings, as written into `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Number of robots.
    pub robots: usize,
    /// Training cycles per robot.
    pub train: usize,
    /// Normal test cycles per robot.
    pub test_normal: usize,
    /// Anomalous cycles per robot and category.
    pub test_per_category: usize,
    /// Seed.
    pub seed: u64,
    /// The fleet's spread.
    pub preset: Preset,
    /// Operating hours at the start.
    pub start_hours: f64,
    /// Seconds of MCAP recording per robot.
    pub record_s: f64,
    /// Evaluate the z-score baseline.
    pub baseline: bool,
    /// Output directory (not written into summary.json, which sits in it and must not depend
    /// on where the dataset was written).
    #[serde(skip_serializing)]
    pub out: PathBuf,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            robots: 4,
            train: 300,
            test_normal: 120,
            test_per_category: 15,
            seed: 7,
            preset: Preset::Home,
            start_hours: 0.0,
            record_s: 0.0,
            baseline: true,
            out: PathBuf::from("data"),
        }
    }
}

impl SimArgs {
    fn resolve(self) -> anyhow::Result<SimConfig> {
        let mut c = match &self.config {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading {}", path.display()))?;
                toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?
            }
            None => SimConfig::default(),
        };
        macro_rules! flag {
            ($($f:ident),*) => { $( if let Some(v) = self.$f { c.$f = v; } )* };
        }
        flag!(
            robots,
            train,
            test_normal,
            test_per_category,
            seed,
            preset,
            start_hours,
            record_s,
            out
        );
        if self.no_baseline {
            c.baseline = false;
        }
        anyhow::ensure!(c.robots > 0, "--robots must be at least 1");
        anyhow::ensure!(c.robots <= 10_000, "--robots is limited to 10000");
        anyhow::ensure!(
            c.train > 0,
            "--train must be at least 1 (the baseline and the model need normals)"
        );
        anyhow::ensure!(
            c.start_hours >= 0.0 && c.record_s >= 0.0,
            "hours and seconds cannot be negative"
        );
        Ok(c)
    }
}

/// What was written for one robot.
#[derive(Debug, Serialize)]
struct RobotSummary {
    robot: String,
    parquet: String,
    mcap: Option<String>,
    samples: usize,
    frames: usize,
    per_category: Vec<(String, usize)>,
    friction_scale: Vec<f64>,
    can_mass_kg: f64,
    tempo: f64,
    wear_per_hour: f64,
    baseline_auroc: Option<Vec<(String, f64)>>,
    baseline_mean_auroc: Option<f64>,
}

/// Seconds spent simulating and writing one robot (kept out of summary.json, which must be
/// byte-identical for one seed).
#[derive(Debug, Default, Clone, Copy)]
struct Timing {
    simulate_s: f64,
    write_s: f64,
}

fn simulate_robot(
    c: &SimConfig,
    index: usize,
    bar: &ProgressBar,
) -> anyhow::Result<(RobotSummary, Timing)> {
    let FleetRobot {
        id,
        seed: robot_seed,
    } = fleet_robot(c.seed, index);
    let profile = RobotProfile::draw(id.clone(), c.preset, &mut StdRng::seed_from_u64(robot_seed));
    let mut sim = RobotSim::new(profile.clone(), robot_seed, SimOptions::default());
    sim.set_operating_hours(c.start_hours);
    let spec = DatasetSpec {
        train: c.train,
        test_normal: c.test_normal,
        test_per_category: c.test_per_category,
        seed: robot_seed,
    };
    let clock = Instant::now();
    let data = generate_with_progress(&mut sim, &spec, |_| bar.inc(1));
    let simulate_s = clock.elapsed().as_secs_f64();
    let parquet = c.out.join(format!("{id}.parquet"));
    let clock = Instant::now();
    sentinel_sim::voraus::write(&parquet, &data)?;
    let write_s = clock.elapsed().as_secs_f64();

    let mcap = if c.record_s > 0.0 {
        let path = c.out.join(format!("{id}.mcap"));
        let mut stream_sim =
            RobotSim::new(profile.clone(), robot_seed ^ 0x5eed, SimOptions::default());
        stream_sim.set_operating_hours(c.start_hours);
        let mut recorder = Recorder::create(&path, &id)?;
        let start_ns = 1_765_000_000_000_000_000;
        for frame in FrameStream::normal(stream_sim, 100.0, start_ns, Pacing::AsFastAsPossible)
            .take((c.record_s * 100.0).round() as usize)
        {
            recorder.record(&frame)?;
        }
        recorder.finish()?;
        Some(file_name(&path))
    } else {
        None
    };

    let report = c.baseline.then(|| {
        evaluate(&sentinel_sim::dataset::to_voraus(
            &data,
            &sentinel_protocol::InputSet::Torques.channels(),
        ))
    });
    let count = |cat: Category| data.iter().filter(|s| s.sample.category == cat).count();
    let summary = RobotSummary {
        robot: id.to_string(),
        parquet: file_name(&parquet),
        mcap,
        samples: data.len(),
        frames: data.iter().map(|s| s.sample.frames.len()).sum(),
        per_category: Category::ANOMALIES
            .iter()
            .chain([&Category::Normal])
            .map(|cat| (cat.name().to_owned(), count(*cat)))
            .collect(),
        friction_scale: profile.friction_scale.to_vec(),
        can_mass_kg: profile.can_mass,
        tempo: profile.tempo,
        wear_per_hour: profile.wear_per_hour,
        baseline_mean_auroc: report.as_ref().map(|r| r.mean()),
        baseline_auroc: report.map(|r| {
            r.per_category
                .iter()
                .map(|(c, a)| (c.name().to_owned(), *a))
                .collect()
        }),
    };
    Ok((
        summary,
        Timing {
            simulate_s,
            write_s,
        },
    ))
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

pub fn run(args: SimArgs) -> anyhow::Result<()> {
    let c = args.resolve()?;
    std::fs::create_dir_all(&c.out).with_context(|| format!("creating {}", c.out.display()))?;
    let started = Instant::now();
    let progress = MultiProgress::new();
    let style = ProgressStyle::with_template(
        "{prefix:>7} [{bar:30}] {pos}/{len} cycles {elapsed_precise} eta {eta}",
    )
    .expect("a valid progress template")
    .progress_chars("=> ");
    let per_robot = DatasetSpec {
        train: c.train,
        test_normal: c.test_normal,
        test_per_category: c.test_per_category,
        seed: 0,
    }
    .len() as u64;
    let workers = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(c.robots);
    let mut summaries: Vec<Option<anyhow::Result<(RobotSummary, Timing)>>> =
        (0..c.robots).map(|_| None).collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results = std::sync::Mutex::new(&mut summaries);
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                if i >= c.robots {
                    break;
                }
                let bar = progress.add(
                    ProgressBar::new(per_robot)
                        .with_style(style.clone())
                        .with_prefix(sentinel_sim::fleet::robot_name(i).to_string()),
                );
                let result = simulate_robot(&c, i, &bar);
                bar.finish();
                results
                    .lock()
                    .expect("no worker panics while holding the lock")[i] = Some(result);
            });
        }
    });
    let done: Vec<(RobotSummary, Timing)> = summaries
        .into_iter()
        .map(|s| s.expect("every robot index was taken by a worker"))
        .collect::<anyhow::Result<_>>()?;
    let (summaries, timings): (Vec<RobotSummary>, Vec<Timing>) = done.into_iter().unzip();
    let simulate_s: f64 = timings.iter().map(|t| t.simulate_s).sum();
    let write_s: f64 = timings.iter().map(|t| t.write_s).sum();
    let wall_s = started.elapsed().as_secs_f64();

    let summary = serde_json::json!({ "config": c, "robots": summaries });
    let summary_path = c.out.join("summary.json");
    std::fs::write(
        &summary_path,
        serde_json::to_string_pretty(&summary)? + "\n",
    )
    .with_context(|| format!("writing {}", summary_path.display()))?;

    let robot_s: f64 = summaries.iter().map(|s| s.frames as f64 / 100.0).sum();
    println!(
        "{:<8} {:>8} {:>9} {:>10}",
        "robot", "samples", "frames", "baseline"
    );
    for s in &summaries {
        let base = s
            .baseline_mean_auroc
            .map_or("-".into(), |a| format!("{:.1} %", 100.0 * a));
        println!(
            "{:<8} {:>8} {:>9} {:>10}",
            s.robot, s.samples, s.frames, base
        );
    }
    if let Some(first) = summaries.first().and_then(|s| s.baseline_auroc.as_ref()) {
        println!(
            "z-score baseline AUROC per category ({}):",
            summaries[0].robot
        );
        for (name, a) in first {
            println!("  {name:<24} {:5.1} %", 100.0 * a);
        }
    }
    println!(
        "{robot_s:.0} robot-seconds of 100 Hz data: simulation {:.0} robot-s per CPU-s, parquet writing {write_s:.1} CPU-s; \
         {wall_s:.1} s wall on {workers} threads; wrote {}",
        robot_s / simulate_s,
        c.out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_override_the_file_and_the_file_overrides_defaults() {
        let dir = std::env::temp_dir().join(format!("sentinel-simcfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let file = dir.join("sim.toml");
        std::fs::write(&file, "robots = 9\ntrain = 50\nseed = 1\n").expect("write config");
        let args = SimArgs {
            config: Some(file.clone()),
            seed: Some(2),
            ..Default::default()
        };
        let c = args.resolve().expect("valid config");
        assert_eq!((c.robots, c.train, c.seed, c.test_normal), (9, 50, 2, 120));
        std::fs::write(&file, "robots = 9\nrobts = 3\n").expect("write config");
        let err = SimArgs {
            config: Some(file),
            ..Default::default()
        }
        .resolve()
        .unwrap_err();
        assert!(format!("{err:#}").contains("robts"), "{err:#}");
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }
}
