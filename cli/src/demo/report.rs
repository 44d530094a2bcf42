//! The figures of a demo run: frame loss between agents and trainer, the fleet-wide push
//! time, and CPU per robot.

use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use sentinel_agent::LiveView;
use sentinel_protocol::RobotId;
use serde::Serialize;

/// CPU seconds of this process's threads, split into the agents' scoring threads and the rest.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct CpuSeconds {
    /// All `score-*` threads (one per robot: validation, windows, scoring, alarms).
    pub scoring_threads: f64,
    /// The whole process (router, trainer, agents' Zenoh tasks, scoring threads).
    pub process: f64,
}

/// Reads per-thread CPU from /proc (Linux); zeros elsewhere.
pub fn thread_cpu_seconds() -> CpuSeconds {
    let ticks = 100.0; // USER_HZ on Linux
    let read = |path: &std::path::Path| -> Option<(String, f64)> {
        let text = std::fs::read_to_string(path).ok()?;
        let open = text.find('(')?;
        let close = text.rfind(')')?;
        let name = text[open + 1..close].to_owned();
        let fields: Vec<&str> = text[close + 2..].split(' ').collect();
        let utime: f64 = fields.get(11)?.parse().ok()?;
        let stime: f64 = fields.get(12)?.parse().ok()?;
        Some((name, (utime + stime) / ticks))
    };
    let mut cpu = CpuSeconds::default();
    if let Ok(tasks) = std::fs::read_dir("/proc/self/task") {
        for task in tasks.flatten() {
            if let Some((name, s)) = read(&task.path().join("stat")) {
                if name.starts_with("score-") {
                    cpu.scoring_threads += s;
                }
            }
        }
    }
    cpu.process = read(std::path::Path::new("/proc/self/stat")).map_or(0.0, |(_, s)| s);
    cpu
}

/// One robot's line.
#[derive(Debug, Serialize)]
pub struct RobotFigures {
    /// The robot.
    pub robot: String,
    /// Valid frames the agent handed to its uplink.
    pub frames_sent: u64,
    /// Frames the trainer stored for it.
    pub frames_stored: u64,
    /// Windows scored.
    pub windows_scored: u64,
    /// Alarms raised.
    pub alarms: u64,
    /// Scoring p99 over the last 1024 windows, ms.
    pub scoring_p99_ms: Option<f32>,
    /// Times the trainer stopped being reachable from this agent ("no trainer subscribed").
    pub trainer_link_losses: u64,
}

/// The run's figures.
#[derive(Debug, Serialize)]
pub struct Report {
    /// Robots.
    pub robots: usize,
    /// The fleet's links: "mutual TLS" or "plain TCP".
    pub transport: &'static str,
    /// Wall time of the run, s.
    pub wall_s: f64,
    /// Frames sent over all robots.
    pub frames_sent: u64,
    /// Frames stored over all robots.
    pub frames_stored: u64,
    /// `1 - stored / sent`, percent.
    pub frame_loss_percent: f64,
    /// Robots whose model was republished at the end (those that had one).
    pub pushed_to: usize,
    /// Time from republishing those models until every one of those agents scored with its
    /// new version, s (includes waiting for the next window boundary, up to one stride).
    pub push_all_s: Option<f64>,
    /// CPU seconds.
    pub cpu: CpuSeconds,
    /// Scoring-thread CPU per robot, percent of one core.
    pub scoring_cpu_percent_per_robot: f64,
    /// Whole-process CPU per robot, percent of one core (an upper bound for an agent: it
    /// includes the router and the trainer's training).
    pub process_cpu_percent_per_robot: f64,
    /// Peak resident memory of the process (router, trainer and every agent), MiB.
    pub peak_rss_mib: Option<f64>,
    /// Times any agent lost the trainer (sum of the robots' `trainer_link_losses`).
    pub trainer_link_losses: u64,
    /// Per robot.
    pub per_robot: Vec<RobotFigures>,
}

/// This process's peak resident set (VmHWM), MiB (Linux; `None` elsewhere).
fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

fn stored_frames(text: &str, robot: &str) -> u64 {
    let series = format!("sentinel_trainer_frames_stored{{robot=\"{robot}\"}} ");
    text.lines()
        .find_map(|l| l.strip_prefix(&series)?.trim().parse().ok())
        .unwrap_or(0)
}

/// Builds the report after the agents stopped (their buffers flushed): polls the trainer's
/// /metrics until every sent frame is stored or 10 s passed.
pub async fn build(
    plain_tcp: bool,
    robots: &[(RobotId, Arc<LiveView>)],
    trainer: Option<SocketAddr>,
    push: Option<(usize, f64)>,
    cpu: CpuSeconds,
    wall_s: f64,
) -> Report {
    let sent: Vec<u64> = robots
        .iter()
        .map(|(_, v)| v.frames_valid.load(Ordering::Relaxed))
        .collect();
    let mut text = String::new();
    if let Some(addr) = trainer {
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        loop {
            text = sentinel_telemetry::fetch(addr, "/metrics", Duration::from_secs(2))
                .await
                .unwrap_or_default();
            let all = robots
                .iter()
                .zip(&sent)
                .all(|((id, _), s)| stored_frames(&text, id.as_str()) >= *s);
            if all || std::time::Instant::now() > deadline {
                break;
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    }
    let per_robot: Vec<RobotFigures> = robots
        .iter()
        .zip(&sent)
        .map(|((id, v), s)| RobotFigures {
            robot: id.to_string(),
            frames_sent: *s,
            frames_stored: stored_frames(&text, id.as_str()),
            windows_scored: v.windows_scored.load(Ordering::Relaxed),
            alarms: v.alarms_raised.load(Ordering::Relaxed),
            scoring_p99_ms: v.latency_p99().map(|s| s * 1e3),
            trainer_link_losses: v.trainer_link_losses.load(Ordering::Relaxed),
        })
        .collect();
    let frames_sent: u64 = per_robot.iter().map(|r| r.frames_sent).sum();
    let frames_stored: u64 = per_robot
        .iter()
        .map(|r| r.frames_stored.min(r.frames_sent))
        .sum();
    let n = robots.len().max(1) as f64;
    let trainer_link_losses = per_robot.iter().map(|r| r.trainer_link_losses).sum();
    Report {
        robots: robots.len(),
        transport: if plain_tcp { "plain TCP" } else { "mutual TLS" },
        wall_s,
        frames_sent,
        frames_stored,
        frame_loss_percent: if frames_sent == 0 {
            0.0
        } else {
            100.0 * (1.0 - frames_stored as f64 / frames_sent as f64)
        },
        pushed_to: push.map_or(0, |p| p.0),
        push_all_s: push.map(|p| p.1),
        cpu,
        scoring_cpu_percent_per_robot: 100.0 * cpu.scoring_threads / wall_s / n,
        process_cpu_percent_per_robot: 100.0 * cpu.process / wall_s / n,
        peak_rss_mib: peak_rss_mib(),
        trainer_link_losses,
        per_robot,
    }
}

/// One paragraph for the terminal.
pub fn describe(r: &Report) -> String {
    format!(
        "{} robots over {}, {:.0} s: {} frames sent, {} stored, loss {:.3} %; trainer lost {} times; \
         push to all agents {}; CPU per robot: scoring thread {:.2} % of a core, whole process \
         {:.2} %; peak RSS {}",
        r.robots,
        r.transport,
        r.wall_s,
        r.frames_sent,
        r.frames_stored,
        r.frame_loss_percent,
        r.trainer_link_losses,
        r.push_all_s
            .map_or("not measured".into(), |s| format!("{s:.2} s")),
        r.scoring_cpu_percent_per_robot,
        r.process_cpu_percent_per_robot,
        r.peak_rss_mib
            .map_or("unknown".into(), |m| format!("{m:.0} MiB"))
    )
}

/// The mean wall time from an alarm to its clip (s) the trainer at `addr` measured so far.
pub async fn clip_delay_s(addr: Option<SocketAddr>) -> Option<f64> {
    let text = sentinel_telemetry::fetch(addr?, "/metrics", Duration::from_secs(2))
        .await
        .ok()?;
    let value = |name: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse::<f64>().ok())
    };
    let count = value("sentinel_trainer_clip_delay_seconds_count")?;
    (count > 0.0).then(|| value("sentinel_trainer_clip_delay_seconds_sum").map(|s| s / count))?
}
