//! The model bundle: what a trainer ships to an agent.
//!
//! A bundle is a [`Manifest`], the generator's weights as named f32 tensors in safetensors format
//! (PyTorch state_dict names and `(out, in)` layouts, see [`expected_tensors`]), and an ed25519
//! signature by the trainer over both. On the wire it is one [`Message`] of kind
//! [`MessageKind::ModelBundle`] whose body holds the manifest *bytes*, the safetensors bytes, the
//! signer's public key and the signature: the signature covers exact bytes, and nothing inside is
//! parsed before it has been checked against a trusted key.
//!
//! Flow: [`UnsignedBundle::new`] (checks everything a verifier checks, so a trainer cannot build
//! what agents reject) → [`UnsignedBundle::sign`] → [`ModelBundle::to_bytes`] → wire →
//! [`ModelBundle::from_bytes`] → [`ModelBundle::verify`] → [`VerifiedBundle`]. Only a
//! `VerifiedBundle` exposes weights, so an agent cannot run an unsigned model by mistake.

use std::collections::BTreeMap;

use ed25519_dalek::{Signature, Signer};
use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};

use crate::agent_to_trainer::RejectReason;
use crate::codec::{
    self, check_finite, check_len, check_text, DecodeError, DecodeLimits, InvalidMessage, Message,
    MessageKind,
};
use crate::ids::{FleetId, RobotId};
use crate::inputs::InputChannels;
use crate::scoring::{ErrorScore, MAX_SMOOTHING_WINDOWS};
use crate::signing::{PublicKey, TrainerKey, TrustedKeys};

/// Domain separation for bundle signatures: a signature made for anything else (another message
/// type, a future bundle format) can never verify as a bundle of this format.
pub const SIGNATURE_DOMAIN: &[u8] = b"sentinel/model-bundle/v1\0";

/// Largest window length or layer width a manifest may declare. Bounds what a manifest can make
/// a verifier allocate for shape checks.
pub const MAX_DIMENSION: u32 = 4096;

/// Sizes of the Sparse MAF-AAE generator (see `docs/model-spec.md`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Architecture {
    /// LSTM hidden size `H` (the spec: 2N = 24).
    pub hidden_size: u32,
    /// Latent size `L` (the spec: 2N = 24).
    pub latent_size: u32,
    /// Number of MADE flows (the spec: 4).
    pub flows: u32,
    /// LSTM layers in the encoder and in the decoder (the spec: 2).
    pub lstm_layers: u32,
}

impl Architecture {
    /// The published architecture for `n_channels` inputs.
    pub fn sparse_maf_aae(n_channels: usize) -> Self {
        let width = 2 * n_channels as u32;
        Architecture {
            hidden_size: width,
            latent_size: width,
            flows: 4,
            lstm_layers: 2,
        }
    }
}

/// How windows are cut from the stream.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WindowSpec {
    /// Window length `T_W` in frames.
    pub length: u32,
    /// Stride `T_S` in frames.
    pub stride: u32,
    /// Frame rate the model expects, in Hz (after downsampling).
    pub rate_hz: f32,
}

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

/// Which triangle of a square MAF weight may be non-zero, in PyTorch `(out, in)` layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MadeMask {
    /// `w[o][i]` non-zero only where `o < i` (the MADE's first map, "encoder").
    StrictlyUpper,
    /// `w[o][i]` non-zero only where `o <= i` (the MADE's second map, "decoder").
    Upper,
}

impl MadeMask {
    /// Whether entry `(out, inp)` may be non-zero.
    pub fn allows(self, out: usize, inp: usize) -> bool {
        match self {
            MadeMask::StrictlyUpper => out < inp,
            MadeMask::Upper => out <= inp,
        }
    }
}

/// One tensor a generator must have.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorSpec {
    /// state_dict name.
    pub name: String,
    /// Shape in PyTorch layout.
    pub shape: Vec<usize>,
    /// The MADE mask, for MAF weights.
    pub mask: Option<MadeMask>,
}

/// The tensors of the Sparse MAF-AAE generator, with the original PyTorch module's state_dict
/// names and shapes, for `n_channels` reconstructed channels, `n_context` context channels and
/// windows of `window_len` steps. Context enters both LSTMs' first layer: the encoder reads
/// `[x_t, c_t]` (`N + C` inputs), the decoder `[z_t, c_t]` (`L + C`); with `n_context = 0` the
/// shapes are the original's exactly.
pub fn expected_tensors(
    architecture: &Architecture,
    n_channels: usize,
    n_context: usize,
    window_len: usize,
) -> Vec<TensorSpec> {
    let h = architecture.hidden_size as usize;
    let l = architecture.latent_size as usize;
    let spec = |name: String, shape: Vec<usize>| TensorSpec {
        name,
        shape,
        mask: None,
    };
    let mut out = Vec::new();
    let mut lstm = |prefix: &str, input: usize| {
        for layer in 0..architecture.lstm_layers as usize {
            let in_size = if layer == 0 { input } else { h };
            out.push(spec(
                format!("{prefix}.weight_ih_l{layer}"),
                vec![4 * h, in_size],
            ));
            out.push(spec(format!("{prefix}.weight_hh_l{layer}"), vec![4 * h, h]));
            out.push(spec(format!("{prefix}.bias_ih_l{layer}"), vec![4 * h]));
            out.push(spec(format!("{prefix}.bias_hh_l{layer}"), vec![4 * h]));
        }
    };
    lstm("encoder.lstm", n_channels + n_context);
    lstm("decoder.lstm", l + n_context);
    for head in ["mean", "log_var"] {
        out.push(spec(format!("encoder.{head}.weight"), vec![l, h]));
        out.push(spec(format!("encoder.{head}.bias"), vec![l]));
    }
    for flow in 0..architecture.flows as usize {
        for (part, mask) in [
            ("encoder", MadeMask::StrictlyUpper),
            ("decoder", MadeMask::Upper),
        ] {
            out.push(TensorSpec {
                name: format!("encoder.maf.made_layers.{flow}.{part}.weight"),
                shape: vec![window_len, window_len],
                mask: Some(mask),
            });
        }
    }
    out.push(spec(
        "decoder.reconstruction.weight".into(),
        vec![n_channels, h],
    ));
    out.push(spec("decoder.reconstruction.bias".into(), vec![n_channels]));
    out.sort_by(|a, b| a.name.cmp(&b.name));
    out
}

/// A dense f32 tensor, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    /// Dimensions.
    pub shape: Vec<usize>,
    /// `shape.iter().product()` values, row-major.
    pub data: Vec<f32>,
}

/// Named tensors, sorted by name.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Weights(BTreeMap<String, Tensor>);

impl Weights {
    /// No tensors.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds (or replaces) a tensor; `data.len()` must equal the product of `shape`.
    pub fn insert(
        &mut self,
        name: impl Into<String>,
        shape: Vec<usize>,
        data: Vec<f32>,
    ) -> Result<(), BundleError> {
        let name = name.into();
        let expected: usize = shape.iter().product();
        if expected != data.len() {
            return Err(BundleError::WrongShape {
                name,
                expected: shape,
                found: vec![data.len()],
            });
        }
        self.0.insert(name, Tensor { shape, data });
        Ok(())
    }

    /// Removes a tensor.
    pub fn remove(&mut self, name: &str) -> Option<Tensor> {
        self.0.remove(name)
    }

    /// A tensor by name.
    pub fn get(&self, name: &str) -> Option<&Tensor> {
        self.0.get(name)
    }

    /// Mutable access to a tensor by name.
    pub fn get_mut(&mut self, name: &str) -> Option<&mut Tensor> {
        self.0.get_mut(name)
    }

    /// Tensors in name order.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &Tensor)> {
        self.0.iter().map(|(k, v)| (k.as_str(), v))
    }

    /// Number of tensors.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// Whether there are no tensors.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Serializes to safetensors (f32, little-endian), loadable by PyTorch's `safetensors`.
    pub fn to_safetensors(&self) -> Vec<u8> {
        let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = self
            .0
            .iter()
            .map(|(name, t)| {
                let raw = t.data.iter().flat_map(|v| v.to_le_bytes()).collect();
                (name.clone(), t.shape.clone(), raw)
            })
            .collect();
        let views = bytes.iter().map(|(name, shape, raw)| {
            let view = TensorView::new(Dtype::F32, shape.clone(), raw)
                .expect("data length equals the shape's product, checked by Weights::insert");
            (name.as_str(), view)
        });
        safetensors::serialize(views, None)
            .expect("serializing well-formed f32 views into memory cannot fail")
    }

    /// Parses safetensors bytes; every tensor must be f32.
    pub fn from_safetensors(bytes: &[u8]) -> Result<Self, BundleError> {
        Ok(Self::from_safetensors_selected(bytes, |_| true)?.0)
    }

    /// Parses the tensors of safetensors bytes whose names `keep` accepts (they must be f32);
    /// returns them and the sorted names of the others (e.g. a PyTorch state_dict's buffers).
    pub fn from_safetensors_selected(
        bytes: &[u8],
        keep: impl Fn(&str) -> bool,
    ) -> Result<(Self, Vec<String>), BundleError> {
        let file = SafeTensors::deserialize(bytes).map_err(|e| BundleError::Malformed {
            detail: format!("weights are not valid safetensors: {e}"),
        })?;
        let mut weights = Weights::new();
        let mut skipped = Vec::new();
        for (name, view) in file.iter() {
            if !keep(name) {
                skipped.push(name.to_owned());
                continue;
            }
            if view.dtype() != Dtype::F32 {
                return Err(BundleError::WrongDtype {
                    name: name.to_owned(),
                    found: format!("{:?}", view.dtype()),
                });
            }
            let data = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            weights.insert(name, view.shape().to_vec(), data)?;
        }
        skipped.sort();
        Ok((weights, skipped))
    }

    /// Checks the tensors against the architecture: names, shapes, finiteness and MADE masks.
    pub fn check(
        &self,
        architecture: &Architecture,
        n_channels: usize,
        n_context: usize,
        window_len: usize,
    ) -> Result<(), BundleError> {
        let specs = expected_tensors(architecture, n_channels, n_context, window_len);
        for spec in &specs {
            let tensor = self
                .get(&spec.name)
                .ok_or_else(|| BundleError::MissingTensor {
                    name: spec.name.clone(),
                })?;
            if tensor.shape != spec.shape {
                return Err(BundleError::WrongShape {
                    name: spec.name.clone(),
                    expected: spec.shape.clone(),
                    found: tensor.shape.clone(),
                });
            }
            if let Some(index) = tensor.data.iter().position(|v| !v.is_finite()) {
                return Err(BundleError::NonFinite {
                    name: spec.name.clone(),
                    index,
                });
            }
            if let Some(mask) = spec.mask {
                let cols = spec.shape[1];
                if let Some(pos) = tensor
                    .data
                    .iter()
                    .enumerate()
                    .position(|(k, v)| *v != 0.0 && !mask.allows(k / cols, k % cols))
                {
                    return Err(BundleError::MaskViolation {
                        name: spec.name.clone(),
                        row: pos / cols,
                        col: pos % cols,
                    });
                }
            }
        }
        if let Some((name, _)) = self.iter().find(|(name, _)| {
            specs
                .binary_search_by(|s| s.name.as_str().cmp(name))
                .is_err()
        }) {
            return Err(BundleError::UnexpectedTensor {
                name: name.to_owned(),
            });
        }
        Ok(())
    }
}

/// Why a bundle was refused. Each failure a verifier can detect has its own variant.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BundleError {
    /// The payload is not a decodable bundle message.
    #[error("bundle payload: {0}")]
    Decode(#[from] DecodeError),
    /// Signed content that does not parse (manifest or safetensors).
    #[error("malformed bundle: {detail}")]
    Malformed {
        /// What failed to parse.
        detail: String,
    },
    /// Signed by a key that is not in the trusted set.
    #[error("bundle signed by untrusted key {signer}")]
    UntrustedKey {
        /// The signer's public key, hex.
        signer: String,
    },
    /// The signature does not verify: manifest or weights were changed after signing, or the
    /// signature itself was damaged.
    #[error("bundle signature does not verify (tampered or corrupted)")]
    BadSignature,
    /// The manifest is inconsistent.
    #[error("bundle manifest is invalid: {0}")]
    BadManifest(InvalidMessage),
    /// Built for another fleet.
    #[error("bundle is for fleet {found}, this robot is in fleet {expected}")]
    WrongFleet {
        /// The verifier's fleet.
        expected: FleetId,
        /// The fleet in the manifest.
        found: FleetId,
    },
    /// Built for another robot.
    #[error("bundle is for robot {found}, this is robot {expected}")]
    WrongRobot {
        /// The robot verifying it.
        expected: RobotId,
        /// The robot in the manifest.
        found: RobotId,
    },
    /// Older than the minimum version the verifier accepts.
    #[error("bundle version {found} is older than the minimum accepted version {minimum}")]
    StaleVersion {
        /// Version in the manifest.
        found: u64,
        /// The verifier's minimum.
        minimum: u64,
    },
    /// A tensor the architecture requires is absent.
    #[error("bundle lacks tensor {name}")]
    MissingTensor {
        /// Its state_dict name.
        name: String,
    },
    /// A tensor the architecture does not have.
    #[error("bundle has unexpected tensor {name}")]
    UnexpectedTensor {
        /// Its name.
        name: String,
    },
    /// A tensor has the wrong shape.
    #[error("tensor {name} has shape {found:?}, expected {expected:?}")]
    WrongShape {
        /// Its name.
        name: String,
        /// The architecture's shape.
        expected: Vec<usize>,
        /// The shape that arrived.
        found: Vec<usize>,
    },
    /// A tensor is not f32.
    #[error("tensor {name} has dtype {found}, expected F32")]
    WrongDtype {
        /// Its name.
        name: String,
        /// The dtype that arrived.
        found: String,
    },
    /// A weight is NaN or infinite.
    #[error("tensor {name} has a non-finite value at flat index {index}")]
    NonFinite {
        /// Its name.
        name: String,
        /// Flat index of the first bad value.
        index: usize,
    },
    /// A MAF weight is non-zero where the MADE mask forbids it.
    #[error("tensor {name} is non-zero at ({row}, {col}), which its MADE mask forbids")]
    MaskViolation {
        /// Its name.
        name: String,
        /// Output index.
        row: usize,
        /// Input index.
        col: usize,
    },
}

impl BundleError {
    /// The reason code an agent acks with (and labels its rejection metric by).
    pub fn reason(&self) -> RejectReason {
        match self {
            BundleError::Decode(_) | BundleError::Malformed { .. } => RejectReason::Malformed,
            BundleError::UntrustedKey { .. } => RejectReason::UntrustedKey,
            BundleError::BadSignature => RejectReason::BadSignature,
            BundleError::BadManifest(_) => RejectReason::BadManifest,
            BundleError::WrongFleet { .. } => RejectReason::WrongFleet,
            BundleError::WrongRobot { .. } => RejectReason::WrongRobot,
            BundleError::StaleVersion { .. } => RejectReason::StaleVersion,
            BundleError::MissingTensor { .. } => RejectReason::MissingTensor,
            BundleError::UnexpectedTensor { .. } => RejectReason::UnexpectedTensor,
            BundleError::WrongShape { .. } | BundleError::WrongDtype { .. } => {
                RejectReason::WrongShape
            }
            BundleError::NonFinite { .. } => RejectReason::NonFinite,
            BundleError::MaskViolation { .. } => RejectReason::MaskViolation,
        }
    }
}

fn encode_manifest(manifest: &Manifest) -> Vec<u8> {
    postcard::to_stdvec(manifest)
        .expect("postcard serializes a manifest into a Vec without failure")
}

fn decode_manifest(bytes: &[u8]) -> Result<Manifest, BundleError> {
    let malformed = |detail: String| BundleError::Malformed {
        detail: format!("manifest: {detail}"),
    };
    let (manifest, rest) =
        postcard::take_from_bytes::<Manifest>(bytes).map_err(|e| malformed(e.to_string()))?;
    if !rest.is_empty() {
        return Err(malformed(format!("{} trailing bytes", rest.len())));
    }
    Ok(manifest)
}

/// The exact bytes a signature covers: domain, then each part with its length, so no byte can
/// move from one part to the other without breaking the signature.
fn signed_message(manifest: &[u8], weights: &[u8]) -> Vec<u8> {
    let mut msg = Vec::with_capacity(SIGNATURE_DOMAIN.len() + 16 + manifest.len() + weights.len());
    msg.extend_from_slice(SIGNATURE_DOMAIN);
    msg.extend_from_slice(&(manifest.len() as u64).to_le_bytes());
    msg.extend_from_slice(manifest);
    msg.extend_from_slice(&(weights.len() as u64).to_le_bytes());
    msg.extend_from_slice(weights);
    msg
}

/// A complete, consistent bundle that has not been signed yet.
#[derive(Debug, Clone, PartialEq)]
pub struct UnsignedBundle {
    manifest: Manifest,
    weights: Weights,
}

impl UnsignedBundle {
    /// Checks the manifest and the weights exactly as [`ModelBundle::verify`] will.
    pub fn new(manifest: Manifest, weights: Weights) -> Result<Self, BundleError> {
        manifest.validate().map_err(BundleError::BadManifest)?;
        weights.check(
            &manifest.architecture,
            manifest.channels.len(),
            manifest.context_channels.len(),
            manifest.window.length as usize,
        )?;
        Ok(Self { manifest, weights })
    }

    /// Skips the checks, to build the broken-but-signed bundles that verifier tests need.
    #[cfg(feature = "test-util")]
    pub fn new_unchecked(manifest: Manifest, weights: Weights) -> Self {
        Self { manifest, weights }
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The weights.
    pub fn weights(&self) -> &Weights {
        &self.weights
    }

    /// Signs manifest and weights.
    pub fn sign(&self, key: &TrainerKey) -> ModelBundle {
        let manifest = encode_manifest(&self.manifest);
        let weights = self.weights.to_safetensors();
        let signature = key.signing_key().sign(&signed_message(&manifest, &weights));
        ModelBundle {
            manifest,
            weights,
            signer: key.public_key().to_bytes().to_vec(),
            signature: signature.to_bytes().to_vec(),
        }
    }
}

/// What a verifier requires beyond a valid signature.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct VerifyPolicy {
    /// The verifier's fleet; `None` accepts any fleet (offline tools).
    pub fleet: Option<FleetId>,
    /// The robot doing the verification; `None` accepts any robot (trainer-side tools).
    pub robot: Option<RobotId>,
    /// Versions below this are refused; an agent passes its current version + 1.
    pub min_version: Option<u64>,
}

/// A signed bundle as it travels; its contents are opaque until [`ModelBundle::verify`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelBundle {
    #[serde(with = "serde_bytes")]
    manifest: Vec<u8>,
    #[serde(with = "serde_bytes")]
    weights: Vec<u8>,
    #[serde(with = "serde_bytes")]
    signer: Vec<u8>,
    #[serde(with = "serde_bytes")]
    signature: Vec<u8>,
}

impl Message for ModelBundle {
    const KIND: MessageKind = MessageKind::ModelBundle;
    const LIMITS: DecodeLimits = DecodeLimits::BUNDLE;

    fn validate(&self) -> Result<(), InvalidMessage> {
        check_len("signer", 32, self.signer.len())?;
        check_len("signature", 64, self.signature.len())
    }
}

impl ModelBundle {
    /// A bundle of arbitrary parts, for tests that play an attacker ([`crate::test_util`]).
    #[cfg(feature = "test-util")]
    pub(crate) fn from_raw_parts(
        manifest: Vec<u8>,
        weights: Vec<u8>,
        signer: [u8; 32],
        signature: [u8; 64],
    ) -> Self {
        Self {
            manifest,
            weights,
            signer: signer.to_vec(),
            signature: signature.to_vec(),
        }
    }

    /// The wire encoding (also the on-disk format of an agent's model store).
    pub fn to_bytes(&self) -> Vec<u8> {
        codec::encode(self)
            .expect("a ModelBundle built by sign() or decode() has valid key and signature lengths")
    }

    /// Parses the wire encoding under [`DecodeLimits::BUNDLE`]. Nothing is trusted yet.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, BundleError> {
        Ok(codec::decode(bytes)?)
    }

    /// Parses under explicit limits.
    pub fn from_bytes_with_limits(bytes: &[u8], limits: DecodeLimits) -> Result<Self, BundleError> {
        Ok(codec::decode_with_limits(bytes, limits)?)
    }

    /// The signer's public key as stated in the bundle (not yet checked).
    pub fn signer(&self) -> Result<PublicKey, BundleError> {
        let bytes: [u8; 32] =
            self.signer
                .as_slice()
                .try_into()
                .map_err(|_| BundleError::Malformed {
                    detail: format!("signer key has {} bytes, expected 32", self.signer.len()),
                })?;
        PublicKey::from_bytes(&bytes).map_err(|_| BundleError::UntrustedKey {
            signer: hex::encode(bytes),
        })
    }

    /// The manifest WITHOUT checking the signature: for display and for naming the version in a
    /// rejection ack. Never act on it.
    pub fn unverified_manifest(&self) -> Result<Manifest, BundleError> {
        decode_manifest(&self.manifest)
    }

    /// The robot and version the manifest claims, NOT checked: read from its first two fields
    /// only, so none of its lists is decoded and a hostile manifest costs nothing before
    /// [`ModelBundle::verify`] has checked the signature. For naming the version in a
    /// rejection ack; never act on it.
    pub fn claimed_identity(&self) -> Option<(RobotId, u64)> {
        postcard::take_from_bytes::<(RobotId, u64)>(&self.manifest)
            .ok()
            .map(|(identity, _)| identity)
    }

    /// Checks signer, signature, manifest, fleet, robot, version and every tensor, in that order; only
    /// then are the weights handed out.
    pub fn verify(
        &self,
        trusted: &TrustedKeys,
        policy: &VerifyPolicy,
    ) -> Result<VerifiedBundle, BundleError> {
        let signer = self.signer()?;
        if !trusted.contains(&signer) {
            return Err(BundleError::UntrustedKey {
                signer: signer.to_string(),
            });
        }
        let signature =
            Signature::from_slice(&self.signature).map_err(|_| BundleError::BadSignature)?;
        signer
            .0
            .verify_strict(&signed_message(&self.manifest, &self.weights), &signature)
            .map_err(|_| BundleError::BadSignature)?;

        let manifest = decode_manifest(&self.manifest)?;
        manifest.validate().map_err(BundleError::BadManifest)?;
        if let Some(fleet) = &policy.fleet {
            if *fleet != manifest.fleet {
                return Err(BundleError::WrongFleet {
                    expected: fleet.clone(),
                    found: manifest.fleet.clone(),
                });
            }
        }
        if let Some(robot) = &policy.robot {
            if *robot != manifest.robot {
                return Err(BundleError::WrongRobot {
                    expected: robot.clone(),
                    found: manifest.robot.clone(),
                });
            }
        }
        if let Some(minimum) = policy.min_version {
            if manifest.version < minimum {
                return Err(BundleError::StaleVersion {
                    found: manifest.version,
                    minimum,
                });
            }
        }
        let weights = Weights::from_safetensors(&self.weights)?;
        weights.check(
            &manifest.architecture,
            manifest.channels.len(),
            manifest.context_channels.len(),
            manifest.window.length as usize,
        )?;
        Ok(VerifiedBundle {
            manifest,
            weights,
            signer,
        })
    }
}

/// A bundle whose signature, manifest and tensors have been checked.
#[derive(Debug, Clone, PartialEq)]
pub struct VerifiedBundle {
    /// The manifest.
    pub manifest: Manifest,
    /// The weights, masks already applied (zeros where the MADE masks say so).
    pub weights: Weights,
    /// The trusted key that signed it.
    pub signer: PublicKey,
}
