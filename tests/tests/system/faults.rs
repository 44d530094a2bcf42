//! Fault injection against real processes on loopback (`sentinel router`, `sentinel-trainer
//! run`, `sentinel-agent`), each test named for its faults and ending with what the issue
//! promises: every frame the agent accepted is stored exactly once, scoring never stopped, and
//! the trainer kept serving. What each fault costs is in `tests/README.md`.
//!
//! Every wait polls a real signal (`/metrics`, a log line, a process exit) with a deadline.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_protocol::codec::FORMAT_VERSION;
use sentinel_protocol::keys::{robot_key, Topic};
use sentinel_protocol::{test_util, ChannelLayout, FleetId, Message, RobotId, TorqueChunk};
use sentinel_tests::{
    frames_stored, metric, outbox_chunks, scrape, series, stored_chunks, until, BlackHoleProxy,
    Fleet, Procs, DEADLINE,
};

/// The frames the offline agent streams: 400 s of robot time at speed 5 (80 s of wall time),
/// so it still runs when the router comes back 60 s after its start.
const OFFLINE_FRAMES: u64 = 40_000;
/// How long the router stays away after the offline agent starts.
const ROUTER_AWAY: Duration = Duration::from_secs(60);

/// What a peer that skips validation puts on the wire: the codec's header and postcard body.
fn unchecked<M: Message>(message: &M) -> Vec<u8> {
    let mut bytes = vec![b'S', b'N', FORMAT_VERSION, M::KIND as u8];
    bytes.extend(postcard::to_stdvec(message).unwrap());
    bytes
}

/// Trainer flags of the tests about versions in production: retrains replace the model at
/// once, without a shadow period (tests/rollout.rs tests shadow and promotion).
const IMMEDIATE: [&str; 1] = ["--no-shadow"];

fn gauge(text: &str, name: &str) -> Option<f64> {
    metric(text, &series(text, name))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn agent_without_router_scores_alarms_and_then_delivers_every_frame_once() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start(&dir, &mut procs);
    let trainer = fleet.trainer(&mut procs);

    // A first model, stored by the agent.
    let agent = fleet.agent(&mut procs, "arm-01", &[]);
    until("arm-01 scoring with v1", agent, &dir, |t| {
        gauge(t, "sentinel_agent_model_version") == Some(1.0)
    })
    .await;
    procs.kill("arm-01");
    // What the killed run had not seen acknowledged: its restart sends it again, so it is in
    // the store at the end whether or not it had arrived before the kill.
    let held_at_kill = outbox_chunks(&dir.join("models-arm-01").join("outbox"));
    // Published while the robot is away: the rollback to v1's weights is v2.
    let (ok, said) = fleet.control(&["rollback", "--to", "1", "--robot", "arm-01"]);
    assert!(ok, "{said}");
    let before = frames_stored(&scrape(trainer).await, "arm-01");
    let first_run: BTreeSet<u64> = stored_chunks(&dir, "arm-01")
        .keys()
        .map(|key| key.stream)
        .collect();
    procs.kill("router");

    // No router: the agent scores with its stored model within 5 s and raises alarms.
    let started = Instant::now();
    let agent = fleet.agent(
        &mut procs,
        "arm-01",
        &[
            "--anomaly-every",
            "2",
            "--max-frames",
            &OFFLINE_FRAMES.to_string(),
        ],
    );
    until("scoring with no router", agent, &dir, |t| {
        gauge(t, "sentinel_agent_windows_scored_total") > Some(0.0)
            && gauge(t, "sentinel_agent_session_open") == Some(0.0)
    })
    .await;
    let scoring_after = started.elapsed();
    assert!(
        scoring_after < Duration::from_secs(5),
        "first window scored {scoring_after:?} after the start"
    );
    let offline = until("an alarm with no router", agent, &dir, |t| {
        gauge(t, "sentinel_agent_alarms_raised_total") >= Some(1.0)
    })
    .await;
    assert_eq!(gauge(&offline, "sentinel_agent_model_version"), Some(1.0));
    assert!(gauge(&offline, "sentinel_agent_session_open_failures_total") >= Some(1.0));
    assert!(gauge(&offline, "sentinel_agent_frames_buffered") > Some(0.0));

    // The router returns 60 s after the agent started: the session opens, the model
    // published meanwhile arrives.
    tokio::time::sleep_until((started + ROUTER_AWAY).into()).await;
    fleet.restart_router(&mut procs);
    let back = Instant::now();
    until("v2 after the reconnect", agent, &dir, |t| {
        gauge(t, "sentinel_agent_session_open") == Some(1.0)
            && gauge(t, "sentinel_agent_model_version") == Some(2.0)
    })
    .await;
    eprintln!(
        "cost: no router at start: first window scored after {scoring_after:.1?}; model v2 {:.1?} after the router returned",
        back.elapsed()
    );
    let status = procs.wait_exit("arm-01", DEADLINE);
    assert!(status.success(), "arm-01 exited with {status}");
    // The agent exits once every chunk it held is acknowledged, so the store is complete.
    let stored = until(
        "every frame of the offline run stored",
        trainer,
        &dir,
        |t| frames_stored(t, "arm-01") >= before + OFFLINE_FRAMES as f64,
    )
    .await;
    let on_disk = stored_chunks(&dir, "arm-01");
    let twice: Vec<_> = on_disk.iter().filter(|(_, (_, n))| *n > 1).collect();
    assert!(twice.is_empty(), "chunks stored more than once: {twice:?}");
    let missing: Vec<_> = held_at_kill
        .iter()
        .filter(|key| !on_disk.contains_key(key))
        .collect();
    assert!(
        missing.is_empty(),
        "held at the kill, never stored: {missing:?}"
    );
    let offline_frames: u64 = on_disk
        .iter()
        .filter(|(key, _)| !first_run.contains(&key.stream))
        .map(|(_, (frames, _))| u64::from(*frames))
        .sum();
    assert_eq!(
        offline_frames, OFFLINE_FRAMES,
        "the offline run, stored once"
    );
    let all_frames: u64 = on_disk.values().map(|(f, _)| u64::from(*f)).sum();
    assert_eq!(
        frames_stored(&stored, "arm-01"),
        all_frames as f64,
        "the trainer counts what its files hold"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn crafted_chunks_a_corrupt_registry_and_an_unreadable_store_file_do_not_stop_the_trainer() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start(&dir, &mut procs);
    let mut trainer = fleet.trainer_with(&mut procs, &IMMEDIATE);
    let agent = fleet.agent(&mut procs, "arm-02", &[]);

    // A stock client plays the attacker while arm-02 collects its first cycles: a chunk for a
    // new robot with counters near u64::MAX (this once panicked the scheduler for good), and
    // one with finite values near f32::MAX (this once poisoned normalization).
    let session = fleet.client().await;
    let demo = FleetId::new("demo").unwrap();
    let evil = RobotId::new("evil-99").unwrap();
    let base = TorqueChunk {
        robot: evil.clone(),
        channels: ChannelLayout::STANDARD,
        sample_rate_hz: 100.0,
        ..test_util::torque_chunk(&mut StdRng::seed_from_u64(3))
    };
    let frames = vec![1.0; 50 * 12];
    let extreme_counters = TorqueChunk {
        seq: u64::MAX - 1,
        oldest_unacked_seq: 0,
        first_frame: u64::MAX - 10,
        timestamp_ns: u64::MAX - 5,
        frame_count: 50,
        frames: frames.clone(),
        ..base.clone()
    };
    let extreme_values = TorqueChunk {
        seq: 0,
        oldest_unacked_seq: 0,
        first_frame: 0,
        timestamp_ns: 1,
        frame_count: 50,
        frames: vec![f32::MAX; 50 * 12],
        ..base
    };
    let key = robot_key(&demo, &evil, Topic::Torque);
    session
        .put(&key, unchecked(&extreme_counters))
        .await
        .unwrap();
    session.put(&key, unchecked(&extreme_values)).await.unwrap();
    let refused = until("both crafted chunks refused", trainer, &dir, |t| {
        metric(
            t,
            "sentinel_trainer_chunks_refused_total{result=\"out_of_range\"}",
        ) >= Some(1.0)
            && metric(
                t,
                "sentinel_trainer_chunks_refused_total{result=\"implausible\"}",
            ) >= Some(1.0)
    })
    .await;
    assert_eq!(frames_stored(&refused, "evil-99"), 0.0);
    assert!(
        !dir.join("trainer/robots/evil-99").exists(),
        "nothing stored"
    );

    // The trainer goes on: arm-02 gets its first model.
    until("arm-02 scoring with v1", agent, &dir, |t| {
        gauge(t, "sentinel_agent_model_version") == Some(1.0)
    })
    .await;

    // Killed, and its disk damaged meanwhile: registry.json no longer parses and arm-02's store
    // holds a file that is not MCAP.
    procs.kill("trainer");
    std::fs::write(
        dir.join("trainer/registry.json"),
        b"{\"arm-02\": {\"versions\": [",
    )
    .unwrap();
    std::fs::write(
        dir.join("trainer/robots/arm-02/data-999998.mcap"),
        b"garbage",
    )
    .unwrap();
    trainer = fleet.trainer_with(&mut procs, &IMMEDIATE);
    let restarted = until("the trainer back, serving arm-02", trainer, &dir, |t| {
        metric(t, "sentinel_trainer_model_version{robot=\"arm-02\"}") == Some(1.0)
    })
    .await;
    assert_eq!(
        metric(
            &restarted,
            "sentinel_trainer_quarantined_files_total{what=\"registry\"}"
        ),
        Some(1.0)
    );
    assert_eq!(
        metric(
            &restarted,
            "sentinel_trainer_quarantined_files_total{what=\"store_file\"}"
        ),
        Some(1.0)
    );
    assert!(dir
        .join("trainer/robots/arm-02/quarantine/data-999998.mcap")
        .exists());

    // Versions stay unique after the rebuild: a retrain is v2, which the agent accepts.
    let (ok, said) = fleet.control(&["retrain", "--robot", "arm-02"]);
    assert!(ok, "{said}");
    until("arm-02 scoring with v2", agent, &dir, |t| {
        gauge(t, "sentinel_agent_model_version") == Some(2.0)
            && gauge(t, "sentinel_agent_windows_scored_total") > Some(0.0)
    })
    .await;
    session.close().await.unwrap();
}

/// Frames of the delivery tests: 60 s of robot time, 12 s of wall time at speed 5.
const STREAM_FRAMES: u64 = 6000;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_partition_of_20_s_loses_no_frame() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start(&dir, &mut procs);
    let trainer = fleet.trainer(&mut procs);
    let proxy = BlackHoleProxy::start(&fleet.endpoint).await;
    let agent = fleet.agent_via(
        &proxy.endpoint,
        &mut procs,
        "arm-05",
        &["--max-frames", &STREAM_FRAMES.to_string()],
    );
    until("arm-05's first frames stored", trainer, &dir, |t| {
        frames_stored(t, "arm-05") > 0.0
    })
    .await;
    proxy.black_hole(true);
    let cut = Instant::now();
    // Nothing reaches the trainer, nothing tells the agent: it holds what is not acknowledged.
    until("arm-05 holding unacknowledged frames", agent, &dir, |t| {
        gauge(t, "sentinel_agent_frames_buffered") > Some(500.0)
    })
    .await;
    let at_cut = frames_stored(&scrape(trainer).await, "arm-05");
    tokio::time::sleep(Duration::from_secs(20).saturating_sub(cut.elapsed())).await;
    assert_eq!(
        frames_stored(&scrape(trainer).await, "arm-05"),
        at_cut,
        "the black hole let frames through"
    );
    proxy.black_hole(false);
    let healed = Instant::now();
    let status = procs.wait_exit("arm-05", DEADLINE);
    assert!(status.success(), "arm-05 exited with {status}");
    let stored = until("all of arm-05's frames stored", trainer, &dir, |t| {
        frames_stored(t, "arm-05") >= STREAM_FRAMES as f64
    })
    .await;
    assert_eq!(frames_stored(&stored, "arm-05"), STREAM_FRAMES as f64);
    let resent = metric(
        &scrape(trainer).await,
        "sentinel_trainer_chunks_refused_total{result=\"duplicate\"}",
    );
    eprintln!(
        "cost: silent partition of 20 s: every frame stored {:.1?} after it healed (duplicates refused by the trainer: {resent:?})",
        healed.elapsed()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_agent_killed_during_an_outage_sends_what_it_held_after_its_restart() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start(&dir, &mut procs);
    let trainer = fleet.trainer(&mut procs);
    procs.kill("router");
    // The first run streams all its frames into the outage, then is killed while it waits.
    let first = fleet.agent(
        &mut procs,
        "arm-06",
        &["--max-frames", &STREAM_FRAMES.to_string()],
    );
    until("the first run holding all its frames", first, &dir, |t| {
        gauge(t, "sentinel_agent_frames_buffered") == Some(STREAM_FRAMES as f64)
    })
    .await;
    procs.kill("arm-06"); // SIGKILL: only the disk remembers
    fleet.restart_router(&mut procs);
    let restarted = Instant::now();
    let _second = fleet.agent(
        &mut procs,
        "arm-06",
        &["--max-frames", &STREAM_FRAMES.to_string()],
    );
    let status = procs.wait_exit("arm-06", DEADLINE);
    assert!(status.success(), "arm-06 exited with {status}");
    let stored = until("both runs' frames stored", trainer, &dir, |t| {
        frames_stored(t, "arm-06") >= 2.0 * STREAM_FRAMES as f64
    })
    .await;
    assert_eq!(frames_stored(&stored, "arm-06"), 2.0 * STREAM_FRAMES as f64);
    eprintln!(
        "cost: agent killed during an outage: both runs stored {:.1?} after the restart",
        restarted.elapsed()
    );
    let outbox = dir.join("models-arm-06").join("outbox");
    assert_eq!(
        std::fs::read_dir(&outbox).unwrap().count(),
        0,
        "everything acknowledged is deleted from {}",
        outbox.display()
    );
}

/// The version numbers in the trainer's registry for `robot`, and its current one.
fn registry_versions(dir: &std::path::Path, robot: &str) -> (Vec<u64>, Option<u64>) {
    let registry =
        sentinel_trainer::registry::read_file(&dir.join("trainer/registry.json")).unwrap();
    let record = &registry[&RobotId::new(robot).unwrap()];
    let versions = record.versions.iter().map(|v| v.version).collect();
    (versions, record.current)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rollback_racing_a_training_and_a_trainer_killed_mid_training_keep_versions_unique() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start(&dir, &mut procs);
    // Trainings long enough (seconds) that a rollback and a kill surely land while one runs.
    let slow_training = ["--epochs", "60", "--no-shadow"];
    let mut trainer = fleet.trainer_with(&mut procs, &slow_training);
    let agent = fleet.agent(&mut procs, "arm-07", &[]);
    let on_version = |v: f64| move |t: &str| gauge(t, "sentinel_agent_model_version") == Some(v);
    until("arm-07 on v1", agent, &dir, on_version(1.0)).await;
    let training = |t: &str| metric(t, "sentinel_trainer_trainings_running") == Some(1.0);

    // A rollback while a retraining of the same robot runs: the training reserved v2, the
    // rollback gets v3 and is published; the training, overtaken, is kept but not published.
    let (ok, said) = fleet.control(&["retrain", "--robot", "arm-07"]);
    assert!(ok, "{said}");
    until("the retraining running", trainer, &dir, training).await;
    let (ok, said) = fleet.control(&["rollback", "--to", "1", "--robot", "arm-07"]);
    assert!(ok, "{said}");
    assert_eq!(
        said.trim(),
        "published version 3 of arm-07 with the weights of version 1"
    );
    until("the overtaken training done", trainer, &dir, |t| {
        metric(t, "sentinel_trainer_trainings_running") == Some(0.0)
            && metric(t, "sentinel_trainer_training_failures_total") == Some(1.0)
    })
    .await;
    until("arm-07 on v3", agent, &dir, on_version(3.0)).await;
    assert_eq!(registry_versions(&dir, "arm-07"), (vec![1, 2, 3], Some(3)));

    // Killed during a training: the number it reserved (v4) is never handed out again.
    let (ok, said) = fleet.control(&["retrain", "--robot", "arm-07"]);
    assert!(ok, "{said}");
    until("the next retraining running", trainer, &dir, training).await;
    procs.kill("trainer");
    trainer = fleet.trainer_with(&mut procs, &slow_training);
    until(
        "the restarted trainer serving arm-07's v3",
        trainer,
        &dir,
        |t| metric(t, "sentinel_trainer_model_version{robot=\"arm-07\"}") == Some(3.0),
    )
    .await;
    fleet
        .control_until_ok(&["retrain", "--robot", "arm-07"])
        .await;
    until("arm-07 on v5", agent, &dir, on_version(5.0)).await;
    let (versions, current) = registry_versions(&dir, "arm-07");
    assert_eq!((versions, current), (vec![1, 2, 3, 5], Some(5)));
    assert_eq!(
        gauge(&scrape(agent).await, "sentinel_agent_windows_scored_total").map(|w| w > 0.0),
        Some(true)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_at_the_trainer_loses_nothing_it_counted_as_stored() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start(&dir, &mut procs);
    // Small store files, so the stream rotates onto the full disk within seconds.
    let config = dir.join("trainer.toml");
    std::fs::write(&config, "rotate_chunks = 40\n").unwrap();
    let config_flags = ["--config", config.to_str().unwrap()];
    let mut trainer = fleet.trainer_with(&mut procs, &config_flags);
    let _agent = fleet.agent(
        &mut procs,
        "arm-08",
        &["--max-frames", &STREAM_FRAMES.to_string()],
    );
    until("arm-08's first frames stored", trainer, &dir, |t| {
        frames_stored(t, "arm-08") > 0.0
    })
    .await;
    // The robot's next two store files are on a full disk: every write to them fails (ENOSPC).
    let store = dir.join("trainer/robots/arm-08");
    for n in [1, 2] {
        std::os::unix::fs::symlink("/dev/full", store.join(format!("data-{n:06}.mcap"))).unwrap();
    }
    let status = procs.wait_exit("arm-08", DEADLINE);
    assert!(status.success(), "arm-08 exited with {status}");
    let full = until(
        "every frame stored after the failed writes",
        trainer,
        &dir,
        |t| frames_stored(t, "arm-08") >= STREAM_FRAMES as f64,
    )
    .await;
    assert_eq!(frames_stored(&full, "arm-08"), STREAM_FRAMES as f64);
    assert_eq!(
        metric(&full, "sentinel_trainer_store_write_failures_total"),
        Some(2.0),
        "one failed write per file on the full disk"
    );
    // Restarted: everything counted as stored is read back; the dead files are set aside.
    procs.kill("trainer");
    trainer = fleet.trainer_with(&mut procs, &config_flags);
    let back = until("the restarted trainer's store", trainer, &dir, |t| {
        frames_stored(t, "arm-08") > 0.0
    })
    .await;
    assert_eq!(frames_stored(&back, "arm-08"), STREAM_FRAMES as f64);
    assert_eq!(
        metric(
            &back,
            "sentinel_trainer_quarantined_files_total{what=\"store_file\"}"
        ),
        Some(2.0)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_trainer_killed_as_it_publishes_and_an_agent_killed_as_it_swaps_end_on_the_current_model()
{
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start(&dir, &mut procs);
    let _trainer = fleet.trainer(&mut procs);
    let mut agent = fleet.agent(&mut procs, "arm-09", &[]);
    let on_version = |v: f64| {
        move |t: &str| {
            gauge(t, "sentinel_agent_model_version") == Some(v)
                && gauge(t, "sentinel_agent_windows_scored_total") > Some(0.0)
        }
    };
    until("arm-09 on v1", agent, &dir, on_version(1.0)).await;

    // The trainer dies the moment it has published v2 (SIGKILL right after the reply): whether
    // the bundle reached the agent or not, the agent ends on the registry's current version
    // (it asks again when the restarted trainer is reachable).
    let (ok, said) = fleet.control(&["rollback", "--to", "1", "--robot", "arm-09"]);
    assert!(ok, "{said}");
    procs.kill("trainer");
    let _restarted = fleet.trainer(&mut procs);
    until("arm-09 on v2", agent, &dir, on_version(2.0)).await;
    assert_eq!(registry_versions(&dir, "arm-09"), (vec![1, 2], Some(2)));

    // The agent dies the moment v3 is published to it (verifying, storing or swapping it): it
    // restarts on a whole stored model, never a torn one, and ends on v3.
    let (ok, said) = fleet.control(&["rollback", "--to", "1", "--robot", "arm-09"]);
    assert!(ok, "{said}");
    procs.kill("arm-09");
    agent = fleet.agent(&mut procs, "arm-09", &[]);
    until("restarted arm-09 on v3", agent, &dir, on_version(3.0)).await;
    let refused = scrape(agent).await;
    assert_eq!(
        metric(
            &refused,
            "sentinel_agent_model_updates_total{robot=\"arm-09\",result=\"bad_signature\"}"
        ),
        Some(0.0),
        "the stored model was whole"
    );
    assert_eq!(registry_versions(&dir, "arm-09"), (vec![1, 2, 3], Some(3)));
}

/// Sets the time of `robot`'s last training in the stopped trainer's registry to `days_ago`.
fn backdate_last_training(dir: &std::path::Path, robot: &str, days_ago: u64) {
    use sentinel_trainer::registry::file;
    let path = dir.join("trainer/registry.json");
    let mut registry = file::read_file(&path).unwrap();
    let now_ns = sentinel_protocol::clock::unix_now_ns();
    let record = registry.get_mut(&RobotId::new(robot).unwrap()).unwrap();
    let last = record.versions.last_mut().unwrap();
    last.created_at_ns = now_ns - days_ago * 86_400 * 1_000_000_000;
    file::write_file(&path, &registry).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_weekly_retrain_fires_across_trainer_restarts() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start(&dir, &mut procs);
    let config = dir.join("trainer.toml");
    std::fs::write(&config, "[triggers]\nperiodic_s = 604800.0\n").unwrap();
    let flags = ["--config", config.to_str().unwrap(), "--no-shadow"];
    let _first = fleet.trainer_with(&mut procs, &flags);
    let agent = fleet.agent(&mut procs, "arm-10", &[]);
    until("arm-10 on v1", agent, &dir, |t| {
        gauge(t, "sentinel_agent_model_version") == Some(1.0)
    })
    .await;
    let periodic = "sentinel_trainer_trainings_started_total{trigger=\"periodic\"}";

    // Restarted "six days" after the training (the registry says when it was): not yet due.
    // Once the restarted trainer measured arm-10's drift, it has asked the policy about it.
    procs.kill("trainer");
    backdate_last_training(&dir, "arm-10", 6);
    let trainer = fleet.trainer_with(&mut procs, &flags);
    let asked = until(
        "the restarted trainer checking arm-10",
        trainer,
        &dir,
        |t| metric(t, "sentinel_trainer_drift_score{robot=\"arm-10\"}").is_some(),
    )
    .await;
    assert_eq!(metric(&asked, periodic), Some(0.0));

    // Restarted "eight days" after: the weekly retrain fires, and the agent gets v2.
    procs.kill("trainer");
    backdate_last_training(&dir, "arm-10", 8);
    let trainer = fleet.trainer_with(&mut procs, &flags);
    until("the periodic retrain", trainer, &dir, |t| {
        metric(t, periodic) >= Some(1.0)
    })
    .await;
    until("arm-10 on v2", agent, &dir, |t| {
        gauge(t, "sentinel_agent_model_version") == Some(2.0)
    })
    .await;
}
