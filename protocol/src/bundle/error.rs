//! Why a bundle was refused, and the reason an agent acks with.

use crate::agent_to_trainer::RejectReason;
use crate::codec::{DecodeError, InvalidMessage};
use crate::ids::{FleetId, RobotId};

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
    /// Signed and readable, but the model needs a newer format than this build speaks
    /// ([`crate::Manifest::min_format`]): the agent keeps what it runs until it is upgraded.
    #[error("model v{version} needs format {needs}, this agent speaks format {speaks}: upgrade the agent")]
    NeedsUpgrade {
        /// The model's version.
        version: u64,
        /// Its `min_format`.
        needs: u8,
        /// [`crate::codec::FORMAT_VERSION`].
        speaks: u8,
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
            BundleError::NeedsUpgrade { .. } => RejectReason::NeedsUpgrade,
        }
    }
}
