//! How a window's reconstruction error becomes an anomaly score: part of the contract, because
//! the trainer calibrates with it and every agent must score exactly as it was calibrated.
//!
//! - [`ErrorScore::Total`] is the paper: `AS = (Σ_c e_c - mu) / sigma`.
//! - [`ErrorScore::WorstChannel`] scores each channel's L1 error against that channel's own
//!   calibration and keeps the worst: `AS = max_c (e_c - mu_c) / sigma_c`. A fault on one joint
//!   (friction on one axis, commutation ripple on one motor) is then not averaged away by the
//!   eleven channels that behave, and channels whose normal error is small weigh as much as the
//!   busy ones.
//! - [`ErrorScore::WorstChannelRippleOrBias`] adds each channel's bias: the absolute mean of
//!   its residual over the window. A small lasting offset (a heavier can, a load off-centre)
//!   moves the mean; riding on reconstruction noise, it barely moves the L1 error.
//! - [`ErrorScore::WorstChannelRippleOrBand`] adds each channel's band energy (oscillations of
//!   a few Hz: a wobbling platform), which neither the L1 error nor the ripple isolates.
//! - [`ErrorScore::WorstChannelRippleBandOrShape`] adds each channel's shape error: the L1
//!   error of the residual less its window mean. A sensor offset that wanders from cycle to
//!   cycle (thermal drift) raises every channel's L1 error in normal operation and so hides
//!   the small faults whose torque follows the motion (friction, an off-centre grip); the
//!   shape error does not see the offset.
//! - [`ScoreSmoother`] averages the scores of the last `k` windows of one stream (`k` =
//!   [`Calibration::smoothing_windows`](crate::Calibration), 1 = off). A lasting fault keeps the
//!   average up; one window's noise does not.

use serde::{Deserialize, Serialize};

mod features;
mod smoother;

pub use features::{
    channel_band, channel_bias, channel_l1, channel_ripple, channel_shape, BAND_SPAN, RIPPLE_SPAN,
};
pub use smoother::ScoreSmoother;

/// Longest smoothing a bundle may ask for, in windows (the smoother's fixed capacity).
pub const MAX_SMOOTHING_WINDOWS: u32 = 16;

/// Per-channel calibration statistics (manifest channel order).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelStats {
    /// Mean over the calibration windows.
    pub mu: Vec<f32>,
    /// Scale (> 0): the standard deviation over the calibration windows, times the factor
    /// that matches this statistic's tail to the other statistics of its rule where the
    /// calibration asks for it (the trainer's family scale).
    pub sigma: Vec<f32>,
}

impl ChannelStats {
    /// The worst channel's standardized value, `value(c)` giving channel `c`'s raw value.
    #[inline]
    pub fn worst(&self, value: impl Fn(usize) -> f32) -> f32 {
        (0..self.mu.len())
            .map(|c| (value(c) - self.mu[c]) / self.sigma[c])
            .fold(f32::NEG_INFINITY, f32::max)
    }
}

crate::vocabulary! {
    /// Which [`ErrorScore`] a calibration fits: the rule's name without its statistics. Written
    /// as its name in config files, on the command line and in reports.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
    pub enum ErrorRule("scoring rule", serde) {
        /// The paper: the window's total L1 error.
        Total => "total",
        /// Each channel's L1 error against its own calibration; the worst channel.
        WorstChannel => "worst-channel",
        /// The worst channel of L1 error or ripple energy (the residual's fast part): the
        /// default of torque-only training, chosen on a validation set (`model/EXPERIMENTS.md`).
        WorstChannelOrRipple => "worst-channel+ripple",
        /// The worst channel of L1 error, ripple energy or bias (the residual's window mean).
        WorstChannelRippleOrBias => "worst-channel+ripple+bias",
        /// The worst channel of L1 error, ripple energy or band energy (oscillations of a few
        /// Hz).
        WorstChannelRippleOrBand => "worst-channel+ripple+band",
        /// [`ErrorRule::WorstChannelRippleOrBand`] and each channel's shape error (the L1 error
        /// less the residual's window mean, blind to drifting sensor offsets): the default of
        /// training, chosen on two validation sets (`model/EXPERIMENTS.md`).
        #[default]
        WorstChannelRippleBandOrShape => "worst-channel+ripple+band+shape",
    }
}

impl ErrorRule {
    /// How many per-channel statistics (L1, ripple, ...) it takes the worst of; 0 for the
    /// total.
    pub const fn families(self) -> usize {
        match self {
            ErrorRule::Total => 0,
            ErrorRule::WorstChannel => 1,
            ErrorRule::WorstChannelOrRipple => 2,
            ErrorRule::WorstChannelRippleOrBias | ErrorRule::WorstChannelRippleOrBand => 3,
            ErrorRule::WorstChannelRippleBandOrShape => 4,
        }
    }
}

/// How a window's residual (`x - x̂`) becomes one anomaly score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub enum ErrorScore {
    /// The paper: the window's total L1 error against the calibration's `mu`, `sigma`.
    #[default]
    Total,
    /// Each channel's L1 error against its own calibration; the worst channel's score.
    WorstChannel(ChannelStats),
    /// [`ErrorScore::WorstChannel`], and each channel's [`channel_ripple`] against its own
    /// calibration: the worst of all 2n standardized values.
    WorstChannelOrRipple {
        /// Per-channel L1 statistics.
        l1: ChannelStats,
        /// Per-channel ripple statistics.
        ripple: ChannelStats,
    },
    /// [`ErrorScore::WorstChannelOrRipple`], and each channel's [`channel_bias`] against its own
    /// calibration: the worst of all 3n standardized values.
    WorstChannelRippleOrBias {
        /// Per-channel L1 statistics.
        l1: ChannelStats,
        /// Per-channel ripple statistics.
        ripple: ChannelStats,
        /// Per-channel bias statistics.
        bias: ChannelStats,
    },
    /// [`ErrorScore::WorstChannelOrRipple`], and each channel's [`channel_band`] against its own
    /// calibration: the worst of all 3n standardized values.
    WorstChannelRippleOrBand {
        /// Per-channel L1 statistics.
        l1: ChannelStats,
        /// Per-channel ripple statistics.
        ripple: ChannelStats,
        /// Per-channel band-energy statistics.
        band: ChannelStats,
    },
    /// [`ErrorScore::WorstChannelRippleOrBand`], and each channel's [`channel_shape`] against
    /// its own calibration: the worst of all 4n standardized values.
    WorstChannelRippleBandOrShape {
        /// Per-channel L1 statistics.
        l1: ChannelStats,
        /// Per-channel ripple statistics.
        ripple: ChannelStats,
        /// Per-channel band-energy statistics.
        band: ChannelStats,
        /// Per-channel shape-error statistics.
        shape: ChannelStats,
    },
}

impl ErrorScore {
    /// The anomaly score of one window from its residual `x - x̂` (`T x n`, step-major);
    /// `total` is its L1 norm and (`mu`, `sigma`) the calibration of the total, used by
    /// [`ErrorScore::Total`].
    #[inline]
    pub fn score(&self, residual: &[f32], n: usize, total: f32, mu: f32, sigma: f32) -> f32 {
        match self {
            ErrorScore::Total => (total - mu) / sigma,
            ErrorScore::WorstChannel(l1) => l1.worst(|c| channel_l1(residual, n, c)),
            ErrorScore::WorstChannelOrRipple { l1, ripple } => l1
                .worst(|c| channel_l1(residual, n, c))
                .max(ripple.worst(|c| channel_ripple(residual, n, c))),
            ErrorScore::WorstChannelRippleOrBias { l1, ripple, bias } => l1
                .worst(|c| channel_l1(residual, n, c))
                .max(ripple.worst(|c| channel_ripple(residual, n, c)))
                .max(bias.worst(|c| channel_bias(residual, n, c))),
            ErrorScore::WorstChannelRippleOrBand { l1, ripple, band } => l1
                .worst(|c| channel_l1(residual, n, c))
                .max(ripple.worst(|c| channel_ripple(residual, n, c)))
                .max(band.worst(|c| channel_band(residual, n, c))),
            ErrorScore::WorstChannelRippleBandOrShape {
                l1,
                ripple,
                band,
                shape,
            } => l1
                .worst(|c| channel_l1(residual, n, c))
                .max(ripple.worst(|c| channel_ripple(residual, n, c)))
                .max(band.worst(|c| channel_band(residual, n, c)))
                .max(shape.worst(|c| channel_shape(residual, n, c))),
        }
    }

    /// `rule` with the same per-channel `stats` for each of its statistics (benchmarks and
    /// tests: the cost of a rule does not depend on its calibration).
    pub fn uniform(rule: ErrorRule, stats: ChannelStats) -> ErrorScore {
        let s = || stats.clone();
        match rule {
            ErrorRule::Total => ErrorScore::Total,
            ErrorRule::WorstChannel => ErrorScore::WorstChannel(s()),
            ErrorRule::WorstChannelOrRipple => ErrorScore::WorstChannelOrRipple {
                l1: s(),
                ripple: s(),
            },
            ErrorRule::WorstChannelRippleOrBias => ErrorScore::WorstChannelRippleOrBias {
                l1: s(),
                ripple: s(),
                bias: s(),
            },
            ErrorRule::WorstChannelRippleOrBand => ErrorScore::WorstChannelRippleOrBand {
                l1: s(),
                ripple: s(),
                band: s(),
            },
            ErrorRule::WorstChannelRippleBandOrShape => ErrorScore::WorstChannelRippleBandOrShape {
                l1: s(),
                ripple: s(),
                band: s(),
                shape: s(),
            },
        }
    }

    /// The rule it implements.
    pub fn rule(&self) -> ErrorRule {
        match self {
            ErrorScore::Total => ErrorRule::Total,
            ErrorScore::WorstChannel(_) => ErrorRule::WorstChannel,
            ErrorScore::WorstChannelOrRipple { .. } => ErrorRule::WorstChannelOrRipple,
            ErrorScore::WorstChannelRippleOrBias { .. } => ErrorRule::WorstChannelRippleOrBias,
            ErrorScore::WorstChannelRippleOrBand { .. } => ErrorRule::WorstChannelRippleOrBand,
            ErrorScore::WorstChannelRippleBandOrShape { .. } => {
                ErrorRule::WorstChannelRippleBandOrShape
            }
        }
    }

    /// A short name for logs and reports ([`ErrorRule::name`]).
    pub fn name(&self) -> &'static str {
        self.rule().name()
    }

    /// The per-channel statistics it carries (to validate against the channel count).
    pub fn channel_stats(&self) -> Vec<(&'static str, &ChannelStats)> {
        match self {
            ErrorScore::Total => vec![],
            ErrorScore::WorstChannel(l1) => vec![("l1", l1)],
            ErrorScore::WorstChannelOrRipple { l1, ripple } => {
                vec![("l1", l1), ("ripple", ripple)]
            }
            ErrorScore::WorstChannelRippleOrBias { l1, ripple, bias } => {
                vec![("l1", l1), ("ripple", ripple), ("bias", bias)]
            }
            ErrorScore::WorstChannelRippleOrBand { l1, ripple, band } => {
                vec![("l1", l1), ("ripple", ripple), ("band", band)]
            }
            ErrorScore::WorstChannelRippleBandOrShape {
                l1,
                ripple,
                band,
                shape,
            } => vec![
                ("l1", l1),
                ("ripple", ripple),
                ("band", band),
                ("shape", shape),
            ],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rule_names_round_trip_and_an_unknown_one_lists_the_valid_names() {
        for rule in ErrorRule::ALL {
            assert_eq!(rule.name().parse::<ErrorRule>(), Ok(rule));
            let json = serde_json::to_string(&rule).unwrap();
            assert_eq!(json, format!("\"{}\"", rule.name()));
        }
        let err = "median".parse::<ErrorRule>().unwrap_err().to_string();
        assert_eq!(
            err,
            "`median` is not a scoring rule; expected one of total, worst-channel, worst-channel+ripple, worst-channel+ripple+bias, worst-channel+ripple+band, worst-channel+ripple+band+shape"
        );
    }

    #[test]
    fn total_is_the_paper_score() {
        let residual = [1.0, -2.0, 3.0];
        assert_eq!(ErrorScore::Total.score(&residual, 3, 6.0, 4.0, 0.5), 4.0);
    }

    #[test]
    fn worst_channel_takes_the_channel_furthest_above_its_own_normal() {
        let rule = ErrorScore::WorstChannel(ChannelStats {
            mu: vec![10.0, 1.0],
            sigma: vec![5.0, 0.5],
        });
        // Two steps of two channels: channel 0 has L1 20 (2 sigma above), channel 1 has L1 3
        // (4 sigma above): 4 wins although its error is the smaller one.
        let residual = [10.0, -1.0, -10.0, 2.0];
        assert_eq!(rule.score(&residual, 2, 23.0, 0.0, 1.0), 4.0);
    }

    #[test]
    fn ripple_sees_fast_oscillation_and_ignores_offsets_and_slopes() {
        let n = 2;
        let steps = 60;
        // Channel 0: an offset plus a slow ramp; channel 1: an alternating ripple of amplitude 1.
        let residual: Vec<f32> = (0..steps)
            .flat_map(|t| [5.0 + 0.1 * t as f32, if t % 2 == 0 { 1.0 } else { -1.0 }])
            .collect();
        assert!(channel_ripple(&residual, n, 0).abs() < 1e-5);
        let r = channel_ripple(&residual, n, 1);
        // The 9-step average of ±1 is ±1/9, so the high part is ±8/9: energy 64/81.
        assert!((r - 64.0 / 81.0).abs() < 1e-4, "{r}");
        assert!((channel_l1(&residual, n, 1) - steps as f32).abs() < 1e-4);
        // Too short a window for the average: no ripple, never a panic.
        assert_eq!(channel_ripple(&residual[..8], n, 1), 0.0);
        let rule = ErrorScore::WorstChannelOrRipple {
            l1: ChannelStats {
                mu: vec![1000.0, 1000.0],
                sigma: vec![1.0, 1.0],
            },
            ripple: ChannelStats {
                mu: vec![0.0, 0.1],
                sigma: vec![1.0, 0.1],
            },
        };
        // L1 is far below normal; channel 1's ripple is (64/81 - 0.1) / 0.1 ~ 6.9 sigma.
        let s = rule.score(&residual, n, 0.0, 0.0, 1.0);
        assert!((s - (64.0 / 81.0 - 0.1) / 0.1).abs() < 1e-3, "{s}");
    }

    #[test]
    fn band_is_the_difference_of_two_centered_averages_and_ignores_offsets_and_ramps() {
        let n = 2;
        let steps = 150;
        // Channel 0: an offset plus a ramp; channel 1: a 3 Hz oscillation at 100 Hz with noise.
        let mut noise = 0.37f32;
        let residual: Vec<f32> = (0..steps)
            .flat_map(|t| {
                noise = (noise * 97.13 + 0.29).fract();
                let wobble = (t as f32 * 2.0 * std::f32::consts::PI * 3.0 / 100.0).sin();
                [4.0 + 0.05 * t as f32, wobble + 0.1 * (noise - 0.5)]
            })
            .collect();
        assert!(channel_band(&residual, n, 0).abs() < 1e-5);
        // The running sums agree with the definition, computed directly.
        let mean = |t: usize, span: usize| {
            let h = span / 2;
            (t - h..=t + h).map(|k| residual[k * n + 1]).sum::<f32>() / span as f32
        };
        let h = BAND_SPAN / 2;
        let direct = (h..steps - h)
            .map(|t| (mean(t, RIPPLE_SPAN) - mean(t, BAND_SPAN)).powi(2))
            .sum::<f32>()
            / (steps - 2 * h) as f32;
        let band = channel_band(&residual, n, 1);
        assert!(direct > 0.1, "{direct}");
        assert!((band - direct).abs() < 1e-4 * direct, "{band} vs {direct}");
        // Too short a window: no band energy, never a panic.
        assert_eq!(channel_band(&residual[..2 * (BAND_SPAN - 1)], n, 1), 0.0);
    }

    #[test]
    fn shape_ignores_an_offset_that_l1_counts_and_sees_what_follows_the_motion() {
        let n = 2;
        // Channel 0: a residual that follows the motion (a sine); channel 1: the same sine
        // shifted by a drifting sensor offset of 3.
        let motion: Vec<f32> = (0..100).map(|t| (t as f32 * 0.2).sin()).collect();
        let residual: Vec<f32> = motion.iter().flat_map(|m| [*m, m + 3.0]).collect();
        let (shape0, shape1) = (
            channel_shape(&residual, n, 0),
            channel_shape(&residual, n, 1),
        );
        assert!((shape0 - shape1).abs() < 1e-3, "{shape0} vs {shape1}");
        assert!(channel_l1(&residual, n, 1) > 2.0 * channel_l1(&residual, n, 0));
        // A pure offset has no shape error at all; a one-step window never panics.
        assert!(channel_shape(&[3.0, 3.0, 3.0], 1, 0).abs() < 1e-6);
        assert_eq!(channel_shape(&[1.0], 1, 0), 0.0);
        // The rule takes the worst of its four statistics: here the shape error, far above
        // its calibration while L1, ripple and band sit at theirs.
        let quiet = |mu: f32| ChannelStats {
            mu: vec![mu, mu],
            sigma: vec![1.0, 1.0],
        };
        let rule = ErrorScore::WorstChannelRippleBandOrShape {
            l1: quiet(1000.0),
            ripple: quiet(1000.0),
            band: quiet(1000.0),
            shape: ChannelStats {
                mu: vec![0.0, 0.0],
                sigma: vec![0.5, 0.5],
            },
        };
        let s = rule.score(&residual, n, 0.0, 0.0, 1.0);
        assert!((s - shape0.max(shape1) / 0.5).abs() < 1e-3, "{s}");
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
