//! Simulated data sets written as voraus-AD parquet: they read back exactly, and the same seed
//! writes the same bytes.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_dataset::voraus::read_inputs;
use sentinel_dataset::Rate;
use sentinel_protocol::{InputSet, RobotId};
use sentinel_sim::dataset::{generate, DatasetSpec};
use sentinel_sim::voraus::write;
use sentinel_sim::{RobotProfile, RobotSim, SimOptions};

#[test]
fn a_simulated_set_round_trips_and_the_same_seed_writes_the_same_bytes() {
    let profile = RobotProfile::sample(
        RobotId::new("arm-01").unwrap(),
        &mut StdRng::seed_from_u64(1),
    );
    let data = generate(
        &mut RobotSim::new(profile, 1, SimOptions::default()),
        &DatasetSpec {
            train: 3,
            test_normal: 2,
            test_per_category: 1,
            seed: 1,
        },
    );
    let dir = tempfile::tempdir().unwrap();
    let dir = dir.path();
    let path = dir.join("sim.parquet");
    write(&path, &data).unwrap();
    let inputs = InputSet::TorquesKinematicsTarget.channels();
    let back = read_inputs(&path, Rate::Hz100, &inputs).unwrap();
    assert_eq!(back.len(), data.len());
    for (b, d) in back.iter().zip(&data) {
        assert_eq!(b.id, d.id);
        assert_eq!(b.category, d.sample.category as i64);
        assert_eq!(b.setting, d.setting);
        assert_eq!(b.frames.len(), d.sample.frames.len());
        for (t, f) in d.sample.frames.iter().enumerate() {
            assert_eq!(b.frames.reconstructed(t), f.torques());
            // Context in the set's order: positions, velocities, target torques per joint.
            let c = b.frames.context(t);
            assert_eq!(c[2], f.q[2] as f32);
            assert_eq!(c[6 + 4], f.qd[4] as f32);
            assert_eq!(c[12 + 5], f.target_torque[5] as f32);
            assert_eq!(b.action[t], f.action as u8);
        }
        // What the reader loads is what the simulator hands out in memory.
        assert_eq!(b.frames, d.to_voraus(&inputs).frames);
    }
    // Same seed, same bytes.
    let again = dir.join("again.parquet");
    write(&again, &data).unwrap();
    assert_eq!(
        std::fs::read(&path).unwrap(),
        std::fs::read(&again).unwrap()
    );
}
