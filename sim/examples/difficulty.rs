//! Measures what the simulator issue asks to report: generation speed (robot-seconds of 100 Hz
//! data per CPU-second) and the per-category AUROC of the z-score baseline.
//!
//! `cargo run --release -p sentinel-sim --example difficulty -- [train] [test_normal] [per_category] [seed]`

use std::time::Instant;

use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_protocol::{RobotId, N_CHANNELS};
use sentinel_sim::baseline::{auroc, ZScoreBaseline};
use sentinel_sim::dataset::{generate, DatasetSpec};
use sentinel_sim::{Category, RobotProfile, RobotSim, SimOptions};

fn main() {
    let arg = |i: usize, default: u64| {
        std::env::args()
            .nth(i)
            .and_then(|a| a.parse().ok())
            .unwrap_or(default)
    };
    let spec = DatasetSpec {
        train: arg(1, 300) as usize,
        test_normal: arg(2, 120) as usize,
        test_per_category: arg(3, 15) as usize,
        seed: arg(4, 7),
    };
    let profile = RobotProfile::sample(
        RobotId::new("arm-01").expect("valid id"),
        &mut StdRng::seed_from_u64(spec.seed),
    );
    let mut sim = RobotSim::new(profile, spec.seed, SimOptions::default());
    let started = Instant::now();
    let data = generate(&mut sim, &spec);
    let cpu_s = started.elapsed().as_secs_f64();
    let robot_s: f64 = data
        .iter()
        .map(|s| s.sample.frames.len() as f64 / 100.0)
        .sum();
    println!(
        "generated {} samples, {robot_s:.0} robot-seconds in {cpu_s:.2} s: {:.0} robot-s per CPU-s (single thread)",
        data.len(),
        robot_s / cpu_s
    );

    // The arm rests at home before each cycle: compare with the voraus-AD excerpt's first second
    // (axis 2 about +29 N m, axis 3 about -32.6 N m, axis 4 about -4.6 N m on sensor A).
    let rest: Vec<[f32; N_CHANNELS]> = data
        .iter()
        .filter(|s| s.is_train())
        .map(|s| s.sample.frames[0].torques())
        .collect();
    let mean = |c: usize| rest.iter().map(|f| f[c] as f64).sum::<f64>() / rest.len() as f64;
    let sd = |c: usize| {
        (rest
            .iter()
            .map(|f| (f[c] as f64 - mean(c)).powi(2))
            .sum::<f64>()
            / rest.len() as f64)
            .sqrt()
    };
    for j in 0..6 {
        println!(
            "rest axis {}: A {:7.2} (sd {:.2})  B {:7.2} (sd {:.2}) N m",
            j + 1,
            mean(2 * j),
            sd(2 * j),
            mean(2 * j + 1),
            sd(2 * j + 1)
        );
    }

    let torques = |s: &sentinel_sim::dataset::LabeledSample| -> Vec<[f32; N_CHANNELS]> {
        s.sample.frames.iter().map(|f| f.torques()).collect()
    };
    let train: Vec<_> = data.iter().filter(|s| s.is_train()).map(torques).collect();
    let baseline = ZScoreBaseline::fit(train.iter().map(|s| s.as_slice()));
    let score = |c: Category| -> Vec<f64> {
        data.iter()
            .filter(|s| !s.is_train() && s.sample.category == c)
            .map(|s| baseline.score(&torques(s)))
            .collect()
    };
    let normal = score(Category::Normal);
    let mut sum = 0.0;
    for c in Category::ANOMALIES {
        let a = auroc(&normal, &score(c));
        sum += a;
        println!("{:>24} {:6.1} %", c.name(), 100.0 * a);
    }
    println!("{:>24} {:6.1} %", "mean", 100.0 * sum / 12.0);
}
