//! Signing and verification: an unsigned bundle becomes a signed [`ModelBundle`], and only a
//! verified one hands out its weights.

use curve25519_dalek::edwards::CompressedEdwardsY;
use ed25519_dalek::{Signature, Signer};
use serde::{Deserialize, Serialize};

use super::manifest::{decode_manifest, encode_manifest};
use super::{BundleError, Manifest, Weights, SIGNATURE_DOMAIN};
use crate::codec::{
    self, check_len, DecodeLimits, InvalidMessage, Message, MessageKind, FORMAT_VERSION,
};
use crate::ids::{FleetId, RobotId};
use crate::signing::{PublicKey, TrainerKey, TrustedKeys};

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

pub(super) fn check_key_lengths(signer: &[u8], signature: &[u8]) -> Result<(), InvalidMessage> {
    check_len("signer", 32, signer.len())?;
    check_len("signature", 64, signature.len())
}

impl Message for ModelBundle {
    const KIND: MessageKind = MessageKind::ModelBundle;
    const LIMITS: DecodeLimits = DecodeLimits::BUNDLE;

    fn validate(&self) -> Result<(), InvalidMessage> {
        check_key_lengths(&self.signer, &self.signature)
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

    /// This bundle's parts, borrowed: what every check below runs on.
    pub fn view(&self) -> BundleView<'_> {
        BundleView {
            manifest: &self.manifest,
            weights: &self.weights,
            signer: &self.signer,
            signature: &self.signature,
        }
    }

    /// [`BundleView::signer`].
    pub fn signer(&self) -> Result<PublicKey, BundleError> {
        self.view().signer()
    }

    /// [`BundleView::unverified_manifest`].
    pub fn unverified_manifest(&self) -> Result<Manifest, BundleError> {
        self.view().unverified_manifest()
    }

    /// [`BundleView::min_format`].
    pub fn min_format(&self) -> Result<u8, BundleError> {
        self.view().min_format()
    }

    /// [`BundleView::claimed_identity`].
    pub fn claimed_identity(&self) -> Option<(RobotId, u64)> {
        self.view().claimed_identity()
    }

    /// [`BundleView::verify`].
    pub fn verify(
        &self,
        trusted: &TrustedKeys,
        policy: &VerifyPolicy,
    ) -> Result<VerifiedBundle, BundleError> {
        self.view().verify(trusted, policy)
    }
}

/// A signed bundle as it lies in a received payload: its parts borrowed from the payload,
/// nothing copied and nothing trusted. An agent checks a bundle this way, so a forged 64 MiB
/// bundle costs it the payload and nothing more before the signature refuses it; the
/// signature is checked over the parts where they lie (streamed into the hash, never joined).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub struct BundleView<'a> {
    manifest: &'a [u8],
    weights: &'a [u8],
    signer: &'a [u8],
    signature: &'a [u8],
}

impl<'a> codec::Decode<'a> for BundleView<'a> {
    const KIND: MessageKind = MessageKind::ModelBundle;

    fn validate(&self) -> Result<(), InvalidMessage> {
        check_key_lengths(self.signer, self.signature)
    }

    // A bundle has no extension fields: those of a newer sender are skipped, as for
    // [`ModelBundle`].
    fn read_extensions(
        &mut self,
        _fields: &mut codec::ExtensionReader<'_>,
    ) -> Result<(), codec::DecodeError> {
        Ok(())
    }
}

impl<'a> BundleView<'a> {
    /// Parses the wire encoding under [`DecodeLimits::BUNDLE`] without copying its parts.
    pub fn from_bytes(bytes: &'a [u8]) -> Result<Self, BundleError> {
        Ok(codec::decode_with_limits(bytes, DecodeLimits::BUNDLE)?)
    }

    /// The signer's public key as stated in the bundle (not yet checked).
    pub fn signer(&self) -> Result<PublicKey, BundleError> {
        signer_key(self.signer)
    }

    /// The manifest WITHOUT checking the signature: for display and for naming the version in a
    /// rejection ack. Never act on it.
    pub fn unverified_manifest(&self) -> Result<Manifest, BundleError> {
        decode_manifest(self.manifest)
    }

    /// The oldest format whose agents can run this bundle's model ([`Manifest::min_format`]),
    /// NOT checked: for a trainer deciding what an agent of an older format can be sent.
    pub fn min_format(&self) -> Result<u8, BundleError> {
        Ok(decode_manifest(self.manifest)?.min_format)
    }

    /// The robot and version the manifest claims, NOT checked: read from its first two fields
    /// only, so none of its lists is decoded and a hostile manifest costs nothing before
    /// [`BundleView::verify`] has checked the signature. For naming the version in a
    /// rejection ack; never act on it.
    pub fn claimed_identity(&self) -> Option<(RobotId, u64)> {
        claimed_identity(self.manifest)
    }

    /// Checks signer, signature, manifest, fleet, robot, version and every tensor, in that order; only
    /// then are the weights handed out.
    pub fn verify(
        &self,
        trusted: &TrustedKeys,
        policy: &VerifyPolicy,
    ) -> Result<VerifiedBundle, BundleError> {
        let signer = trusted_signer(self.signer, trusted)?;
        check_signature(&signer, self.signature, &[self.manifest], &[self.weights])?;

        let manifest = decode_manifest(self.manifest)?;
        // Before the manifest's checks: a newer format's model may hold what this build
        // would call invalid.
        if manifest.min_format > FORMAT_VERSION {
            return Err(BundleError::NeedsUpgrade {
                version: manifest.version,
                needs: manifest.min_format,
                speaks: FORMAT_VERSION,
            });
        }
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
        let weights = Weights::from_safetensors(self.weights)?;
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

/// The signer's public key as a bundle states it (not yet trusted).
fn signer_key(bytes: &[u8]) -> Result<PublicKey, BundleError> {
    let key: [u8; 32] = bytes.try_into().map_err(|_| BundleError::Malformed {
        detail: format!("signer key has {} bytes, expected 32", bytes.len()),
    })?;
    PublicKey::from_bytes(&key).map_err(|_| BundleError::UntrustedKey {
        signer: hex::encode(key),
    })
}

/// The stated signer, if it is one of `trusted`.
pub(super) fn trusted_signer(
    bytes: &[u8],
    trusted: &TrustedKeys,
) -> Result<PublicKey, BundleError> {
    let signer = signer_key(bytes)?;
    if !trusted.contains(&signer) {
        return Err(BundleError::UntrustedKey {
            signer: signer.to_string(),
        });
    }
    Ok(signer)
}

/// The robot and version a manifest's first two fields claim (unchecked).
pub(super) fn claimed_identity(manifest_start: &[u8]) -> Option<(RobotId, u64)> {
    postcard::take_from_bytes::<(RobotId, u64)>(manifest_start)
        .ok()
        .map(|(identity, _)| identity)
}

/// The signature over domain, manifest and weights, with `verify_strict`'s rules (a small-order
/// R is refused; the signer's key is a trusted one, so never weak), hashed piece by piece where
/// the parts lie (in one piece each, or in a transport's fragments), never over a joined copy.
pub(super) fn check_signature(
    signer: &PublicKey,
    signature: &[u8],
    manifest: &[&[u8]],
    weights: &[&[u8]],
) -> Result<(), BundleError> {
    let signature = Signature::from_slice(signature).map_err(|_| BundleError::BadSignature)?;
    let small_order_r = CompressedEdwardsY(signature.r_bytes().to_owned())
        .decompress()
        .is_none_or(|r| r.is_small_order());
    if small_order_r || signer.0.is_weak() {
        return Err(BundleError::BadSignature);
    }
    let mut hashed = signer
        .0
        .verify_stream(&signature)
        .map_err(|_| BundleError::BadSignature)?;
    hashed.update(SIGNATURE_DOMAIN);
    for part in [manifest, weights] {
        let len: usize = part.iter().map(|piece| piece.len()).sum();
        hashed.update((len as u64).to_le_bytes());
        for piece in part {
            hashed.update(piece);
        }
    }
    hashed
        .finalize_and_verify()
        .map_err(|_| BundleError::BadSignature)
}
