//! At least 100k random and mutated byte strings through every decoder: each returns, Ok or Err,
//! and never panics. (The cargo-fuzz targets in `protocol/fuzz` explore further, guided.)

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use sentinel_protocol::test_util;
use sentinel_protocol::{
    decode, encode, AgentStatus, AlarmEvent, Message, ModelAck, ModelBundle, TorqueChunk,
    TrainerKey, UnsignedBundle,
};

const RANDOM_INPUTS: usize = 50_000;
const MUTATED_INPUTS: usize = 60_000;

/// Random bytes, half of them behind a valid header so the body parser is reached.
fn random_input<R: Rng>(rng: &mut R, kind: u8) -> Vec<u8> {
    let len = rng.gen_range(0..256);
    let mut bytes: Vec<u8> = (0..len).map(|_| rng.gen()).collect();
    if rng.gen_bool(0.5) && bytes.len() >= 4 {
        bytes[..4].copy_from_slice(&[b'S', b'N', 1, kind]);
    }
    bytes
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

fn hammer<M: Message>(name: &str, seeds: impl Fn(&mut StdRng) -> Vec<u8>) -> (usize, usize) {
    let mut rng = StdRng::seed_from_u64(0x05e7_17e1);
    let mut accepted = 0;
    for _ in 0..RANDOM_INPUTS {
        let input = random_input(&mut rng, M::KIND as u8);
        accepted += decode::<M>(&input).is_ok() as usize;
    }
    for i in 0..MUTATED_INPUTS {
        let valid = seeds(&mut rng);
        let input = mutate(&mut rng, &valid);
        if let Ok(m) = decode::<M>(&input) {
            // Whatever the decoder accepts must re-encode: it satisfies every invariant.
            assert!(
                encode(&m).is_ok(),
                "{name}: input {i} decoded to an invalid message"
            );
            accepted += 1;
        }
    }
    (RANDOM_INPUTS + MUTATED_INPUTS, accepted)
}

#[test]
fn torque_chunk_decoder_survives_fuzzing() {
    let (n, _) = hammer::<TorqueChunk>("TorqueChunk", |r| {
        encode(&test_util::torque_chunk(r)).unwrap()
    });
    assert!(n >= 100_000);
}

#[test]
fn alarm_event_decoder_survives_fuzzing() {
    let (n, _) = hammer::<AlarmEvent>("AlarmEvent", |r| {
        encode(&test_util::alarm_event(r)).unwrap()
    });
    assert!(n >= 100_000);
}

#[test]
fn agent_status_decoder_survives_fuzzing() {
    let (n, _) = hammer::<AgentStatus>("AgentStatus", |r| {
        encode(&test_util::agent_status(r)).unwrap()
    });
    assert!(n >= 100_000);
}

#[test]
fn model_ack_decoder_survives_fuzzing() {
    let (n, _) = hammer::<ModelAck>("ModelAck", |r| encode(&test_util::model_ack(r)).unwrap());
    assert!(n >= 100_000);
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
    let (n, _) = hammer::<ModelBundle>("ModelBundle", |r| {
        valid[r.gen_range(0..valid.len())].clone()
    });
    assert!(n >= 100_000);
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
