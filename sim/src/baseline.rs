//! The simple baseline the model must beat: a per-time-step z-score against the training
//! normals (frames aligned by index from the start of the cycle); a sample's score is the
//! largest |z| over its frames and channels. And AUROC, to judge any scorer.

use sentinel_protocol::N_CHANNELS;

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

/// Area under the ROC curve of `anomalous` scores against `normal` ones (Mann-Whitney U; ties
/// count half). 1 = perfect separation, 0.5 = chance.
pub fn auroc(normal: &[f64], anomalous: &[f64]) -> f64 {
    if normal.is_empty() || anomalous.is_empty() {
        return f64::NAN;
    }
    let mut wins = 0.0;
    for a in anomalous {
        for n in normal {
            wins += if a > n {
                1.0
            } else if a == n {
                0.5
            } else {
                0.0
            };
        }
    }
    wins / (normal.len() * anomalous.len()) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auroc_of_known_cases() {
        assert_eq!(auroc(&[0.0, 1.0], &[2.0, 3.0]), 1.0);
        assert_eq!(auroc(&[2.0, 3.0], &[0.0, 1.0]), 0.0);
        assert_eq!(auroc(&[1.0], &[1.0]), 0.5);
        assert!((auroc(&[0.0, 2.0], &[1.0, 3.0]) - 0.75).abs() < 1e-12);
    }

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

/// The baseline's per-category AUROC on a dataset: fit on its training split, score the test
/// samples, compare each anomaly category with the test normals.
#[derive(Debug, Clone, PartialEq)]
pub struct BaselineReport {
    /// AUROC per anomaly category, in code order (NaN where a category has no samples).
    pub per_category: Vec<(crate::anomaly::Category, f64)>,
}

impl BaselineReport {
    /// Mean over the categories that have samples.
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

/// Runs the z-score baseline over a dataset made by [`crate::dataset::generate`].
pub fn evaluate(data: &[crate::dataset::LabeledSample]) -> BaselineReport {
    use crate::anomaly::Category;
    let torques = |s: &crate::dataset::LabeledSample| -> Vec<[f32; N_CHANNELS]> {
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
    BaselineReport {
        per_category: Category::ANOMALIES
            .iter()
            .map(|c| (*c, auroc(&normal, &scores(*c))))
            .collect(),
    }
}
