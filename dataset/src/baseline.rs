//! The simple baseline the model must beat: a per-time-step z-score against the training
//! normals (frames aligned by index from the start of the cycle); a sample's score is the
//! largest |z| over its frames and channels.

use crate::frames::Frames;
use crate::labels::Category;
use crate::ranking::auroc;
use crate::voraus::VorausSample;

/// Smallest standard deviation used, N m: keeps near-constant channels from exploding.
const STD_FLOOR: f64 = 0.05;

/// Per-time-step mean and standard deviation of every channel.
#[derive(Debug, Clone, PartialEq)]
pub struct ZScoreBaseline {
    /// Channels per frame.
    channels: usize,
    /// `[step][channel]`, flattened.
    mean: Vec<f64>,
    std: Vec<f64>,
}

impl ZScoreBaseline {
    /// Fits on the reconstructed channels of training samples (their context is ignored: the
    /// baseline scores what the model scores). Time steps beyond a sample's end use the samples
    /// that are that long.
    pub fn fit<'a>(samples: impl IntoIterator<Item = &'a Frames>) -> ZScoreBaseline {
        let mut channels = 0;
        let mut sum: Vec<f64> = Vec::new();
        let mut sq: Vec<f64> = Vec::new();
        let mut count: Vec<f64> = Vec::new();
        for frames in samples {
            channels = frames.n_reconstructed();
            if frames.len() * channels > sum.len() {
                sum.resize(frames.len() * channels, 0.0);
                sq.resize(frames.len() * channels, 0.0);
                count.resize(frames.len(), 0.0);
            }
            for t in 0..frames.len() {
                for (c, v) in frames.reconstructed(t).iter().enumerate() {
                    sum[t * channels + c] += f64::from(*v);
                    sq[t * channels + c] += f64::from(*v).powi(2);
                }
                count[t] += 1.0;
            }
        }
        let n = |k: usize| count[k / channels.max(1)];
        let mean: Vec<f64> = sum.iter().enumerate().map(|(k, s)| s / n(k)).collect();
        let std = sq
            .iter()
            .enumerate()
            .map(|(k, q)| {
                ((q / n(k) - mean[k] * mean[k]).max(0.0))
                    .sqrt()
                    .max(STD_FLOOR)
            })
            .collect();
        ZScoreBaseline {
            channels,
            mean,
            std,
        }
    }

    /// The sample score: max |z| over frames and reconstructed channels (frames past the
    /// longest training sample are compared with its last step).
    pub fn score(&self, frames: &Frames) -> f64 {
        let steps = self.mean.len() / self.channels.max(1);
        let last = steps.saturating_sub(1);
        (0..frames.len())
            .flat_map(|t| {
                let base = t.min(last) * self.channels;
                frames
                    .reconstructed(t)
                    .iter()
                    .enumerate()
                    .map(move |(c, v)| {
                        ((f64::from(*v) - self.mean[base + c]) / self.std[base + c]).abs()
                    })
            })
            .fold(0.0, f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_off_by_many_sigmas_scores_high() {
        let normal: Vec<Frames> = (0..20)
            .map(|i| Frames::from_rows(&[[(i % 3) as f32 * 0.1; 12]; 10]))
            .collect();
        let b = ZScoreBaseline::fit(&normal);
        let mut odd = Frames::new(12, 0);
        for t in 0..10 {
            let mut f = normal[0].frame(t).to_vec();
            if t == 4 {
                f[7] += 5.0;
            }
            odd.push(&f);
        }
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
            .map(|s| &s.frames),
    );
    let scores = |keep: &dyn Fn(&VorausSample) -> bool| -> Vec<f64> {
        samples
            .iter()
            .filter(|s| !s.is_train() && keep(s))
            .map(|s| baseline.score(&s.frames))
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
