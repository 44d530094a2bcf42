#![allow(clippy::unwrap_used)] // tests fail loudly by design
//! Parity between the agent's f32 scorer and the burn model's forward: the same weights give
//! the same reconstruction within 1e-4 (relative to the reconstruction's largest value), for
//! random weights and for trained models, at T = 30, 75 and 150.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use sentinel_model::data::{Frame, Windows};
use sentinel_model::export::{from_weights, to_weights};
use sentinel_model::inference::{reconstruct, Sampling};
use sentinel_model::pipeline::{fit, FitOptions};
use sentinel_model::training::no_progress;
use sentinel_protocol::bundle::{Architecture, Manifest, Weights};
use sentinel_protocol::ids::RobotId;
use sentinel_protocol::test_util;
use sentinel_protocol::Rate;
use sentinel_scorer::{Generator, Scorer};
use sentinel_sim::dataset::{generate, DatasetSpec};
use sentinel_sim::{RobotProfile, RobotSim, SimOptions};

const CHANNELS: usize = 12;
const TOLERANCE: f32 = 1e-4;

fn random_windows(t: usize, n: usize, rng: &mut StdRng) -> Windows {
    Windows {
        data: (0..n * t * CHANNELS)
            .map(|_| rng.gen_range(-2.5f32..2.5))
            .collect(),
        length: t,
    }
}

/// Largest |burn - scorer| over all windows, relative to the largest |burn| value.
fn relative_gap(manifest: &Manifest, weights: &Weights, windows: &Windows) -> f32 {
    let t = windows.length;
    let device = sentinel_model::cpu_device();
    let burn = from_weights(weights, &manifest.architecture, CHANNELS, t, &device).unwrap();
    let expected = reconstruct(&burn, windows, &device, Sampling::Deterministic);
    let generator = Generator::from_weights(&manifest.architecture, CHANNELS, t, weights).unwrap();
    let mut scorer = Scorer::new(generator, &manifest.normalization, &manifest.calibration, 1);
    let (mut gap, mut scale) = (0f32, 0f32);
    for i in 0..windows.len() {
        let got = scorer.reconstruct_normalized(windows.window(i)).unwrap();
        for (a, b) in expected.window(i).iter().zip(got) {
            gap = gap.max((a - b).abs());
            scale = scale.max(a.abs());
        }
    }
    gap / scale.max(1e-6)
}

#[test]
fn scorer_matches_burn_for_random_weights() {
    let mut rng = StdRng::seed_from_u64(5);
    for t in [30u32, 75, 150] {
        let manifest = test_util::manifest(RobotId::new("arm-01").unwrap(), 1, t);
        let weights = test_util::random_weights(&manifest, &mut rng);
        let windows = random_windows(t as usize, 6, &mut rng);
        let gap = relative_gap(&manifest, &weights, &windows);
        assert!(gap <= TOLERANCE, "T = {t}: relative gap {gap:e}");
    }
}

#[test]
fn scorer_matches_burn_for_trained_models() {
    let id = RobotId::new("arm-01").unwrap();
    let profile = RobotProfile::sample(id.clone(), &mut StdRng::seed_from_u64(3));
    let mut sim = RobotSim::new(profile, 3, SimOptions::default());
    let data = generate(
        &mut sim,
        &DatasetSpec {
            train: 6,
            test_normal: 0,
            test_per_category: 0,
            seed: 3,
        },
    );
    for rate in [Rate::Hz10, Rate::Hz25, Rate::Hz100] {
        let divider = rate.divider() as usize;
        let normal: Vec<Vec<Frame>> = data
            .iter()
            .map(|s| {
                s.sample
                    .frames
                    .iter()
                    .step_by(divider)
                    .map(|f| f.torques())
                    .collect()
            })
            .collect();
        let options =
            FitOptions::paper(rate).map_training(|t| t.with_epochs(1).with_batch_samples(2));
        let slices: Vec<&[Frame]> = normal.iter().map(|s| s.as_slice()).collect();
        let model = fit(
            &slices,
            &options,
            &sentinel_model::cpu_device(),
            &no_progress,
        )
        .unwrap();
        let manifest = model.manifest(id.clone(), 1, 0);
        let windows = model.windows_of(&normal[0]);
        let gap = relative_gap(&manifest, &to_weights(&model.generator), &windows);
        assert!(gap <= TOLERANCE, "{rate} Hz: relative gap {gap:e}");
        assert_eq!(
            manifest.architecture,
            Architecture::sparse_maf_aae(CHANNELS)
        );
    }
}
