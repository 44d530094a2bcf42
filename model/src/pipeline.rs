//! The one function the CLI and the trainer service call: normal samples in, a trained and
//! calibrated model out; and the model to and from a bundle.

use std::time::Instant;

use burn::prelude::*;
use sentinel_protocol::bundle::{
    Calibration, Manifest, Normalization, TrainingSummary, UnsignedBundle, VerifiedBundle,
    WindowSpec,
};
use sentinel_protocol::channels::{CHANNEL_NAMES, N_CHANNELS};
use sentinel_protocol::ids::RobotId;
use sentinel_protocol::Rate;

use crate::calibration::{
    calibrate, holdout_split, window_scores, HoldOut, ScoringOptions, ThresholdRule,
};
use crate::data::{Frame, Normalizer, SampleWindows, Windowing, Windows};
use crate::export::{architecture, from_weights, to_weights, ImportError};
use crate::inference::{reconstruct, window_errors, Sampling, WindowErrors};
use crate::model::{Generator, ModelConfig};
use crate::training::{train, EpochStats, Progress, TrainingConfig};

/// What [`fit`] needs besides the data. Start from [`FitOptions::recommended`] or
/// [`FitOptions::paper`] and change what a caller configures with the `with_*` setters, so the
/// CLI and the trainer service build their options the same way.
#[derive(Debug, Clone)]
pub struct FitOptions {
    /// Rate of the frames.
    pub rate: Rate,
    /// Window length and stride.
    pub windowing: Windowing,
    /// Training hyper-parameters (the window length in `training.model` must match).
    pub training: TrainingConfig,
    /// Part of the training samples held out for calibration (default 0.2).
    pub calibration_fraction: f64,
    /// Which of them (default: a seeded random share).
    pub holdout: HoldOut,
    /// How the threshold is chosen.
    pub threshold: ThresholdRule,
    /// How window errors become scores (the paper: [`ScoringOptions::PAPER`]).
    pub scoring: ScoringOptions,
    /// Backend name recorded in the bundle.
    pub backend: String,
}

impl FitOptions {
    /// Our defaults at `rate`: the paper's hyper-parameters with
    /// [`TrainingConfig::RECOMMENDED_BATCH_SAMPLES`] samples per batch, scoring by
    /// [`ScoringOptions::RECOMMENDED`], a random 20 % calibration hold-out and a 0.1 %
    /// false-alarm threshold.
    pub fn recommended(rate: Rate) -> FitOptions {
        let windowing = Windowing::for_rate(rate);
        let model = ModelConfig::new().with_window(windowing.length);
        FitOptions {
            rate,
            windowing,
            training: TrainingConfig::recommended(rate, model),
            calibration_fraction: 0.2,
            holdout: HoldOut::Random,
            threshold: ThresholdRule::default(),
            scoring: ScoringOptions::RECOMMENDED,
            backend: "flex".into(),
        }
    }

    /// The paper exactly at `rate`: its preset (batches of 8 samples) and its total-error
    /// score, with a random calibration hold-out (the paper calibrates on test normals, which
    /// we never do).
    pub fn paper(rate: Rate) -> FitOptions {
        let recommended = FitOptions::recommended(rate);
        FitOptions {
            training: TrainingConfig::paper_preset(rate, recommended.training.model.clone()),
            scoring: ScoringOptions::PAPER,
            ..recommended
        }
    }

    /// Replaces the training hyper-parameters (keep `training.model.window` at the
    /// windowing's length).
    pub fn with_training(mut self, training: TrainingConfig) -> Self {
        self.training = training;
        self
    }

    /// Changes the training configuration in place: `options.map_training(|t| t.with_seed(7))`.
    pub fn map_training(mut self, f: impl FnOnce(TrainingConfig) -> TrainingConfig) -> Self {
        self.training = f(self.training);
        self
    }

    /// The share of training normals held out for calibration.
    pub fn with_calibration_fraction(mut self, fraction: f64) -> Self {
        self.calibration_fraction = fraction;
        self
    }

    /// Which training normals are held out.
    pub fn with_holdout(mut self, holdout: HoldOut) -> Self {
        self.holdout = holdout;
        self
    }

    /// How the threshold is chosen.
    pub fn with_threshold(mut self, threshold: ThresholdRule) -> Self {
        self.threshold = threshold;
        self
    }

    /// How window errors become scores.
    pub fn with_scoring(mut self, scoring: ScoringOptions) -> Self {
        self.scoring = scoring;
        self
    }

    /// The backend name recorded in the bundle.
    pub fn with_backend(mut self, backend: impl Into<String>) -> Self {
        self.backend = backend.into();
        self
    }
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
    /// Frame rate.
    pub rate: Rate,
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
    progress: Progress<'_>,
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
        rate: options.rate,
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
        self.calibration.threshold_rule = ThresholdRule::Fixed(threshold).to_string();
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
                rate_hz: self.rate.hz_f32(),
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
        rate: Rate,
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
            rate,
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
            rate: Rate::from_hz_f32(m.window.rate_hz)?,
            calibration: m.calibration.clone(),
            training: m.training.clone(),
            history: Vec::new(),
        })
    }
}
