//! The test set must not be trivial: the per-time-step z-score baseline separates some
//! categories and fails on others. A small set keeps this quick; the closing note reports the
//! full-size figures.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_protocol::{RobotId, N_CHANNELS};
use sentinel_sim::baseline::{auroc, ZScoreBaseline};
use sentinel_sim::dataset::{generate, DatasetSpec, LabeledSample};
use sentinel_sim::{Category, RobotProfile, RobotSim, SimOptions};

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
    assert_eq!(data.len(), 120 + 60 + 12 * 8);
    let torques = |s: &LabeledSample| -> Vec<[f32; N_CHANNELS]> {
        s.sample.frames.iter().map(|f| f.torques()).collect()
    };
    let train: Vec<_> = data.iter().filter(|s| s.is_train()).map(torques).collect();
    let baseline = ZScoreBaseline::fit(train.iter().map(|s| s.as_slice()));
    let scores = |c: Category| -> Vec<f64> {
        data.iter()
            .filter(|s| !s.is_train() && s.sample.category == c)
            .map(|s| baseline.score(&torques(s)))
            .collect()
    };
    let normal = scores(Category::Normal);
    let per_category: Vec<f64> = Category::ANOMALIES
        .iter()
        .map(|c| auroc(&normal, &scores(*c)))
        .collect();
    let mean = per_category.iter().sum::<f64>() / 12.0;
    assert!(
        (0.6..0.92).contains(&mean),
        "mean AUROC {mean}: {per_category:?}"
    );
    // Some categories stay hard for it, so a good model has room to show.
    assert!(per_category.iter().any(|a| *a < 0.75), "{per_category:?}");
}
