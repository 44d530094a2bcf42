//! The fleet loop as separate OS processes on loopback: a router (`sentinel router`), a trainer
//! (`sentinel-trainer run`) and agents (`sentinel-agent`), plus this test's own Zenoh client.
//!
//! One fleet is started and taken through every scenario in order, because first models cost
//! a training each: first models trained, pushed, verified and acked; an injected anomaly
//! raises an alarm (on the alarm key and in /metrics); a tampered bundle is rejected and acked
//! as such while the old model keeps scoring; a rollback request republishes old weights as a
//! new version and bad requests get typed refusals; a restarted agent resumes with its last good
//! model; a killed and restarted trainer has lost no stored frame; a router outage loses no frame.
//!
//! The binaries come from the same `cargo build --release --workspace --all-targets` as this test
//! (scripts/test.sh builds them first). Every wait polls a real signal with a deadline.

use std::time::Duration;

use sentinel_protocol::keys::{robot_key, Topic};
use sentinel_protocol::{
    decode, AckVerdict, AlarmEvent, AlarmState, ControlOutcome, ControlRefusal, ControlReply,
    FleetId, ModelAck, RejectReason, RobotId,
};
use sentinel_tests::{frames_stored, metric, scrape, series, until, Fleet, Procs, DEADLINE};

mod alarm_clip;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_fleet_loop_survives_tampering_restarts_and_outages() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start(&dir, &mut procs);
    let mut trainer_metrics = fleet.trainer(&mut procs);
    // arm-01 runs an anomaly every 6th cycle; arm-02 only normal cycles.
    let a_metrics = fleet.agent(&mut procs, "arm-01", &["--anomaly-every", "6"]);
    let mut b_metrics = fleet.agent(&mut procs, "arm-02", &[]);

    // This test's own client: it watches alarms and acks, and plays the attacker.
    let session = fleet.client().await;
    let demo = FleetId::new("demo").unwrap();
    let (arm1, arm2) = (
        RobotId::new("arm-01").unwrap(),
        RobotId::new("arm-02").unwrap(),
    );
    let alarms = session
        .declare_subscriber(robot_key(&demo, &arm1, Topic::Alarm))
        .await
        .unwrap();
    let acks = session
        .declare_subscriber(robot_key(&demo, &arm2, Topic::ModelAck))
        .await
        .unwrap();

    // 1. First models: trained, pushed, verified, acked; scoring starts.
    until("two accepted acks", trainer_metrics, &dir, |t| {
        metric(t, "sentinel_trainer_acks_total{result=\"accepted\"}") >= Some(2.0)
    })
    .await;
    for m in [a_metrics, b_metrics] {
        until("an agent scoring with model v1", m, &dir, |t| {
            metric(t, &series(t, "sentinel_agent_model_version")) == Some(1.0)
                && metric(t, &series(t, "sentinel_agent_windows_scored_total")) > Some(0.0)
        })
        .await;
    }

    // 2. An injected anomaly raises an alarm, on the alarm key and in /metrics.
    let raised = tokio::time::timeout(DEADLINE, async {
        loop {
            let sample = alarms.recv_async().await.unwrap();
            let event: AlarmEvent = decode(&sample.payload().to_bytes()).unwrap();
            if event.state == AlarmState::Raised {
                break event;
            }
        }
    })
    .await
    .expect("an alarm on arm-01's alarm key");
    assert!(raised.score > raised.threshold);
    assert_eq!(raised.model_version, 1);
    assert_eq!(raised.channel_contributions.len(), 12);
    until("the alarm in arm-01's metrics", a_metrics, &dir, |t| {
        metric(t, "sentinel_agent_alarms_raised_total{robot=\"arm-01\"}") >= Some(1.0)
    })
    .await;
    alarm_clip::the_alarm_has_its_clip(&dir, trainer_metrics, &raised).await;

    // 3. A tampered bundle is rejected and acked as such; the old model keeps scoring.
    let mut bundle = std::fs::read(dir.join("trainer/bundles/arm-02/v000001.bundle")).unwrap();
    let n = bundle.len();
    bundle[n - 10] ^= 0x01; // inside the signature
    session
        .put(robot_key(&demo, &arm2, Topic::ModelBundle), bundle)
        .await
        .unwrap();
    let ack = tokio::time::timeout(DEADLINE, async {
        loop {
            let sample = acks.recv_async().await.unwrap();
            let ack: ModelAck = decode(&sample.payload().to_bytes()).unwrap();
            if ack.verdict != AckVerdict::Accepted {
                break ack;
            }
        }
    })
    .await
    .expect("a rejection ack from arm-02");
    assert!(
        matches!(
            ack.verdict,
            AckVerdict::Rejected {
                reason: RejectReason::BadSignature,
                ..
            }
        ),
        "{ack:?}"
    );
    let before = scrape(b_metrics).await;
    let scored = metric(
        &before,
        "sentinel_agent_windows_scored_total{robot=\"arm-02\"}",
    )
    .unwrap();
    until(
        "arm-02 still scoring with v1 after the rejection",
        b_metrics,
        &dir,
        |t| {
            metric(t, "sentinel_agent_model_version{robot=\"arm-02\"}") == Some(1.0)
                && metric(
                    t,
                    "sentinel_agent_model_updates_total{robot=\"arm-02\",result=\"bad_signature\"}",
                ) == Some(1.0)
                && metric(t, "sentinel_agent_windows_scored_total{robot=\"arm-02\"}") > Some(scored)
        },
    )
    .await;

    // 4. Operators' requests are typed both ways: a rollback republishes v1's weights as v2,
    // an unknown version and a malformed request are refused with their reason.
    let control = |args: &[&str]| fleet.control(&[args, &["--robot", "arm-02"]].concat());
    let (ok, said) = control(&["rollback", "--to", "1"]);
    assert!(ok, "{said}");
    assert_eq!(
        said.trim(),
        "published version 2 of arm-02 with the weights of version 1"
    );
    until(
        "arm-02 scoring with the rollback, v2",
        b_metrics,
        &dir,
        |t| metric(t, "sentinel_agent_model_version{robot=\"arm-02\"}") == Some(2.0),
    )
    .await;
    let (ok, said) = control(&["rollback", "--to", "99"]);
    assert!(!ok && said.contains("refused (unknown_version)"), "{said}");
    let replies = session
        .get(robot_key(&demo, &arm2, Topic::ModelRetrain))
        .payload(b"retrain arm-02 please".to_vec())
        .timeout(Duration::from_secs(10))
        .await
        .unwrap();
    let reply = replies.recv_async().await.unwrap();
    let reply: ControlReply = decode(&reply.result().unwrap().payload().to_bytes()).unwrap();
    assert!(
        matches!(
            reply.outcome,
            ControlOutcome::Refused {
                reason: ControlRefusal::BadRequest,
                ..
            }
        ),
        "{reply}"
    );

    // 5. A restarted agent resumes with its last good model.
    procs.kill("arm-02");
    b_metrics = fleet.agent(&mut procs, "arm-02", &[]);
    until("restarted arm-02 scoring with v2", b_metrics, &dir, |t| {
        metric(t, "sentinel_agent_model_version{robot=\"arm-02\"}") == Some(2.0)
            && metric(t, "sentinel_agent_windows_scored_total{robot=\"arm-02\"}") > Some(0.0)
    })
    .await;

    // 6. Killing the trainer loses no stored frame.
    let stored = frames_stored;
    let before = scrape(trainer_metrics).await;
    let (s1, s2) = (stored(&before, "arm-01"), stored(&before, "arm-02"));
    assert!(s1 > 0.0 && s2 > 0.0, "{before}");
    procs.kill("trainer"); // SIGKILL: no clean shutdown
    trainer_metrics = fleet.trainer(&mut procs);
    until(
        "the restarted trainer holding every frame stored before",
        trainer_metrics,
        &dir,
        |t| stored(t, "arm-01") >= s1 && stored(t, "arm-02") >= s2,
    )
    .await;

    // 7. A router outage loses no frame: arm-03 streams exactly 6000 frames, the router goes
    // away in the middle and comes back; every frame reaches the trainer's store once.
    let c_metrics = fleet.agent(&mut procs, "arm-03", &["--max-frames", "6000"]);
    until("arm-03's first frames stored", trainer_metrics, &dir, |t| {
        stored(t, "arm-03") > 0.0
    })
    .await;
    procs.kill("router");
    until(
        "arm-03 buffering while the router is down",
        c_metrics,
        &dir,
        |t| metric(t, "sentinel_agent_frames_buffered{robot=\"arm-03\"}") > Some(0.0),
    )
    .await;
    // Back on the same endpoint: the agents are configured with it.
    fleet.restart_router(&mut procs);
    let status = procs.wait_exit("arm-03", DEADLINE);
    assert!(status.success(), "arm-03 exited with {status}");
    until(
        "all 6000 of arm-03's frames stored",
        trainer_metrics,
        &dir,
        |t| stored(t, "arm-03") == 6000.0,
    )
    .await;
    session.close().await.unwrap();
}
