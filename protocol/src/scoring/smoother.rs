//! Smoothing of window scores: the running mean of the last k, fixed capacity.

use super::MAX_SMOOTHING_WINDOWS;

/// The running mean of the last `k` window scores of one stream, without allocating.
#[derive(Debug, Clone)]
pub struct ScoreSmoother {
    recent: [f32; MAX_SMOOTHING_WINDOWS as usize],
    pub(super) k: usize,
    filled: usize,
    next: usize,
}

impl ScoreSmoother {
    /// Averages over `k` windows, clamped to `1..=MAX_SMOOTHING_WINDOWS` (1 = no smoothing).
    pub fn new(k: u32) -> Self {
        Self {
            recent: [0.0; MAX_SMOOTHING_WINDOWS as usize],
            k: k.clamp(1, MAX_SMOOTHING_WINDOWS) as usize,
            filled: 0,
            next: 0,
        }
    }

    /// Adds a window's score; returns the mean of the last `k` (fewer at a stream's start).
    pub fn push(&mut self, score: f32) -> f32 {
        self.recent[self.next] = score;
        self.next = (self.next + 1) % self.k;
        self.filled = (self.filled + 1).min(self.k);
        self.recent[..self.filled].iter().sum::<f32>() / self.filled as f32
    }

    /// Forgets the stream (after a gap the next window starts a new average).
    pub fn reset(&mut self) {
        self.filled = 0;
        self.next = 0;
    }

    /// Smooths a whole sequence of window scores, as a stream would see them.
    pub fn smooth(k: u32, scores: &[f32]) -> Vec<f32> {
        let mut s = Self::new(k);
        scores.iter().map(|v| s.push(*v)).collect()
    }
}
