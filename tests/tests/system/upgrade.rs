//! A rolling upgrade, met halfway: a trainer of this build serves a robot whose agent still
//! speaks wire format 6, over a real router, and answers it in format 6 every time.
//!
//! No older binary is built: the format-6 agent is this test's own Zenoh client, writing
//! exactly the bytes a format-6 build wrote (`encode_as(.., 6)`, pinned against the frozen
//! vectors in `protocol/tests/wire_compat.rs`). A real agent of this build first gets the robot
//! its model; then it is stopped (its agent "downgraded") and the old one takes over: its torque
//! is stored and acknowledged in format 6, it is sent its current model framed in format 6 when
//! it asks, a rollback reaches it in format 6, and its format-6 ack is taken.

use sentinel_protocol::keys::{robot_key, Topic};
use sentinel_protocol::{
    decode, encode_as, format_of, AckVerdict, FleetId, ModelAck, ModelBundle, RobotId, StoredAck,
    TrustedKeys, FORMAT_VERSION,
};
use sentinel_tests::{forged, metric, series, until, Fleet, Procs, DEADLINE};

type Subscriber =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// The next payload `sub` receives, within [`DEADLINE`].
async fn next_payload(sub: &Subscriber, what: &str) -> Vec<u8> {
    let sample = tokio::time::timeout(DEADLINE, sub.recv_async())
        .await
        .unwrap_or_else(|_| panic!("no {what} within {DEADLINE:?}"))
        .unwrap();
    sample.payload().to_bytes().into_owned()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_format_6_agent_is_served_in_format_6() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_owned();
    let mut procs = Procs::default();
    let fleet = Fleet::start(&dir, &mut procs);
    let trainer = fleet.trainer(&mut procs);
    let agent = fleet.agent(&mut procs, "arm-02", &[]);
    until("arm-02 scoring with its first model", agent, &dir, |t| {
        metric(t, &series(t, "sentinel_agent_model_version")) == Some(1.0)
    })
    .await;
    let t = until(
        "the trainer hears arm-02 speak its format",
        trainer,
        &dir,
        |t| metric(t, "sentinel_trainer_agent_format{robot=\"arm-02\"}").is_some(),
    )
    .await;
    assert_eq!(
        metric(&t, "sentinel_trainer_agent_format{robot=\"arm-02\"}"),
        Some(f64::from(FORMAT_VERSION))
    );
    procs.kill("arm-02");

    // The old agent takes over arm-02.
    let session = fleet.client().await;
    let demo = FleetId::new("demo").unwrap();
    let robot = RobotId::new("arm-02").unwrap();
    let key = |topic| robot_key(&demo, &robot, topic);
    let stored_acks = session
        .declare_subscriber(key(Topic::TorqueAck))
        .await
        .unwrap();
    let bundles = session
        .declare_subscriber(key(Topic::ModelBundle))
        .await
        .unwrap();
    let publisher = session.declare_publisher(key(Topic::Torque)).await.unwrap();
    sentinel_net::session::wait_for_subscriber(&publisher, DEADLINE)
        .await
        .unwrap();

    // 1. Torque in format 6 is stored and acknowledged in format 6.
    // What a format-6 agent sends: 50 frames of the default inputs, in format 6.
    let chunk = encode_as(&forged::torque_chunk("arm-02", 0x66, 0), 6).unwrap();
    publisher.put(chunk).await.unwrap();
    let ack_bytes = loop {
        let bytes = next_payload(&stored_acks, "stored acknowledgement").await;
        if decode::<StoredAck>(&bytes).is_ok_and(|a| a.stream == 0x66) {
            break bytes;
        }
    };
    assert_eq!(format_of(&ack_bytes), Some(6), "acknowledged in format 6");
    assert_eq!(decode::<StoredAck>(&ack_bytes).unwrap().next_seq, 1);
    until("the trainer knows arm-02 speaks 6", trainer, &dir, |t| {
        metric(t, "sentinel_trainer_agent_format{robot=\"arm-02\"}") == Some(6.0)
    })
    .await;

    // 2. Asked for its current model, it gets it framed in format 6, signed as ever.
    let trusted = TrustedKeys::from_hex(std::slice::from_ref(&fleet.public_key)).unwrap();
    let replies = session
        .get(key(Topic::ModelCurrent))
        .timeout(DEADLINE)
        .await
        .unwrap();
    let reply = tokio::time::timeout(DEADLINE, replies.recv_async())
        .await
        .unwrap()
        .unwrap();
    let current = reply.result().unwrap().payload().to_bytes().into_owned();
    assert_eq!(
        format_of(&current),
        Some(6),
        "the current model in format 6"
    );
    let verified = ModelBundle::from_bytes(&current)
        .unwrap()
        .verify(&trusted, &Default::default())
        .unwrap();
    assert_eq!(verified.manifest.version, 1);

    // 3. A rollback reaches it in format 6, and its format-6 ack is taken.
    let (ok, said) = fleet.control(&["rollback", "--robot", "arm-02", "--to", "1"]);
    assert!(ok, "{said}");
    let pushed = loop {
        let bytes = next_payload(&bundles, "the rolled-back model").await;
        let bundle = ModelBundle::from_bytes(&bytes).unwrap();
        if bundle.claimed_identity().is_some_and(|(_, v)| v == 2) {
            break bytes;
        }
    };
    assert_eq!(format_of(&pushed), Some(6), "pushed in format 6");
    let acks = session
        .declare_publisher(key(Topic::ModelAck))
        .await
        .unwrap();
    let accepted = ModelAck {
        robot: robot.clone(),
        version: 2,
        verdict: AckVerdict::Accepted,
    };
    sentinel_net::session::wait_for_subscriber(&acks, DEADLINE)
        .await
        .unwrap();
    let before = metric(
        &sentinel_tests::scrape(trainer).await,
        "sentinel_trainer_acks_total{result=\"accepted\"}",
    )
    .unwrap_or(0.0);
    acks.put(encode_as(&accepted, 6).unwrap()).await.unwrap();
    until("the format-6 ack taken", trainer, &dir, |t| {
        metric(t, "sentinel_trainer_acks_total{result=\"accepted\"}").unwrap_or(0.0) > before
    })
    .await;
    let t = sentinel_tests::scrape(trainer).await;
    assert_eq!(
        metric(
            &t,
            "sentinel_trainer_messages_refused_total{kind=\"ack\",reason=\"malformed\"}"
        ),
        Some(0.0),
        "nothing the old agent said was refused"
    );
    session.close().await.unwrap();
}
