//! The test set must not be trivial: the per-time-step z-score baseline separates some
//! categories and fails on others. A small set keeps this quick; the closing note reports the
//! full-size figures.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_dataset::baseline::evaluate;
use sentinel_protocol::RobotId;
use sentinel_sim::dataset::{generate, to_voraus, DatasetSpec};
use sentinel_sim::{RobotProfile, RobotSim, SimOptions};

#[test]
fn the_z_score_baseline_neither_solves_nor_misses_everything() {
    let spec = DatasetSpec {
        train: 120,
        test_normal: 60,
        test_per_category: 8,
        seed: 3,
    };
    let profile = RobotProfile::sample(
        RobotId::new("arm-01").unwrap(),
        &mut StdRng::seed_from_u64(3),
    );
    let data = generate(&mut RobotSim::new(profile, 3, SimOptions::default()), &spec);
    assert_eq!(data.len(), spec.len());
    let report = evaluate(&to_voraus(
        &data,
        &sentinel_protocol::InputSet::Torques.channels(),
    ));
    let mean = report.mean();
    assert!((0.6..0.92).contains(&mean), "mean AUROC {mean}: {report:?}");
    // Some categories stay hard for it, so a good model has room to show.
    assert!(
        report.per_category.iter().any(|(_, a)| *a < 0.75),
        "{report:?}"
    );
}
