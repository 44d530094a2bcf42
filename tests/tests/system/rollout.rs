//! Shadow scoring and staged rollout as separate OS processes on loopback (router, trainer,
//! agents, and `sentinel-trainer rollout` as an operator runs it).
//!
//! - A retrain goes to shadow, is promoted after its shadow period, and the shadow reports
//!   show the candidate scored every production window while it was loaded (consecutive
//!   indices); a deliberately bad rollout's candidate is rejected with a reason an operator can
//!   read, and no alarm ever carried its version; a forged candidate, a cut withdrawal, shadow
//!   reports that are malformed, from another robot or about no candidate, and a malformed
//!   rollout request are each refused and counted.
//! - A rollout over 10 agents in 3 cohorts: the second cohort's error condition (an agent that
//!   never answers) pauses it and rolls back exactly that cohort; the trainer, killed while the
//!   rollout runs, resumes it after its restart.

use std::net::SocketAddr;
use std::path::Path;
use std::time::Instant;

use sentinel_protocol::keys::{robot_key, Topic};
use sentinel_protocol::{
    decode, encode, AlarmEvent, CandidateWithdrawal, FleetId, RobotId, RolloutReply, ShadowCounts,
    ShadowReport,
};
use sentinel_tests::{labelled, metric, scrape, series, until, Fleet, Procs, DEADLINE, POLL};

/// Shadow periods and rollout conditions a test can wait for. The good candidate is trained
/// like production (the fast preset, which flags a few per cent of normal windows), the bad
/// one on 3 cycles with its threshold at the median of its calibration windows (`far:0.5`).
const TRAINER_TOML: &str = r#"
[shadow]
min_windows = 100
min_seconds = 3.0
max_flagged_on_normal = 0.1
min_flags_caught = 0.0
max_seconds = 120.0

[rollout]
ack_timeout_s = 20.0
soak_s = 3.0
"#;

const BAD_TRAINING: &str = "[training]\nmax_cycles = 3\nthreshold = \"far:0.5\"\n";

fn value(text: &str, name: &str) -> f64 {
    metric(text, &series(text, name)).unwrap_or(-1.0)
}

/// `sentinel-trainer rollout ARGS` until it succeeds; its output.
async fn rollout(fleet: &Fleet, args: &[&str]) -> String {
    let args: Vec<&str> = ["rollout"].iter().chain(args).copied().collect();
    fleet.control_until_ok(&args).await
}

/// `rollout status` until its output satisfies `f`.
async fn status_until(fleet: &Fleet, dir: &Path, what: &str, f: impl Fn(&str) -> bool) -> String {
    let started = Instant::now();
    loop {
        let said = rollout(fleet, &["status"]).await;
        if f(&said) {
            return said;
        }
        assert!(
            started.elapsed() < DEADLINE,
            "timed out waiting for {what}; rollout status:\n{said}\nlogs:\n{}",
            sentinel_tests::log_tails(dir)
        );
        tokio::time::sleep(POLL * 4).await;
    }
}

async fn model_version(addr: SocketAddr) -> f64 {
    value(&scrape(addr).await, "sentinel_agent_model_version")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_good_candidate_is_promoted_after_shadow_and_a_bad_one_rejected_without_an_alarm() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start(&dir, &mut procs);
    let trainer = fleet.trainer_configured(&mut procs, TRAINER_TOML);
    let agent = fleet.agent(&mut procs, "arm-01", &[]);
    until("arm-01 scoring with v1", agent, &dir, |t| {
        value(t, "sentinel_agent_model_version") == 1.0
    })
    .await;

    let session = fleet.client().await;
    let (demo, arm) = (
        FleetId::new("demo").unwrap(),
        RobotId::new("arm-01").unwrap(),
    );
    let alarms = session
        .declare_subscriber(robot_key(&demo, &arm, Topic::Alarm))
        .await
        .unwrap();
    let reports = session
        .declare_subscriber(robot_key(&demo, &arm, Topic::Shadow))
        .await
        .unwrap();

    // Production's windows over the candidates' lives: one per stride of frames read.
    let first = scrape(agent).await;
    let counted = |t: &str| {
        (
            value(t, "sentinel_agent_frames_read_total"),
            value(t, "sentinel_agent_windows_scored_total"),
        )
    };
    let (frames0, windows0) = counted(&first);

    // A retrain goes to shadow first, then is promoted by the policy.
    let (ok, said) = fleet.control(&["retrain", "--robot", "arm-01"]);
    assert!(ok, "{said}");
    until("v2 in shadow on arm-01", agent, &dir, |t| {
        value(t, "sentinel_agent_candidate_version") == 2.0
    })
    .await;
    let promoted = until("v2 promoted and out of shadow", agent, &dir, |t| {
        value(t, "sentinel_agent_model_version") == 2.0
            && value(t, "sentinel_agent_candidate_version") == 0.0
    })
    .await;
    assert!(
        value(&promoted, "sentinel_agent_candidate_windows_total") >= 100.0,
        "promoted only after its shadow period"
    );
    let t = until("the promotion counted", trainer, &dir, |t| {
        metric(
            t,
            "sentinel_trainer_candidate_decisions_total{result=\"promoted\"}",
        ) == Some(1.0)
    })
    .await;
    assert_eq!(
        metric(&t, "sentinel_trainer_model_version{robot=\"arm-01\"}"),
        Some(2.0)
    );
    // The candidate shadowed every production window while it was loaded.
    let mut indices = Vec::new();
    let mut last_counts = None;
    while let Ok(Some(sample)) = reports.try_recv() {
        let report: ShadowReport = decode(&sample.payload().to_bytes()).unwrap();
        if report.candidate_version == 2 {
            assert_eq!(report.windows_left_out, 0);
            indices.extend(report.windows.iter().map(|w| w.index));
            last_counts = Some(report.counts);
        }
    }
    assert!(indices.len() >= 50, "{} windows reported", indices.len());
    assert!(
        indices.windows(2).all(|w| w[1] == w[0] + 1),
        "a production window was not shadowed: {indices:?}"
    );
    assert_eq!(
        last_counts.unwrap().windows,
        indices.len() as u64,
        "the tally counts exactly the windows reported"
    );

    // Hostile input on the new keys: each is refused and counted, and changes nothing.
    let on = |topic| robot_key(&demo, &arm, topic);
    let mut forged = std::fs::read(dir.join("trainer/bundles/arm-01/v000002.bundle")).unwrap();
    let n = forged.len();
    forged[n - 10] ^= 0x01; // inside the signature
    session
        .put(on(Topic::ModelCandidate), forged)
        .await
        .unwrap();
    let mut cut = encode(&CandidateWithdrawal {
        robot: arm.clone(),
        version: 2,
        reason: "r".into(),
    })
    .unwrap();
    cut.truncate(6);
    session.put(on(Topic::ModelCandidate), cut).await.unwrap();
    until(
        "the forged candidate and the cut withdrawal refused",
        agent,
        &dir,
        |t| {
            labelled(t, "sentinel_agent_candidate_orders_total", "bad_signature") == 1.0
                && labelled(t, "sentinel_agent_candidate_orders_total", "truncated") == 1.0
                && value(t, "sentinel_agent_candidate_version") == 0.0
        },
    )
    .await;
    let report = |robot: &str, candidate_version| ShadowReport {
        robot: RobotId::new(robot).unwrap(),
        candidate_version,
        production_version: 2,
        counts: ShadowCounts::default(),
        windows: Vec::new(),
        windows_left_out: 0,
    };
    let shadow_key = on(Topic::Shadow);
    session
        .put(&shadow_key, b"SN\x06\x0agarbage".to_vec())
        .await
        .unwrap();
    // Another robot's report under arm-01's key, and one about no candidate of arm-01's.
    session
        .put(&shadow_key, encode(&report("arm-02", 3)).unwrap())
        .await
        .unwrap();
    session
        .put(&shadow_key, encode(&report("arm-01", 99)).unwrap())
        .await
        .unwrap();
    let t = until("the bad shadow reports refused", trainer, &dir, |t| {
        let reports = |result: &str| {
            metric(
                t,
                &format!("sentinel_trainer_shadow_reports_total{{result=\"{result}\"}}"),
            )
        };
        reports("malformed") == Some(1.0)
            && reports("refused") == Some(1.0)
            && reports("stale") >= Some(1.0)
    })
    .await;
    assert_eq!(
        metric(
            &t,
            "sentinel_trainer_candidate_decisions_total{result=\"promoted\"}"
        ),
        Some(1.0),
        "no decision came of them"
    );
    let replies = session
        .get(sentinel_protocol::keys::rollout_key(&demo))
        .payload(b"not a request".to_vec())
        .timeout(std::time::Duration::from_secs(10))
        .await
        .unwrap();
    let reply = replies.recv_async().await.unwrap();
    let reply: RolloutReply = decode(&reply.result().unwrap().payload().to_bytes()).unwrap();
    assert!(
        matches!(&reply, RolloutReply::Refused(why) if why.contains("malformed rollout request")),
        "{reply:?}"
    );

    // A deliberately bad rollout: its canary's candidate is rejected with a readable reason.
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, BAD_TRAINING).unwrap();
    let started = rollout(
        &fleet,
        &[
            "start",
            "--training",
            bad.to_str().unwrap(),
            "--canary",
            "arm-01",
            "--cohorts",
            "100",
        ],
    )
    .await;
    assert!(started.contains("rollout 1"), "{started}");
    let paused = status_until(&fleet, &dir, "the bad rollout paused", |s| {
        s.contains("paused")
    })
    .await;
    assert!(
        paused.contains("arm-01: v3 rejected: it flagged")
            && paused.contains("production calls normal"),
        "{paused}"
    );
    let t = until("the rejection counted", trainer, &dir, |t| {
        metric(
            t,
            "sentinel_trainer_candidate_decisions_total{result=\"false_alarms\"}",
        ) == Some(1.0)
    })
    .await;
    assert_eq!(
        metric(&t, "sentinel_trainer_rollout_phase{phase=\"paused\"}"),
        Some(1.0)
    );
    let after = until("v3 out of shadow, v2 scoring", agent, &dir, |t| {
        value(t, "sentinel_agent_candidate_version") == 0.0
    })
    .await;
    assert_eq!(value(&after, "sentinel_agent_model_version"), 2.0);
    assert!(value(&after, "sentinel_agent_candidate_flagged_on_normal_total") > 0.0);
    // Production never stopped: no window was skipped once it had a model.
    let scored = value(&after, "sentinel_agent_windows_scored_total");
    until("production still scoring", agent, &dir, |t| {
        value(t, "sentinel_agent_windows_scored_total") > scored
    })
    .await;
    // Loaded, promoted (a swap), loaded again and dropped: production scored a window every
    // stride (50 frames at 100 Hz) throughout; the two counters are read a frame or so apart.
    let (frames1, windows1) = counted(&scrape(agent).await);
    let expected = (frames1 - frames0) / 50.0;
    assert!(
        ((windows1 - windows0) - expected).abs() <= 2.0,
        "{} windows scored over {} frames: production skipped windows",
        windows1 - windows0,
        frames1 - frames0
    );
    // The candidate raised nothing: every alarm the robot sent is production's.
    while let Ok(Some(sample)) = alarms.try_recv() {
        let event: AlarmEvent = decode(&sample.payload().to_bytes()).unwrap();
        assert!(
            event.model_version <= 2,
            "an alarm from the candidate: {event:?}"
        );
    }
    let aborted = rollout(&fleet, &["abort"]).await;
    assert!(aborted.contains("aborted"), "{aborted}");
    session.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rollout_pauses_on_its_second_cohort_rolls_back_exactly_it_and_survives_a_trainer_kill() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start(&dir, &mut procs);
    let trainer = fleet.trainer_configured(&mut procs, TRAINER_TOML);
    let robots: Vec<String> = (1..=10).map(|i| format!("arm-{i:02}")).collect();
    let agents: Vec<SocketAddr> = robots
        .iter()
        .map(|r| fleet.agent(&mut procs, r, &[]))
        .collect();
    until("ten first models accepted", trainer, &dir, |t| {
        metric(t, "sentinel_trainer_acks_total{result=\"accepted\"}") >= Some(10.0)
    })
    .await;
    for a in &agents {
        until("an agent on v1", *a, &dir, |t| {
            value(t, "sentinel_agent_model_version") == 1.0
        })
        .await;
    }
    // arm-04, in the second cohort, will never answer its new version.
    procs.kill("arm-04");

    let change = dir.join("epochs.toml");
    std::fs::write(&change, "epochs = 3\n").unwrap();
    let started = rollout(
        &fleet,
        &[
            "start",
            "--training",
            change.to_str().unwrap(),
            "--description",
            "three epochs",
            "--cohorts",
            "50,100",
        ],
    )
    .await;
    assert!(started.contains("cohort 1 of 3"), "{started}");
    let lines = |s: &str, robot: &str| {
        s.lines()
            .find(|l| l.trim_start().starts_with(robot))
            .unwrap_or_default()
            .to_owned()
    };
    assert!(lines(&started, "arm-01").contains("canary"), "{started}");
    assert!(lines(&started, "arm-05").contains("cohort 2"), "{started}");
    assert!(lines(&started, "arm-06").contains("cohort 3"), "{started}");

    // The canary passes; once the second cohort runs, the trainer is killed and restarted.
    status_until(&fleet, &dir, "the second cohort started", |s| {
        s.contains("cohort 2 of 3")
    })
    .await;
    assert_eq!(
        model_version(agents[0]).await,
        2.0,
        "the canary runs its new version"
    );
    procs.kill("trainer");
    let trainer = fleet.trainer_with(
        &mut procs,
        &["--config", dir.join("trainer.toml").to_str().unwrap()],
    );
    let log = std::fs::read_to_string(dir.join("trainer.log")).unwrap_or_default();
    let resumed = status_until(&fleet, &dir, "the rollout paused", |s| s.contains("paused")).await;
    let log = format!(
        "{log}{}",
        std::fs::read_to_string(dir.join("trainer.log")).unwrap_or_default()
    );
    assert!(
        log.contains("resuming the rollout"),
        "the restarted trainer resumed it"
    );
    assert!(
        resumed.contains("cohort 2 failed: arm-04: no answer from its agent"),
        "{resumed}"
    );
    assert!(
        lines(&resumed, "arm-01").contains("runs v2 (was v1)"),
        "{resumed}"
    );
    for robot in ["arm-02", "arm-03", "arm-04", "arm-05"] {
        let line = lines(&resumed, robot);
        assert!(line.contains("rolled back"), "{robot}: {resumed}");
    }
    for robot in &robots[5..] {
        assert!(
            lines(&resumed, robot).contains("pending (runs v1)"),
            "{resumed}"
        );
    }
    // Exactly the second cohort: its live agents run v1's weights again, the third never
    // left v1, the canary keeps v2.
    // The status says "rolled back" once the rollout decided it; the rollback itself (a new
    // version with the old weights) lands in the registry a moment later.
    let started = Instant::now();
    let weights_of = |record: &sentinel_trainer::registry::RobotRecord| {
        let current = record.current?;
        let v = record.versions.iter().find(|v| v.version == current)?;
        Some(v.rollback_of.unwrap_or(current))
    };
    let registry = loop {
        let registry =
            sentinel_trainer::registry::read_file(&dir.join("trainer/registry.json")).unwrap();
        let settled = robots.iter().enumerate().all(|(i, robot)| {
            let id = sentinel_protocol::RobotId::new(robot.as_str()).unwrap();
            let expected = if i == 0 { 2 } else { 1 };
            registry.get(&id).and_then(weights_of) == Some(expected)
        });
        if settled || started.elapsed() > DEADLINE {
            break registry;
        }
        tokio::time::sleep(POLL).await;
    };
    for (i, robot) in robots.iter().enumerate() {
        let record = &registry[&sentinel_protocol::RobotId::new(robot.as_str()).unwrap()];
        let current = record.current.unwrap();
        let weights_of = record
            .versions
            .iter()
            .find(|v| v.version == current)
            .map(|v| v.rollback_of.unwrap_or(current))
            .unwrap();
        let expected = if i == 0 { 2 } else { 1 };
        assert_eq!(
            weights_of, expected,
            "{robot} runs the weights of v{weights_of}: {record:?}"
        );
        assert!(
            record.candidate.is_none(),
            "{robot} keeps no candidate: {record:?}"
        );
        if robot == "arm-04" {
            continue;
        }
        until(
            "every live agent on its expected weights",
            agents[i],
            &dir,
            |t| {
                value(t, "sentinel_agent_model_version") == current as f64
                    && value(t, "sentinel_agent_candidate_version") == 0.0
            },
        )
        .await;
    }
    let t = until("the pause in the trainer's metrics", trainer, &dir, |t| {
        metric(t, "sentinel_trainer_rollout_phase{phase=\"paused\"}") == Some(1.0)
    })
    .await;
    assert_eq!(metric(&t, "sentinel_trainer_rollout_cohort"), Some(1.0));
}
