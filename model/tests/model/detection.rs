//! Training on simulated normals: the losses fall, the trained model detects the simulator's
//! anomalies far better than the same network untrained, torque-only (the paper) and
//! conditioned on kinematics (the default), and the bundle round trip keeps every score. Runs
//! at 10 Hz (T = 30) on a small set so the suite stays short.

use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_dataset::Frames;
use sentinel_dataset::{voraus, Rate, VorausSample};
use sentinel_model::cpu_device;
use sentinel_model::evaluation::{evaluate, EvalReport};
use sentinel_model::inference::Sampling;
use sentinel_model::pipeline::{fit, FitOptions, TrainedModel};
use sentinel_model::training::no_progress;
use sentinel_protocol::bundle::{ModelBundle, VerifyPolicy};
use sentinel_protocol::ids::{FleetId, RobotId};
use sentinel_protocol::signing::{TrainerKey, TrustedKeys};
use sentinel_protocol::{InputChannels, InputSet};
use sentinel_sim::dataset::{generate, DatasetSpec};
use sentinel_sim::{RobotProfile, RobotSim, SimOptions};

const RATE: Rate = Rate::Hz10;
const EPOCHS: usize = 12;

fn dataset(inputs: &InputChannels) -> Vec<VorausSample> {
    let id = RobotId::new("arm-test").unwrap();
    let profile = RobotProfile::sample(id, &mut StdRng::seed_from_u64(11));
    let mut sim = RobotSim::new(profile, 11, SimOptions::default());
    let data = generate(
        &mut sim,
        &DatasetSpec {
            train: 32,
            test_normal: 16,
            test_per_category: 3,
            seed: 11,
        },
    );
    // Through a real parquet file, as a user's data arrives.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sim.parquet");
    sentinel_sim::voraus::write(&path, &data).unwrap();
    voraus::read_inputs(&path, RATE, inputs).unwrap()
}

fn options(epochs: usize, inputs: &InputChannels) -> FitOptions {
    // Two samples per step: enough optimizer steps on a small set to train in seconds. A
    // conditioned model trains as the default does: from the context alone.
    FitOptions::paper(RATE)
        .with_inputs(inputs.clone())
        .map_training(|t| {
            t.with_epochs(epochs)
                .with_batch_samples(2)
                .with_torque_masking(FitOptions::RECOMMENDED_TORQUE_MASKING)
        })
}

fn run(
    samples: &[VorausSample],
    inputs: &InputChannels,
    epochs: usize,
) -> (TrainedModel, EvalReport) {
    let device = cpu_device();
    let normal: Vec<&Frames> = samples
        .iter()
        .filter(|s| s.is_train() && !s.anomaly)
        .map(|s| &s.frames)
        .collect();
    let model = fit(&normal, &options(epochs, inputs), &device, &no_progress).unwrap();
    let test: Vec<&VorausSample> = samples.iter().filter(|s| !s.is_train()).collect();
    let report = evaluate(&model, &test, &device, Sampling::Deterministic).unwrap();
    (model, report)
}

#[test]
fn a_conditioned_model_learns_and_separates_anomalies_far_better_than_untrained() {
    let inputs = FitOptions::RECOMMENDED_INPUTS.channels();
    let samples = dataset(&inputs);
    let (_, before) = run(&samples, &inputs, 0);
    let (trained, after) = run(&samples, &inputs, EPOCHS);
    eprintln!("untrained\n{}\ntrained\n{}", before.table(), after.table());
    assert_eq!(trained.generator.context_channels(), inputs.n_context());
    let h = &trained.history;
    assert!(
        h[EPOCHS - 1].reconstruction < 0.5 * h[0].reconstruction,
        "reconstruction loss must fall: {h:?}"
    );
    // Untrained it is at chance (0.54 on this set); trained for 12 epochs from the context
    // alone it reaches 0.72. The bound, 12 points over untrained, leaves 6 points of room for float differences between
    // machines (the run is seeded, so it does not vary run to run on one machine).
    assert!(
        after.mean_auroc >= before.mean_auroc + 0.12,
        "trained mean AUROC {:.3} vs untrained {:.3}",
        after.mean_auroc,
        before.mean_auroc
    );
}

#[test]
fn training_lowers_the_loss_and_lifts_detection_far_above_an_untrained_model() {
    let inputs = InputSet::Torques.channels();
    let samples = dataset(&inputs);
    let (untrained, before) = run(&samples, &inputs, 0);
    assert!(untrained.history.is_empty());
    let (trained, after) = run(&samples, &inputs, EPOCHS);
    eprintln!("untrained\n{}\ntrained\n{}", before.table(), after.table());

    let h = &trained.history;
    assert_eq!(h.len(), EPOCHS);
    assert!(
        h[EPOCHS - 1].reconstruction < 0.5 * h[0].reconstruction,
        "reconstruction loss must fall: {h:?}"
    );
    assert!(h
        .iter()
        .all(|e| e.loss_g.is_finite() && e.loss_d.is_finite()));
    // Untrained, the score is the input's own L1 size: chance level (0.53 on this set). Trained for
    // 12 epochs it reaches 0.69 here; the bound, 10 points over untrained, leaves 5 points of room
    // for float differences between machines (the run is seeded, so it does not vary run to run).
    assert!(
        after.mean_auroc >= before.mean_auroc + 0.10,
        "trained mean AUROC {:.3} vs untrained {:.3}",
        after.mean_auroc,
        before.mean_auroc
    );

    // Bundle round trip: sign, verify, load; every window score is unchanged.
    let key = TrainerKey::from_seed([9; 32]);
    let robot = RobotId::new("arm-test").unwrap();
    let signed = trained
        .to_bundle(FleetId::new("demo").unwrap(), robot.clone(), 1, 0)
        .unwrap()
        .sign(&key);
    let bytes = signed.to_bytes();
    let verified = ModelBundle::from_bytes(&bytes)
        .unwrap()
        .verify(
            &TrustedKeys::new([key.public_key()]),
            &VerifyPolicy {
                robot: Some(robot),
                ..Default::default()
            },
        )
        .unwrap();
    let device = cpu_device();
    let loaded = TrainedModel::from_bundle(&verified, &device).unwrap();
    let test: Vec<&VorausSample> = samples.iter().filter(|s| !s.is_train()).collect();
    let again = evaluate(&loaded, &test, &device, Sampling::Deterministic).unwrap();
    for (a, b) in after.samples.iter().zip(&again.samples) {
        assert_eq!(a.score, b.score, "sample {}", a.id);
    }
}
