//! encode → decode is the identity for every message type.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use proptest::prelude::*;
use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_protocol::agent_to_trainer::MAX_COUNTER;
use sentinel_protocol::test_util;
use sentinel_protocol::{
    decode, encode, AgentStatus, AlarmEvent, ChannelLayout, ControlReply, InputSet, Message,
    ModelAck, ModelBundle, RetrainRequest, RobotId, RollbackRequest, TorqueChunk, TrainerKey,
    UnsignedBundle,
};

/// Valid channel names: every voraus-AD axis signal of axes 1..=7.
fn known_names() -> Vec<String> {
    sentinel_protocol::inputs::AXIS_SIGNALS
        .iter()
        .flat_map(|s| (1..=7).map(move |a| format!("{s}_{a}")))
        .collect()
}

fn round_trip<M: Message + PartialEq + std::fmt::Debug>(message: &M) {
    let bytes = encode(message).expect("valid message encodes");
    let back: M = decode(&bytes).expect("encoded message decodes");
    assert_eq!(&back, message);
    // Canonical: re-encoding gives the same bytes.
    assert_eq!(encode(&back).unwrap(), bytes);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn torque_chunk_round_trips(
        robot in "[A-Za-z0-9_-]{1,64}",
        stream: u64,
        seq in 0..=MAX_COUNTER, first_frame in 0..=MAX_COUNTER, timestamp_ns in 0..=MAX_COUNTER,
        rate in 0.001f32..10_000.0,
        named in proptest::option::of(proptest::sample::subsequence(known_names(), 1..16)),
        set in 0usize..3,
        frames_seed in proptest::collection::vec(-1e6f32..1e6, 1..600),
    ) {
        let channels = match named {
            Some(names) => ChannelLayout::Named(names),
            None => ChannelLayout::Set(InputSet::ALL[set]),
        };
        let n = channels.len();
        let frame_count = (frames_seed.len() / n).max(1);
        let frames: Vec<f32> = frames_seed.iter().copied().cycle().take(frame_count * n).collect();
        round_trip(&TorqueChunk {
            robot: RobotId::new(robot).unwrap(),
            stream, seq, oldest_unacked_seq: seq / 2, first_frame, timestamp_ns,
            sample_rate_hz: rate,
            channels,
            frame_count: frame_count as u32,
            frames,
        });
    }

    #[test]
    fn sampled_messages_round_trip(seed: u64) {
        let mut rng = StdRng::seed_from_u64(seed);
        round_trip::<TorqueChunk>(&test_util::torque_chunk(&mut rng));
        round_trip::<AlarmEvent>(&test_util::alarm_event(&mut rng));
        round_trip::<AgentStatus>(&test_util::agent_status(&mut rng));
        round_trip::<ModelAck>(&test_util::model_ack(&mut rng));
        round_trip::<RetrainRequest>(&test_util::retrain_request(&mut rng));
        round_trip::<RollbackRequest>(&test_util::rollback_request(&mut rng));
        round_trip::<ControlReply>(&test_util::control_reply(&mut rng));
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(16))]

    #[test]
    fn bundles_round_trip_and_verify(seed: u64, window_len in 1u32..40, version: u64) {
        let mut rng = StdRng::seed_from_u64(seed);
        let manifest = test_util::manifest(test_util::robot(&mut rng), version, window_len);
        let weights = test_util::random_weights(&manifest, &mut rng);
        let key = TrainerKey::from_seed([seed as u8; 32]);
        let signed = UnsignedBundle::new(manifest.clone(), weights.clone()).unwrap().sign(&key);
        round_trip::<ModelBundle>(&signed);
        let verified = ModelBundle::from_bytes(&signed.to_bytes())
            .unwrap()
            .verify(&sentinel_protocol::TrustedKeys::new([key.public_key()]), &Default::default())
            .unwrap();
        prop_assert_eq!(verified.manifest, manifest);
        prop_assert_eq!(verified.weights, weights);
    }
}
