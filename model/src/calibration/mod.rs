//! Calibration on held-out TRAINING normals (never the test set): `mu`, `sigma` of the window
//! L1 error, the anomaly score `AS = (e - mu) / sigma`, and a threshold chosen without labels.
//!
//! Two documented options change how errors become scores ([`ScoringOptions`]); both off is
//! the paper. The rules themselves live in the protocol ([`ErrorScore`], [`ScoreSmoother`]) so
//! that the agent scores exactly as calibrated here.

use std::ops::Range;

use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use sentinel_protocol::bundle::Calibration;
pub use sentinel_protocol::scoring::ErrorRule;
use sentinel_protocol::scoring::{
    channel_band, channel_bias, channel_l1, channel_ripple, channel_shape, ChannelStats,
    ErrorScore, ScoreSmoother, MAX_SMOOTHING_WINDOWS,
};

use crate::data::Windows;

mod family_scale;
mod threshold;
use family_scale::FittedFamily;
pub use family_scale::{FamilyScale, FAMILY_TAIL_RATE};
pub use threshold::{
    normal_quantile, tail_quantile, ThresholdRule, ThresholdRuleError, TAIL_SHARE,
};

/// How window errors become anomaly scores.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScoringOptions {
    /// What is standardized and compared.
    pub error: ErrorRule,
    /// Average the scores of this many consecutive windows of a stream (1 = off).
    pub smoothing_windows: u32,
    /// How the rule's statistic families are put on a common scale.
    pub family_scale: FamilyScale,
}

impl ScoringOptions {
    /// The paper: total error, no smoothing.
    pub const PAPER: ScoringOptions = ScoringOptions {
        error: ErrorRule::Total,
        smoothing_windows: 1,
        family_scale: FamilyScale::Spread,
    };

    /// The default of `sentinel train`, `sentinel eval` and the trainer service, chosen on a
    /// validation set simulated with another seed than the reported test set (figures in
    /// `model/EXPERIMENTS.md`).
    pub const RECOMMENDED: ScoringOptions = ScoringOptions {
        error: ErrorRule::WorstChannelRippleBandOrShape,
        smoothing_windows: 1,
        family_scale: FamilyScale::Tail,
    };

    /// A short name, e.g. `worst-channel+smooth3`, or `worst-channel+ripple (spread)` for a
    /// rule of several families on their spread only.
    pub fn describe(&self) -> String {
        let mut name = self.error.name().to_string();
        if self.smoothing_windows > 1 {
            name = format!("{name}+smooth{}", self.smoothing_windows);
        }
        if self.family_scale != FamilyScale::Tail && self.error.families() > 1 {
            name = format!("{name} ({})", self.family_scale);
        }
        name
    }
}

impl Default for ScoringOptions {
    fn default() -> Self {
        Self::RECOMMENDED
    }
}

sentinel_protocol::vocabulary! {
    /// Which training samples are held out for calibration.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
    pub enum HoldOut("hold-out", serde) {
        /// A seeded random share, spread over the whole training period (the default: better on
        /// the validation set, see `model/EXPERIMENTS.md`).
        #[default]
        Random => "random",
        /// The newest share (samples are in time order): the calibration then sees the latest
        /// state of the robot (its wear, its sensors' drift), as the windows to come will.
        Newest => "newest",
    }
}

/// Splits `n` samples (in time order) into (fit, calibration) index sets, `fraction` of them (at
/// least one when `n >= 2`) held out for calibration as `how` says (the random split is seeded).
pub fn holdout_split(n: usize, fraction: f64, seed: u64, how: HoldOut) -> (Vec<usize>, Vec<usize>) {
    let mut order: Vec<usize> = (0..n).collect();
    if how == HoldOut::Random {
        order.shuffle(&mut StdRng::seed_from_u64(seed ^ 0xCA11_B8A7));
    }
    let held =
        ((n as f64 * fraction).round() as usize).clamp(usize::from(n >= 2), n.saturating_sub(1));
    let calibration = order.split_off(n - held);
    order.sort_unstable();
    let mut calibration = calibration;
    calibration.sort_unstable();
    (order, calibration)
}

/// Population mean and standard deviation (floored at 1e-6 so scores stay finite).
fn mean_std(values: impl Iterator<Item = f64> + Clone) -> (f32, f32) {
    let n = values.clone().count().max(1) as f64;
    let mu = values.clone().sum::<f64>() / n;
    let var = values.map(|v| (v - mu).powi(2)).sum::<f64>() / n;
    (mu as f32, var.sqrt().max(1e-6) as f32)
}

/// `x - x̂` of every window.
fn residuals(windows: &Windows, reconstructions: &Windows) -> Vec<Vec<f32>> {
    (0..windows.len())
        .map(|i| {
            windows
                .window(i)
                .iter()
                .zip(reconstructions.window(i))
                .map(|(x, y)| x - y)
                .collect()
        })
        .collect()
}

/// Per-channel statistics of `value(residual, channel)` over the windows.
fn channel_stats(
    residuals: &[Vec<f32>],
    n: usize,
    value: fn(&[f32], usize, usize) -> f32,
) -> ChannelStats {
    let (mu, sigma) = (0..n)
        .map(|c| {
            let (m, s) = mean_std(residuals.iter().map(|r| f64::from(value(r, n, c))));
            // A channel that barely varies must not turn rounding noise into alarms.
            (m, s.max(1e-3 * m.abs()))
        })
        .unzip();
    ChannelStats { mu, sigma }
}

/// Each window's score (before smoothing) under `calibration`.
pub fn window_scores(
    calibration: &Calibration,
    windows: &Windows,
    reconstructions: &Windows,
) -> Vec<f32> {
    residuals(windows, reconstructions)
        .iter()
        .map(|r| {
            let total = r.iter().map(|v| v.abs()).sum();
            calibration.window_score(r, windows.channels, total)
        })
        .collect()
}

/// Window scores as a stream sees them: smoothed over `calibration.smoothing_windows`
/// consecutive windows, restarting at every sample (one range of windows per sample).
pub fn stream_scores(
    calibration: &Calibration,
    scores: &[f32],
    samples: &[Range<usize>],
) -> Vec<f32> {
    let mut out = vec![0.0; scores.len()];
    for range in samples {
        let smoothed = ScoreSmoother::smooth(calibration.smoothing_windows, &scores[range.clone()]);
        out[range.clone()].copy_from_slice(&smoothed);
    }
    out
}

/// Fits the calibration on held-out normal windows and their reconstructions (`samples`: the
/// windows of each calibration sample, so smoothing never spans two samples) and applies the
/// threshold `rule` to their stream scores.
pub fn calibrate(
    windows: &Windows,
    reconstructions: &Windows,
    samples: &[Range<usize>],
    rule: ThresholdRule,
    scoring: ScoringOptions,
) -> Calibration {
    let residuals = residuals(windows, reconstructions);
    let n = windows.channels;
    let totals: Vec<f32> = residuals
        .iter()
        .map(|r| r.iter().map(|v| v.abs()).sum())
        .collect();
    let (mu, sigma) = mean_std(totals.iter().map(|e| f64::from(*e)));
    let family =
        |value| FittedFamily::new(channel_stats(&residuals, n, value), &residuals, n, value);
    // The L1 family is the scale every other family of the rule is matched to.
    let l1 = family(channel_l1);
    let matched = |value| family(value).scaled_to(&l1, scoring.family_scale);
    let error_score = match scoring.error {
        ErrorRule::Total => ErrorScore::Total,
        ErrorRule::WorstChannel => ErrorScore::WorstChannel(l1.stats),
        ErrorRule::WorstChannelOrRipple => ErrorScore::WorstChannelOrRipple {
            ripple: matched(channel_ripple),
            l1: l1.stats,
        },
        ErrorRule::WorstChannelRippleOrBias => ErrorScore::WorstChannelRippleOrBias {
            ripple: matched(channel_ripple),
            bias: matched(channel_bias),
            l1: l1.stats,
        },
        ErrorRule::WorstChannelRippleOrBand => ErrorScore::WorstChannelRippleOrBand {
            ripple: matched(channel_ripple),
            band: matched(channel_band),
            l1: l1.stats,
        },
        ErrorRule::WorstChannelRippleBandOrShape => ErrorScore::WorstChannelRippleBandOrShape {
            ripple: matched(channel_ripple),
            band: matched(channel_band),
            shape: matched(channel_shape),
            l1: l1.stats,
        },
    };
    let mut calibration = Calibration {
        mu,
        sigma,
        threshold: 0.0,
        threshold_rule: rule.to_string(),
        windows: totals.len() as u64,
        error_score,
        smoothing_windows: scoring.smoothing_windows.clamp(1, MAX_SMOOTHING_WINDOWS),
    };
    let sorted_scores = || {
        let raw: Vec<f32> = residuals
            .iter()
            .zip(&totals)
            .map(|(r, total)| calibration.window_score(r, n, *total))
            .collect();
        let mut scores = stream_scores(&calibration, &raw, samples);
        scores.sort_by(f32::total_cmp);
        scores
    };
    let k = compared_values(&calibration.error_score);
    calibration.threshold = rule.apply(sorted_scores, k);
    calibration
}

/// How many standardized values a rule takes the worst of.
fn compared_values(score: &ErrorScore) -> usize {
    score
        .channel_stats()
        .iter()
        .map(|(_, s)| s.mu.len())
        .sum::<usize>()
        .max(1)
}

/// `AS = (e - mu) / sigma`.
pub fn anomaly_score(calibration: &Calibration, error: f32) -> f32 {
    (error - calibration.mu) / calibration.sigma
}

#[cfg(test)]
// One sample holding every window is the case most tests need: a one-range list is meant.
#[allow(clippy::single_range_in_vec_init)]
mod tests {
    use super::*;
    use sentinel_protocol::channels::N_CHANNELS;

    /// All-zero reconstructions of `x`, so the residual is `x` itself.
    fn zeros_like(x: &Windows) -> Windows {
        Windows {
            data: vec![0.0; x.data.len()],
            ..Windows::empty(x.length, x.channels, 0)
        }
    }

    /// One-step windows whose residual is `errors[i]` spread evenly over the channels, and
    /// all-zero reconstructions; one sample holding all windows.
    fn even(errors: &[f32]) -> (Windows, Windows, Vec<Range<usize>>) {
        let mut x = Windows::empty(1, N_CHANNELS, 0);
        for e in errors {
            x.data.extend([e / N_CHANNELS as f32; N_CHANNELS]);
        }
        let zero = zeros_like(&x);
        (x, zero, vec![0..errors.len()])
    }

    #[test]
    fn the_threshold_meets_its_false_alarm_rate() {
        let errors: Vec<f32> = (0..1000).map(|i| i as f32).collect();
        let (x, rec, samples) = even(&errors);
        let c = calibrate(
            &x,
            &rec,
            &samples,
            ThresholdRule::FalseAlarmRate(0.01),
            ScoringOptions::PAPER,
        );
        let above = errors
            .iter()
            .filter(|e| anomaly_score(&c, **e) > c.threshold)
            .count();
        assert_eq!(above, 10);
        assert!((c.mu - 499.5).abs() < 1e-3);
        assert_eq!(c.threshold_rule, "far:0.01");
    }

    #[test]
    fn too_few_windows_for_the_rate_fall_back_to_the_normal_quantile() {
        assert!((normal_quantile(0.999) - 3.090_232).abs() < 1e-5);
        assert!((normal_quantile(0.5)).abs() < 1e-12);
        assert!((normal_quantile(0.025) + 1.959_964).abs() < 1e-5);
        // 30 windows cannot resolve 0.1 %: their maximum AS (about 2) would alarm far too often.
        let errors: Vec<f32> = (0..30).map(|i| i as f32).collect();
        let (x, rec, samples) = even(&errors);
        let c = calibrate(
            &x,
            &rec,
            &samples,
            ThresholdRule::FalseAlarmRate(0.001),
            ScoringOptions::PAPER,
        );
        assert!((c.threshold - 3.0902).abs() < 1e-3, "{}", c.threshold);
        // The worst of 12 channel scores is held to the 1 - rate/12 quantile.
        let worst = ScoringOptions {
            error: ErrorRule::WorstChannel,
            smoothing_windows: 1,
            family_scale: FamilyScale::Spread,
        };
        let c = calibrate(
            &x,
            &rec,
            &samples,
            ThresholdRule::FalseAlarmRate(0.001),
            worst,
        );
        let want = normal_quantile(1.0 - 0.001 / 12.0) as f32;
        assert!(
            c.threshold >= want - 1e-4 && want > 3.7,
            "{} < {want}",
            c.threshold
        );
    }

    #[test]
    fn worst_channel_calibrates_every_channel_and_flags_a_quiet_one() {
        // Channel 0 carries most of the error and varies; channel 11 is small and steady.
        let n = 200;
        let mut x = Windows::empty(1, N_CHANNELS, 0);
        for i in 0..n {
            let mut e = [1.0f32; N_CHANNELS];
            e[0] = 50.0 + (i % 10) as f32;
            e[11] = 0.5 + 0.01 * (i % 5) as f32;
            x.data.extend(e);
        }
        let rec = zeros_like(&x);
        let options = ScoringOptions {
            error: ErrorRule::WorstChannel,
            smoothing_windows: 1,
            family_scale: FamilyScale::Spread,
        };
        let c = calibrate(
            &x,
            &rec,
            &[0..n],
            ThresholdRule::FalseAlarmRate(0.01),
            options,
        );
        let ErrorScore::WorstChannel(stats) = &c.error_score else {
            panic!("worst-channel rule expected, got {:?}", c.error_score);
        };
        assert!((stats.mu[0] - 54.5).abs() < 1e-3 && (stats.mu[11] - 0.52).abs() < 1e-3);
        assert!(stats.sigma.iter().all(|s| *s > 0.0));
        // Doubling the quiet channel's error is a huge channel score and a small total change.
        let mut e = [1.0f32; N_CHANNELS];
        e[0] = 54.5;
        e[11] = 1.04;
        let total: f32 = e.iter().sum();
        assert!(c.window_score(&e, N_CHANNELS, total) > 10.0 * c.threshold.max(1.0));
        assert!((total - c.mu) / c.sigma < 1.0);
    }

    #[test]
    fn ripple_rule_fits_both_statistics() {
        // Ten-step windows with a little alternating ripple on channel 3 only.
        let mut x = Windows::empty(10, N_CHANNELS, 0);
        for i in 0..50 {
            for t in 0..10 {
                let mut f = [0.1f32; N_CHANNELS];
                f[3] = if t % 2 == 0 { 0.2 } else { -0.2 } * (1.0 + 0.01 * i as f32);
                x.data.extend(f);
            }
        }
        let rec = zeros_like(&x);
        let options = ScoringOptions {
            error: ErrorRule::WorstChannelOrRipple,
            smoothing_windows: 1,
            family_scale: FamilyScale::Spread,
        };
        let c = calibrate(&x, &rec, &[0..50], ThresholdRule::Fixed(4.0), options);
        let ErrorScore::WorstChannelOrRipple { l1, ripple } = &c.error_score else {
            panic!("ripple rule expected, got {:?}", c.error_score);
        };
        assert!(ripple.mu[3] > 100.0 * ripple.mu[0].abs().max(1e-6));
        assert!((l1.mu[0] - 1.0).abs() < 1e-4);
        assert_eq!(c.threshold, 4.0);
    }

    #[test]
    fn smoothing_is_calibrated_per_sample_as_the_stream_sees_it() {
        // Two samples; a lone spike in each is halved by 2-window smoothing.
        let errors = [1.0, 1.0, 9.0, 1.0, 1.0, 9.0];
        let (x, rec, _) = even(&errors);
        let samples = [0..3, 3..6];
        let smooth = ScoringOptions {
            error: ErrorRule::Total,
            smoothing_windows: 2,
            family_scale: FamilyScale::Spread,
        };
        let c = calibrate(&x, &rec, &samples, ThresholdRule::Fixed(1.0), smooth);
        assert_eq!(c.smoothing_windows, 2);
        let raw = window_scores(&c, &x, &rec);
        let streamed = stream_scores(&c, &raw, &samples);
        // The first window of the second sample is not averaged with the last of the first.
        assert_eq!(streamed[3], raw[3]);
        assert!((streamed[2] - (raw[1] + raw[2]) / 2.0).abs() < 1e-6);
        assert_eq!(
            ScoringOptions {
                error: ErrorRule::WorstChannel,
                smoothing_windows: 3,
                family_scale: FamilyScale::Tail,
            }
            .describe(),
            "worst-channel+smooth3"
        );
    }

    #[test]
    fn the_tail_scale_matches_every_family_to_the_l1_family_where_alarms_are_decided() {
        // Pseudo-random residuals with rare sharp spikes: the ripple family's normal tail is
        // heavier than the L1 family's.
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
        };
        let (len, count) = (20, 400);
        let mut x = Windows::empty(len, N_CHANNELS, 0);
        for w in 0..count {
            for t in 0..len {
                for c in 0..N_CHANNELS {
                    let spike = if (w + c) % 37 == 0 && t == 7 {
                        6.0
                    } else {
                        0.0
                    };
                    x.data.push(next() + spike);
                }
            }
        }
        let rec = zeros_like(&x);
        let fit = |family_scale| {
            let options = ScoringOptions {
                error: ErrorRule::WorstChannelOrRipple,
                smoothing_windows: 1,
                family_scale,
            };
            let c = calibrate(&x, &rec, &[0..count], ThresholdRule::Fixed(4.0), options);
            let ErrorScore::WorstChannelOrRipple { l1, ripple } = c.error_score else {
                panic!("ripple rule expected, got {:?}", c.error_score);
            };
            (l1, ripple)
        };
        let r = residuals(&x, &rec);
        let level = |stats: &ChannelStats, value| {
            FittedFamily::new(stats.clone(), &r, N_CHANNELS, value).tail_level()
        };
        let (l1, ripple) = fit(FamilyScale::Spread);
        let (spread_l1, spread_ripple) = (level(&l1, channel_l1), level(&ripple, channel_ripple));
        assert!(
            spread_ripple > 1.2 * spread_l1,
            "the data must give the families different tails: {spread_ripple} vs {spread_l1}"
        );
        let (tail_l1, tail_ripple) = fit(FamilyScale::Tail);
        assert_eq!(
            tail_l1, l1,
            "the L1 family is the reference and stays as it is"
        );
        assert_eq!(tail_ripple.mu, ripple.mu);
        let matched = level(&tail_ripple, channel_ripple);
        assert!(
            (matched - spread_l1).abs() < 1e-3 * spread_l1,
            "ripple's tail {matched} against L1's {spread_l1}"
        );
    }

    #[test]
    fn holdout_is_disjoint_and_covers_everything() {
        let (fit, cal) = holdout_split(10, 0.2, 7, HoldOut::Random);
        assert_eq!(cal.len(), 2);
        let mut all: Vec<usize> = fit.iter().chain(&cal).copied().collect();
        all.sort_unstable();
        assert_eq!(all, (0..10).collect::<Vec<_>>());
        assert_eq!(
            holdout_split(10, 0.2, 7, HoldOut::Random),
            (fit, cal),
            "seeded"
        );
        // The newest share: the last samples in time.
        let (fit, cal) = holdout_split(10, 0.2, 7, HoldOut::Newest);
        assert_eq!((fit, cal), ((0..8).collect(), vec![8, 9]));
        assert_eq!("newest".parse::<HoldOut>(), Ok(HoldOut::Newest));
        assert_eq!(
            "oldest".parse::<HoldOut>().unwrap_err().to_string(),
            "`oldest` is not a hold-out; expected one of random, newest"
        );
    }
}
