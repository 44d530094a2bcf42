//! Training smoke test on whichever backend the build enables: `cargo run --release -p
//! sentinel-model --example train` (CPU, flex) or with `--features wgpu` (first wgpu adapter: a
//! GPU, or Mesa's software Vulkan). Trains a small simulated set and checks the loss fell.

use std::time::Instant;

use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_model::data::{Frame, Normalizer, SampleWindows, Windowing};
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
    let frames: Vec<Vec<Frame>> = data
        .iter()
        .map(|s| s.sample.frames.iter().map(|f| f.torques()).collect())
        .collect();
    let normalizer = Normalizer::fit(frames.iter().map(|f| f.as_slice()));
    let windows = SampleWindows::new(frames.iter().map(|f| f.as_slice()), windowing, &normalizer);
    let config = TrainingConfig::paper_100hz(ModelConfig::new().with_window(windowing.length))
        .with_epochs(3);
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
