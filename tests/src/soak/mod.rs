//! The soak: a router, a trainer and N agents as real processes over mutual TLS, in
//! accelerated time, for a set wall time, with a fault schedule ([`schedule`]), sampled all
//! along ([`sample`]) and judged at the end ([`judge`]).
//!
//! Acceleration: agents replay at `speed` times real time, the trainer trains with the fast
//! preset and retrains on short periodic and drift triggers, keeps a small store (retention by
//! size) and lets each robot send `speed` times the deployed byte rate. Every fault stays
//! within the agents' offline buffer, so zero loss is the claim: every chunk key is stored
//! exactly once or still held in its agent's outbox when the soak ends.
//!
//! `soak` (tests/src/bin/soak.rs, scripts/soak.sh) runs it for hours; the system test
//! `endurance::a_short_soak_*` (tests/tests/system/endurance.rs) runs [`SoakOptions::short`]
//! in the test command.

mod auditor;
mod finish;
mod inject;
pub mod judge;
mod options;
mod report;
pub mod sample;
pub mod schedule;

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use judge::{Check, ProcessSample};
pub use options::SoakOptions;
use options::BUFFER_MINUTES;
pub use report::{FaultRecord, SoakReport};

use crate::{metric, scrape, series, BlackHoleProxy, Fleet, Procs};

/// A running process the soak watches.
#[derive(Debug, Clone, Copy)]
struct Watched {
    life: u32,
    metrics: Option<SocketAddr>,
    /// The last sample's (seconds since the start, windows scored, scoring) for agents.
    scored: Option<(f64, f64, bool)>,
    /// The last sample's trainer link losses, for agents.
    losses: Option<f64>,
}

impl Watched {
    /// A process not started yet.
    const NEW: Watched = Watched {
        life: 0,
        metrics: None,
        scored: None,
        losses: None,
    };

    /// (Re)started with /metrics at `addr`: a new life after the first, its progress unknown.
    fn started(&mut self, addr: SocketAddr) {
        if self.metrics.is_some() {
            self.life += 1;
        }
        self.metrics = Some(addr);
        self.scored = None;
        self.losses = None;
    }
}

/// The fleet under soak.
struct Soak<'a> {
    opts: &'a SoakOptions,
    procs: Procs,
    fleet: Fleet,
    proxy: BlackHoleProxy,
    watched: BTreeMap<String, Watched>,
    auditor: Option<auditor::Auditor>,
    started: Instant,
    samples: Vec<ProcessSample>,
    storage: Vec<(f64, f64, f64)>,
    /// The most model bundles one robot's registry directory held at a sample.
    most_bundles: usize,
    checks: Vec<Check>,
    faults: Vec<FaultRecord>,
    /// When the last fault healed (seconds since the start).
    healed_s: f64,
    /// Trainer link losses seen away from any fault (the matching-status flap).
    flaps: Vec<String>,
    /// Robots whose clock runs off the host's ([`schedule::Fault::ClockOffset`]), seconds.
    clock_offsets: BTreeMap<usize, i32>,
}

/// A link loss this long after a fault healed is still that fault's.
const FAULT_SETTLE_S: f64 = 30.0;

/// Scoring progress is judged over at least this much wall time (a shorter span says
/// nothing at 2 windows a robot-second).
const GAP_MIN_S: f64 = 4.0;

impl Soak<'_> {
    fn t_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    /// Keeps the log of `name`'s life that ended as `<name>.<life>.log` (the next life writes
    /// `<name>.log` afresh).
    fn keep_log(&self, name: &str) {
        if let Some(w) = self.watched.get(name) {
            let log = self.opts.dir.join(format!("{name}.log"));
            std::fs::rename(&log, self.opts.dir.join(format!("{name}.{}.log", w.life))).ok();
        }
    }

    fn start_trainer(&mut self) {
        self.keep_log("trainer");
        let addr = self
            .fleet
            .trainer_configured(&mut self.procs, &self.opts.trainer_toml());
        self.watched
            .entry("trainer".into())
            .or_insert(Watched::NEW)
            .started(addr);
    }

    fn start_agent(&mut self, i: usize) {
        let robot = SoakOptions::robot(i);
        self.keep_log(&robot);
        let speed = self.opts.speed.to_string();
        let offset = self.clock_offsets.get(&i).map(i32::to_string);
        let mut extra = vec!["--speed", &speed, "--buffer-minutes", BUFFER_MINUTES];
        if let Some(offset) = &offset {
            extra.extend(["--clock-offset-s", offset]);
        }
        // The last robot has faults injected, so alarms are raised all along.
        if i == self.opts.robots - 1 {
            extra.extend(["--anomaly-every", "8"]);
        }
        let endpoint = if i == 0 {
            self.proxy.endpoint.clone()
        } else {
            self.fleet.endpoint.clone()
        };
        let env: &[(String, String)] = if i % 2 == 1 {
            &self.opts.even_agents_env
        } else {
            &[]
        };
        let addr = self
            .fleet
            .agent_via_with_env(&endpoint, &mut self.procs, &robot, &extra, env);
        self.watched
            .entry(robot)
            .or_insert(Watched::NEW)
            .started(addr);
    }

    /// One sample of every process, the stores and the registry; scoring gaps checked.
    async fn sample(&mut self) {
        let t_s = self.t_s();
        let names: Vec<String> = self.watched.keys().cloned().collect();
        for name in names {
            let Some(pid) = self.procs.try_pid(&name) else {
                continue;
            };
            let Some((rss_mib, fds, threads)) = sample::process(pid) else {
                continue;
            };
            let w = self.watched[&name];
            let text = match w.metrics {
                Some(addr) => scrape(addr).await,
                None => String::new(),
            };
            let series_n = if text.is_empty() {
                f64::NAN
            } else {
                sample::series_count(&text)
            };
            if name.starts_with("arm-") && !text.is_empty() {
                self.scoring_gap(&name, &text, t_s);
                self.link_flap(&name, &text, t_s);
            }
            self.samples.push(ProcessSample {
                t_s,
                process: name,
                life: w.life,
                rss_mib,
                fds,
                threads,
                series: series_n,
            });
        }
        let robots = self.opts.dir.join("trainer/robots");
        let largest = (0..self.opts.robots)
            .map(|i| sample::dir_bytes(&robots.join(SoakOptions::robot(i))))
            .max()
            .unwrap_or(0);
        let registry = sample::dir_bytes(&self.opts.dir.join("trainer/bundles"))
            + std::fs::metadata(self.opts.dir.join("trainer/registry.json")).map_or(0, |m| m.len());
        self.storage
            .push((t_s, largest as f64 / 1048576.0, registry as f64 / 1048576.0));
        let bundles = self.opts.dir.join("trainer/bundles");
        let most = (0..self.opts.robots)
            .map(|i| sample::bundle_files(&bundles.join(SoakOptions::robot(i))))
            .max()
            .unwrap_or(0);
        self.most_bundles = self.most_bundles.max(most);
    }

    /// Fails a check when an agent that was scoring scored under a tenth of the windows its
    /// speed promises between two samples at least [`GAP_MIN_S`] apart: a stall of the
    /// scoring thread (a busy machine slows a replay down; a stall stops it).
    fn scoring_gap(&mut self, name: &str, text: &str, t_s: f64) {
        let scored = metric(text, &series(text, "sentinel_agent_windows_scored_total"));
        let scoring = metric(text, &series(text, "sentinel_agent_scoring")) == Some(1.0);
        let w = self.watched.get_mut(name).expect("watched");
        let Some(now) = scored else {
            return;
        };
        let Some((since, before, was_scoring)) = w.scored else {
            w.scored = Some((t_s, now, scoring));
            return;
        };
        let interval = t_s - since;
        if interval < GAP_MIN_S {
            return;
        }
        w.scored = Some((t_s, now, scoring));
        if !(was_scoring && scoring) {
            return;
        }
        // A window every half second of robot time (stride 50 frames at 100 Hz).
        let expected = interval * self.opts.speed * 2.0;
        if now - before < expected / 10.0 {
            self.checks.push(Check {
                name: format!("{name} scored without a gap"),
                ok: Some(false),
                detail: format!(
                    "{} windows in the {interval:.0} s before {t_s:.0} s, expected about {expected:.0}",
                    now - before
                ),
            });
        }
    }

    /// Notes a trainer link loss of agent `name` with no fault injected or healing since the
    /// last sample: the link flapped on its own.
    fn link_flap(&mut self, name: &str, text: &str, t_s: f64) {
        let losses = metric(
            text,
            &series(text, "sentinel_agent_trainer_link_losses_total"),
        );
        let w = self.watched.get_mut(name).expect("watched");
        let before = std::mem::replace(&mut w.losses, losses);
        let (Some(now), Some(before)) = (losses, before) else {
            return;
        };
        let quiet_since = self.healed_s + FAULT_SETTLE_S;
        let previous = t_s - self.opts.sample_every.as_secs_f64();
        if now > before && previous > quiet_since {
            self.flaps.push(format!(
                "{name}: {} lost between {previous:.0} and {t_s:.0} s",
                now - before
            ));
        }
    }
}

/// Runs a soak and judges it.
pub async fn run(opts: &SoakOptions) -> SoakReport {
    assert!(opts.robots >= 2, "a soak needs at least 2 robots");
    std::fs::create_dir_all(&opts.dir).expect("the soak directory");
    let names: Vec<String> = (0..opts.robots).map(SoakOptions::robot).collect();
    let name_refs: Vec<&str> = names.iter().map(String::as_str).collect();
    let mut procs = Procs::default();
    let fleet = Fleet::start_tls(&opts.dir, &mut procs, &name_refs);
    let proxy = BlackHoleProxy::start(&fleet.endpoint).await;
    let mut soak = Soak {
        opts,
        procs,
        fleet,
        proxy,
        watched: BTreeMap::new(),
        auditor: Some(auditor::Auditor::start(opts.dir.join("trainer/robots"))),
        started: Instant::now(),
        samples: Vec::new(),
        storage: Vec::new(),
        most_bundles: 0,
        checks: Vec::new(),
        faults: Vec::new(),
        healed_s: f64::NEG_INFINITY,
        flaps: Vec::new(),
        clock_offsets: BTreeMap::new(),
    };
    soak.watched.insert("router".into(), Watched::NEW);
    soak.start_trainer();
    for i in 0..opts.robots {
        soak.start_agent(i);
    }
    let plan = schedule::plan(opts.duration, opts.robots);
    let max_outage = plan
        .iter()
        .map(|(_, f)| f.outage())
        .max()
        .unwrap_or_default();
    let progress = indicatif::ProgressBar::new(opts.duration.as_secs());
    let mut next_fault = plan.into_iter().peekable();
    let mut next_sample = Instant::now();
    while soak.started.elapsed() < opts.duration {
        if next_fault
            .peek()
            .is_some_and(|(at, _)| soak.started.elapsed() >= *at)
        {
            let (_, fault) = next_fault.next().expect("peeked");
            let at_s = soak.t_s();
            progress.set_message(fault.name());
            // A fault in progress counts as one not healed yet.
            soak.healed_s = f64::INFINITY;
            let note = soak.inject(fault).await;
            soak.healed_s = soak.t_s();
            soak.faults.push(FaultRecord {
                at_s,
                fault: fault.name(),
                took_s: soak.healed_s - at_s,
                note,
            });
        }
        if Instant::now() >= next_sample {
            soak.sample().await;
            // After a fault that took longer than a sample period, no burst of catch-up
            // samples: the next one is a period from now.
            next_sample = (next_sample + opts.sample_every).max(Instant::now());
        }
        progress.set_position(soak.started.elapsed().as_secs());
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    progress.finish_and_clear();
    let wall_s = soak.t_s();
    soak.versions_acknowledged().await;
    let delivery = soak.stop_and_audit().await;
    let mut checks = std::mem::take(&mut soak.checks);
    let half = wall_s / 2.0;
    checks.extend(judge::growth(&soak.samples, half, &opts.bounds));
    checks.extend(judge::series(&soak.samples, &opts.bounds));
    let store_bound = SoakOptions::STORE_BYTES as f64 / 1048576.0 + soak.largest_file_mib();
    let store_peak = soak.storage.iter().map(|s| s.1).fold(0.0, f64::max);
    checks.push(Check {
        name: "store within its retention bound plus one file".into(),
        ok: Some(store_peak <= store_bound),
        detail: format!("peak {store_peak:.1} MiB (bound {store_bound:.1} MiB)"),
    });
    checks.push(registry_bound(soak.most_bundles));
    checks.extend(delivery);
    checks.push(Check {
        name: "faults within the offline buffer".into(),
        ok: Some(
            max_outage.as_secs_f64() * opts.speed
                <= 60.0 * BUFFER_MINUTES.parse::<f64>().unwrap_or(0.0),
        ),
        detail: format!(
            "longest outage {max_outage:?} = {:.0} s of robot time, buffer {BUFFER_MINUTES} min",
            max_outage.as_secs_f64() * opts.speed
        ),
    });
    checks.extend(finish::panics(&opts.dir));
    checks.push(Check {
        name: "no trainer link loss away from a fault (no matching-status flap)".into(),
        ok: Some(soak.flaps.is_empty()),
        detail: if soak.flaps.is_empty() {
            format!("none more than {FAULT_SETTLE_S} s after a fault healed")
        } else {
            soak.flaps.join("; ")
        },
    });
    SoakReport {
        wall_s,
        robots: opts.robots,
        speed: opts.speed,
        robot_hours: wall_s * opts.speed * opts.robots as f64 / 3600.0,
        samples: soak.samples,
        storage: soak.storage,
        faults: soak.faults,
        checks,
    }
}

/// The registry's bundles per robot against its retention: the newest kept, plus at most
/// current, candidate, two production versions and a rollout's target outside them, plus what
/// a minute between prunes adds (a retrain and a rollback).
fn registry_bound(most_bundles: usize) -> Check {
    let bound = SoakOptions::MODEL_VERSIONS_KEPT + 5 + 2;
    Check {
        name: "registry within its retention bound".into(),
        ok: Some(most_bundles <= bound),
        detail: format!(
            "at most {most_bundles} bundles for one robot (bound {bound}: {} newest kept and those protected)",
            SoakOptions::MODEL_VERSIONS_KEPT
        ),
    }
}
