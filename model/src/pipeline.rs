//! The one function the CLI and the trainer service call: normal samples in, a trained and
//! calibrated model out; and the model to and from a bundle.

use std::time::Instant;

use burn::prelude::*;
use indicatif::ProgressBar;
use sentinel_protocol::bundle::{
    Calibration, Manifest, Normalization, TrainingSummary, UnsignedBundle, VerifiedBundle,
    WindowSpec,
};
use sentinel_protocol::channels::{CHANNEL_NAMES, N_CHANNELS};
use sentinel_protocol::ids::RobotId;

use crate::calibration::{
    calibrate, holdout_split, window_scores, HoldOut, ScoringOptions, ThresholdRule,
};
use crate::data::{Frame, Normalizer, SampleWindows, Windowing, Windows};
use crate::export::{architecture, from_weights, to_weights, ImportError};
use crate::inference::{reconstruct, window_errors, Sampling, WindowErrors};
use crate::model::Generator;
use crate::training::{train, EpochStats, TrainingConfig};

/// What [`fit`] needs besides the data.
#[derive(Debug, Clone)]
pub struct FitOptions {
    /// Rate of the frames, Hz.
    pub rate_hz: u32,
    /// Window length and stride.
    pub windowing: Windowing,
    /// Training hyper-parameters (the window length in `training.model` must match).
    pub training: TrainingConfig,
    /// Part of the training samples held out for calibration (default 0.2).
    pub calibration_fraction: f64,
    /// Which of them (default: the newest).
    pub holdout: HoldOut,
    /// How the threshold is chosen.
    pub threshold: ThresholdRule,
    /// How window errors become scores (the paper: [`ScoringOptions::PAPER`]).
    pub scoring: ScoringOptions,
    /// Backend name recorded in the bundle.
    pub backend: String,
}

/// Why [`fit`] refused.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    /// Fewer than two normal samples: nothing to both train and calibrate on.
    #[error("need at least 2 normal samples to train and calibrate, got {0}")]
    TooFewSamples(usize),
    /// The model's window length and the windowing disagree.
    #[error("the model is built for windows of {model} steps but windowing cuts {windowing}")]
    WindowMismatch {
        /// `training.model.window`.
        model: usize,
        /// `windowing.length`.
        windowing: usize,
    },
}

/// A trained, calibrated model with everything a bundle needs.
#[derive(Debug)]
pub struct TrainedModel {
    /// The generator (gradients off).
    pub generator: Generator,
    /// Input normalization fitted on the training part.
    pub normalizer: Normalizer,
    /// Window length and stride.
    pub windowing: Windowing,
    /// Frame rate, Hz.
    pub rate_hz: u32,
    /// `mu`, `sigma`, threshold.
    pub calibration: Calibration,
    /// What it was trained on.
    pub training: TrainingSummary,
    /// Losses per epoch (empty for a loaded model).
    pub history: Vec<EpochStats>,
}

/// Scores of some windows.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WindowScores {
    /// L1 errors and per-channel shares.
    pub errors: WindowErrors,
    /// `AS` per window.
    pub scores: Vec<f32>,
    /// The reconstructions (normalized), in window order.
    pub reconstructions: Windows,
}

/// Trains on `normal` samples (frames at `options.rate_hz`), holding out a part for calibration.
pub fn fit(
    normal: &[&[Frame]],
    options: &FitOptions,
    device: &Device,
    progress: &ProgressBar,
) -> Result<TrainedModel, FitError> {
    if normal.len() < 2 {
        return Err(FitError::TooFewSamples(normal.len()));
    }
    if options.training.model.window != options.windowing.length {
        return Err(FitError::WindowMismatch {
            model: options.training.model.window,
            windowing: options.windowing.length,
        });
    }
    let started = Instant::now();
    let (fit_idx, cal_idx) = holdout_split(
        normal.len(),
        options.calibration_fraction,
        options.training.seed,
        options.holdout,
    );
    let fit_samples: Vec<&[Frame]> = fit_idx.iter().map(|i| normal[*i]).collect();
    let normalizer = Normalizer::fit(fit_samples.iter().copied());
    let train_windows =
        SampleWindows::new(fit_samples.iter().copied(), options.windowing, &normalizer);
    tracing::info!(
        samples = fit_samples.len(),
        windows = train_windows.windows.len(),
        calibration_samples = cal_idx.len(),
        "training"
    );
    let outcome = train(&options.training, device, &train_windows, progress);
    let cal = SampleWindows::new(
        cal_idx.iter().map(|i| normal[*i]),
        options.windowing,
        &normalizer,
    );
    let calibration = calibrate_on(
        &outcome.generator,
        &cal,
        options.threshold,
        options.scoring,
        device,
    );
    Ok(TrainedModel {
        generator: outcome.generator,
        normalizer,
        windowing: options.windowing,
        rate_hz: options.rate_hz,
        calibration,
        training: TrainingSummary {
            samples: fit_samples.len() as u64,
            windows: train_windows.windows.len() as u64,
            data_start_ns: 0,
            data_end_ns: 0,
            epochs: options.training.epochs as u32,
            duration_s: started.elapsed().as_secs_f32(),
            backend: options.backend.clone(),
        },
        history: outcome.history,
    })
}

/// Scores the calibration samples' windows deterministically and fits the calibration.
fn calibrate_on(
    generator: &Generator,
    cal: &SampleWindows,
    threshold: ThresholdRule,
    scoring: ScoringOptions,
    device: &Device,
) -> Calibration {
    let rec = reconstruct(generator, &cal.windows, device, Sampling::Deterministic);
    calibrate(&cal.windows, &rec, &cal.sample_ranges(), threshold, scoring)
}

impl TrainedModel {
    /// Refits the calibration with `options`' threshold rule and scoring options, without
    /// retraining, on the samples that [`fit`] with the same `options` (fraction, seed,
    /// hold-out) held out of `normal`, so a model trained on these normals is still calibrated
    /// on windows it never trained on.
    pub fn recalibrate(
        &mut self,
        normal: &[&[Frame]],
        options: &FitOptions,
        device: &Device,
    ) -> Result<(), FitError> {
        if normal.len() < 2 {
            return Err(FitError::TooFewSamples(normal.len()));
        }
        let (_, cal_idx) = holdout_split(
            normal.len(),
            options.calibration_fraction,
            options.training.seed,
            options.holdout,
        );
        let cal = SampleWindows::new(
            cal_idx.iter().map(|i| normal[*i]),
            self.windowing,
            &self.normalizer,
        );
        self.calibration = calibrate_on(
            &self.generator,
            &cal,
            options.threshold,
            options.scoring,
            device,
        );
        Ok(())
    }

    /// Cuts and normalizes the windows of one sample.
    pub fn windows_of(&self, frames: &[Frame]) -> Windows {
        let mut w = Windows::empty(self.windowing.length);
        w.push_sample(frames, self.windowing, &self.normalizer);
        w
    }

    /// Scores already-normalized windows, each on its own (smoothing over consecutive windows,
    /// where the calibration asks for it, is [`crate::calibration::stream_scores`]).
    pub fn score_windows(
        &self,
        windows: &Windows,
        device: &Device,
        sampling: Sampling,
    ) -> WindowScores {
        let rec = reconstruct(&self.generator, windows, device, sampling);
        let errors = window_errors(windows, &rec);
        let scores = window_scores(&self.calibration, windows, &rec);
        WindowScores {
            errors,
            scores,
            reconstructions: rec,
        }
    }

    /// Re-applies a threshold rule to new calibration errors without retraining.
    pub fn set_threshold(&mut self, threshold: f32) {
        self.calibration.threshold = threshold;
        self.calibration.threshold_rule = ThresholdRule::Fixed(threshold).describe();
    }

    /// The manifest for `robot` at `version`.
    pub fn manifest(&self, robot: RobotId, version: u64, created_at_ns: u64) -> Manifest {
        Manifest {
            robot,
            version,
            created_at_ns,
            architecture: architecture(&self.generator),
            window: WindowSpec {
                length: self.windowing.length as u32,
                stride: self.windowing.stride as u32,
                rate_hz: self.rate_hz as f32,
            },
            channels: CHANNEL_NAMES.iter().map(|c| c.to_string()).collect(),
            normalization: Normalization {
                mean: self.normalizer.mean.clone(),
                std: self.normalizer.std.clone(),
            },
            calibration: self.calibration.clone(),
            training: self.training.clone(),
            metrics: Default::default(),
        }
    }

    /// An unsigned bundle (sign it with the trainer's key to deploy).
    pub fn to_bundle(
        &self,
        robot: RobotId,
        version: u64,
        created_at_ns: u64,
    ) -> Result<UnsignedBundle, sentinel_protocol::bundle::BundleError> {
        UnsignedBundle::new(
            self.manifest(robot, version, created_at_ns),
            to_weights(&self.generator),
        )
    }

    /// Wraps a generator trained elsewhere (e.g. by the original PyTorch code): normalization is
    /// fitted on all of `normal` and calibration on their windows.
    pub fn from_generator(
        generator: Generator,
        normal: &[&[Frame]],
        rate_hz: u32,
        windowing: Windowing,
        threshold: ThresholdRule,
        scoring: ScoringOptions,
        device: &Device,
    ) -> Result<TrainedModel, FitError> {
        if normal.is_empty() {
            return Err(FitError::TooFewSamples(0));
        }
        if let Some(t) = generator.window().filter(|t| *t != windowing.length) {
            return Err(FitError::WindowMismatch {
                model: t,
                windowing: windowing.length,
            });
        }
        let normalizer = Normalizer::fit(normal.iter().copied());
        let cal = SampleWindows::new(normal.iter().copied(), windowing, &normalizer);
        let calibration = calibrate_on(&generator, &cal, threshold, scoring, device);
        Ok(TrainedModel {
            generator,
            normalizer,
            windowing,
            rate_hz,
            calibration,
            training: TrainingSummary {
                samples: 0,
                windows: 0,
                data_start_ns: 0,
                data_end_ns: 0,
                epochs: 0,
                duration_s: 0.0,
                backend: "pytorch (imported)".into(),
            },
            history: Vec::new(),
        })
    }

    /// Loads a verified bundle onto `device`.
    pub fn from_bundle(
        bundle: &VerifiedBundle,
        device: &Device,
    ) -> Result<TrainedModel, ImportError> {
        let m = &bundle.manifest;
        let generator = from_weights(
            &bundle.weights,
            &m.architecture,
            N_CHANNELS,
            m.window.length as usize,
            device,
        )?;
        Ok(TrainedModel {
            generator,
            normalizer: Normalizer {
                mean: m.normalization.mean.clone(),
                std: m.normalization.std.clone(),
            },
            windowing: Windowing {
                length: m.window.length as usize,
                stride: m.window.stride as usize,
            },
            rate_hz: m.window.rate_hz.round() as u32,
            calibration: m.calibration.clone(),
            training: m.training.clone(),
            history: Vec::new(),
        })
    }
}
