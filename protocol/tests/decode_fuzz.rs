//! 110k random and mutated byte strings through every decoder: each returns, Ok or Err, and
//! never panics, and most of them get past the header into the body parser (the test counts
//! them, so a header change that made every input stop at the version check would fail here).
//! The cargo-fuzz targets in `protocol/fuzz` explore further, guided (`scripts/fuzz.sh`).

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use sentinel_protocol::codec::{FORMAT_VERSION, HEADER_LEN, MAGIC};
use sentinel_protocol::test_util;
use sentinel_protocol::{
    decode, encode, AgentStatus, AlarmEvent, CandidateWithdrawal, ClipReply, ClipRequest,
    ControlReply, DecodeError, Message, ModelAck, ModelBundle, RetrainRequest, RollbackRequest,
    RolloutReply, RolloutRequest, ShadowReport, StoredAck, TorqueChunk, TrainerKey, UnsignedBundle,
};

const RANDOM_INPUTS: usize = 50_000;
const MUTATED_INPUTS: usize = 60_000;

/// Random bytes, half of them behind this build's header so the body parser is reached.
fn random_input<R: Rng>(rng: &mut R, kind: u8) -> Vec<u8> {
    let len = rng.gen_range(0..256);
    let mut bytes: Vec<u8> = (0..len).map(|_| rng.gen()).collect();
    if rng.gen_bool(0.5) && bytes.len() >= HEADER_LEN {
        bytes[..HEADER_LEN].copy_from_slice(&[MAGIC[0], MAGIC[1], FORMAT_VERSION, kind]);
    }
    bytes
}

/// Whether decoding got past the header checks into the body (accepted, or refused for what
/// the body holds).
fn reached_body<M>(input: &[u8], result: &Result<M, DecodeError>) -> bool {
    match result {
        Ok(_) => true,
        Err(DecodeError::Truncated { len, .. }) => *len > HEADER_LEN,
        Err(e) => {
            matches!(
                e,
                DecodeError::Malformed { .. }
                    | DecodeError::TrailingBytes { .. }
                    | DecodeError::Invalid { .. }
            ) && input.len() >= HEADER_LEN
        }
    }
}

/// What a run of [`hammer`] saw.
struct Run {
    /// Inputs decoded (random and mutated).
    inputs: usize,
    /// Random inputs that got past the header.
    random_reached_body: usize,
    /// Mutated valid payloads that got past the header.
    mutated_reached_body: usize,
    /// Inputs accepted.
    accepted: usize,
}

impl Run {
    /// Every input was decoded and many reached the body parser: about half of the random ones
    /// (those behind this build's header; none would if the header were stale), and of the
    /// mutated valid payloads those whose mutations spared the header (most, for all but the
    /// smallest messages).
    fn assert_reached_the_body(&self, name: &str) {
        assert_eq!(self.inputs, RANDOM_INPUTS + MUTATED_INPUTS, "{name}");
        let random_floor = RANDOM_INPUTS * 2 / 5;
        assert!(
            self.random_reached_body >= random_floor,
            "{name}: only {} of {RANDOM_INPUTS} random inputs reached the body parser (expected >= {random_floor})",
            self.random_reached_body
        );
        let mutated_floor = MUTATED_INPUTS / 4;
        assert!(
            self.mutated_reached_body >= mutated_floor,
            "{name}: only {} of {MUTATED_INPUTS} mutated inputs reached the body parser (expected >= {mutated_floor})",
            self.mutated_reached_body
        );
        assert!(self.accepted < self.inputs, "{name}: nothing was refused");
    }
}

/// A valid payload with 1-8 mutations: flipped bits, replaced/inserted/deleted bytes,
/// truncation, duplication of a slice.
fn mutate<R: Rng>(rng: &mut R, valid: &[u8]) -> Vec<u8> {
    let mut bytes = valid.to_vec();
    for _ in 0..rng.gen_range(1..=8) {
        if bytes.is_empty() {
            bytes.push(rng.gen());
            continue;
        }
        let at = rng.gen_range(0..bytes.len());
        match rng.gen_range(0..6) {
            0 => bytes[at] ^= 1 << rng.gen_range(0..8),
            1 => bytes[at] = rng.gen(),
            2 => bytes.insert(at, rng.gen()),
            3 => {
                bytes.remove(at);
            }
            4 => bytes.truncate(at),
            _ => {
                let end = (at + rng.gen_range(1..16)).min(bytes.len());
                let slice = bytes[at..end].to_vec();
                bytes.splice(at..at, slice);
            }
        }
    }
    bytes
}

fn hammer<M: Message>(name: &str, seeds: impl Fn(&mut StdRng) -> Vec<u8>) -> Run {
    let mut rng = StdRng::seed_from_u64(0x05e7_17e1);
    let (mut accepted, mut random_reached, mut mutated_reached) = (0, 0, 0);
    for _ in 0..RANDOM_INPUTS {
        let input = random_input(&mut rng, M::KIND as u8);
        let result = decode::<M>(&input);
        random_reached += reached_body(&input, &result) as usize;
        accepted += result.is_ok() as usize;
    }
    for i in 0..MUTATED_INPUTS {
        let valid = seeds(&mut rng);
        let input = mutate(&mut rng, &valid);
        let result = decode::<M>(&input);
        mutated_reached += reached_body(&input, &result) as usize;
        if let Ok(m) = result {
            // Whatever the decoder accepts must re-encode: it satisfies every invariant.
            assert!(
                encode(&m).is_ok(),
                "{name}: input {i} decoded to an invalid message"
            );
            accepted += 1;
        }
    }
    Run {
        inputs: RANDOM_INPUTS + MUTATED_INPUTS,
        random_reached_body: random_reached,
        mutated_reached_body: mutated_reached,
        accepted,
    }
}

#[test]
fn torque_chunk_decoder_survives_fuzzing() {
    hammer::<TorqueChunk>("TorqueChunk", |r| {
        encode(&test_util::torque_chunk(r)).unwrap()
    })
    .assert_reached_the_body("TorqueChunk");
}

#[test]
fn alarm_event_decoder_survives_fuzzing() {
    hammer::<AlarmEvent>("AlarmEvent", |r| {
        encode(&test_util::alarm_event(r)).unwrap()
    })
    .assert_reached_the_body("AlarmEvent");
}

#[test]
fn agent_status_decoder_survives_fuzzing() {
    hammer::<AgentStatus>("AgentStatus", |r| {
        encode(&test_util::agent_status(r)).unwrap()
    })
    .assert_reached_the_body("AgentStatus");
}

#[test]
fn model_ack_decoder_survives_fuzzing() {
    hammer::<ModelAck>("ModelAck", |r| encode(&test_util::model_ack(r)).unwrap())
        .assert_reached_the_body("ModelAck");
}

#[test]
fn stored_ack_decoder_survives_fuzzing() {
    hammer::<StoredAck>("StoredAck", |r| encode(&test_util::stored_ack(r)).unwrap())
        .assert_reached_the_body("StoredAck");
}

#[test]
fn control_decoders_survive_fuzzing() {
    hammer::<RetrainRequest>("RetrainRequest", |r| {
        encode(&test_util::retrain_request(r)).unwrap()
    })
    .assert_reached_the_body("RetrainRequest");
    hammer::<RollbackRequest>("RollbackRequest", |r| {
        encode(&test_util::rollback_request(r)).unwrap()
    })
    .assert_reached_the_body("RollbackRequest");
    hammer::<ControlReply>("ControlReply", |r| {
        encode(&test_util::control_reply(r)).unwrap()
    })
    .assert_reached_the_body("ControlReply");
}

#[test]
fn shadow_and_rollout_decoders_survive_fuzzing() {
    hammer::<ShadowReport>("ShadowReport", |r| {
        encode(&test_util::shadow_report(r)).unwrap()
    })
    .assert_reached_the_body("ShadowReport");
    hammer::<CandidateWithdrawal>("CandidateWithdrawal", |r| {
        encode(&test_util::candidate_withdrawal(r)).unwrap()
    })
    .assert_reached_the_body("CandidateWithdrawal");
    hammer::<RolloutRequest>("RolloutRequest", |r| {
        encode(&test_util::rollout_request(r)).unwrap()
    })
    .assert_reached_the_body("RolloutRequest");
    hammer::<RolloutReply>("RolloutReply", |r| {
        encode(&test_util::rollout_reply(r)).unwrap()
    })
    .assert_reached_the_body("RolloutReply");
    hammer::<ClipRequest>("ClipRequest", |r| {
        encode(&test_util::clip_request(r)).unwrap()
    })
    .assert_reached_the_body("ClipRequest");
    hammer::<ClipReply>("ClipReply", |r| encode(&test_util::clip_reply(r)).unwrap())
        .assert_reached_the_body("ClipReply");
}

#[test]
fn model_bundle_parser_and_verifier_survive_fuzzing() {
    // Small windows keep each bundle a few kB, so 100k verifications stay quick.
    let key = TrainerKey::from_seed([9; 32]);
    let trusted = sentinel_protocol::TrustedKeys::new([key.public_key()]);
    let valid: Vec<Vec<u8>> = (0..8u32)
        .map(|i| {
            let mut rng = StdRng::seed_from_u64(i as u64);
            let m = test_util::manifest(test_util::robot(&mut rng), i as u64, 2 + i);
            let w = test_util::random_weights(&m, &mut rng);
            UnsignedBundle::new(m, w).unwrap().sign(&key).to_bytes()
        })
        .collect();
    hammer::<ModelBundle>("ModelBundle", |r| {
        valid[r.gen_range(0..valid.len())].clone()
    })
    .assert_reached_the_body("ModelBundle");
    // And the signed contents of mutated bundles never verify.
    let mut rng = StdRng::seed_from_u64(77);
    let mut verified = 0;
    for _ in 0..20_000 {
        let pick = rng.gen_range(0..valid.len());
        let input = mutate(&mut rng, &valid[pick]);
        if let Ok(b) = ModelBundle::from_bytes(&input) {
            if b.verify(&trusted, &Default::default()).is_ok() {
                // Only possible if the mutations cancelled out (or spelled a length
                // prefix differently): the signed contents must be the original ones.
                let originals: Vec<ModelBundle> = valid
                    .iter()
                    .map(|v| ModelBundle::from_bytes(v).unwrap())
                    .collect();
                assert!(originals.contains(&b), "a mutated bundle verified");
                verified += 1;
            }
        }
    }
    assert!(verified < 20_000);
}
