//! What the demo prints: its introduction, the live table redrawn every second, and the
//! summary at the end.

use std::io::Write;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Instant;

use sentinel_agent::LiveView;

use super::faults::FaultTally;
use super::{DemoArgs, Robot, Scenario};

pub(super) fn print_intro(
    args: &DemoArgs,
    endpoint: &str,
    trainer_url: &str,
    data_dir: &std::path::Path,
) {
    println!(
        "Sentinel demo: router {endpoint}, {} robots, data in {}",
        args.robots,
        data_dir.display()
    );
    println!("trainer metrics: {trainer_url}");
    if args.metrics_port != 0 {
        println!(
            "agent metrics:   http://127.0.0.1:{}/metrics .. :{}/metrics",
            args.metrics_port + 1,
            args.metrics_port as usize + args.robots
        );
    }
    println!(
        "first models after {} normal cycles (~{} s), then anomalies and drift; Ctrl-C ends it",
        args.first_model_after_cycles,
        args.first_model_after_cycles * 10
    );
    println!(
        "Prometheus (rules + alerts, scrapes these default ports):\n  \
         prometheus --config.file=deploy/prometheus/prometheus.yml --storage.tsdb.path=/tmp/sentinel-prometheus\n\
         Grafana: provision dashboards/provisioning (datasource http://127.0.0.1:9090), see dashboards/README.md"
    );
}

/// The robot's state; while learning, how many of the cycles its first model needs it has
/// streamed (10 s cycles at 100 Hz, the trainer's default).
pub(super) fn state(view: &LiveView, first_model_after_cycles: usize) -> String {
    if view.model_version.load(Ordering::Relaxed) == 0 {
        let cycles = view.frames_valid.load(Ordering::Relaxed) / 1000;
        format!(
            "learn {}/{first_model_after_cycles}",
            cycles.min(first_model_after_cycles as u64)
        )
    } else if view.alarm_active.load(Ordering::Relaxed) {
        "ALARM".into()
    } else if view.candidate_version.load(Ordering::Relaxed) > 0 {
        format!("shadow v{}", view.candidate_version.load(Ordering::Relaxed))
    } else {
        "scoring".into()
    }
}

pub(super) fn draw(
    robots: &[Robot],
    scenario: &Scenario,
    started: Instant,
    trainer_url: &str,
    first_model_after_cycles: usize,
) -> anyhow::Result<()> {
    let mut out = String::new();
    out.push_str("\x1b[2J\x1b[H");
    out.push_str(&format!(
        "Sentinel demo  {:>5.0} s   trainer {trainer_url}   Ctrl-C to stop\n\n",
        started.elapsed().as_secs_f64()
    ));
    out.push_str(&format!(
        "{:<8} {:<11} {:>5} {:>8} {:>9} {:>7} {:>10} {:>9} {:>6}  {}\n",
        "robot",
        "state",
        "model",
        "score",
        "threshold",
        "alarms",
        "windows",
        "p99 ms",
        "buffer",
        "metrics"
    ));
    let shown = robots.len().min(40);
    for r in &robots[..shown] {
        let v = &r.hooks.view;
        let score = v.score().map_or("-".into(), |s| format!("{s:.2}"));
        let version = v.model_version.load(Ordering::Relaxed);
        let threshold = if version > 0 {
            format!("{:.2}", f32::from_bits(v.threshold.load(Ordering::Relaxed)))
        } else {
            "-".into()
        };
        let p99 = v
            .latency_p99()
            .map_or("-".into(), |s| format!("{:.3}", s * 1e3));
        let url = v
            .metrics_url
            .lock()
            .map(|u| u.clone().unwrap_or_default())
            .unwrap_or_default();
        out.push_str(&format!(
            "{:<8} {:<11} {:>5} {:>8} {:>9} {:>7} {:>10} {:>9} {:>6}  {}\n",
            r.id.as_str(),
            state(v, first_model_after_cycles),
            if version > 0 {
                format!("v{version}")
            } else {
                "-".into()
            },
            score,
            threshold,
            v.alarms_raised.load(Ordering::Relaxed),
            v.windows_scored.load(Ordering::Relaxed),
            p99,
            v.frames_buffered.load(Ordering::Relaxed),
            url
        ));
    }
    if robots.len() > shown {
        out.push_str(&format!("... and {} more robots\n", robots.len() - shown));
    }
    out.push_str("\nevents\n");
    for e in scenario.events.iter().rev().take(8).rev() {
        out.push_str(&format!("  {e}\n"));
    }
    if !scenario.injected {
        out.push_str("  (anomalies start once every robot scores)\n");
    }
    let mut stdout = std::io::stdout().lock();
    stdout.write_all(out.as_bytes())?;
    stdout.flush()?;
    Ok(())
}

pub(super) fn summary(robots: &[Robot], started: Instant, faults: &FaultTally) {
    println!("\nafter {:.0} s:", started.elapsed().as_secs_f64());
    for r in robots {
        let v: &Arc<LiveView> = &r.hooks.view;
        println!(
            "  {}: model v{}, {} windows scored, {} alarms, scoring p99 {}",
            r.id,
            v.model_version.load(Ordering::Relaxed),
            v.windows_scored.load(Ordering::Relaxed),
            v.alarms_raised.load(Ordering::Relaxed),
            v.latency_p99()
                .map_or("-".into(), |s| format!("{:.3} ms", s * 1e3)),
        );
    }
    if !faults.per_kind.is_empty() {
        println!(
            "injected faults that raised an alarm within 15 s: {:.0} %",
            100.0 * faults.alarmed_share()
        );
        for line in faults.lines() {
            println!("  {line}");
        }
    }
}

/// How many of the alarms raised have their clip, and how long a clip took.
pub(super) fn clips_summary(robots: &[Robot], clip_dir: &std::path::Path, delay_s: Option<f64>) {
    let alarms: u64 = robots
        .iter()
        .map(|r| r.hooks.view.alarms_raised.load(Ordering::Relaxed))
        .sum();
    if alarms == 0 {
        return;
    }
    let limits = sentinel_trainer::clips::ClipSettings::default().limits();
    let clips = sentinel_trainer::clips::ClipStore::open(clip_dir, limits)
        .and_then(|store| store.list_all())
        .map_or(0, |all| all.len());
    println!(
        "alarm clips: {clips} for {alarms} alarms raised{} in {} (open one in Foxglove with dashboards/foxglove-clip-layout.json)",
        delay_s.map_or(String::new(), |d| format!(", {d:.1} s from alarm to clip on average")),
        clip_dir.display()
    );
}
