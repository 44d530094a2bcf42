//! What the trainer believes (real router, real trainer process, a stock Zenoh client playing
//! the attacker): a message names its robot in its key and in its payload, and the trainer
//! takes it only when both agree and the robot is enrolled; torque is also held to a per-robot
//! byte rate. Every refusal is counted and leaves nothing on disk.

use sentinel_protocol::keys::{robot_key, Topic};
use sentinel_protocol::{test_util, FleetId};
use sentinel_tests::forged::{self, chunk, id, key};
use sentinel_tests::{frames_stored, labelled, metric, until, Fleet, Procs};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_trainer_believes_only_enrolled_robots_under_their_own_keys_and_within_their_rate() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start(&dir, &mut procs);
    // Two enrolled robots; a bucket of 10 kB refilled at 100 B/s holds one chunk (about
    // 6 kB), and the next one fits only 20 s later.
    let trainer = fleet.trainer_configured(
        &mut procs,
        "[enrollment]\nrobots = [\"arm-01\", \"arm-02\"]\nmax_bytes_per_s = 100\nburst_s = 100.0\n",
    );
    let session = fleet.client().await;
    let robots = dir.join("trainer/robots");

    // arm-01 writes arm-02's torque, alarm and ack under its own keys.
    session
        .put(key("arm-01", Topic::Torque), chunk("arm-02", 1, 0))
        .await
        .unwrap();
    session
        .put(key("arm-01", Topic::Alarm), forged::alarm("arm-02"))
        .await
        .unwrap();
    session
        .put(
            key("arm-01", Topic::ModelAck),
            forged::accepted_ack("arm-02", 1),
        )
        .await
        .unwrap();
    // A robot that is not enrolled, under its own key.
    session
        .put(key("evil-99", Topic::Torque), chunk("evil-99", 1, 0))
        .await
        .unwrap();
    let refused = until("every forged message refused", trainer, &dir, |t| {
        let count = |series: &str| metric(t, series).unwrap_or(0.0);
        count("sentinel_trainer_chunks_refused_total{result=\"wrong_key\"}") == 1.0
            && count("sentinel_trainer_chunks_refused_total{result=\"not_enrolled\"}") == 1.0
            && count("sentinel_trainer_messages_refused_total{kind=\"alarm\",reason=\"wrong_key\"}")
                == 1.0
            && count("sentinel_trainer_messages_refused_total{kind=\"ack\",reason=\"wrong_key\"}")
                == 1.0
    })
    .await;
    assert_eq!(
        metric(&refused, "sentinel_trainer_acks_total{result=\"accepted\"}"),
        Some(0.0),
        "the forged ack was not taken for arm-02's"
    );
    for robot in ["arm-01", "arm-02", "evil-99"] {
        assert!(!robots.join(robot).exists(), "nothing stored for {robot}");
    }
    // A flood of garbage on one key: every message counted, five logged.
    for _ in 0..200 {
        session
            .put(
                key("arm-01", Topic::Torque),
                b"not a Sentinel message".to_vec(),
            )
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .unwrap();
    }
    until("200 malformed chunks counted", trainer, &dir, |t| {
        metric(t, "sentinel_trainer_chunks_refused_total{result=\"magic\"}") == Some(200.0)
    })
    .await;
    let log = std::fs::read_to_string(dir.join("trainer.log")).unwrap();
    let logged = log
        .lines()
        .filter(|l| l.contains("malformed torque"))
        .count();
    assert_eq!(
        logged, 5,
        "the first five of a run of refusals are logged, not all 200"
    );
    // An operator's retrain of a robot that is not enrolled is refused, by name.
    let (ok, said) = fleet.control(&["retrain", "--robot", "evil-99"]);
    assert!(!ok, "{said}");
    assert!(said.contains("not enrolled"), "{said}");

    // arm-01's own chunk is stored; its next one, at once, is over its rate.
    session
        .put(key("arm-01", Topic::Torque), chunk("arm-01", 1, 0))
        .await
        .unwrap();
    session
        .put(key("arm-01", Topic::Torque), chunk("arm-01", 1, 1))
        .await
        .unwrap();
    let limited = until("arm-01's second chunk over its rate", trainer, &dir, |t| {
        metric(
            t,
            "sentinel_trainer_chunks_refused_total{result=\"rate_limited\"}",
        ) == Some(1.0)
            && frames_stored(t, "arm-01") == 50.0
    })
    .await;
    assert_eq!(frames_stored(&limited, "arm-02"), 0.0);
    assert!(!robots.join("arm-02").exists() && !robots.join("evil-99").exists());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_older_signed_bundle_is_refused_after_the_agents_current_bundle_is_deleted() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start(&dir, &mut procs);
    let _trainer = fleet.trainer_with(&mut procs, &["--no-shadow"]);
    let mut agent = fleet.agent(&mut procs, "arm-05", &[]);
    let on_version = |v: f64| move |t: &str| labelled(t, "sentinel_agent_model_version", "") == v;
    until("arm-05 on v1", agent, &dir, on_version(1.0)).await;
    let (ok, said) = fleet.control(&["retrain", "--robot", "arm-05"]);
    assert!(ok, "{said}");
    until("arm-05 on v2", agent, &dir, on_version(2.0)).await;

    // The trainer goes away; the agent restarts without its current bundle, and someone
    // replays the trainer's own, validly signed v1 on its bundle key.
    procs.kill("trainer");
    procs.kill("arm-05");
    std::fs::remove_file(dir.join("models-arm-05/current.bundle")).unwrap();
    agent = fleet.agent(&mut procs, "arm-05", &[]);
    let old = std::fs::read(dir.join("trainer/bundles/arm-05/v000001.bundle")).unwrap();
    let session = fleet.client().await;
    let bundle_key = robot_key(
        &FleetId::new("demo").unwrap(),
        &id("arm-05"),
        Topic::ModelBundle,
    );
    let refused = until("the replayed v1 refused as stale", agent, &dir, |t| {
        labelled(
            t,
            "sentinel_agent_model_updates_total",
            "result=\"stale_version\"",
        ) >= 1.0
    });
    let refused = put_until(&session, &bundle_key, old, refused).await;
    assert_eq!(
        labelled(&refused, "sentinel_agent_model_version", ""),
        0.0,
        "still learning: no model older than the floor was taken"
    );
}

/// Puts `bytes` on `key` until `refused` resolves (an agent subscribes once its session
/// opens, so a single put may come before it listens); what `refused` returned.
async fn put_until<T>(
    session: &zenoh::Session,
    key: &str,
    bytes: Vec<u8>,
    refused: impl std::future::Future<Output = T>,
) -> T {
    let replay = async {
        loop {
            session.put(key, bytes.clone()).await.unwrap();
            tokio::time::sleep(sentinel_tests::POLL).await;
        }
    };
    tokio::select! {
        text = refused => text,
        () = replay => unreachable!(),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bundle_signed_for_another_fleet_is_refused() {
    // One trainer key signs for two plants (robot ids repeat across plants): plant-b's
    // arm-05 gets its model, and that validly signed bundle is then put on plant demo's
    // arm-05, which must refuse it by its fleet.
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start(&dir, &mut procs);
    let _trainer = fleet.trainer_with(&mut procs, &["--fleet", "plant-b"]);
    let plant_b = fleet.agent(&mut procs, "arm-05", &["--fleet", "plant-b"]);
    until("plant-b's arm-05 on v1", plant_b, &dir, |t| {
        labelled(t, "sentinel_agent_model_version", "") == 1.0
    })
    .await;
    procs.kill("arm-05");
    std::fs::remove_dir_all(dir.join("models-arm-05")).unwrap();
    let demo_agent = fleet.agent(&mut procs, "arm-05", &[]);
    let plant_b_bundle = std::fs::read(dir.join("trainer/bundles/arm-05/v000001.bundle")).unwrap();
    let session = fleet.client().await;
    let bundle_key = robot_key(
        &FleetId::new("demo").unwrap(),
        &id("arm-05"),
        Topic::ModelBundle,
    );
    let refused = until("plant-b's bundle refused by fleet", demo_agent, &dir, |t| {
        labelled(
            t,
            "sentinel_agent_model_updates_total",
            "result=\"wrong_fleet\"",
        ) >= 1.0
    });
    let refused = put_until(&session, &bundle_key, plant_b_bundle, refused).await;
    assert_eq!(
        labelled(&refused, "sentinel_agent_model_version", ""),
        0.0,
        "demo's arm-05 runs no model of plant-b"
    );
    assert!(!dir.join("models-arm-05/current.bundle").exists());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_trainer_key_rotation_keeps_every_robot_on_its_model_and_rollbacks_working() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start(&dir, &mut procs);
    // The rotation's first step: a new key, which agents trust beside the old one.
    let new_key = dir.join("new.key");
    let keygen = std::process::Command::new(sentinel_tests::bin("sentinel-trainer"))
        .args(["keygen", "--out", new_key.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(keygen.status.success());
    let new_public = String::from_utf8_lossy(&keygen.stdout).trim().to_owned();
    let _trainer = fleet.trainer(&mut procs);
    let agent = fleet.agent(&mut procs, "arm-06", &["--trust", &new_public]);
    let on_version = |v: f64| move |t: &str| labelled(t, "sentinel_agent_model_version", "") == v;
    until(
        "arm-06 on v1, signed by the old key",
        agent,
        &dir,
        on_version(1.0),
    )
    .await;

    // The trainer restarts with the new key and names the old one as a previous key.
    procs.kill("trainer");
    let config = dir.join("rotated.toml");
    std::fs::write(
        &config,
        format!("previous_keys = [\"{}\"]\n", fleet.public_key),
    )
    .unwrap();
    let trainer = fleet.trainer_with(
        &mut procs,
        &[
            "--key",
            new_key.to_str().unwrap(),
            "--config",
            config.to_str().unwrap(),
        ],
    );
    let restored = until("the old key's v1 read back", trainer, &dir, |t| {
        metric(t, "sentinel_trainer_model_version{robot=\"arm-06\"}") == Some(1.0)
    })
    .await;
    assert_eq!(
        metric(
            &restored,
            "sentinel_trainer_trainings_started_total{trigger=\"first\"}"
        ),
        Some(0.0),
        "no robot retrains from scratch"
    );
    // A rollback to the old key's version is re-signed with the new key and taken.
    let said = fleet
        .control_until_ok(&["rollback", "--to", "1", "--robot", "arm-06"])
        .await;
    assert_eq!(
        said.trim(),
        "published version 2 of arm-06 with the weights of version 1"
    );
    until(
        "arm-06 on v2, signed by the new key",
        agent,
        &dir,
        on_version(2.0),
    )
    .await;
}

/// A field of `/proc/<pid>/status` in KiB (e.g. `VmHWM`, the peak resident set).
fn proc_status_kib(pid: u32, field: &str) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix(field)?.strip_prefix(':'))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or_else(|| panic!("{field} in /proc/{pid}/status"))
}

/// How much an agent's peak resident set may grow while it refuses forged bundles of the
/// largest size the protocol lets through (64 MiB): about two copies. Zenoh hands the payload
/// over in about 1400 fragments and the agent checks the signature over them where they lie
/// (`check_signature_in_pieces`), joining nothing: what remains is Zenoh's own reassembly
/// (measured +115 MiB; +180 MiB when the fragments were joined first, +257 MiB with four
/// copies), with room for the allocator. A decode of the manifest before the check would
/// need about 1.5 GiB.
const FORGED_BUNDLE_RSS_BOUND_MIB: u64 = 144;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forged_oversized_bundles_keep_the_agent_under_its_memory_bound_and_scoring() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start(&dir, &mut procs);
    let _trainer = fleet.trainer(&mut procs);
    let agent = fleet.agent(&mut procs, "arm-06", &[]);
    let version = |t: &str| labelled(t, "sentinel_agent_model_version", "");
    until("arm-06 on v1", agent, &dir, |t| version(t) == 1.0).await;
    let pid = procs.pid("arm-06");
    let peak_before = proc_status_kib(pid, "VmHWM");

    // The empty-names manifest, naming the trusted trainer key (it is public) with a
    // signature of zeros, as large as a bundle may be.
    let signer: sentinel_protocol::PublicKey = fleet.public_key.parse().unwrap();
    let manifest = test_util::empty_names_manifest(&id("arm-06"), 99, (64 << 20) - 4096);
    let forged = test_util::forged_bundle(manifest, &signer);
    let session = fleet.client().await;
    let bundle_key = robot_key(
        &FleetId::new("demo").unwrap(),
        &id("arm-06"),
        Topic::ModelBundle,
    );
    let refused = |t: &str| {
        labelled(
            t,
            "sentinel_agent_model_updates_total",
            "result=\"bad_signature\"",
        )
    };
    for n in 1..=3 {
        // Blocking, as the trainer sends bundles: a 64 MiB message is a thousand fragments,
        // and the default (drop under congestion) may lose one.
        session
            .put(&bundle_key, forged.clone())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .unwrap();
        until("the forged bundle refused", agent, &dir, |t| {
            refused(t) >= f64::from(n)
        })
        .await;
    }
    let peak_after = proc_status_kib(pid, "VmHWM");
    let grown_mib = peak_after.saturating_sub(peak_before) / 1024;
    eprintln!(
        "arm-06 peak RSS {} MiB before, {} MiB after three forged 64 MiB bundles (+{grown_mib} MiB)",
        peak_before / 1024,
        peak_after / 1024
    );
    assert!(
        grown_mib < FORGED_BUNDLE_RSS_BOUND_MIB,
        "peak RSS grew by {grown_mib} MiB (bound {FORGED_BUNDLE_RSS_BOUND_MIB} MiB)"
    );
    // Still on v1, and still scoring.
    let after = sentinel_tests::scrape(agent).await;
    assert_eq!(version(&after), 1.0);
    let scored = labelled(&after, "sentinel_agent_windows_scored_total", "");
    until("arm-06 scores on", agent, &dir, |t| {
        labelled(t, "sentinel_agent_windows_scored_total", "") >= scored + 20.0
    })
    .await;
}
