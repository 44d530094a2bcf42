//! Mutual TLS under load (issue 28): a router, a trainer and a fleet of agents as separate
//! processes, every link mutual TLS with the deployed ACL, agents streaming faster than real
//! time while the trainer trains and publishes their first models. zenoh-link-tls 1.10.2 let
//! a link's reading and writing tasks use one rustls connection at once
//! (eclipse-zenoh/zenoh#2557): writes failed on a half-updated state, the router dropped the
//! link (every agent logged "no trainer subscribed" and sent its chunks again), and after
//! minutes the corruption aborted a process. The fleet here must end with every process alive,
//! no agent ever losing the trainer, and every frame it sent stored exactly once.
//!
//! The short run in the CI suite takes about a minute; `scripts/soak-tls.sh` runs the same
//! test longer and larger (`SENTINEL_TLS_LOAD_ROBOTS`, `SENTINEL_TLS_LOAD_SECONDS`,
//! `SENTINEL_TLS_LOAD_SPEED`).
#![allow(clippy::unwrap_used)] // tests fail loudly by design

use std::time::{Duration, Instant};

use sentinel_tests::{frames_stored, metric, until, Fleet, Procs, DEADLINE, POLL};

/// The simulated robots' frame rate, Hz (the agent's default).
const RATE_HZ: f64 = 100.0;

fn setting(name: &str, default: f64) -> f64 {
    std::env::var(name)
        .ok()
        .map(|v| v.parse().unwrap_or_else(|e| panic!("{name}={v}: {e}")))
        .unwrap_or(default)
}

/// How often `log` says the trainer went away.
fn trainer_losses(log: &std::path::Path) -> usize {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .matches("no trainer subscribed")
        .count()
}

fn last_lines(log: &std::path::Path, n: usize) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fleet_over_mutual_tls_under_load_keeps_every_link_and_frame() {
    let robots = setting("SENTINEL_TLS_LOAD_ROBOTS", 8.0) as usize;
    let seconds = setting("SENTINEL_TLS_LOAD_SECONDS", 45.0);
    let speed = setting("SENTINEL_TLS_LOAD_SPEED", 20.0);
    let frames = (RATE_HZ * speed * seconds) as u64;
    let names: Vec<String> = (1..=robots).map(|i| format!("arm-{i:02}")).collect();
    let ids: Vec<&str> = names.iter().map(String::as_str).collect();

    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start_tls(&dir, &mut procs, &ids);
    // Each robot sends `speed` times its real-time byte rate: let the trainer admit it.
    let enrolled = ids.iter().map(|r| format!("\"{r}\"")).collect::<Vec<_>>();
    let trainer = fleet.trainer_configured(
        &mut procs,
        &format!(
            "[enrollment]\nrobots = [{}]\nmax_bytes_per_s = {}\n",
            enrolled.join(", "),
            (16_384.0 * speed.max(1.0)) as u64
        ),
    );
    let speed_arg = speed.to_string();
    let frames_arg = frames.to_string();
    for robot in &ids {
        fleet.agent(
            &mut procs,
            robot,
            &["--speed", &speed_arg, "--max-frames", &frames_arg],
        );
    }
    let started = Instant::now();

    // The run: no process may die, no agent may lose the trainer.
    let mut ended = 0;
    let mut ended_agents = vec![false; ids.len()];
    while ended < ids.len() {
        for name in ["router", "trainer"] {
            if let Some(status) = procs.exited(name) {
                panic!(
                    "the {name} died {:.0} s into the run ({status}); its log ends:\n{}",
                    started.elapsed().as_secs_f64(),
                    last_lines(&dir.join(format!("{name}.log")), 30)
                );
            }
        }
        for (i, robot) in ids.iter().enumerate() {
            if ended_agents[i] {
                continue;
            }
            if let Some(status) = procs.exited(robot) {
                assert!(status.success(), "{robot} exited with {status}");
                ended_agents[i] = true;
                ended += 1;
            }
        }
        assert!(
            started.elapsed() < Duration::from_secs_f64(seconds) + DEADLINE,
            "the agents did not finish their {frames} frames in time"
        );
        tokio::time::sleep(POLL).await;
    }
    let losses: Vec<(String, usize)> = ids
        .iter()
        .map(|r| (r.to_string(), trainer_losses(&dir.join(format!("{r}.log")))))
        .filter(|(_, n)| *n > 0)
        .collect();
    assert!(
        losses.is_empty(),
        "agents lost the trainer over mutual TLS (times, by robot): {losses:?}"
    );

    // Every frame each agent sent is stored exactly once.
    let stored = until("every frame stored", trainer, &dir, |t| {
        ids.iter().all(|r| frames_stored(t, r) >= frames as f64)
    })
    .await;
    for robot in &ids {
        assert_eq!(frames_stored(&stored, robot), frames as f64, "{robot}");
    }
    // The load included the trainer's writes: a first model for every robot (trainings queue
    // behind each other on two cores, so the last may end after the last frame is stored).
    let t = until("a first model for every robot", trainer, &dir, |t| {
        metric(t, "sentinel_trainer_models_published_total") >= Some(robots as f64)
    })
    .await;
    let published = metric(&t, "sentinel_trainer_models_published_total");
    assert!(
        published >= Some(robots as f64),
        "first models published: {published:?} of {robots}"
    );
}
