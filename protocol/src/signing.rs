//! ed25519 keys: the trainer signs bundles, agents trust a set of trainer public keys.
//!
//! Keys travel as lowercase hex (64 characters): a trainer's secret key file holds its 32-byte
//! seed, an agent's config lists trusted public keys. Reading and writing files is the binaries'
//! job; this module only converts text.

use std::fmt;
use std::str::FromStr;

use ed25519_dalek::{SigningKey, VerifyingKey};

/// Why a key could not be parsed or generated.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    /// Not 64 hex characters.
    #[error("{what} must be 64 hex characters (32 bytes), got {detail}")]
    Hex {
        /// "secret key" or "public key".
        what: &'static str,
        /// What arrived.
        detail: String,
    },
    /// 32 bytes that are not a valid ed25519 point.
    #[error("public key {hex} is not a valid ed25519 key")]
    InvalidPoint {
        /// The rejected key.
        hex: String,
    },
    /// The OS random number generator failed.
    #[error("the operating system's random number generator failed: {0}")]
    Rng(String),
}

fn parse_32(what: &'static str, text: &str) -> Result<[u8; 32], KeyError> {
    let text = text.trim();
    let mut out = [0u8; 32];
    hex::decode_to_slice(text, &mut out).map_err(|e| KeyError::Hex {
        what,
        detail: format!("{} characters ({e})", text.len()),
    })?;
    Ok(out)
}

/// A trainer's signing key.
pub struct TrainerKey(SigningKey);

impl TrainerKey {
    /// Generates a key from the operating system's RNG.
    pub fn generate() -> Result<Self, KeyError> {
        let mut seed = [0u8; 32];
        getrandom::getrandom(&mut seed).map_err(|e| KeyError::Rng(e.to_string()))?;
        Ok(Self::from_seed(seed))
    }

    /// A key from its 32-byte seed (deterministic keys for tests and examples).
    pub fn from_seed(seed: [u8; 32]) -> Self {
        Self(SigningKey::from_bytes(&seed))
    }

    /// Parses the hex seed stored in a key file (surrounding whitespace is ignored).
    pub fn from_hex_seed(text: &str) -> Result<Self, KeyError> {
        parse_32("secret key", text).map(Self::from_seed)
    }

    /// The hex seed, for writing a key file. Treat it as a secret.
    pub fn to_hex_seed(&self) -> String {
        hex::encode(self.0.to_bytes())
    }

    /// The matching public key, which agents list as trusted.
    pub fn public_key(&self) -> PublicKey {
        PublicKey(self.0.verifying_key())
    }

    pub(crate) fn signing_key(&self) -> &SigningKey {
        &self.0
    }
}

impl fmt::Debug for TrainerKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // Never print the secret.
        write!(f, "TrainerKey(public {})", self.public_key())
    }
}

/// An ed25519 public key.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct PublicKey(pub(crate) VerifyingKey);

impl PublicKey {
    /// The 32 key bytes.
    pub fn to_bytes(&self) -> [u8; 32] {
        self.0.to_bytes()
    }

    /// A key from its 32 bytes.
    pub fn from_bytes(bytes: &[u8; 32]) -> Result<Self, KeyError> {
        VerifyingKey::from_bytes(bytes)
            .map(Self)
            .map_err(|_| KeyError::InvalidPoint {
                hex: hex::encode(bytes),
            })
    }
}

impl FromStr for PublicKey {
    type Err = KeyError;
    fn from_str(text: &str) -> Result<Self, KeyError> {
        Self::from_bytes(&parse_32("public key", text)?)
    }
}

impl fmt::Display for PublicKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&hex::encode(self.0.to_bytes()))
    }
}

impl fmt::Debug for PublicKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "PublicKey({self})")
    }
}

/// The trainer keys an agent accepts bundles from.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TrustedKeys(Vec<PublicKey>);

impl TrustedKeys {
    /// A set of trusted keys.
    pub fn new(keys: impl IntoIterator<Item = PublicKey>) -> Self {
        let mut keys: Vec<PublicKey> = keys.into_iter().collect();
        keys.sort_by_key(PublicKey::to_bytes);
        keys.dedup();
        Self(keys)
    }

    /// Parses hex public keys, e.g. from an agent's config.
    pub fn from_hex<S: AsRef<str>>(keys: &[S]) -> Result<Self, KeyError> {
        keys.iter()
            .map(|k| k.as_ref().parse())
            .collect::<Result<Vec<_>, _>>()
            .map(Self::new)
    }

    /// These keys and `key`.
    pub fn with(self, key: PublicKey) -> Self {
        Self::new(self.0.into_iter().chain([key]))
    }

    /// Whether `key` is trusted.
    pub fn contains(&self, key: &PublicKey) -> bool {
        self.0.contains(key)
    }

    /// Whether no key is trusted (then no bundle verifies).
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_and_public_key_round_trip_through_hex() {
        let key = TrainerKey::generate().unwrap();
        let again = TrainerKey::from_hex_seed(&format!("{}\n", key.to_hex_seed())).unwrap();
        assert_eq!(key.public_key(), again.public_key());
        let public: PublicKey = key.public_key().to_string().parse().unwrap();
        assert_eq!(public, key.public_key());
        assert!(!format!("{key:?}").contains(&key.to_hex_seed()));
    }

    #[test]
    fn bad_hex_is_rejected_with_its_length() {
        let err = "abc".parse::<PublicKey>().unwrap_err();
        assert!(err.to_string().contains("3 characters"), "{err}");
        assert!(TrainerKey::from_hex_seed(&"zz".repeat(32)).is_err());
    }

    #[test]
    fn trusted_set_deduplicates() {
        let k = TrainerKey::from_seed([7; 32]).public_key();
        let set = TrustedKeys::new([k, k]);
        assert!(set.contains(&k));
        assert!(!set.contains(&TrainerKey::from_seed([8; 32]).public_key()));
    }
}
