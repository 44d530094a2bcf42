#![allow(clippy::unwrap_used)] // tests fail loudly by design
//! Parity between the agent's f32 scorer and the burn model's forward: the same weights give
//! the same reconstruction within 1e-4 (relative to the reconstruction's largest value), for
//! random weights and for trained models, at T = 30, 75 and 150, torque-only and conditioned on
//! kinematics (context channels).

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use sentinel_model::data::Windows;
use sentinel_model::export::{from_weights, to_weights};
use sentinel_model::inference::{reconstruct, Sampling};
use sentinel_model::pipeline::{fit, FitOptions};
use sentinel_model::training::no_progress;
use sentinel_protocol::bundle::{Architecture, Manifest, Weights};
use sentinel_protocol::ids::{FleetId, RobotId};
use sentinel_protocol::test_util;
use sentinel_protocol::{InputChannels, InputSet, Rate};
use sentinel_scorer::{Generator, Scorer};
use sentinel_sim::dataset::{generate, DatasetSpec};
use sentinel_sim::{RobotProfile, RobotSim, SimOptions};

const CHANNELS: usize = 12;
const TOLERANCE: f32 = 1e-4;

fn random_windows(t: usize, n: usize, context: usize, rng: &mut StdRng) -> Windows {
    let mut values =
        |k: usize| -> Vec<f32> { (0..k).map(|_| rng.gen_range(-2.5f32..2.5)).collect() };
    Windows {
        data: values(n * t * CHANNELS),
        context: values(n * t * context),
        ..Windows::empty(t, CHANNELS, context)
    }
}

/// Largest |burn - scorer| over all windows, relative to the largest |burn| value.
fn relative_gap(manifest: &Manifest, weights: &Weights, windows: &Windows) -> f32 {
    let t = windows.length;
    let (n, c) = (manifest.channels.len(), manifest.context_channels.len());
    let device = sentinel_model::cpu_device();
    let burn = from_weights(weights, &manifest.architecture, n, c, t, &device).unwrap();
    let expected = reconstruct(&burn, windows, &device, Sampling::Deterministic);
    let generator = Generator::from_weights(&manifest.architecture, n, c, t, weights).unwrap();
    let mut scorer = Scorer::new(generator, &manifest.normalization, &manifest.calibration, 1);
    let (mut gap, mut scale) = (0f32, 0f32);
    for i in 0..windows.len() {
        let got = scorer
            .reconstruct_normalized(&windows.interleaved(i))
            .unwrap();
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
    for inputs in [InputSet::Torques, InputSet::TorquesKinematics] {
        let inputs = inputs.channels();
        for t in [30u32, 75, 150] {
            let manifest = test_util::with_inputs(
                test_util::manifest(RobotId::new("arm-01").unwrap(), 1, t),
                &inputs,
            );
            let weights = test_util::random_weights(&manifest, &mut rng);
            let windows = random_windows(t as usize, 6, inputs.n_context(), &mut rng);
            let gap = relative_gap(&manifest, &weights, &windows);
            assert!(
                gap <= TOLERANCE,
                "T = {t}, {} context: relative gap {gap:e}",
                inputs.n_context()
            );
        }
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
    let runs: [(Rate, InputChannels); 4] = [
        (Rate::Hz10, InputSet::Torques.channels()),
        (Rate::Hz25, InputSet::Torques.channels()),
        (Rate::Hz100, InputSet::Torques.channels()),
        (Rate::Hz25, InputSet::TorquesKinematics.channels()),
    ];
    for (rate, inputs) in runs {
        let divider = rate.divider() as usize;
        let normal: Vec<sentinel_dataset::Frames> = data
            .iter()
            .map(|s| {
                let thinned: Vec<_> = s.sample.frames.iter().step_by(divider).cloned().collect();
                sentinel_dataset::voraus::select(&thinned, &inputs)
            })
            .collect();
        let options = FitOptions::paper(rate)
            .with_inputs(inputs.clone())
            .map_training(|t| t.with_epochs(1).with_batch_samples(2));
        let slices: Vec<&sentinel_dataset::Frames> = normal.iter().collect();
        let model = fit(
            &slices,
            &options,
            &sentinel_model::cpu_device(),
            &no_progress,
        )
        .unwrap();
        let manifest = model.manifest(FleetId::new("demo").unwrap(), id.clone(), 1, 0);
        let windows = model.windows_of(&normal[0]).unwrap();
        let gap = relative_gap(&manifest, &to_weights(&model.generator), &windows);
        assert!(
            gap <= TOLERANCE,
            "{rate} Hz, {} context: relative gap {gap:e}",
            inputs.n_context()
        );
        assert_eq!(
            manifest.architecture,
            Architecture::sparse_maf_aae(CHANNELS)
        );
    }
}
