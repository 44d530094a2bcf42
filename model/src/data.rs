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
use sentinel_dataset::Frames;
use sentinel_protocol::Rate;
use serde::{Deserialize, Serialize};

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
/// population standard deviation; a constant channel keeps std 1), over every input: the
/// reconstructed channels, then the context channels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    /// Per-channel mean.
    pub mean: Vec<f32>,
    /// Per-channel standard deviation.
    pub std: Vec<f32>,
}

impl Normalizer {
    /// Fits on every frame of `samples` (all of the same width).
    pub fn fit<'a>(samples: impl IntoIterator<Item = &'a Frames>) -> Normalizer {
        let mut n = 0f64;
        let mut sum: Vec<f64> = Vec::new();
        let mut sq: Vec<f64> = Vec::new();
        for sample in samples {
            if sum.is_empty() {
                sum = vec![0.0; sample.width()];
                sq = vec![0.0; sample.width()];
            }
            for frame in sample.iter() {
                n += 1.0;
                for (c, v) in frame.iter().enumerate() {
                    sum[c] += f64::from(*v);
                    sq[c] += f64::from(*v) * f64::from(*v);
                }
            }
        }
        let n = n.max(1.0);
        let mean: Vec<f32> = sum.iter().map(|s| (s / n) as f32).collect();
        let std = sum
            .iter()
            .zip(&sq)
            .map(|(s, q)| {
                let var = (q / n - (s / n).powi(2)).max(0.0);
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

    /// Normalizes one frame (`N + C` values) into `out`.
    pub fn apply(&self, frame: &[f32], out: &mut [f32]) {
        for (c, (o, v)) in out.iter_mut().zip(frame).enumerate() {
            *o = (v - self.mean[c]) / self.std[c];
        }
    }

    /// Values per frame it normalizes.
    pub fn width(&self) -> usize {
        self.mean.len()
    }
}

/// Normalized windows: the reconstructed channels `[windows, T, N]` and, apart from them, the
/// context channels `[windows, T, C]` (row-major). Keeping the two apart means nothing that
/// compares a window with its reconstruction can ever read context.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Windows {
    /// `windows · T · N` values.
    pub data: Vec<f32>,
    /// `windows · T · C` values (empty without context).
    pub context: Vec<f32>,
    /// T.
    pub length: usize,
    /// N.
    pub channels: usize,
    /// C.
    pub context_channels: usize,
}

impl Windows {
    /// No windows of length `length` over `channels` reconstructed and `context_channels`
    /// context channels.
    pub fn empty(length: usize, channels: usize, context_channels: usize) -> Self {
        Self {
            data: Vec::new(),
            context: Vec::new(),
            length,
            channels,
            context_channels,
        }
    }

    /// Cuts, normalizes and appends the windows of one sample; returns how many were added.
    pub fn push_sample(
        &mut self,
        frames: &Frames,
        windowing: Windowing,
        normalizer: &Normalizer,
    ) -> usize {
        debug_assert_eq!(frames.n_reconstructed(), self.channels);
        debug_assert_eq!(frames.n_context(), self.context_channels);
        if frames.is_empty() {
            return 0;
        }
        let starts = windowing.starts(frames.len());
        let mut row = vec![0f32; frames.width()];
        let n = self.channels;
        for start in &starts {
            for k in 0..windowing.length {
                // Cyclic index: only a sample shorter than a window wraps.
                normalizer.apply(frames.frame((start + k) % frames.len()), &mut row);
                self.data.extend_from_slice(&row[..n]);
                self.context.extend_from_slice(&row[n..]);
            }
        }
        starts.len()
    }

    /// Windows from step-major values holding each step's `channels` reconstructed values then
    /// its `context_channels` context values (how the agent's scorer reads a window).
    pub fn from_interleaved(
        values: &[f32],
        length: usize,
        channels: usize,
        context_channels: usize,
    ) -> Windows {
        let mut out = Windows::empty(length, channels, context_channels);
        for step in values.chunks_exact(channels + context_channels) {
            out.data.extend_from_slice(&step[..channels]);
            out.context.extend_from_slice(&step[channels..]);
        }
        out
    }

    /// Window `i` as the agent's scorer reads it: each step's reconstructed values, then its
    /// context values.
    pub fn interleaved(&self, i: usize) -> Vec<f32> {
        let (x, c) = (self.window(i), self.window_context(i));
        let (n, k) = (self.channels, self.context_channels);
        (0..self.length)
            .flat_map(|t| x[t * n..(t + 1) * n].iter().chain(&c[t * k..(t + 1) * k]))
            .copied()
            .collect()
    }

    /// Appends already-normalized windows.
    pub fn extend(&mut self, other: &Windows) {
        debug_assert_eq!(self.length, other.length);
        self.data.extend_from_slice(&other.data);
        self.context.extend_from_slice(&other.context);
    }

    /// Values of one window's reconstructed part, `T · N`.
    fn stride(&self) -> usize {
        self.length * self.channels
    }

    /// Values of one window's context, `T · C`.
    fn context_stride(&self) -> usize {
        self.length * self.context_channels
    }

    /// Number of windows.
    pub fn len(&self) -> usize {
        self.data.len() / self.stride().max(1)
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Window `i`'s reconstructed channels, `T · N` values.
    pub fn window(&self, i: usize) -> &[f32] {
        let w = self.stride();
        &self.data[i * w..(i + 1) * w]
    }

    /// Window `i`'s context channels, `T · C` values (empty without context).
    pub fn window_context(&self, i: usize) -> &[f32] {
        let w = self.context_stride();
        &self.context[i * w..(i + 1) * w]
    }

    /// The reconstructed channels of windows `range` as one `[n, T, N]` tensor on `device`.
    pub fn tensor(&self, range: std::ops::Range<usize>, device: &Device) -> Tensor<3> {
        let w = self.stride();
        let values = self.data[range.start * w..range.end * w].to_vec();
        Tensor::from_data(
            TensorData::new(values, [range.len(), self.length, self.channels]),
            device,
        )
    }

    /// The context of windows `range` as one `[n, T, C]` tensor, `None` without context.
    pub fn context_tensor(
        &self,
        range: std::ops::Range<usize>,
        device: &Device,
    ) -> Option<Tensor<3>> {
        if self.context_channels == 0 {
            return None;
        }
        let w = self.context_stride();
        let values = self.context[range.start * w..range.end * w].to_vec();
        Some(Tensor::from_data(
            TensorData::new(values, [range.len(), self.length, self.context_channels]),
            device,
        ))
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
    /// Windows every sample in `samples` (all of `shape`'s widths: `N` reconstructed, `C`
    /// context).
    pub fn new<'a>(
        samples: impl IntoIterator<Item = &'a Frames>,
        windowing: Windowing,
        normalizer: &Normalizer,
        shape: (usize, usize),
    ) -> Self {
        let mut windows = Windows::empty(windowing.length, shape.0, shape.1);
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
        let all = &self.windows;
        let (w, wc) = (all.stride(), all.context_stride());
        let mut out = Windows::empty(all.length, all.channels, all.context_channels);
        for &i in indices {
            let r = self.range(i);
            out.data
                .extend_from_slice(&all.data[r.start * w..r.end * w]);
            out.context
                .extend_from_slice(&all.context[r.start * wc..r.end * wc]);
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
        let rows: Vec<[f32; 12]> = (0..4).map(|i| [i as f32; 12]).collect();
        let frames = Frames::from_rows(&rows);
        let norm = Normalizer {
            mean: vec![0.0; 12],
            std: vec![1.0; 12],
        };
        let mut w = Windows::empty(10, 12, 0);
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
        let firsts: Vec<f32> = (0..10).map(|k| w.window(0)[k * 12]).collect();
        assert_eq!(firsts, vec![0., 1., 2., 3., 0., 1., 2., 3., 0., 1.]);
    }

    #[test]
    fn normalizer_standardizes_and_guards_constant_channels() {
        let mut a = [[0f32; 12]; 2];
        a[0][0] = 1.0;
        a[1][0] = 3.0;
        let n = Normalizer::fit([&Frames::from_rows(&a)]);
        assert_eq!(n.mean[0], 2.0);
        assert_eq!(n.std[0], 1.0);
        assert_eq!(n.std[1], 1.0, "a constant channel keeps std 1");
        let mut out = [0f32; 12];
        n.apply(&a[1], &mut out);
        assert_eq!(out[0], 1.0);
    }

    #[test]
    fn context_is_normalized_but_kept_apart_from_what_is_reconstructed() {
        let mut f = Frames::new(2, 1);
        for t in 0..6 {
            f.push(&[t as f32, -(t as f32), 100.0 + t as f32]);
        }
        let norm = Normalizer::fit([&f]);
        assert_eq!(norm.width(), 3);
        let mut w = Windows::empty(3, 2, 1);
        let windowing = Windowing {
            length: 3,
            stride: 3,
        };
        assert_eq!(w.push_sample(&f, windowing, &norm), 2);
        assert_eq!(w.window(1).len(), 6);
        assert_eq!(w.window_context(1).len(), 3);
        let mean_c: f32 = w.context.iter().sum::<f32>() / 6.0;
        assert!(mean_c.abs() < 1e-5, "context is standardized too: {mean_c}");
    }
}
