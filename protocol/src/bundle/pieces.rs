//! A bundle's signature checked over the pieces a transport delivered it in, before any copy.
//!
//! Zenoh hands a 64 MiB bundle to an agent as about 1400 fragments; joining them only to find
//! a forged signature would cost a second copy of the payload. Here only the header and the
//! four length prefixes are read, and the manifest and weights are hashed where they lie. A
//! bundle whose signature holds is then joined and decoded in full ([`BundleView::from_bytes`],
//! [`BundleView::verify`]), which checks everything again.
//!
//! [`BundleView::from_bytes`]: super::BundleView::from_bytes
//! [`BundleView::verify`]: super::BundleView::verify

use super::verify::{check_key_lengths, check_signature, claimed_identity, trusted_signer};
use super::BundleError;
use crate::codec::{check_header, DecodeError, DecodeLimits, MessageKind, HEADER_LEN};
use crate::signing::TrustedKeys;

/// A bundle in pieces that was refused before it was joined.
#[derive(Debug)]
pub struct RefusedInPieces {
    /// The version its manifest claims, unchecked (0 when unreadable): for the rejection ack.
    pub claimed_version: u64,
    /// Why.
    pub error: BundleError,
}

/// Checks that the bundle whose wire encoding is `pieces` (in order) is signed by one of
/// `trusted`, without joining the pieces. `Ok` says only that the signature holds: the joined
/// bundle is still to be decoded and verified in full.
pub fn check_signature_in_pieces(
    pieces: &[&[u8]],
    trusted: &TrustedKeys,
) -> Result<(), RefusedInPieces> {
    let mut claimed_version = 0;
    let mut check = || {
        let kind = MessageKind::ModelBundle;
        let len: usize = pieces.iter().map(|piece| piece.len()).sum();
        let mut cursor = Cursor::new(pieces);
        let start: Vec<u8> = std::iter::from_fn(|| cursor.byte())
            .take(HEADER_LEN)
            .collect();
        check_header(&start, len, kind, DecodeLimits::BUNDLE)?;
        let truncated = || BundleError::from(DecodeError::Truncated { kind, len });
        let mut part = || cursor.part().ok_or_else(truncated);
        let (manifest, weights, signer, signature) = (part()?, part()?, part()?, part()?);
        let (signer, signature) = (joined(&signer, 32), joined(&signature, 64));
        check_key_lengths(&signer, &signature)
            .map_err(|source| DecodeError::Invalid { kind, source })?;
        // Enough of the manifest for its robot and version (a robot id is at most 64 bytes).
        claimed_version = claimed_identity(&joined(&manifest, 96)).map_or(0, |(_, v)| v);
        let signer = trusted_signer(&signer, trusted)?;
        check_signature(&signer, &signature, &manifest, &weights)
    };
    check().map_err(|error| RefusedInPieces {
        claimed_version,
        error,
    })
}

/// The first `at_most` bytes of `part`, joined (the small parts only: keys, a manifest's head).
fn joined(part: &[&[u8]], at_most: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(at_most.min(part.iter().map(|p| p.len()).sum()) + 1);
    for piece in part {
        let room = (at_most + 1).saturating_sub(out.len());
        out.extend_from_slice(&piece[..piece.len().min(room)]);
    }
    out
}

/// A read position over the pieces.
struct Cursor<'p, 'a> {
    pieces: &'p [&'a [u8]],
    piece: usize,
    at: usize,
}

impl<'p, 'a> Cursor<'p, 'a> {
    fn new(pieces: &'p [&'a [u8]]) -> Self {
        Cursor {
            pieces,
            piece: 0,
            at: 0,
        }
    }

    fn byte(&mut self) -> Option<u8> {
        loop {
            let piece = self.pieces.get(self.piece)?;
            if let Some(byte) = piece.get(self.at) {
                self.at += 1;
                return Some(*byte);
            }
            self.piece += 1;
            self.at = 0;
        }
    }

    /// The next `n` bytes, as sub-slices of the pieces; `None` past the end.
    fn take(&mut self, mut n: usize) -> Option<Vec<&'a [u8]>> {
        let mut out = Vec::new();
        while n > 0 {
            let piece: &'a [u8] = self.pieces.get(self.piece)?;
            let left = &piece[self.at..];
            if left.is_empty() {
                self.piece += 1;
                self.at = 0;
                continue;
            }
            let k = left.len().min(n);
            out.push(&left[..k]);
            self.at += k;
            n -= k;
        }
        Some(out)
    }

    /// One byte-string field as postcard writes it: a LEB128 length, then the bytes.
    fn part(&mut self) -> Option<Vec<&'a [u8]>> {
        let mut len: u64 = 0;
        for shift in (0..70).step_by(7) {
            let byte = self.byte()?;
            len |= u64::from(byte & 0x7f).checked_shl(shift)?;
            if byte & 0x80 == 0 {
                return self.take(usize::try_from(len).ok()?);
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bundle::{BundleView, ModelBundle, UnsignedBundle};
    use crate::signing::TrainerKey;
    use crate::{test_util, RobotId};
    use rand::rngs::StdRng;
    use rand::SeedableRng;

    fn signed(key: &TrainerKey) -> Vec<u8> {
        let manifest = test_util::manifest(RobotId::new("arm-01").unwrap(), 3, 150);
        let weights = test_util::random_weights(&manifest, &mut StdRng::seed_from_u64(7));
        UnsignedBundle::new(manifest, weights)
            .unwrap()
            .sign(key)
            .to_bytes()
    }

    fn in_pieces(bytes: &[u8], size: usize) -> Vec<&[u8]> {
        bytes.chunks(size).collect()
    }

    #[test]
    fn a_signed_bundle_holds_in_any_split_and_a_changed_byte_anywhere_does_not() {
        let key = TrainerKey::generate().unwrap();
        let trusted = TrustedKeys::new([key.public_key()]);
        let bytes = signed(&key);
        for size in [1, 7, 1000, bytes.len()] {
            check_signature_in_pieces(&in_pieces(&bytes, size), &trusted).unwrap();
        }
        let view = BundleView::from_bytes(&bytes).unwrap();
        let claimed = view.claimed_identity().unwrap().1;
        for at in [HEADER_LEN + 3, bytes.len() / 2, bytes.len() - 70] {
            let mut tampered = bytes.clone();
            tampered[at] ^= 1;
            let refused = check_signature_in_pieces(&in_pieces(&tampered, 500), &trusted);
            let refused = refused.expect_err("a changed byte");
            assert!(
                matches!(
                    refused.error,
                    BundleError::BadSignature
                        | BundleError::UntrustedKey { .. }
                        | BundleError::Decode(_)
                        | BundleError::Malformed { .. }
                ),
                "{at}: {:?}",
                refused.error
            );
            if at > HEADER_LEN + 40 {
                assert_eq!(refused.claimed_version, claimed, "{at}");
            }
        }
    }

    #[test]
    fn an_untrusted_signer_a_short_bundle_and_another_kind_are_refused_with_their_reason() {
        let key = TrainerKey::generate().unwrap();
        let bytes = signed(&key);
        let other = TrustedKeys::new([TrainerKey::generate().unwrap().public_key()]);
        let refused = check_signature_in_pieces(&in_pieces(&bytes, 333), &other).unwrap_err();
        assert!(matches!(refused.error, BundleError::UntrustedKey { .. }));
        let trusted = TrustedKeys::new([key.public_key()]);
        let cut = &bytes[..bytes.len() - 10];
        let refused = check_signature_in_pieces(&in_pieces(cut, 333), &trusted).unwrap_err();
        assert!(
            matches!(
                refused.error,
                BundleError::Decode(DecodeError::Truncated { .. })
            ),
            "{:?}",
            refused.error
        );
        let mut wrong_kind = bytes.clone();
        wrong_kind[3] = MessageKind::TorqueChunk as u8;
        let refused = check_signature_in_pieces(&[&wrong_kind], &trusted).unwrap_err();
        assert!(matches!(
            refused.error,
            BundleError::Decode(DecodeError::WrongKind { .. })
        ));
        assert!(ModelBundle::from_bytes(&bytes).is_ok());
    }
}
