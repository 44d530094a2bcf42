//! The simple baseline the model must beat: a per-time-step z-score against the training
//! normals (frames aligned by index from the start of the cycle); a sample's score is the
//! largest |z| over its frames and channels.

use sentinel_protocol::N_CHANNELS;

use crate::labels::Category;
use crate::ranking::auroc;
use crate::voraus::VorausSample;

/// Smallest standard deviation used, N m: keeps near-constant channels from exploding.
const STD_FLOOR: f64 = 0.05;

/// Per-time-step mean and standard deviation of every channel.
#[derive(Debug, Clone, PartialEq)]
pub struct ZScoreBaseline {
    mean: Vec<[f64; N_CHANNELS]>,
    std: Vec<[f64; N_CHANNELS]>,
}

impl ZScoreBaseline {
    /// Fits on training samples, each a list of frames of 12 channels. Time steps beyond a
    /// sample's end use the samples that are that long.
    pub fn fit<'a>(samples: impl IntoIterator<Item = &'a [[f32; N_CHANNELS]]>) -> ZScoreBaseline {
        let mut sum: Vec<[f64; N_CHANNELS]> = Vec::new();
        let mut sq: Vec<[f64; N_CHANNELS]> = Vec::new();
        let mut count: Vec<f64> = Vec::new();
        for frames in samples {
            if frames.len() > sum.len() {
                sum.resize(frames.len(), [0.0; N_CHANNELS]);
                sq.resize(frames.len(), [0.0; N_CHANNELS]);
                count.resize(frames.len(), 0.0);
            }
            for (t, f) in frames.iter().enumerate() {
                for c in 0..N_CHANNELS {
                    sum[t][c] += f[c] as f64;
                    sq[t][c] += (f[c] as f64).powi(2);
                }
                count[t] += 1.0;
            }
        }
        let mean: Vec<_> = sum
            .iter()
            .zip(&count)
            .map(|(s, n)| std::array::from_fn(|c| s[c] / n))
            .collect();
        let std = sq
            .iter()
            .zip(&count)
            .zip(&mean)
            .map(
                |((q, n), m): ((&[f64; N_CHANNELS], &f64), &[f64; N_CHANNELS])| {
                    std::array::from_fn(|c| {
                        ((q[c] / n - m[c] * m[c]).max(0.0)).sqrt().max(STD_FLOOR)
                    })
                },
            )
            .collect();
        ZScoreBaseline { mean, std }
    }

    /// The sample score: max |z| over frames and channels (frames past the longest training
    /// sample are compared with its last step).
    pub fn score(&self, frames: &[[f32; N_CHANNELS]]) -> f64 {
        let last = self.mean.len().saturating_sub(1);
        frames
            .iter()
            .enumerate()
            .flat_map(|(t, f)| {
                let t = t.min(last);
                (0..N_CHANNELS)
                    .map(move |c| ((f[c] as f64 - self.mean[t][c]) / self.std[t][c]).abs())
            })
            .fold(0.0, f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_off_by_many_sigmas_scores_high() {
        let normal: Vec<Vec<[f32; N_CHANNELS]>> = (0..20)
            .map(|i| vec![[(i % 3) as f32 * 0.1; N_CHANNELS]; 10])
            .collect();
        let b = ZScoreBaseline::fit(normal.iter().map(|s| s.as_slice()));
        let mut odd = normal[0].clone();
        odd[4][7] += 5.0;
        assert!(b.score(&odd) > 10.0 * b.score(&normal[1]));
    }
}

/// The baseline's per-category AUROC on a data set: fit on its training split, score the test
/// samples, compare each anomaly category with the test normals.
#[derive(Debug, Clone, PartialEq)]
pub struct BaselineReport {
    /// AUROC per anomaly category, in code order (NaN where a category has no samples).
    pub per_category: Vec<(Category, f64)>,
}

impl BaselineReport {
    /// Mean over the categories that have samples (NaN when none has).
    pub fn mean(&self) -> f64 {
        let valid: Vec<f64> = self
            .per_category
            .iter()
            .map(|(_, a)| *a)
            .filter(|a| a.is_finite())
            .collect();
        valid.iter().sum::<f64>() / valid.len() as f64
    }
}

/// Runs the z-score baseline over a data set in voraus-AD's split (setting 72 trains).
pub fn evaluate(samples: &[VorausSample]) -> BaselineReport {
    let baseline = ZScoreBaseline::fit(
        samples
            .iter()
            .filter(|s| s.is_train() && !s.anomaly)
            .map(|s| s.torques.as_slice()),
    );
    let scores = |keep: &dyn Fn(&VorausSample) -> bool| -> Vec<f64> {
        samples
            .iter()
            .filter(|s| !s.is_train() && keep(s))
            .map(|s| baseline.score(&s.torques))
            .collect()
    };
    let normal = scores(&|s| !s.anomaly);
    BaselineReport {
        per_category: Category::ANOMALIES
            .iter()
            .map(|c| {
                let code = *c as i64;
                (
                    *c,
                    auroc(&normal, &scores(&|s| s.anomaly && s.category == code)),
                )
            })
            .collect(),
    }
}
