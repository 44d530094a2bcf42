//! Datasets in voraus-AD's shape: training normals, test normals and test anomalies of every
//! category, with severities drawn so that some anomalies are subtle.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::anomaly::{Anomaly, Category};
use crate::robot::{RobotSim, Sample};
use crate::trajectory::Action;

pub use sentinel_dataset::voraus::{ANOMALY_SETTING, TEST_NORMAL_SETTING, TRAIN_SETTING};
use sentinel_dataset::{voraus, VorausSample};
use sentinel_protocol::InputChannels;

/// How many samples of each kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DatasetSpec {
    /// Normal training cycles.
    pub train: usize,
    /// Normal test cycles.
    pub test_normal: usize,
    /// Anomalous test cycles per category.
    pub test_per_category: usize,
    /// Seed of anomaly draws (the robot's own seed drives plans and noise).
    pub seed: u64,
}

/// A sample with its voraus-AD meta data.
#[derive(Debug, Clone, PartialEq)]
pub struct LabeledSample {
    /// voraus-AD `sample` id (unique within a dataset).
    pub id: i64,
    /// voraus-AD `setting`.
    pub setting: i64,
    /// Severity of the anomaly (0 for normals).
    pub severity: f64,
    /// The simulated cycle.
    pub sample: Sample,
}

impl DatasetSpec {
    /// Total number of samples.
    pub fn len(&self) -> usize {
        self.train + self.test_normal + Category::ANOMALIES.len() * self.test_per_category
    }

    /// Whether the dataset is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl LabeledSample {
    /// Whether it belongs to the training split.
    pub fn is_train(&self) -> bool {
        self.setting == TRAIN_SETTING
    }

    /// The sample as a voraus-AD reader would load `inputs` of it at 100 Hz.
    pub fn to_voraus(&self, inputs: &InputChannels) -> VorausSample {
        VorausSample {
            id: self.id,
            category: self.sample.category as i64,
            anomaly: self.sample.category != Category::Normal,
            setting: self.setting,
            time: self.sample.frames.iter().map(|f| f.t_s).collect(),
            action: self.sample.frames.iter().map(|f| f.action as u8).collect(),
            frames: voraus::select(&self.sample.frames, inputs),
        }
    }
}

/// A whole simulated set as voraus-AD samples of `inputs` ([`LabeledSample::to_voraus`]).
pub fn to_voraus(samples: &[LabeledSample], inputs: &InputChannels) -> Vec<VorausSample> {
    samples.iter().map(|s| s.to_voraus(inputs)).collect()
}

/// Runs `sim` through a dataset: training normals first (in time order, so wear grows through
/// them), then test normals and anomalies interleaved in a seeded random order.
pub fn generate(sim: &mut RobotSim, spec: &DatasetSpec) -> Vec<LabeledSample> {
    generate_with_progress(sim, spec, |_| {})
}

/// [`generate`], calling `progress(done)` after each sample (for progress bars).
pub fn generate_with_progress(
    sim: &mut RobotSim,
    spec: &DatasetSpec,
    mut progress: impl FnMut(usize),
) -> Vec<LabeledSample> {
    let mut rng = StdRng::seed_from_u64(spec.seed);
    let mut out = Vec::with_capacity(spec.train + spec.test_normal + 12 * spec.test_per_category);
    for _ in 0..spec.train {
        let id = out.len() as i64;
        out.push(LabeledSample {
            id,
            setting: TRAIN_SETTING,
            severity: 0.0,
            sample: sim.run_cycle(None),
        });
        progress(out.len());
    }
    let mut test: Vec<Category> = std::iter::repeat_n(Category::Normal, spec.test_normal)
        .chain(
            Category::ANOMALIES
                .iter()
                .flat_map(|c| std::iter::repeat_n(*c, spec.test_per_category)),
        )
        .collect();
    // Fisher-Yates with our seeded rng, so the order is part of the seed.
    for i in (1..test.len()).rev() {
        test.swap(i, rng.gen_range(0..=i));
    }
    for category in test {
        let plan = sim.next_plan();
        let carry = plan
            .window_of(Action::Carry)
            .expect("every plan has a carry segment");
        let severity = if category == Category::Normal {
            0.0
        } else {
            rng.gen_range(0.05..=1.0)
        };
        let anomaly = Anomaly::draw(category, severity, carry, &mut rng);
        let id = out.len() as i64;
        out.push(LabeledSample {
            id,
            setting: if anomaly.is_some() {
                ANOMALY_SETTING
            } else {
                TEST_NORMAL_SETTING
            },
            severity,
            sample: sim.run_plan(&plan, anomaly),
        });
        progress(out.len());
    }
    out
}
