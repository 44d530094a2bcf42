//! The work a trainer does for one robot, without the network: train and sign a version,
//! re-sign an old version for a rollback, measure drift.

use sentinel_protocol::clock::unix_now_ns;

use sentinel_dataset::Frames;
use sentinel_model::calibration::ScoringOptions;
use sentinel_model::inference::Sampling;
use sentinel_model::pipeline::{fit, FitError, FitOptions, TrainedModel};
use sentinel_model::training::no_progress;
use sentinel_model::Device;
use sentinel_protocol::bundle::{BundleError, UnsignedBundle, VerifyPolicy};
use sentinel_protocol::{InputSet, ModelBundle, RobotId, TrainerKey, TrustedKeys};

use crate::config::{Backend, TrainerConfig};
use crate::registry::VersionRecord;
use crate::trigger::Trigger;

/// A signed version, ready to publish and register.
#[derive(Debug)]
pub struct Published {
    /// The registry entry.
    pub record: VersionRecord,
    /// The signed bundle bytes.
    pub bundle: Vec<u8>,
    /// The model, for drift checks.
    pub model: TrainedModel,
}

/// Why a job produced no version.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    /// The backend asked for is not in this build.
    #[error(
        "--backend wgpu needs a trainer built with `--features wgpu` (see scripts/check-gpu.sh)"
    )]
    BackendNotBuilt,
    /// Training refused the data.
    #[error("training: {0}")]
    Fit(#[from] FitError),
    /// The bundle could not be made, or the old one to roll back to does not verify.
    #[error("bundle: {0}")]
    Bundle(#[from] BundleError),
    /// The settings a rollout trains with are out of range.
    #[error("settings: {0}")]
    Settings(#[from] crate::invalid_setting::InvalidSetting),
}

/// The burn device of a backend.
pub fn device(backend: Backend) -> Result<Device, JobError> {
    match backend {
        Backend::Cpu => Ok(sentinel_model::cpu_device()),
        #[cfg(feature = "wgpu")]
        Backend::Wgpu => Ok(sentinel_model::gpu_device()),
        #[cfg(not(feature = "wgpu"))]
        Backend::Wgpu => Err(JobError::BackendNotBuilt),
    }
}

/// The fit options the config describes for models reading `inputs`: the paper's preset for
/// the rate with the configured hyper-parameters and scoring (the same constructor the CLI
/// starts from).
pub fn fit_options(config: &TrainerConfig, inputs: InputSet) -> FitOptions {
    let t = &config.training;
    FitOptions::paper(config.rate_hz)
        .map_training(|training| {
            training
                .with_epochs(t.epochs)
                .with_batch_samples(t.batch_samples.max(1))
                .with_seed(t.seed)
                .with_shards(t.shards.max(1))
                .with_torque_masking(t.torque_masking.clamp(0.0, 1.0))
        })
        .with_inputs(inputs.channels())
        .with_calibration_fraction(t.calibration_fraction)
        .with_holdout(t.calibration_holdout)
        .with_threshold(t.threshold)
        .with_scoring(ScoringOptions {
            error: t.error_score,
            smoothing_windows: t.smoothing_windows,
            family_scale: t.family_scale,
        })
        .with_backend(match config.backend {
            Backend::Cpu => "flex",
            Backend::Wgpu => "wgpu",
        })
}

/// Makes the thread pool that training runs on (rayon's, which burn's CPU backend and the
/// sharded steps use) yield at `nice`: its threads set their level as they start. Called once,
/// before the first training; a pool built before (by another user in the process) keeps its
/// level, which is logged.
pub fn yield_training_pool(nice: i32) {
    if nice == 0 {
        return;
    }
    let built = rayon::ThreadPoolBuilder::new()
        .thread_name(|i| format!("training-{i}"))
        .start_handler(move |_| {
            if let Err(e) = sentinel_telemetry::priority::set_current_thread_nice(nice) {
                tracing::warn!(nice, error = %e, "a training thread keeps its nice level");
            }
        })
        .build_global();
    if let Err(e) = built {
        tracing::warn!(nice, error = %e, "training threads keep their nice level");
    }
}

/// Runs `work` (a training) on a thread of its own at `nice`, so the level never leaks into
/// threads that do other work; `None` if the work panicked.
pub async fn on_training_thread<T: Send + 'static>(
    nice: i32,
    work: impl FnOnce() -> T + Send + 'static,
) -> Option<T> {
    let (done, result) = tokio::sync::oneshot::channel();
    let spawned = std::thread::Builder::new()
        .name("training".into())
        .spawn(move || {
            if let Err(e) = sentinel_telemetry::priority::set_current_thread_nice(nice) {
                tracing::warn!(nice, error = %e, "the training thread keeps its nice level");
            }
            done.send(work()).ok();
        });
    match spawned {
        Ok(_) => result.await.ok(),
        Err(e) => {
            tracing::error!(error = %e, "starting a training thread");
            None
        }
    }
}

/// Trains, calibrates and signs version `version` of `robot` on `cycles`; `joints` are the
/// robot's joint names in axis order where its chunks named them (a ROS 2 robot), which the
/// bundle then names.
#[allow(clippy::too_many_arguments)]
pub fn train_version(
    robot: &RobotId,
    version: u64,
    trigger: Trigger,
    cycles: &[Frames],
    joints: Option<Vec<String>>,
    config: &TrainerConfig,
    key: &TrainerKey,
    device: &Device,
) -> Result<Published, JobError> {
    let options = fit_options(config, config.inputs_of(robot));
    let normal: Vec<&Frames> = cycles.iter().collect();
    let mut model = fit(&normal, &options, device, &no_progress)?;
    model.joints = joints.unwrap_or_default();
    let created_at_ns = unix_now_ns();
    let unsigned = model.to_bundle(config.fleet.clone(), robot.clone(), version, created_at_ns)?;
    let bundle = unsigned.sign(key).to_bytes();
    let record = VersionRecord {
        version,
        created_at_ns,
        trigger,
        rollback_of: None,
        threshold: model.calibration.threshold,
        calibration_windows: model.calibration.windows,
        train_windows: model.training.windows,
        duration_s: model.training.duration_s,
        ack: None,
        shadow: None,
        pruned_at_ns: None,
    };
    Ok(Published {
        record,
        bundle,
        model,
    })
}

/// Re-signs the weights and calibration of an earlier bundle (signed by a key in `trusted`,
/// e.g. one retired since) with `key` as a new `version` (versions stay monotonic, so agents
/// accept a rollback like any update).
pub fn rollback_version(
    old_bundle: &[u8],
    version: u64,
    key: &TrainerKey,
    trusted: &TrustedKeys,
) -> Result<(VersionRecord, Vec<u8>), JobError> {
    let old = ModelBundle::from_bytes(old_bundle)?.verify(trusted, &VerifyPolicy::default())?;
    let mut manifest = old.manifest.clone();
    let rollback_of = manifest.version;
    manifest.version = version;
    manifest.created_at_ns = unix_now_ns();
    manifest
        .metrics
        .insert("rollback_of_version".into(), rollback_of as f64);
    let record = VersionRecord {
        version,
        created_at_ns: manifest.created_at_ns,
        trigger: Trigger::Rollback,
        rollback_of: Some(rollback_of),
        threshold: manifest.calibration.threshold,
        calibration_windows: manifest.calibration.windows,
        train_windows: manifest.training.windows,
        duration_s: 0.0,
        ack: None,
        shadow: None,
        pruned_at_ns: None,
    };
    let bundle = UnsignedBundle::new(manifest, old.weights)?
        .sign(key)
        .to_bytes();
    Ok((record, bundle))
}

/// Mean anomaly score of the last `windows` windows of `recent` under `model` (deterministic).
/// A mean lets a short fault burst that slipped below the alarm move it; a median would not
/// (not changed here: the drift trigger's behaviour stays as it was).
pub fn drift_score(
    model: &TrainedModel,
    recent: &[Frames],
    windows: usize,
    device: &Device,
) -> Option<f32> {
    let (n, c) = model.shape();
    let mut all = sentinel_model::data::Windows::empty(model.windowing.length, n, c);
    for cycle in recent.iter().rev() {
        // The store holds the trainer's inputs; a model trained on other inputs (before a
        // change of input set) reads the torques alone, or cannot judge drift at all.
        let cut = match model.windows_of(cycle) {
            Ok(w) => w,
            Err(_) if c == 0 => model.windows_of(&cycle.without_context()).ok()?,
            Err(e) => {
                tracing::warn!(error = %e, "drift check skipped: the stored data lacks the model's inputs");
                return None;
            }
        };
        all.extend(&cut);
        if all.len() >= windows {
            break;
        }
    }
    if all.is_empty() {
        return None;
    }
    let scores = model
        .score_windows(&all, device, Sampling::Deterministic)
        .scores;
    Some(scores.iter().sum::<f32>() / scores.len() as f32)
}
