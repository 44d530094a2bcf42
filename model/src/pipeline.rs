//! The one function the CLI and the trainer service call: normal samples in, a trained and
//! calibrated model out; and the model to and from a bundle.

use std::time::Instant;

use burn::prelude::*;
use sentinel_dataset::Frames;
use sentinel_protocol::bundle::{
    Calibration, Manifest, Normalization, TrainingSummary, UnsignedBundle, VerifiedBundle,
    WindowSpec,
};
use sentinel_protocol::ids::{FleetId, RobotId};
use sentinel_protocol::{InputChannels, InputSet, Rate};

use crate::calibration::{
    calibrate, holdout_split, window_scores, HoldOut, ScoringOptions, ThresholdRule,
};
use crate::data::{Normalizer, SampleWindows, Windowing, Windows};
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
    /// What the model reconstructs and what conditions it (the frames passed to [`fit`] hold
    /// these channels in this order; `training.model`'s sizes follow them).
    pub inputs: InputChannels,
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
    /// [`TrainingConfig::RECOMMENDED_BATCH_SAMPLES`] samples per batch, the inputs of
    /// [`FitOptions::RECOMMENDED_INPUTS`], scoring by [`ScoringOptions::RECOMMENDED`], a random
    /// 20 % calibration hold-out and a 0.1 % false-alarm threshold.
    pub fn recommended(rate: Rate) -> FitOptions {
        let windowing = Windowing::for_rate(rate);
        let inputs = Self::RECOMMENDED_INPUTS.channels();
        let model = ModelConfig::new()
            .with_window(windowing.length)
            .with_channels(inputs.n_reconstructed())
            .with_context(inputs.n_context());
        FitOptions {
            rate,
            inputs,
            windowing,
            training: TrainingConfig::recommended(rate, model)
                .with_torque_masking(Self::RECOMMENDED_TORQUE_MASKING),
            calibration_fraction: 0.2,
            holdout: HoldOut::Random,
            threshold: ThresholdRule::default(),
            scoring: ScoringOptions::RECOMMENDED,
            backend: "flex".into(),
        }
    }

    /// The input set [`FitOptions::recommended`] trains on (chosen on the validation set, see
    /// `model/EXPERIMENTS.md`).
    pub const RECOMMENDED_INPUTS: InputSet = InputSet::TorquesKinematicsTarget;

    /// The share of training windows whose torques [`FitOptions::recommended`] hides from the
    /// encoder ([`TrainingConfig::torque_masking`]): all of them, so the model reconstructs
    /// what the motion explains (chosen on the validation set, `model/EXPERIMENTS.md`).
    pub const RECOMMENDED_TORQUE_MASKING: f64 = 1.0;

    /// The paper exactly at `rate`: its preset (batches of 8 samples), the torques alone and its
    /// total-error score, with a random calibration hold-out (the paper calibrates on test
    /// normals, which we never do).
    pub fn paper(rate: Rate) -> FitOptions {
        let recommended = FitOptions::recommended(rate).with_inputs(InputSet::Torques.channels());
        FitOptions {
            training: TrainingConfig::paper_preset(rate, recommended.training.model.clone()),
            scoring: ScoringOptions::PAPER,
            ..recommended
        }
    }

    /// Trains on `inputs` (the model's sizes follow them).
    pub fn with_inputs(mut self, inputs: InputChannels) -> Self {
        self.training.model = self
            .training
            .model
            .clone()
            .with_channels(inputs.n_reconstructed())
            .with_context(inputs.n_context());
        self.inputs = inputs;
        self
    }

    /// Cuts windows of another length and stride than the rate's (the model's window follows).
    pub fn with_windowing(mut self, windowing: Windowing) -> Self {
        self.training.model = self.training.model.clone().with_window(windowing.length);
        self.windowing = windowing;
        self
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
    /// A sample's frames do not hold the model's inputs.
    #[error("the model reads {expected_reconstructed} reconstructed and {expected_context} context channels per frame, a sample has {found_reconstructed} and {found_context}")]
    InputShape {
        /// N of the model.
        expected_reconstructed: usize,
        /// C of the model.
        expected_context: usize,
        /// N of the sample.
        found_reconstructed: usize,
        /// C of the sample.
        found_context: usize,
    },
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
    /// What it reconstructs and what conditions it.
    pub inputs: InputChannels,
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
    /// The robot's joint names, axis 1 first, when it was trained on a ROS 2 `JointState`
    /// (empty otherwise); the bundle names them ([`Manifest::joints`]).
    pub joints: Vec<String>,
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

/// Checks that `frames` hold `shape.0` reconstructed and `shape.1` context channels.
fn check_shape(frames: &Frames, shape: (usize, usize)) -> Result<(), FitError> {
    if (frames.n_reconstructed(), frames.n_context()) == shape {
        return Ok(());
    }
    Err(FitError::InputShape {
        expected_reconstructed: shape.0,
        expected_context: shape.1,
        found_reconstructed: frames.n_reconstructed(),
        found_context: frames.n_context(),
    })
}

/// Trains on `normal` samples (frames of `options.inputs` at `options.rate`), holding out a part
/// for calibration.
pub fn fit(
    normal: &[&Frames],
    options: &FitOptions,
    device: &Device,
    progress: Progress<'_>,
) -> Result<TrainedModel, FitError> {
    if normal.len() < 2 {
        return Err(FitError::TooFewSamples(normal.len()));
    }
    let shape = (options.inputs.n_reconstructed(), options.inputs.n_context());
    for frames in normal {
        check_shape(frames, shape)?;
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
    let fit_samples: Vec<&Frames> = fit_idx.iter().map(|i| normal[*i]).collect();
    let normalizer = Normalizer::fit(fit_samples.iter().copied());
    let train_windows = SampleWindows::new(
        fit_samples.iter().copied(),
        options.windowing,
        &normalizer,
        shape,
    );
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
        shape,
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
        inputs: options.inputs.clone(),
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
        joints: Vec::new(),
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
        normal: &[&Frames],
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
        for frames in normal {
            self.check_frames(frames)?;
        }
        let cal = SampleWindows::new(
            cal_idx.iter().map(|i| normal[*i]),
            self.windowing,
            &self.normalizer,
            self.shape(),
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

    /// `(N, C)`: reconstructed and context channels per frame.
    pub fn shape(&self) -> (usize, usize) {
        (self.inputs.n_reconstructed(), self.inputs.n_context())
    }

    /// Whether `frames` hold this model's inputs.
    pub fn check_frames(&self, frames: &Frames) -> Result<(), FitError> {
        check_shape(frames, self.shape())
    }

    /// Cuts and normalizes the windows of one sample (frames of [`TrainedModel::inputs`]).
    pub fn windows_of(&self, frames: &Frames) -> Result<Windows, FitError> {
        self.check_frames(frames)?;
        let (n, c) = self.shape();
        let mut w = Windows::empty(self.windowing.length, n, c);
        w.push_sample(frames, self.windowing, &self.normalizer);
        Ok(w)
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

    /// The manifest for `robot` of `fleet` at `version`.
    pub fn manifest(
        &self,
        fleet: FleetId,
        robot: RobotId,
        version: u64,
        created_at_ns: u64,
    ) -> Manifest {
        Manifest {
            robot,
            version,
            fleet,
            created_at_ns,
            architecture: architecture(&self.generator),
            window: WindowSpec {
                length: self.windowing.length as u32,
                stride: self.windowing.stride as u32,
                rate_hz: self.rate.hz_f32(),
            },
            channels: self.inputs.reconstructed.clone(),
            context_channels: self.inputs.context.clone(),
            joints: self.joints.clone(),
            normalization: Normalization {
                mean: self.normalizer.mean.clone(),
                std: self.normalizer.std.clone(),
            },
            calibration: self.calibration.clone(),
            training: self.training.clone(),
            metrics: Default::default(),
            min_format: sentinel_protocol::OLDEST_FORMAT,
        }
    }

    /// An unsigned bundle (sign it with the trainer's key to deploy).
    pub fn to_bundle(
        &self,
        fleet: FleetId,
        robot: RobotId,
        version: u64,
        created_at_ns: u64,
    ) -> Result<UnsignedBundle, sentinel_protocol::bundle::BundleError> {
        UnsignedBundle::new(
            self.manifest(fleet, robot, version, created_at_ns),
            to_weights(&self.generator),
        )
    }

    /// Wraps a torque-only generator trained elsewhere (e.g. by the original PyTorch code):
    /// normalization is fitted on all of `normal` (torque frames) and calibration on their
    /// windows.
    pub fn from_generator(
        generator: Generator,
        normal: &[&Frames],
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
        let inputs = InputSet::Torques.channels();
        let shape = (inputs.n_reconstructed(), 0);
        for frames in normal {
            check_shape(frames, shape)?;
        }
        let normalizer = Normalizer::fit(normal.iter().copied());
        let cal = SampleWindows::new(normal.iter().copied(), windowing, &normalizer, shape);
        let calibration = calibrate_on(&generator, &cal, threshold, scoring, device);
        Ok(TrainedModel {
            generator,
            inputs,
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
            joints: Vec::new(),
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
            m.channels.len(),
            m.context_channels.len(),
            m.window.length as usize,
            device,
        )?;
        Ok(TrainedModel {
            generator,
            inputs: m.inputs(),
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
            joints: m.joints.clone(),
        })
    }
}
