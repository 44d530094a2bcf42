//! Calibration on held-out TRAINING normals (never the test set): `mu`, `sigma` of the window
//! L1 error, the anomaly score `AS = (e - mu) / sigma`, and a threshold chosen without labels.

use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use sentinel_protocol::bundle::Calibration;

/// How the alarm threshold on `AS` is chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ThresholdRule {
    /// The smallest threshold that at most `rate` of the calibration windows exceed: a target
    /// per-window false-alarm rate on normal data held out from training. With fewer than
    /// `1 / rate` calibration windows, at least the standard normal's `1 - rate` quantile.
    FalseAlarmRate(f64),
    /// A fixed value of `AS`.
    Fixed(f32),
}

impl Default for ThresholdRule {
    /// 0.1 % of normal windows: at 100 Hz (a window every 0.5 s) about 7 windows per hour above
    /// threshold before alarm hysteresis, which the agent's k-of-n policy removes.
    fn default() -> Self {
        ThresholdRule::FalseAlarmRate(0.001)
    }
}

impl ThresholdRule {
    /// Parses `far:0.001` or `fixed:3.5` (the form stored in the bundle).
    pub fn parse(text: &str) -> Option<ThresholdRule> {
        let (kind, value) = text.split_once(':')?;
        match kind {
            "far" => value
                .parse()
                .ok()
                .filter(|r: &f64| (0.0..1.0).contains(r))
                .map(ThresholdRule::FalseAlarmRate),
            "fixed" => value
                .parse()
                .ok()
                .filter(|v: &f32| v.is_finite())
                .map(ThresholdRule::Fixed),
            _ => None,
        }
    }

    /// The stored form, e.g. `far:0.001`.
    pub fn describe(&self) -> String {
        match self {
            ThresholdRule::FalseAlarmRate(r) => format!("far:{r}"),
            ThresholdRule::Fixed(v) => format!("fixed:{v}"),
        }
    }
}

/// Splits `n` samples into (fit, calibration) index sets, `fraction` of them (at least one when
/// `n >= 2`) held out for calibration, seeded.
pub fn holdout_split(n: usize, fraction: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut order: Vec<usize> = (0..n).collect();
    order.shuffle(&mut StdRng::seed_from_u64(seed ^ 0xCA11_B8A7));
    let held =
        ((n as f64 * fraction).round() as usize).clamp(usize::from(n >= 2), n.saturating_sub(1));
    let calibration = order.split_off(n - held);
    order.sort_unstable();
    let mut calibration = calibration;
    calibration.sort_unstable();
    (order, calibration)
}

/// Fits `mu` and `sigma` (population) on calibration window errors and applies `rule`.
pub fn calibrate(errors: &[f32], rule: ThresholdRule) -> Calibration {
    let n = errors.len().max(1) as f64;
    let mu = errors.iter().map(|e| f64::from(*e)).sum::<f64>() / n;
    let var = errors
        .iter()
        .map(|e| (f64::from(*e) - mu).powi(2))
        .sum::<f64>()
        / n;
    let sigma = var.sqrt().max(1e-6);
    let mut calibration = Calibration {
        mu: mu as f32,
        sigma: sigma as f32,
        threshold: 0.0,
        threshold_rule: rule.describe(),
        windows: errors.len() as u64,
    };
    calibration.threshold = match rule {
        ThresholdRule::Fixed(v) => v,
        ThresholdRule::FalseAlarmRate(rate) => {
            let mut scores: Vec<f32> = errors
                .iter()
                .map(|e| anomaly_score(&calibration, *e))
                .collect();
            scores.sort_by(f32::total_cmp);
            // At most floor(rate · n) calibration windows lie strictly above the threshold.
            let above = (rate * scores.len() as f64).floor() as usize;
            let empirical = scores
                .len()
                .checked_sub(above + 1)
                .map_or(0.0, |i| scores[i]);
            // With fewer than 1/rate windows the rate cannot be resolved (the rule would just
            // pick the maximum): then AS, standardized on these windows, is held at least to
            // the standard normal's (1 - rate) quantile, e.g. 3.09 for 0.001.
            if (scores.len() as f64) * rate < 1.0 {
                empirical.max(normal_quantile(1.0 - rate) as f32)
            } else {
                empirical
            }
        }
    };
    calibration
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

/// `AS = (e - mu) / sigma`.
pub fn anomaly_score(calibration: &Calibration, error: f32) -> f32 {
    (error - calibration.mu) / calibration.sigma
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_threshold_meets_its_false_alarm_rate() {
        let errors: Vec<f32> = (0..1000).map(|i| i as f32).collect();
        let c = calibrate(&errors, ThresholdRule::FalseAlarmRate(0.01));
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
        let c = calibrate(&errors, ThresholdRule::FalseAlarmRate(0.001));
        assert!((c.threshold - 3.0902).abs() < 1e-3, "{}", c.threshold);
    }

    #[test]
    fn rules_round_trip_and_reject_nonsense() {
        for rule in [
            ThresholdRule::FalseAlarmRate(0.001),
            ThresholdRule::Fixed(3.5),
        ] {
            assert_eq!(ThresholdRule::parse(&rule.describe()), Some(rule));
        }
        for bad in ["far:2", "fixed:NaN", "q:0.1", "far"] {
            assert_eq!(ThresholdRule::parse(bad), None, "{bad}");
        }
    }

    #[test]
    fn holdout_is_disjoint_and_covers_everything() {
        let (fit, cal) = holdout_split(10, 0.2, 7);
        assert_eq!(cal.len(), 2);
        let mut all: Vec<usize> = fit.iter().chain(&cal).copied().collect();
        all.sort_unstable();
        assert_eq!(all, (0..10).collect::<Vec<_>>());
        assert_eq!(holdout_split(10, 0.2, 7), (fit, cal), "seeded");
    }
}
