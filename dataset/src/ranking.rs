//! Ranking metrics of anomaly scores: AUROC, average precision and ROC points. A score ranks
//! anomalous samples against normal ones; higher means more anomalous. Every scorer (the model,
//! the z-score baseline, a score file) is judged with these, so they live once, here.

/// Area under the ROC curve of `anomalous` scores against `normal` ones (Mann-Whitney U; ties
/// count half). 1 = perfect separation, 0.5 = chance; NaN when either side is empty.
pub fn auroc(normal: &[f64], anomalous: &[f64]) -> f64 {
    if normal.is_empty() || anomalous.is_empty() {
        return f64::NAN;
    }
    let mut wins = 0.0;
    for a in anomalous {
        for n in normal {
            wins += if a > n {
                1.0
            } else if a == n {
                0.5
            } else {
                0.0
            };
        }
    }
    wins / (normal.len() * anomalous.len()) as f64
}

/// Average precision (area under the precision-recall curve, step-wise) of `anomalous` scores
/// ranked against `normal` ones; tied scores enter together.
pub fn average_precision(normal: &[f64], anomalous: &[f64]) -> f64 {
    let mut all: Vec<(f64, bool)> = normal
        .iter()
        .map(|s| (*s, false))
        .chain(anomalous.iter().map(|s| (*s, true)))
        .collect();
    all.sort_by(|a, b| b.0.total_cmp(&a.0));
    let positives = anomalous.len() as f64;
    let (mut tp, mut fp, mut ap, mut last_recall) = (0f64, 0f64, 0f64, 0f64);
    let mut i = 0;
    while i < all.len() {
        let mut j = i;
        while j < all.len() && all[j].0 == all[i].0 {
            if all[j].1 {
                tp += 1.0
            } else {
                fp += 1.0
            }
            j += 1;
        }
        let recall = tp / positives;
        ap += (recall - last_recall) * tp / (tp + fp);
        last_recall = recall;
        i = j;
    }
    ap
}

/// ROC curve points (false positive rate, true positive rate) of `anomalous` vs `normal`, from
/// (0, 0) to (1, 1), one point per distinct score.
pub fn roc_points(normal: &[f32], anomalous: &[f32]) -> Vec<(f64, f64)> {
    let mut all: Vec<(f32, bool)> = normal
        .iter()
        .map(|s| (*s, false))
        .chain(anomalous.iter().map(|s| (*s, true)))
        .collect();
    all.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (n, p) = (normal.len().max(1) as f64, anomalous.len().max(1) as f64);
    let (mut tp, mut fp) = (0.0, 0.0);
    let mut out = vec![(0.0, 0.0)];
    for (i, (score, positive)) in all.iter().enumerate() {
        if *positive {
            tp += 1.0;
        } else {
            fp += 1.0;
        }
        // One point per distinct score: ties move both rates at once.
        if all.get(i + 1).is_none_or(|next| next.0 != *score) {
            out.push((fp / n, tp / p));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auroc_of_known_cases() {
        assert_eq!(auroc(&[0.0, 1.0], &[2.0, 3.0]), 1.0);
        assert_eq!(auroc(&[2.0, 3.0], &[0.0, 1.0]), 0.0);
        assert_eq!(auroc(&[1.0], &[1.0]), 0.5);
        assert!((auroc(&[0.0, 2.0], &[1.0, 3.0]) - 0.75).abs() < 1e-12);
        assert!(auroc(&[], &[1.0]).is_nan());
    }

    #[test]
    fn roc_runs_from_origin_to_one_and_separates_perfectly_when_scores_do() {
        let pts = roc_points(&[0.1, 0.2, 0.3], &[0.9, 0.8]);
        assert_eq!(pts.first(), Some(&(0.0, 0.0)));
        assert_eq!(pts.last(), Some(&(1.0, 1.0)));
        assert!(pts.contains(&(0.0, 1.0)), "{pts:?}");
        // A tie moves both rates in one step.
        assert_eq!(roc_points(&[0.5], &[0.5]), vec![(0.0, 0.0), (1.0, 1.0)]);
    }

    #[test]
    fn average_precision_of_known_rankings() {
        assert_eq!(average_precision(&[0.0, 1.0], &[2.0, 3.0]), 1.0);
        // Ranking: a(3) n(2) a(1): AP = 1·½ + ⅔·½.
        let ap = average_precision(&[2.0], &[3.0, 1.0]);
        assert!((ap - (0.5 + 1.0 / 3.0)).abs() < 1e-12, "{ap}");
    }
}
