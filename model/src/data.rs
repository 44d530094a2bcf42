//! Samples -> normalized windows -> batch tensors.
//!
//! Windowing (docs/model-spec.md, "Data"): windows of `length` frames start at
//! `0, stride, 2·stride, …` while they fit in the sample. Where the last such window ends
//! before the sample does, one more window aligned to the sample's end is added, so the tail
//! of a cycle (where a dropped can or a late collision shows) is always scored; the original
//! pads a short last window with its own first frames instead. A sample shorter than one window
//! is repeated cyclically to one window's length.

use burn::prelude::*;
use burn::tensor::TensorData;
use sentinel_protocol::channels::N_CHANNELS;
use sentinel_protocol::Rate;
use serde::{Deserialize, Serialize};

/// One frame: the 12 torques in protocol channel order.
pub type Frame = [f32; N_CHANNELS];

/// Window length and stride, in frames at the model's rate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Windowing {
    /// `T_W`.
    pub length: usize,
    /// `T_S`.
    pub stride: usize,
}

impl Windowing {
    /// The paper's windows for a rate ([`Rate::paper_window`]).
    pub fn for_rate(rate: Rate) -> Windowing {
        let spec = rate.paper_window();
        Windowing {
            length: spec.length as usize,
            stride: spec.stride as usize,
        }
    }

    /// Start frames of the windows of a sample of `len` frames (see the module docs).
    pub fn starts(&self, len: usize) -> Vec<usize> {
        if len <= self.length {
            return vec![0];
        }
        let mut starts: Vec<usize> = (0..=len - self.length).step_by(self.stride).collect();
        let last_end = starts.last().map_or(0, |s| s + self.length);
        if last_end < len {
            starts.push(len - self.length);
        }
        starts
    }
}

/// Per-channel standardization fitted on training frames (like scikit-learn's StandardScaler:
/// population standard deviation; a constant channel keeps std 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    /// Per-channel mean.
    pub mean: Vec<f32>,
    /// Per-channel standard deviation.
    pub std: Vec<f32>,
}

impl Normalizer {
    /// Fits on every frame of `samples`.
    pub fn fit<'a>(samples: impl IntoIterator<Item = &'a [Frame]>) -> Normalizer {
        let mut n = 0f64;
        let mut sum = [0f64; N_CHANNELS];
        let mut sq = [0f64; N_CHANNELS];
        for sample in samples {
            for frame in sample {
                n += 1.0;
                for (c, v) in frame.iter().enumerate() {
                    sum[c] += f64::from(*v);
                    sq[c] += f64::from(*v) * f64::from(*v);
                }
            }
        }
        let n = n.max(1.0);
        let mean: Vec<f32> = sum.iter().map(|s| (s / n) as f32).collect();
        let std = (0..N_CHANNELS)
            .map(|c| {
                let var = (sq[c] / n - (sum[c] / n).powi(2)).max(0.0);
                let std = var.sqrt() as f32;
                if std > 1e-6 {
                    std
                } else {
                    1.0
                }
            })
            .collect();
        Normalizer { mean, std }
    }

    /// Normalizes one frame into `out`.
    pub fn apply(&self, frame: &Frame, out: &mut [f32]) {
        for c in 0..N_CHANNELS {
            out[c] = (frame[c] - self.mean[c]) / self.std[c];
        }
    }
}

/// Normalized windows, `[windows, T, N]` row-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Windows {
    /// `windows · T · N` values.
    pub data: Vec<f32>,
    /// T.
    pub length: usize,
}

impl Windows {
    /// No windows of length `length`.
    pub fn empty(length: usize) -> Self {
        Self {
            data: Vec::new(),
            length,
        }
    }

    /// Cuts, normalizes and appends the windows of one sample; returns how many were added.
    pub fn push_sample(
        &mut self,
        frames: &[Frame],
        windowing: Windowing,
        normalizer: &Normalizer,
    ) -> usize {
        if frames.is_empty() {
            return 0;
        }
        let starts = windowing.starts(frames.len());
        let mut row = [0f32; N_CHANNELS];
        for start in &starts {
            for k in 0..windowing.length {
                // Cyclic index: only a sample shorter than a window wraps.
                normalizer.apply(&frames[(start + k) % frames.len()], &mut row);
                self.data.extend_from_slice(&row);
            }
        }
        starts.len()
    }

    /// Appends already-normalized windows.
    pub fn extend(&mut self, other: &Windows) {
        debug_assert_eq!(self.length, other.length);
        self.data.extend_from_slice(&other.data);
    }

    /// Number of windows.
    pub fn len(&self) -> usize {
        self.data.len() / (self.length * N_CHANNELS).max(1)
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Window `i`, `T · N` values.
    pub fn window(&self, i: usize) -> &[f32] {
        let w = self.length * N_CHANNELS;
        &self.data[i * w..(i + 1) * w]
    }

    /// Windows `range` as one `[n, T, N]` tensor on `device`.
    pub fn tensor(&self, range: std::ops::Range<usize>, device: &Device) -> Tensor<3> {
        let w = self.length * N_CHANNELS;
        let values = self.data[range.start * w..range.end * w].to_vec();
        Tensor::from_data(
            TensorData::new(values, [range.len(), self.length, N_CHANNELS]),
            device,
        )
    }
}

/// The windows of several samples, remembering which sample each came from.
#[derive(Debug, Clone)]
pub struct SampleWindows {
    /// All windows, sample after sample.
    pub windows: Windows,
    /// `offsets[i]..offsets[i + 1]` are sample `i`'s windows.
    pub offsets: Vec<usize>,
}

impl SampleWindows {
    /// Windows every sample in `samples`.
    pub fn new<'a>(
        samples: impl IntoIterator<Item = &'a [Frame]>,
        windowing: Windowing,
        normalizer: &Normalizer,
    ) -> Self {
        let mut windows = Windows::empty(windowing.length);
        let mut offsets = vec![0];
        for frames in samples {
            let added = windows.push_sample(frames, windowing, normalizer);
            offsets.push(offsets.last().copied().unwrap_or(0) + added);
        }
        Self { windows, offsets }
    }

    /// Number of samples.
    pub fn samples(&self) -> usize {
        self.offsets.len() - 1
    }

    /// Window index range of sample `i`.
    pub fn range(&self, i: usize) -> std::ops::Range<usize> {
        self.offsets[i]..self.offsets[i + 1]
    }

    /// The window range of every sample, in order.
    pub fn sample_ranges(&self) -> Vec<std::ops::Range<usize>> {
        (0..self.samples()).map(|i| self.range(i)).collect()
    }

    /// The windows of the samples at `indices`, concatenated: one training batch.
    pub fn gather(&self, indices: &[usize]) -> Windows {
        let w = self.windows.length * N_CHANNELS;
        let mut out = Windows::empty(self.windows.length);
        for &i in indices {
            let r = self.range(i);
            out.data
                .extend_from_slice(&self.windows.data[r.start * w..r.end * w]);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_cover_the_whole_sample() {
        let w = Windowing {
            length: 150,
            stride: 50,
        };
        assert_eq!(w.starts(150), vec![0]);
        assert_eq!(w.starts(300), vec![0, 50, 100, 150]);
        // 320 frames: 0..=150 by 50, then one window ending at frame 320.
        assert_eq!(w.starts(320), vec![0, 50, 100, 150, 170]);
        assert_eq!(w.starts(20), vec![0]);
    }

    #[test]
    fn a_short_sample_repeats_to_one_window() {
        let frames: Vec<Frame> = (0..4).map(|i| [i as f32; N_CHANNELS]).collect();
        let norm = Normalizer {
            mean: vec![0.0; N_CHANNELS],
            std: vec![1.0; N_CHANNELS],
        };
        let mut w = Windows::empty(10);
        assert_eq!(
            w.push_sample(
                &frames,
                Windowing {
                    length: 10,
                    stride: 5
                },
                &norm
            ),
            1
        );
        let firsts: Vec<f32> = (0..10).map(|k| w.window(0)[k * N_CHANNELS]).collect();
        assert_eq!(firsts, vec![0., 1., 2., 3., 0., 1., 2., 3., 0., 1.]);
    }

    #[test]
    fn normalizer_standardizes_and_guards_constant_channels() {
        let mut a = [[0f32; N_CHANNELS]; 2];
        a[0][0] = 1.0;
        a[1][0] = 3.0;
        let n = Normalizer::fit([a.as_slice()]);
        assert_eq!(n.mean[0], 2.0);
        assert_eq!(n.std[0], 1.0);
        assert_eq!(n.std[1], 1.0, "a constant channel keeps std 1");
        let mut out = [0f32; N_CHANNELS];
        n.apply(&a[1], &mut out);
        assert_eq!(out[0], 1.0);
    }
}
