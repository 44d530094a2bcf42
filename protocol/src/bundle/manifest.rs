//! Everything about a model except its weights, its consistency checks and its signed encoding.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::{Architecture, BundleError, WindowSpec, MAX_DIMENSION};
use crate::codec::{
    check_finite, check_len, check_text, InvalidMessage, EXTENSIBLE_FORMAT, FORMAT_VERSION,
    OLDEST_FORMAT,
};
use crate::ids::{FleetId, RobotId};
use crate::inputs::InputChannels;
use crate::scoring::{ErrorScore, MAX_SMOOTHING_WINDOWS};

/// Per-channel standardization fitted on training normals: `x' = (x - mean) / std`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalization {
    /// Channel means, in manifest channel order.
    pub mean: Vec<f32>,
    /// Channel standard deviations (> 0), in manifest channel order.
    pub std: Vec<f32>,
}

/// Score calibration fitted on held-out training normals.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// Mean window L1 error of the calibration windows.
    pub mu: f32,
    /// Standard deviation of that error (> 0).
    pub sigma: f32,
    /// Alarm threshold on the anomaly score `(e - mu) / sigma`.
    pub threshold: f32,
    /// How the threshold was chosen, for people reading the manifest.
    pub threshold_rule: String,
    /// Number of calibration windows.
    pub windows: u64,
    /// How a window's errors become its score (the paper: [`ErrorScore::Total`]).
    pub error_score: ErrorScore,
    /// Consecutive windows whose scores are averaged before the threshold (1 = none, the
    /// paper; at most [`MAX_SMOOTHING_WINDOWS`]).
    pub smoothing_windows: u32,
}

impl Calibration {
    /// The anomaly score of one window from its residual `x - x̂` (`T x n`, step-major) and
    /// the residual's L1 norm `total`, before smoothing.
    #[inline]
    pub fn window_score(&self, residual: &[f32], n: usize, total: f32) -> f32 {
        self.error_score
            .score(residual, n, total, self.mu, self.sigma)
    }
}

/// What the model was trained on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingSummary {
    /// Task samples (cycles) used for training.
    pub samples: u64,
    /// Training windows.
    pub windows: u64,
    /// Robot clock of the first training frame, ns since the Unix epoch.
    pub data_start_ns: u64,
    /// Robot clock of the last training frame, ns since the Unix epoch.
    pub data_end_ns: u64,
    /// Epochs trained.
    pub epochs: u32,
    /// Wall time of the training, in seconds.
    pub duration_s: f32,
    /// Backend that trained it (e.g. "flex", "wgpu").
    pub backend: String,
}

/// Everything about a model except its weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// The robot the model is for.
    pub robot: RobotId,
    /// Monotonic version per robot, assigned by the trainer's registry.
    pub version: u64,
    /// The fleet whose trainer built it: one key may sign for several plants, and a robot of
    /// one must never run another's model (robot ids repeat across plants).
    pub fleet: FleetId,
    /// Wall clock at creation, ns since the Unix epoch.
    pub created_at_ns: u64,
    /// Generator sizes.
    pub architecture: Architecture,
    /// Windowing the model was trained with.
    pub window: WindowSpec,
    /// The reconstructed and scored channels, in order (normally [`crate::CHANNEL_NAMES`]).
    pub channels: Vec<String>,
    /// The context channels that condition the encoder and the decoder at every step, in order,
    /// after the reconstructed ones in every frame (empty for a torque-only model).
    pub context_channels: Vec<String>,
    /// The robot's joint names, axis 1 first, for a model trained on a ROS 2 robot's
    /// `JointState` (empty for every other source): an agent whose robot names its joints
    /// otherwise, or in another order, refuses the model rather than score joint 2 as joint 1.
    pub joints: Vec<String>,
    /// Normalization of every input: the reconstructed channels, then the context channels.
    pub normalization: Normalization,
    /// Score calibration and threshold.
    pub calibration: Calibration,
    /// Training data summary.
    pub training: TrainingSummary,
    /// Named evaluation figures (e.g. "calibration_false_alarm_rate"), sorted by name.
    pub metrics: BTreeMap<String, f64>,
    /// The oldest format whose agents can run this model: [`OLDEST_FORMAT`] unless it uses
    /// something a later format added. Format 7: written after the base fields (with the format
    /// that wrote them) only when above [`OLDEST_FORMAT`], so a format-6 agent reads every
    /// manifest it can run and refuses, as malformed, one it cannot; from format 7 on an agent
    /// refuses a model above its own format as [`BundleError::NeedsUpgrade`].
    #[serde(skip, default = "oldest_format")]
    pub min_format: u8,
}

fn oldest_format() -> u8 {
    OLDEST_FORMAT
}

impl Manifest {
    /// The model's inputs: [`Manifest::channels`] reconstructed, [`Manifest::context_channels`]
    /// as context.
    pub fn inputs(&self) -> InputChannels {
        InputChannels {
            reconstructed: self.channels.clone(),
            context: self.context_channels.clone(),
        }
    }
}

fn bad_manifest(field: &'static str, detail: String) -> InvalidMessage {
    InvalidMessage::OutOfRange { field, detail }
}

impl Manifest {
    /// Checks the manifest's internal consistency.
    pub fn validate(&self) -> Result<(), InvalidMessage> {
        let a = &self.architecture;
        for (field, v) in [
            ("architecture.hidden_size", a.hidden_size),
            ("architecture.latent_size", a.latent_size),
            ("architecture.flows", a.flows),
            ("architecture.lstm_layers", a.lstm_layers),
            ("window.length", self.window.length),
            ("window.stride", self.window.stride),
        ] {
            if v == 0 || v > MAX_DIMENSION {
                return Err(bad_manifest(
                    field,
                    format!("{v}, expected 1..={MAX_DIMENSION}"),
                ));
            }
        }
        if !(self.window.rate_hz.is_finite() && self.window.rate_hz > 0.0) {
            return Err(bad_manifest(
                "window.rate_hz",
                format!("{} Hz, expected a finite rate above 0", self.window.rate_hz),
            ));
        }
        for name in self.channels.iter().chain(&self.context_channels) {
            check_text("channels", name, 64)?;
        }
        let inputs = self.inputs();
        inputs.validate().map_err(InvalidMessage::Channels)?;
        if !self.joints.is_empty() {
            crate::agent_to_trainer::check_joint_names("joints", &self.joints)?;
        }
        let (n, width) = (inputs.n_reconstructed(), inputs.width());
        check_len("normalization.mean", width, self.normalization.mean.len())?;
        check_len("normalization.std", width, self.normalization.std.len())?;
        check_finite("normalization.mean", &self.normalization.mean)?;
        check_finite("normalization.std", &self.normalization.std)?;
        if let Some(s) = self.normalization.std.iter().find(|s| **s <= 0.0) {
            return Err(bad_manifest(
                "normalization.std",
                format!("{s}, expected > 0"),
            ));
        }
        let c = &self.calibration;
        check_finite("calibration", &[c.mu, c.sigma, c.threshold])?;
        if c.sigma <= 0.0 {
            return Err(bad_manifest(
                "calibration.sigma",
                format!("{}, expected > 0", c.sigma),
            ));
        }
        check_text("calibration.threshold_rule", &c.threshold_rule, 256)?;
        for (name, stats) in c.error_score.channel_stats() {
            let (mu, sigma) = match name {
                "l1" => (
                    "calibration.error_score.l1.mu",
                    "calibration.error_score.l1.sigma",
                ),
                "bias" => (
                    "calibration.error_score.bias.mu",
                    "calibration.error_score.bias.sigma",
                ),
                "band" => (
                    "calibration.error_score.band.mu",
                    "calibration.error_score.band.sigma",
                ),
                _ => (
                    "calibration.error_score.ripple.mu",
                    "calibration.error_score.ripple.sigma",
                ),
            };
            check_len(mu, n, stats.mu.len())?;
            check_len(sigma, n, stats.sigma.len())?;
            check_finite(mu, &stats.mu)?;
            check_finite(sigma, &stats.sigma)?;
            if let Some(s) = stats.sigma.iter().find(|s| **s <= 0.0) {
                return Err(bad_manifest(sigma, format!("{s}, expected > 0")));
            }
        }
        if !(1..=MAX_SMOOTHING_WINDOWS).contains(&c.smoothing_windows) {
            return Err(bad_manifest(
                "calibration.smoothing_windows",
                format!(
                    "{}, expected 1..={MAX_SMOOTHING_WINDOWS}",
                    c.smoothing_windows
                ),
            ));
        }
        check_text("training.backend", &self.training.backend, 64)?;
        check_finite("training.duration_s", &[self.training.duration_s])?;
        for (name, value) in &self.metrics {
            check_text("metrics", name, 128)?;
            if !value.is_finite() {
                return Err(bad_manifest("metrics", format!("{name} = {value}")));
            }
        }
        Ok(())
    }
}

/// The signed bytes of a manifest: its base fields, then, only for a model that needs more than
/// format 6, this build's format and [`Manifest::min_format`] (the extension fields of
/// `crate::codec::extensions`, which a manifest carries without a header).
pub(super) fn encode_manifest(manifest: &Manifest) -> Vec<u8> {
    let base = postcard::to_stdvec(manifest)
        .expect("postcard serializes a manifest into a Vec without failure");
    if manifest.min_format <= OLDEST_FORMAT {
        return base;
    }
    postcard::to_extend(&(FORMAT_VERSION, manifest.min_format), base)
        .expect("postcard serializes two bytes into a Vec without failure")
}

pub(super) fn decode_manifest(bytes: &[u8]) -> Result<Manifest, BundleError> {
    let malformed = |detail: String| BundleError::Malformed {
        detail: format!("manifest: {detail}"),
    };
    let (mut manifest, rest) =
        postcard::take_from_bytes::<Manifest>(bytes).map_err(|e| malformed(e.to_string()))?;
    if rest.is_empty() {
        return Ok(manifest);
    }
    let ((written_in, min_format), rest) = postcard::take_from_bytes::<(u8, u8)>(rest)
        .map_err(|e| malformed(format!("extension fields: {e}")))?;
    if written_in < EXTENSIBLE_FORMAT || min_format < OLDEST_FORMAT {
        return Err(malformed(format!(
            "extension fields written in format {written_in} with min_format {min_format}"
        )));
    }
    // Fields a newer format appended are skipped; from our own format or an older one, left
    // over bytes mean writer and reader disagree.
    if !rest.is_empty() && written_in <= FORMAT_VERSION {
        return Err(malformed(format!("{} trailing bytes", rest.len())));
    }
    manifest.min_format = min_format;
    Ok(manifest)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util;

    fn base() -> (Manifest, Vec<u8>) {
        let manifest = test_util::manifest(RobotId::new("arm-01").unwrap(), 3, 4);
        let bytes = postcard::to_stdvec(&manifest).unwrap();
        (manifest, bytes)
    }

    #[test]
    fn a_model_format_6_can_run_is_written_without_extension_fields() {
        let (manifest, bytes) = base();
        assert_eq!(encode_manifest(&manifest), bytes);
        assert_eq!(decode_manifest(&bytes).unwrap(), manifest);
    }

    #[test]
    fn min_format_round_trips_and_a_newer_writers_fields_are_skipped() {
        let (mut manifest, base) = base();
        manifest.min_format = 7;
        let bytes = encode_manifest(&manifest);
        assert_eq!(bytes[base.len()..], [FORMAT_VERSION, 7]);
        assert_eq!(decode_manifest(&bytes).unwrap(), manifest);

        let mut from_newer = base.clone();
        from_newer.extend([FORMAT_VERSION + 1, 7, 0x03, 0xaa, 0xbb, 0xcc]);
        assert_eq!(decode_manifest(&from_newer).unwrap(), manifest);

        let mut from_ours = base.clone();
        from_ours.extend([FORMAT_VERSION, 7, 0x01]);
        assert!(matches!(
            decode_manifest(&from_ours),
            Err(BundleError::Malformed { .. })
        ));
        let mut not_extensible = base;
        not_extensible.extend([6, 7]);
        assert!(matches!(
            decode_manifest(&not_extensible),
            Err(BundleError::Malformed { .. })
        ));
    }
}
