//! A real in-process Zenoh router on 127.0.0.1 and two client sessions: a torque chunk goes
//! through it, and a liveliness token appears and vanishes.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_net::config::is_scouting_disabled;
use sentinel_net::session::wait_for_subscriber;
use sentinel_net::test_util::{within, LoopbackRouter, STEP_TIMEOUT};
use sentinel_protocol::keys::{fleet_wildcard, parse_key, robot_key, Topic};
use sentinel_protocol::test_util;
use sentinel_protocol::{decode, encode, FleetId, TorqueChunk};
use zenoh::sample::SampleKind;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn torque_chunk_crosses_a_loopback_router() {
    let router = LoopbackRouter::start().await;
    assert!(router.endpoint.starts_with("tcp/127.0.0.1:"));
    assert!(is_scouting_disabled(&router.client_config()));
    let agent = router.client().await;
    let trainer = router.client().await;

    let fleet = FleetId::new("plant-a").unwrap();
    let chunk = test_util::torque_chunk(&mut StdRng::seed_from_u64(11));
    let key = robot_key(&fleet, &chunk.robot, Topic::Torque);

    let subscriber = within(
        "subscriber",
        trainer.declare_subscriber(fleet_wildcard(&fleet, Topic::Torque)),
    )
    .await
    .unwrap();
    let publisher = within("publisher", agent.declare_publisher(key.clone()))
        .await
        .unwrap();
    // Publish only once the router has told the publisher a subscriber matches: no sleeps.
    wait_for_subscriber(&publisher, STEP_TIMEOUT).await.unwrap();
    within("put", publisher.put(encode(&chunk).unwrap()))
        .await
        .unwrap();

    let sample = within("torque sample", subscriber.recv_async())
        .await
        .unwrap();
    assert_eq!(sample.key_expr().as_str(), key);
    let parsed = parse_key(sample.key_expr().as_str()).unwrap();
    assert_eq!(
        (parsed.robot, parsed.topic),
        (chunk.robot.clone(), Topic::Torque)
    );
    let received: TorqueChunk = decode(&sample.payload().to_bytes()).unwrap();
    assert_eq!(received, chunk);

    within("undeclare publisher", publisher.undeclare())
        .await
        .unwrap();
    within("close agent", agent.close()).await.unwrap();
    within("close trainer", trainer.close()).await.unwrap();
    router.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn liveliness_token_appears_and_vanishes() {
    let router = LoopbackRouter::start().await;
    let agent = router.client().await;
    let watcher = router.client().await;

    let fleet = FleetId::new("plant-a").unwrap();
    let robot = "arm-03".parse().unwrap();
    let key = robot_key(&fleet, &robot, Topic::Alive);

    // history(true): tokens declared before the subscription reached the router are reported
    // too, so the order of the two declarations cannot race.
    let alive = within(
        "liveliness subscriber",
        watcher
            .liveliness()
            .declare_subscriber(fleet_wildcard(&fleet, Topic::Alive))
            .history(true),
    )
    .await
    .unwrap();
    let token = within("token", agent.liveliness().declare_token(key.clone()))
        .await
        .unwrap();

    let appeared = within("token appears", alive.recv_async()).await.unwrap();
    assert_eq!(appeared.kind(), SampleKind::Put);
    assert_eq!(appeared.key_expr().as_str(), key);

    within("undeclare token", token.undeclare()).await.unwrap();
    let vanished = within("token vanishes", alive.recv_async()).await.unwrap();
    assert_eq!(vanished.kind(), SampleKind::Delete);
    assert_eq!(vanished.key_expr().as_str(), key);

    within("close agent", agent.close()).await.unwrap();
    within("close watcher", watcher.close()).await.unwrap();
    router.close().await;
}
