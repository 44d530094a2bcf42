//! How the alarm threshold on `AS` is set from the calibration windows' scores: read off them
//! (`far`), extrapolated from their tail (`tail`, the default) or fixed.

use serde::{Deserialize, Serialize};

/// How the alarm threshold on `AS` is chosen. Written `far:0.001`, `tail:0.0001` or `fixed:3.5` in config
/// files, on the command line and in the bundle's `threshold_rule`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum ThresholdRule {
    /// The smallest threshold that at most `rate` of the calibration windows exceed: a target
    /// per-window false-alarm rate on normal data held out from training. With fewer than
    /// `1 / rate` calibration windows, at least the standard normal's `1 - rate` quantile.
    FalseAlarmRate(f64),
    /// The score that a share `rate` of normal windows would exceed, extrapolated from the
    /// tail of the calibration windows (peaks over threshold): the excesses of the highest
    /// [`TAIL_SHARE`] of them over the smallest of those fitted by an exponential. Unlike
    /// `far`, it resolves rates far below one window in the calibration set, so the threshold
    /// does not rest on the one or two highest calibration windows.
    TailFit(f64),
    /// A fixed value of `AS`.
    Fixed(f32),
}

/// Share of the calibration windows whose scores [`ThresholdRule::TailFit`] fits.
pub const TAIL_SHARE: f64 = 0.1;

impl Default for ThresholdRule {
    /// 0.01 % of normal windows, from the fitted tail: at 100 Hz (7200 windows an hour) at most
    /// 0.72 windows an hour above the threshold, so under one false alarm an hour even before
    /// the agent's hysteresis; a calibration set holds about 1000 windows, too few to read
    /// that rate off directly (`model/EXPERIMENTS.md`).
    fn default() -> Self {
        ThresholdRule::TailFit(1e-4)
    }
}

/// A threshold rule that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "`{given}` is not a threshold rule; expected far:RATE or tail:RATE (0 <= RATE < 1) or fixed:SCORE"
)]
pub struct ThresholdRuleError {
    /// What arrived.
    pub given: String,
}

impl std::str::FromStr for ThresholdRule {
    type Err = ThresholdRuleError;

    /// Parses `far:0.001`, `tail:0.0001` or `fixed:3.5` (the form stored in the bundle).
    fn from_str(text: &str) -> Result<ThresholdRule, ThresholdRuleError> {
        let bad = || ThresholdRuleError {
            given: text.to_owned(),
        };
        let (kind, value) = text.split_once(':').ok_or_else(bad)?;
        let rate = || value.parse().ok().filter(|r: &f64| (0.0..1.0).contains(r));
        match kind {
            "far" => rate().map(ThresholdRule::FalseAlarmRate),
            "tail" => rate().map(ThresholdRule::TailFit),
            "fixed" => value
                .parse()
                .ok()
                .filter(|v: &f32| v.is_finite())
                .map(ThresholdRule::Fixed),
            _ => None,
        }
        .ok_or_else(bad)
    }
}

impl std::fmt::Display for ThresholdRule {
    /// The stored form, e.g. `far:0.001`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ThresholdRule::FalseAlarmRate(r) => write!(f, "far:{r}"),
            ThresholdRule::TailFit(r) => write!(f, "tail:{r}"),
            ThresholdRule::Fixed(v) => write!(f, "fixed:{v}"),
        }
    }
}

impl TryFrom<String> for ThresholdRule {
    type Error = ThresholdRuleError;

    fn try_from(text: String) -> Result<ThresholdRule, ThresholdRuleError> {
        text.parse()
    }
}

impl From<ThresholdRule> for String {
    fn from(rule: ThresholdRule) -> String {
        rule.to_string()
    }
}

impl ThresholdRule {
    /// The threshold on `AS` this rule sets, from the calibration windows' stream scores
    /// (`sorted_scores`, ascending; computed only when the rule reads them) of a scoring rule
    /// that takes the worst of `compared_values` standardized values per window.
    pub fn apply(self, sorted_scores: impl FnOnce() -> Vec<f32>, compared_values: usize) -> f32 {
        match self {
            ThresholdRule::Fixed(v) => v,
            ThresholdRule::TailFit(rate) => tail_quantile(&sorted_scores(), rate),
            ThresholdRule::FalseAlarmRate(rate) => {
                let scores = sorted_scores();
                // At most floor(rate · n) calibration windows lie strictly above the threshold.
                let above = (rate * scores.len() as f64).floor() as usize;
                let empirical = scores
                    .len()
                    .checked_sub(above + 1)
                    .map_or(0.0, |i| scores[i]);
                // With fewer than 1/rate windows the rate cannot be resolved (the rule would
                // just pick the maximum): then AS, standardized on these windows, is held at
                // least to the standard normal's (1 - rate / k) quantile, where k standardized
                // values are compared per window (the union bound for the worst of k): 3.09
                // for the paper's single score at 0.001, 3.93 for the worst of 24.
                if (scores.len() as f64) * rate < 1.0 {
                    let k = compared_values.max(1) as f64;
                    empirical.max(normal_quantile(1.0 - rate / k) as f32)
                } else {
                    empirical
                }
            }
        }
    }
}

/// The score a share `rate` of windows exceeds, from `sorted` (ascending) calibration scores:
/// the excesses of the highest [`TAIL_SHARE`] (at least 10) over the next lower score are
/// fitted by an exponential (its maximum-likelihood scale is their mean excess), which is then
/// extrapolated, `u + scale · ln(share / rate)`. A rate inside the fitted share is read off the
/// scores directly. Never below the highest calibration score's neighbour `u`; 0 for no scores.
pub fn tail_quantile(sorted: &[f32], rate: f64) -> f32 {
    let len = sorted.len();
    let tail = ((len as f64 * TAIL_SHARE).ceil() as usize)
        .max(10)
        .min(len.saturating_sub(1));
    if tail == 0 {
        return sorted.last().copied().unwrap_or(0.0);
    }
    let u = sorted[len - tail - 1];
    let share = tail as f64 / len as f64;
    if rate >= share {
        let above = (rate * len as f64).floor() as usize;
        return sorted[len - above.min(len - 1) - 1];
    }
    let scale = sorted[len - tail..]
        .iter()
        .map(|s| f64::from(s - u))
        .sum::<f64>()
        / tail as f64;
    (f64::from(u) + scale * (share / rate.max(f64::MIN_POSITIVE)).ln()) as f32
}

/// The standard normal quantile function (Acklam's rational approximation, relative error
/// below 1.2e-9), for 0 < p < 1.
pub fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.383_577_518_672_69e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e1,
        1.615858368580409e2,
        -1.556989798598866e2,
        6.680131188771972e1,
        -1.328068155288572e1,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-3,
        3.224671290700398e-1,
        2.445134137142996,
        3.754408661907416,
    ];
    let p = p.clamp(1e-300, 1.0 - 1e-16);
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rules_round_trip_and_reject_nonsense() {
        for rule in [
            ThresholdRule::FalseAlarmRate(0.001),
            ThresholdRule::Fixed(3.5),
        ] {
            assert_eq!(rule.to_string().parse::<ThresholdRule>(), Ok(rule));
            let json = serde_json::to_string(&rule).unwrap();
            assert_eq!(serde_json::from_str::<ThresholdRule>(&json).unwrap(), rule);
        }
        for bad in [
            "far:2",
            "tail:1",
            "tail:-0.1",
            "tail:NaN",
            "fixed:NaN",
            "q:0.1",
            "far",
        ] {
            let err = bad.parse::<ThresholdRule>().unwrap_err().to_string();
            assert!(err.contains("expected far:RATE"), "{bad}: {err}");
        }
    }

    #[test]
    fn the_tail_fit_extrapolates_an_exponential_tail_beyond_the_calibration_windows() {
        // 900 scores spaced by the exact quantiles of a unit exponential: the score that a
        // share p exceeds is ln(1 / p).
        let n = 900;
        let sorted: Vec<f32> = (0..n)
            .map(|i| -(1.0 - (i as f64 + 0.5) / n as f64).ln() as f32)
            .collect();
        let expected = (1e4f64).ln() as f32;
        let fitted = tail_quantile(&sorted, 1e-4);
        assert!((fitted - expected).abs() < 0.15, "{fitted} vs {expected}");
        // Beyond the highest calibration score, where `far` would stop at the maximum.
        assert!(fitted > sorted[n - 1] + 1.0);
        // Lower rates give higher thresholds; a rate inside the fitted share is read off.
        assert!(tail_quantile(&sorted, 1e-5) > fitted);
        assert_eq!(tail_quantile(&sorted, 0.5), sorted[n / 2 - 1]);
        // Too few scores to fit a tail: no panic, and the rule is stored by name.
        assert_eq!(tail_quantile(&[], 1e-4), 0.0);
        assert_eq!(tail_quantile(&[2.0], 1e-4), 2.0);
        assert!(tail_quantile(&[1.0, 2.0, 3.0], 1e-4) >= 2.0);
        let rule: ThresholdRule = "tail:0.0001".parse().unwrap();
        assert_eq!(rule, ThresholdRule::TailFit(1e-4));
        assert_eq!(rule.to_string(), "tail:0.0001");
    }
}
