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
    /// per-window false-alarm rate on normal data held out from training.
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
            scores
                .len()
                .checked_sub(above + 1)
                .map_or(0.0, |i| scores[i])
        }
    };
    calibration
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
