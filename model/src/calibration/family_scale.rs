//! How the statistic families of one scoring rule are put on a common scale.
//!
//! A rule such as `worst-channel+ripple+band+shape` takes the worst of several standardized
//! statistics. Divided by their calibration spread alone, the families do not reach the same
//! values in normal operation: the worst of twelve ripple or shape values has a heavier tail than
//! the worst of twelve L1 errors. The heaviest family then sets the threshold, and a fault seen
//! by the L1 error only (an extra weight on an axis: a lasting offset) must clear a bar raised
//! by another family's normal noise. [`FamilyScale::Tail`] rescales each family so that its
//! worst channel reaches, at the rate [`FAMILY_TAIL_RATE`], the level the L1 family reaches
//! there; every family then contributes alike to the false alarms at the threshold.

use sentinel_protocol::scoring::ChannelStats;

use super::threshold::tail_quantile;

/// Per-window rate at which [`FamilyScale::Tail`] matches the families: the default
/// threshold's (`tail:0.0001`), so they are matched where alarms are decided.
pub const FAMILY_TAIL_RATE: f64 = 1e-4;

sentinel_protocol::vocabulary! {
    /// How each statistic family of a rule is scaled before the worst value is taken.
    /// `ALL` lists the default first.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
    pub enum FamilyScale("family scale", serde) {
        /// Matched at the tail, [`FAMILY_TAIL_RATE`], to the L1 family after the spread (the
        /// default: better on both validation sets, see `model/EXPERIMENTS.md`).
        #[default]
        Tail => "tail",
        /// By its calibration standard deviation only (every rule before the tail scale).
        Spread => "spread",
    }
}

/// One statistic family fitted on the calibration residuals: its per-channel statistics and
/// the level its worst channel reaches at [`FAMILY_TAIL_RATE`].
pub(super) struct FittedFamily {
    pub stats: ChannelStats,
    tail_level: f32,
}

impl FittedFamily {
    /// `stats` fitted on `residuals` (`T x n` each) with `value(residual, n, channel)`.
    pub fn new(
        stats: ChannelStats,
        residuals: &[Vec<f32>],
        n: usize,
        value: fn(&[f32], usize, usize) -> f32,
    ) -> FittedFamily {
        let mut worst: Vec<f32> = residuals
            .iter()
            .map(|r| stats.worst(|c| value(r, n, c)))
            .collect();
        worst.sort_by(f32::total_cmp);
        let tail_level = tail_quantile(&worst, FAMILY_TAIL_RATE);
        FittedFamily { stats, tail_level }
    }

    /// The level its worst channel reaches at [`FAMILY_TAIL_RATE`].
    #[cfg(test)]
    pub fn tail_level(&self) -> f32 {
        self.tail_level
    }

    /// Its statistics on the scale `scale` asks for, `reference` being the rule's L1 family.
    /// A level that is not positive and finite (too few or degenerate windows) leaves the
    /// family on its spread.
    pub fn scaled_to(self, reference: &FittedFamily, scale: FamilyScale) -> ChannelStats {
        let usable = |level: f32| level.is_finite() && level > 1e-3;
        if scale == FamilyScale::Spread || !usable(self.tail_level) || !usable(reference.tail_level)
        {
            return self.stats;
        }
        let factor = self.tail_level / reference.tail_level;
        let mut stats = self.stats;
        for sigma in &mut stats.sigma {
            *sigma *= factor;
        }
        stats
    }
}
