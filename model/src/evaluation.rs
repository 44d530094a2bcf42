//! The paper's evaluation protocol on voraus-AD-format data: a sample's score is the maximum
//! `AS` over its windows (smoothed first where the calibration asks for it); per anomaly category, AUROC of its samples against all normal test
//! samples; plus AUPRC and false alarms per hour of normal operation at the model's threshold
//! (raised as an agent raises them, [`sentinel_protocol::alarm`]).

use burn::prelude::*;
use sentinel_dataset::ranking::{auroc, average_precision};
use sentinel_dataset::{Category, VorausSample};
use sentinel_protocol::alarm::{AlarmPolicy, Hysteresis, Transition};
use serde::Serialize;

use sentinel_protocol::Calibration;

use crate::calibration::{
    calibrate, stream_scores, window_scores, FamilyScale, ScoringOptions, ThresholdRule,
};
use crate::data::{SampleWindows, Windows};
use crate::inference::{reconstruct, Sampling};
use crate::pipeline::{FitError, TrainedModel};

/// One anomaly category's result.
#[derive(Debug, Clone, Serialize)]
pub struct CategoryResult {
    /// voraus-AD category code.
    pub code: i64,
    /// Its name.
    pub name: String,
    /// Test samples of that category.
    pub samples: usize,
    /// AUROC against the normal test samples, in [0, 1] (NaN without samples).
    pub auroc: f64,
    /// Average precision against the normal test samples.
    pub auprc: f64,
    /// Share of its samples whose score exceeds the threshold.
    pub detected: f64,
}

/// One test sample's score.
#[derive(Debug, Clone, Serialize)]
pub struct SampleScore {
    /// `sample` id.
    pub id: i64,
    /// Category code (12 = normal).
    pub category: i64,
    /// Maximum `AS` over its windows.
    pub score: f32,
}

/// The highest-scoring test window, for the reconstruction plot.
#[derive(Debug, Clone, Serialize)]
pub struct TopWindow {
    /// Sample id.
    pub sample: i64,
    /// Its category.
    pub category: i64,
    /// Window index within the sample.
    pub window: usize,
    /// `AS`.
    pub score: f32,
    /// Normalized input, `T · N` row-major.
    pub input: Vec<f32>,
    /// Normalized reconstruction, `T · N`.
    pub reconstruction: Vec<f32>,
}

/// The full report.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// Frame rate evaluated at.
    pub rate_hz: u32,
    /// Per anomaly category, in code order.
    pub per_category: Vec<CategoryResult>,
    /// Mean AUROC over categories with samples, in [0, 1].
    pub mean_auroc: f64,
    /// Average precision of all anomalies against the normal test samples.
    pub auprc_all: f64,
    /// Threshold on `AS` used for the counts below.
    pub threshold: f32,
    /// Normal test samples.
    pub normal_samples: usize,
    /// Hours of normal test operation.
    pub normal_hours: f64,
    /// Window onsets (a window above threshold after one below, or the first window) per hour
    /// of normal test operation.
    pub window_onsets_per_hour: f64,
    /// Alarms an agent would raise (the default [`AlarmPolicy`]: two consecutive windows above
    /// the threshold) per hour of normal test operation: the false alarms an operator sees.
    pub false_alarms_per_hour: f64,
    /// Every test sample's score.
    pub samples: Vec<SampleScore>,
    /// The highest-scoring window.
    pub top_window: Option<TopWindow>,
}

impl EvalReport {
    /// The per-category AUROCs in percent, with the mean, as a table.
    pub fn table(&self) -> String {
        let mut out = format!(
            "{:<34} {:>7} {:>9} {:>9} {:>9}\n",
            "category", "samples", "AUROC %", "AUPRC %", "detected"
        );
        for c in &self.per_category {
            out.push_str(&format!(
                "{:<34} {:>7} {:>9.2} {:>9.2} {:>8.1}%\n",
                format!("{} {}", c.code, c.name),
                c.samples,
                100.0 * c.auroc,
                100.0 * c.auprc,
                100.0 * c.detected
            ));
        }
        out.push_str(&format!(
            "{:<34} {:>7} {:>9.2} {:>9.2}\n",
            "mean",
            "",
            100.0 * self.mean_auroc,
            100.0 * self.auprc_all
        ));
        out.push_str(&format!(
            "threshold AS > {:.3}: {:.2} false alarms per hour (an agent's default hysteresis; {:.2} single-window onsets) over {:.2} h of normal test operation\n",
            self.threshold, self.false_alarms_per_hour, self.window_onsets_per_hour, self.normal_hours
        ));
        out
    }
}

/// Scores every test sample (read with the model's inputs, [`TrainedModel::inputs`]) and
/// computes the report.
pub fn evaluate(
    model: &TrainedModel,
    test: &[&VorausSample],
    device: &Device,
    sampling: Sampling,
) -> Result<EvalReport, FitError> {
    for s in test {
        model.check_frames(&s.frames)?;
    }
    let windows = SampleWindows::new(
        test.iter().map(|s| &s.frames),
        model.windowing,
        &model.normalizer,
        model.shape(),
    );
    let scored = model.score_windows(&windows.windows, device, sampling);
    // What an agent would have seen: smoothed within each sample where the calibration says so.
    let streamed = stream_scores(&model.calibration, &scored.scores, &windows.sample_ranges());
    Ok(report(
        model,
        test,
        &windows,
        &streamed,
        &scored.reconstructions,
    ))
}

/// The task phase of each window of `samples`: the `action` of its middle frame.
fn window_phases(model: &TrainedModel, samples: &[&VorausSample]) -> Vec<u8> {
    let w = model.windowing;
    samples
        .iter()
        .flat_map(|s| {
            w.starts(s.frames.len())
                .into_iter()
                .map(|start| s.action[(start + w.length / 2) % s.action.len().max(1)])
        })
        .collect()
}

/// Phase-aware scoring, measured against global statistics (`docs/model-spec.md` keeps global
/// ones unless this wins on validation): the model's scoring rule is calibrated once per task
/// phase (the `action` of a window's middle frame) on the `calibration` normals' windows of that
/// phase, and each test window is scored against its phase's statistics (a phase with fewer
/// than [`MIN_PHASE_WINDOWS`] calibration windows keeps the global ones). Scores are shifted
/// so that each phase's own threshold lands on the model's: the report's counts stay meaningful.
pub fn evaluate_phase_calibrated(
    model: &TrainedModel,
    calibration: &[&VorausSample],
    test: &[&VorausSample],
    device: &Device,
) -> Result<EvalReport, FitError> {
    for s in calibration.iter().chain(test) {
        model.check_frames(&s.frames)?;
    }
    let cut = |samples: &[&VorausSample]| {
        SampleWindows::new(
            samples.iter().map(|s| &s.frames),
            model.windowing,
            &model.normalizer,
            model.shape(),
        )
    };
    let (cal, tests) = (cut(calibration), cut(test));
    let cal_rec = reconstruct(
        &model.generator,
        &cal.windows,
        device,
        Sampling::Deterministic,
    );
    let (cal_phase, test_phase) = (
        window_phases(model, calibration),
        window_phases(model, test),
    );
    let rule: ThresholdRule = model.calibration.threshold_rule.parse().unwrap_or_default();
    let scoring = ScoringOptions {
        error: model.calibration.error_score.rule(),
        smoothing_windows: 1,
        family_scale: FamilyScale::default(),
    };
    let mut per_phase: Vec<Option<Calibration>> = vec![None; 256];
    for phase in 0..=u8::MAX {
        let picked: Vec<usize> = (0..cal.windows.len())
            .filter(|i| cal_phase[*i] == phase)
            .collect();
        if picked.len() < MIN_PHASE_WINDOWS {
            continue;
        }
        let take = |w: &Windows| {
            let mut out = Windows::empty(w.length, w.channels, w.context_channels);
            for i in &picked {
                out.data.extend_from_slice(w.window(*i));
                out.context.extend_from_slice(w.window_context(*i));
            }
            out
        };
        let ranges: Vec<std::ops::Range<usize>> = (0..picked.len()).map(|i| i..i + 1).collect();
        per_phase[usize::from(phase)] = Some(calibrate(
            &take(&cal.windows),
            &take(&cal_rec),
            &ranges,
            rule,
            scoring,
        ));
    }
    let scored = model.score_windows(&tests.windows, device, Sampling::Deterministic);
    let global = &model.calibration;
    let scores: Vec<f32> = (0..tests.windows.len())
        .map(|i| {
            let one = |w: &Windows| Windows {
                data: w.window(i).to_vec(),
                context: Vec::new(),
                ..Windows::empty(w.length, w.channels, 0)
            };
            match &per_phase[usize::from(test_phase[i])] {
                Some(c) => {
                    window_scores(c, &one(&tests.windows), &one(&scored.reconstructions))[0]
                        - c.threshold
                        + global.threshold
                }
                None => scored.scores[i],
            }
        })
        .collect();
    Ok(report(
        model,
        test,
        &tests,
        &scores,
        &scored.reconstructions,
    ))
}

/// Calibration windows a phase needs for statistics of its own.
pub const MIN_PHASE_WINDOWS: usize = 50;

/// The report of `test`'s windows scored `streamed` (in window order).
fn report(
    model: &TrainedModel,
    test: &[&VorausSample],
    windows: &SampleWindows,
    streamed: &[f32],
    reconstructions: &Windows,
) -> EvalReport {
    let threshold = model.calibration.threshold;

    let mut samples = Vec::with_capacity(test.len());
    let mut top: Option<(usize, usize)> = None;
    let mut onsets = 0usize;
    let mut alarms = 0usize;
    let mut normal_frames = 0usize;
    for (i, sample) in test.iter().enumerate() {
        let range = windows.range(i);
        let scores = &streamed[range.clone()];
        let max = scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        if let Some(best) = range
            .clone()
            .max_by(|a, b| streamed[*a].total_cmp(&streamed[*b]))
        {
            if top.is_none_or(|(_, w)| streamed[best] > streamed[w]) {
                top = Some((i, best));
            }
        }
        if !sample.anomaly {
            normal_frames += sample.frames.len();
            let mut above = false;
            let mut hysteresis = Hysteresis::new(AlarmPolicy::default());
            for s in scores {
                let now = *s > threshold;
                onsets += usize::from(now && !above);
                above = now;
                alarms += usize::from(hysteresis.update(now) == Some(Transition::Raised));
            }
        }
        samples.push(SampleScore {
            id: sample.id,
            category: sample.category,
            score: max,
        });
    }
    let normal: Vec<f64> = samples
        .iter()
        .zip(test)
        .filter(|(_, t)| !t.anomaly)
        .map(|(s, _)| f64::from(s.score))
        .collect();
    let of_category = |code: i64| -> Vec<f64> {
        samples
            .iter()
            .zip(test)
            .filter(|(_, t)| t.anomaly && t.category == code)
            .map(|(s, _)| f64::from(s.score))
            .collect()
    };
    let per_category: Vec<CategoryResult> = Category::ANOMALIES
        .iter()
        .map(|c| {
            let code = *c as i64;
            let anomalous = of_category(code);
            let (auroc_v, auprc_v) = if anomalous.is_empty() || normal.is_empty() {
                (f64::NAN, f64::NAN)
            } else {
                (
                    auroc(&normal, &anomalous),
                    average_precision(&normal, &anomalous),
                )
            };
            CategoryResult {
                code,
                name: c.name().to_string(),
                samples: anomalous.len(),
                auroc: auroc_v,
                auprc: auprc_v,
                detected: fraction_above(&anomalous, f64::from(threshold)),
            }
        })
        .collect();
    let valid: Vec<f64> = per_category
        .iter()
        .map(|c| c.auroc)
        .filter(|a| a.is_finite())
        .collect();
    let all_anomalous: Vec<f64> = samples
        .iter()
        .zip(test)
        .filter(|(_, t)| t.anomaly)
        .map(|(s, _)| f64::from(s.score))
        .collect();
    let normal_hours = normal_frames as f64 / f64::from(model.rate.hz()) / 3600.0;
    let per_hour = |count: usize| {
        if normal_hours > 0.0 {
            count as f64 / normal_hours
        } else {
            f64::NAN
        }
    };
    let top_window = top.map(|(i, w)| TopWindow {
        sample: test[i].id,
        category: test[i].category,
        window: w - windows.offsets[i],
        score: streamed[w],
        input: windows.windows.window(w).to_vec(),
        reconstruction: reconstructions.window(w).to_vec(),
    });
    EvalReport {
        rate_hz: model.rate.hz(),
        mean_auroc: valid.iter().sum::<f64>() / valid.len().max(1) as f64,
        auprc_all: if all_anomalous.is_empty() || normal.is_empty() {
            f64::NAN
        } else {
            average_precision(&normal, &all_anomalous)
        },
        per_category,
        threshold,
        normal_samples: normal.len(),
        normal_hours,
        window_onsets_per_hour: per_hour(onsets),
        false_alarms_per_hour: per_hour(alarms),
        samples,
        top_window,
    }
}

fn fraction_above(scores: &[f64], threshold: f64) -> f64 {
    if scores.is_empty() {
        return f64::NAN;
    }
    scores.iter().filter(|s| **s > threshold).count() as f64 / scores.len() as f64
}
