//! Training smoke test on whichever backend the build enables: `cargo run --release -p
//! sentinel-model --example train` (CPU, flex) or with `--features wgpu` (first wgpu adapter: a
//! GPU, or Mesa's software Vulkan). Trains the default conditioned model (torques with joint
//! positions and velocities as context) on a small simulated set and checks the loss fell.

use std::time::Instant;

use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_model::data::{Normalizer, SampleWindows, Windowing};
use sentinel_model::model::ModelConfig;
use sentinel_model::training::{no_progress, train, TrainingConfig};
use sentinel_protocol::ids::RobotId;
use sentinel_sim::dataset::{generate, DatasetSpec};
use sentinel_sim::{RobotProfile, RobotSim, SimOptions};

#[cfg(feature = "wgpu")]
fn device() -> (burn::prelude::Device, &'static str) {
    (sentinel_model::gpu_device(), "wgpu")
}

#[cfg(not(feature = "wgpu"))]
fn device() -> (burn::prelude::Device, &'static str) {
    (sentinel_model::cpu_device(), "flex")
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (device, name) = device();
    let windowing = Windowing::for_rate(sentinel_protocol::Rate::Hz100);
    let profile = RobotProfile::sample(RobotId::new("arm-gpu")?, &mut StdRng::seed_from_u64(1));
    let mut sim = RobotSim::new(profile, 1, SimOptions::default());
    let data = generate(
        &mut sim,
        &DatasetSpec {
            train: 16,
            test_normal: 0,
            test_per_category: 0,
            seed: 1,
        },
    );
    let inputs = sentinel_protocol::InputSet::TorquesKinematics.channels();
    let frames: Vec<sentinel_dataset::Frames> = data
        .iter()
        .map(|s| sentinel_dataset::voraus::select(&s.sample.frames, &inputs))
        .collect();
    let normalizer = Normalizer::fit(&frames);
    let shape = (inputs.n_reconstructed(), inputs.n_context());
    let windows = SampleWindows::new(&frames, windowing, &normalizer, shape);
    let model = ModelConfig::new()
        .with_window(windowing.length)
        .with_context(inputs.n_context());
    let config = TrainingConfig::paper_100hz(model).with_epochs(3);
    let started = Instant::now();
    let outcome = train(&config, &device, &windows, &no_progress);
    let seconds = started.elapsed().as_secs_f64();
    let (first, last) = (&outcome.history[0], &outcome.history[config.epochs - 1]);
    println!(
        "backend {name}: {} windows x {} epochs in {seconds:.1} s ({:.0} windows/s); reconstruction {:.1} -> {:.1}",
        windows.windows.len(),
        config.epochs,
        (windows.windows.len() * config.epochs) as f64 / seconds,
        first.reconstruction,
        last.reconstruction
    );
    if !(last.reconstruction.is_finite() && last.reconstruction < first.reconstruction) {
        return Err(format!("{name}: the loss did not fall").into());
    }
    Ok(())
}
