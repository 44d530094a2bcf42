//! The model bundle: what a trainer ships to an agent.
//!
//! A bundle is a [`Manifest`], the generator's weights as named f32 tensors in safetensors format
//! (PyTorch state_dict names and `(out, in)` layouts, see [`expected_tensors`]), and an ed25519
//! signature by the trainer over both. On the wire it is one [`Message`](crate::Message) of kind
//! [`MessageKind::ModelBundle`](crate::codec::MessageKind::ModelBundle) whose body holds the manifest *bytes*, the safetensors bytes, the
//! signer's public key and the signature: the signature covers exact bytes, and nothing inside is
//! parsed before it has been checked against a trusted key.
//!
//! Flow: [`UnsignedBundle::new`] (checks everything a verifier checks, so a trainer cannot build
//! what agents reject) → [`UnsignedBundle::sign`] → [`ModelBundle::to_bytes`] → wire →
//! [`ModelBundle::from_bytes`] → [`ModelBundle::verify`] → [`VerifiedBundle`]. Only a
//! `VerifiedBundle` exposes weights, so an agent cannot run an unsigned model by mistake.

mod architecture;
mod error;
mod manifest;
mod pieces;
mod verify;
mod weights;

pub use architecture::{expected_tensors, Architecture, MadeMask, TensorSpec, WindowSpec};
pub use error::BundleError;
pub use manifest::{Calibration, Manifest, Normalization, TrainingSummary};
pub use pieces::{check_signature_in_pieces, RefusedInPieces};
pub use verify::{BundleView, ModelBundle, UnsignedBundle, VerifiedBundle, VerifyPolicy};
pub use weights::{Tensor, Weights};

/// Domain separation for bundle signatures: a signature made for anything else (another message
/// type, a future bundle format) can never verify as a bundle of this format.
pub const SIGNATURE_DOMAIN: &[u8] = b"sentinel/model-bundle/v1\0";

/// Largest window length or layer width a manifest may declare. Bounds what a manifest can make
/// a verifier allocate for shape checks.
pub const MAX_DIMENSION: u32 = 4096;
