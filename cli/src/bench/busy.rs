//! `sentinel bench busy`: the scoring thread's window latency with every core busy, under each
//! placement the agent offers (`[scoring]`: a core, a nice level, `SCHED_FIFO`) and without one,
//! side by side in one run.
//!
//! A CPU hog of the benchmark's own spins on every core (pinned one per core, normal priority:
//! a controller stack that takes all it can). Each placement has its own scoring thread, placed
//! with the agent's own code (`sentinel_agent::placement`); the threads take turns in blocks of
//! `--block` windows scored back to back, so every placement sees the same machine state. The
//! same scorer and windows as the agent's default model at 100 Hz (T = 150, conditioned).

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::Instant;

use sentinel_agent::placement::{available_cpus, Applied, ScoringPlacement};
use sentinel_protocol::{InputSet, VerifiedBundle};
use sentinel_scorer::Scorer;
use serde::Serialize;

use super::random_bundle;

/// Options of `sentinel bench busy`.
#[derive(clap::Args, Debug)]
pub struct BusyBenchArgs {
    /// Windows timed per placement (after 200 warm-up windows each).
    #[arg(long, default_value_t = 10_000)]
    windows: usize,
    /// Windows per turn: the placements take turns in blocks of this many.
    #[arg(long, default_value_t = 250)]
    block: usize,
    /// CPU hogs, pinned round robin over the available cores (default: one per core).
    #[arg(long)]
    hogs: Option<usize>,
    /// The core the placed scoring threads are pinned to (default: the last available).
    #[arg(long)]
    cpu: Option<usize>,
    /// Nice level of the `nice` placement (below 0 needs CAP_SYS_NICE).
    #[arg(long, default_value_t = -20, allow_hyphen_values = true)]
    nice: i32,
    /// SCHED_FIFO priority of the `realtime` placement (needs CAP_SYS_NICE).
    #[arg(long, default_value_t = 50)]
    realtime_priority: u8,
    /// Write the figures as JSON here.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
}

/// Latency percentiles of one placement, milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    /// Median.
    pub p50_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
    /// 99.9th percentile.
    pub p999_ms: f64,
    /// Slowest window.
    pub max_ms: f64,
}

impl Percentiles {
    /// Of `ms` (sorted in place; at least one value).
    pub fn of(ms: &mut [f64]) -> Percentiles {
        ms.sort_by(f64::total_cmp);
        let pick = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
        Percentiles {
            p50_ms: pick(0.5),
            p99_ms: pick(0.99),
            p999_ms: pick(0.999),
            max_ms: pick(1.0),
        }
    }
}

#[derive(Debug, Serialize)]
struct PlacementReport {
    placement: String,
    /// Whether the hogs ran while it was timed.
    busy: bool,
    windows: usize,
    /// What the host refused (the placement was then not timed).
    refused: Option<String>,
    latency: Option<Percentiles>,
    /// p99 over the idle machine's p99.
    p99_over_idle: Option<f64>,
}

#[derive(Debug, Serialize)]
struct BusyReport {
    cpu: String,
    cores: Vec<usize>,
    hogs: usize,
    block: usize,
    placements: Vec<PlacementReport>,
}

/// A scoring thread with its placement, scoring blocks on request.
struct ScoringThread {
    name: String,
    blocks: mpsc::Sender<usize>,
    timed: mpsc::Receiver<Vec<f64>>,
    ms: Vec<f64>,
}

impl ScoringThread {
    /// Starts a thread that places itself, warms up, and then scores `n` windows per request,
    /// answering with each window's time. Returns what the placement did.
    fn start(
        name: &str,
        bundle: &VerifiedBundle,
        placement: ScoringPlacement,
    ) -> anyhow::Result<(ScoringThread, Applied)> {
        let mut scorer = Scorer::from_bundle(bundle)?;
        let pool = super::window_pool(&scorer);
        let (blocks, requests) = mpsc::channel::<usize>();
        let (answers, timed) = mpsc::channel::<Vec<f64>>();
        let (placed_tx, placed) = mpsc::channel();
        std::thread::Builder::new()
            .name(format!("score-{name}"))
            .spawn(move || {
                placed_tx.send(placement.apply_to_current_thread()).ok();
                let mut windows = pool.iter().cycle();
                let mut sink = 0.0f32;
                for w in windows.by_ref().take(200) {
                    sink += scorer.score(w).map_or(0.0, |s| s.score);
                }
                while let Ok(n) = requests.recv() {
                    let mut ms = Vec::with_capacity(n);
                    for w in windows.by_ref().take(n) {
                        let t = Instant::now();
                        sink += scorer.score(w).map_or(f32::NAN, |s| s.score);
                        ms.push(t.elapsed().as_secs_f64() * 1e3);
                    }
                    if !sink.is_finite() || answers.send(ms).is_err() {
                        break;
                    }
                }
            })?;
        let applied = placed.recv()?;
        Ok((
            ScoringThread {
                name: name.to_owned(),
                blocks,
                timed,
                ms: Vec::new(),
            },
            applied,
        ))
    }

    fn block(&mut self, n: usize) -> anyhow::Result<()> {
        self.blocks.send(n)?;
        let ms = self
            .timed
            .recv()
            .map_err(|_| anyhow::anyhow!("{}: a score was not finite", self.name))?;
        self.ms.extend(ms);
        Ok(())
    }
}

/// Spinning threads pinned round robin over `cores`, until dropped.
struct Hogs {
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Hogs {
    fn start(n: usize, cores: &[usize]) -> anyhow::Result<Hogs> {
        let stop = Arc::new(AtomicBool::new(false));
        let mut threads = Vec::new();
        for i in 0..n {
            let stop = stop.clone();
            let cpu = cores.get(i % cores.len().max(1)).copied();
            threads.push(std::thread::Builder::new().name(format!("hog-{i}")).spawn(
                move || {
                    ScoringPlacement {
                        cpu,
                        ..ScoringPlacement::default()
                    }
                    .apply_to_current_thread();
                    let mut x = 1u64;
                    while !stop.load(Ordering::Relaxed) {
                        for _ in 0..10_000 {
                            x = std::hint::black_box(x.wrapping_mul(6364136223846793005) ^ 1);
                        }
                    }
                },
            )?);
        }
        Ok(Hogs { stop, threads })
    }
}

impl Drop for Hogs {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            t.join().ok();
        }
    }
}

/// Runs the benchmark and prints its table.
pub fn bench_busy(args: BusyBenchArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.windows >= 1000, "--windows must be at least 1000");
    anyhow::ensure!(args.block >= 1, "--block must be at least 1");
    let cores = available_cpus();
    anyhow::ensure!(
        !cores.is_empty(),
        "this platform does not say which cores exist"
    );
    let cpu = args.cpu.unwrap_or(*cores.last().expect("checked above"));
    let hogs = args.hogs.unwrap_or(cores.len());
    let t = sentinel_protocol::Rate::Hz100.paper_window().length;
    let bundle = random_bundle(t, 0, InputSet::default());
    let pinned = ScoringPlacement {
        cpu: Some(cpu),
        ..ScoringPlacement::default()
    };
    let placements = [
        ("none".to_owned(), ScoringPlacement::default()),
        (format!("cpu {cpu}"), pinned),
        (
            format!("cpu {cpu}, nice {}", args.nice),
            ScoringPlacement {
                nice: Some(args.nice),
                ..pinned
            },
        ),
        (
            format!("cpu {cpu}, SCHED_FIFO {}", args.realtime_priority),
            ScoringPlacement {
                realtime_priority: Some(args.realtime_priority),
                ..pinned
            },
        ),
    ];
    let mut reports = Vec::new();

    // The reference: the idle machine, no placement.
    let (mut idle, _) = ScoringThread::start("idle", &bundle, ScoringPlacement::default())?;
    while idle.ms.len() < args.windows {
        idle.block(args.block)?;
    }
    let idle_latency = Percentiles::of(&mut idle.ms);
    reports.push(PlacementReport {
        placement: "none (idle machine)".into(),
        busy: false,
        windows: idle.ms.len(),
        refused: None,
        latency: Some(idle_latency),
        p99_over_idle: Some(1.0),
    });

    let mut threads = Vec::new();
    for (name, placement) in placements {
        let (thread, applied) = ScoringThread::start(&name, &bundle, placement)?;
        match applied.refused.first() {
            Some(refused) => reports.push(PlacementReport {
                placement: name,
                busy: true,
                windows: 0,
                refused: Some(refused.to_string()),
                latency: None,
                p99_over_idle: None,
            }),
            None => threads.push(thread),
        }
    }
    let bar = indicatif::ProgressBar::new((args.windows * threads.len()) as u64);
    {
        let _hogs = Hogs::start(hogs, &cores)?;
        while threads.iter().any(|t| t.ms.len() < args.windows) {
            for thread in &mut threads {
                thread.block(args.block)?;
                bar.inc(args.block as u64);
            }
        }
    }
    bar.finish_and_clear();
    for mut thread in threads {
        let latency = Percentiles::of(&mut thread.ms);
        reports.push(PlacementReport {
            placement: thread.name,
            busy: true,
            windows: thread.ms.len(),
            refused: None,
            latency: Some(latency),
            p99_over_idle: Some(latency.p99_ms / idle_latency.p99_ms),
        });
    }
    let report = BusyReport {
        cpu: super::cpu_model(),
        cores,
        hogs,
        block: args.block,
        placements: reports,
    };
    print_table(&report);
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)?)?;
        println!("figures written to {}", path.display());
    }
    Ok(())
}

fn print_table(report: &BusyReport) {
    println!(
        "scoring latency per window, default conditioned model at 100 Hz (T = 150), {} hogs on cores {:?}, blocks of {} ({})",
        report.hogs, report.cores, report.block, report.cpu
    );
    println!(
        "{:<28} {:>5} {:>8} {:>9} {:>9} {:>9} {:>9} {:>10}",
        "placement", "busy", "windows", "p50 ms", "p99 ms", "p99.9 ms", "max ms", "p99/idle"
    );
    for r in &report.placements {
        match (&r.latency, &r.refused) {
            (Some(l), _) => println!(
                "{:<28} {:>5} {:>8} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.2}x",
                r.placement,
                if r.busy { "yes" } else { "no" },
                r.windows,
                l.p50_ms,
                l.p99_ms,
                l.p999_ms,
                l.max_ms,
                r.p99_over_idle.unwrap_or(f64::NAN)
            ),
            (None, refused) => println!(
                "{:<28} refused by the host: {}",
                r.placement,
                refused.as_deref().unwrap_or("?")
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_pick_the_sorted_ranks() {
        let mut ms: Vec<f64> = (1..=1000).rev().map(f64::from).collect();
        let p = Percentiles::of(&mut ms);
        assert_eq!(
            p,
            Percentiles {
                p50_ms: 501.0,
                p99_ms: 990.0,
                p999_ms: 999.0,
                max_ms: 1000.0
            }
        );
    }
}
