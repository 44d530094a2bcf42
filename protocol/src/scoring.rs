//! How a window's reconstruction error becomes an anomaly score: part of the contract, because
//! the trainer calibrates with it and every agent must score exactly as it was calibrated.
//!
//! - [`ErrorScore::Total`] is the paper: `AS = (Σ_c e_c - mu) / sigma`.
//! - [`ErrorScore::WorstChannel`] scores each channel's L1 error against that channel's own
//!   calibration and keeps the worst: `AS = max_c (e_c - mu_c) / sigma_c`. A fault on one joint
//!   (friction on one axis, commutation ripple on one motor) is then not averaged away by the
//!   eleven channels that behave, and channels whose normal error is small weigh as much as the
//!   busy ones.
//! - [`ScoreSmoother`] averages the scores of the last `k` windows of one stream (`k` =
//!   [`Calibration::smoothing_windows`](crate::Calibration), 1 = off). A lasting fault keeps the
//!   average up; one window's noise does not.

use serde::{Deserialize, Serialize};

/// Longest smoothing a bundle may ask for, in windows (the smoother's fixed capacity).
pub const MAX_SMOOTHING_WINDOWS: u32 = 16;

/// How a window's per-channel L1 errors combine into one anomaly score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub enum ErrorScore {
    /// The paper: the window's total L1 error against the calibration's `mu`, `sigma`.
    #[default]
    Total,
    /// Each channel's L1 error against its own calibration; the worst channel's score.
    WorstChannel {
        /// Mean L1 error of each channel on the calibration windows, manifest channel order.
        mu: Vec<f32>,
        /// Its standard deviation (> 0).
        sigma: Vec<f32>,
    },
}

impl ErrorScore {
    /// The anomaly score of one window from its per-channel L1 errors; `total` is their sum and
    /// (`mu`, `sigma`) the calibration of the total, used by [`ErrorScore::Total`].
    #[inline]
    pub fn score(&self, channel_errors: &[f32], total: f32, mu: f32, sigma: f32) -> f32 {
        match self {
            ErrorScore::Total => (total - mu) / sigma,
            ErrorScore::WorstChannel { mu, sigma } => channel_errors
                .iter()
                .zip(mu.iter().zip(sigma))
                .map(|(e, (m, s))| (e - m) / s)
                .fold(f32::NEG_INFINITY, f32::max),
        }
    }

    /// A short name for logs and reports.
    pub fn name(&self) -> &'static str {
        match self {
            ErrorScore::Total => "total",
            ErrorScore::WorstChannel { .. } => "worst-channel",
        }
    }
}

/// The running mean of the last `k` window scores of one stream, without allocating.
#[derive(Debug, Clone)]
pub struct ScoreSmoother {
    recent: [f32; MAX_SMOOTHING_WINDOWS as usize],
    k: usize,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn total_is_the_paper_score() {
        let s = ErrorScore::Total.score(&[1.0, 2.0, 3.0], 6.0, 4.0, 0.5);
        assert_eq!(s, 4.0);
    }

    #[test]
    fn worst_channel_takes_the_channel_furthest_above_its_own_normal() {
        let rule = ErrorScore::WorstChannel {
            mu: vec![10.0, 1.0],
            sigma: vec![5.0, 0.5],
        };
        // Channel 0 is 2 sigma above, channel 1 is 4 sigma above: 4 wins although its error
        // is the smaller one.
        assert_eq!(rule.score(&[20.0, 3.0], 23.0, 0.0, 1.0), 4.0);
    }

    #[test]
    fn smoothing_averages_the_last_k_and_restarts_after_reset() {
        assert_eq!(
            ScoreSmoother::smooth(2, &[1.0, 3.0, 5.0, 7.0]),
            vec![1.0, 2.0, 4.0, 6.0]
        );
        assert_eq!(ScoreSmoother::smooth(1, &[1.0, 3.0]), vec![1.0, 3.0]);
        let mut s = ScoreSmoother::new(3);
        s.push(9.0);
        s.reset();
        assert_eq!(s.push(1.0), 1.0);
        // Out-of-range k is clamped, never a panic.
        assert_eq!(ScoreSmoother::new(0).push(2.0), 2.0);
        assert_eq!(ScoreSmoother::new(1000).k, MAX_SMOOTHING_WINDOWS as usize);
    }
}
