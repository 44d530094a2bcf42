//! Writes the seed corpus of the cargo-fuzz targets (`protocol/fuzz/corpus/<target>/`): a few
//! valid messages of each kind, so the fuzzers start from inputs that pass the header and reach
//! the body parser. `scripts/fuzz.sh` runs it when a corpus is missing; the committed corpus is
//! its output.
//!
//! ```text
//! cargo run --release -p sentinel-protocol --example fuzz_seeds -- protocol/fuzz/corpus
//! ```

use std::path::PathBuf;

use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_protocol::{encode, test_util, Message, TrainerKey, UnsignedBundle};

const SEEDS: u64 = 4;

fn write<M: Message>(
    dir: &std::path::Path,
    target: &str,
    make: impl Fn(&mut StdRng) -> M,
) -> std::io::Result<()> {
    let dir = dir.join(target);
    std::fs::create_dir_all(&dir)?;
    for seed in 0..SEEDS {
        let message = make(&mut StdRng::seed_from_u64(seed));
        let bytes = encode(&message).expect("test_util builds valid messages");
        std::fs::write(dir.join(format!("seed-{seed}")), bytes)?;
    }
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out: PathBuf = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("protocol/fuzz/corpus"));
    write(&out, "decode_torque_chunk", test_util::torque_chunk)?;
    write(&out, "decode_alarm_event", test_util::alarm_event)?;
    write(&out, "decode_agent_status", test_util::agent_status)?;
    write(&out, "decode_model_ack", test_util::model_ack)?;
    write(&out, "decode_stored_ack", test_util::stored_ack)?;
    write(&out, "decode_retrain_request", test_util::retrain_request)?;
    write(&out, "decode_rollback_request", test_util::rollback_request)?;
    write(&out, "decode_control_reply", test_util::control_reply)?;
    write(&out, "decode_shadow_report", test_util::shadow_report)?;
    write(
        &out,
        "decode_candidate_withdrawal",
        test_util::candidate_withdrawal,
    )?;
    write(&out, "decode_rollout_request", test_util::rollout_request)?;
    write(&out, "decode_rollout_reply", test_util::rollout_reply)?;
    // Bundles signed by the key the verify target trusts, with small windows (a few kB each).
    let key = TrainerKey::from_seed([9; 32]);
    let dir = out.join("verify_model_bundle");
    std::fs::create_dir_all(&dir)?;
    for seed in 0..SEEDS {
        let mut rng = StdRng::seed_from_u64(seed);
        let manifest = test_util::manifest(test_util::robot(&mut rng), seed + 1, 3 + seed as u32);
        let weights = test_util::random_weights(&manifest, &mut rng);
        let bytes = UnsignedBundle::new(manifest, weights)?
            .sign(&key)
            .to_bytes();
        std::fs::write(dir.join(format!("seed-{seed}")), bytes)?;
    }
    println!("seed corpus written to {}", out.display());
    Ok(())
}
