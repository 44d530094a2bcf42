//! Why a message cannot be encoded or decoded: each cause its own variant, with a stable
//! `reason()` label for metrics.

use super::{MessageKind, FORMAT_VERSION, OLDEST_FORMAT};

/// An invariant of a decoded (or about to be encoded) message that does not hold.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InvalidMessage {
    /// Two lengths that must agree do not.
    #[error("{field} has length {found}, expected {expected}")]
    LengthMismatch {
        /// The field whose length is wrong.
        field: &'static str,
        /// The length the other fields imply.
        expected: usize,
        /// The length that arrived.
        found: usize,
    },
    /// A float is NaN or infinite.
    #[error("{field}[{index}] is not finite ({value})")]
    NonFinite {
        /// The field holding the value.
        field: &'static str,
        /// Index within the field (0 for scalars).
        index: usize,
        /// The offending value.
        value: f32,
    },
    /// Channel names that cannot be a model's inputs (unknown, repeated, none).
    #[error("channels: {0}")]
    Channels(#[from] crate::inputs::ChannelError),
    /// A finite value beyond what any robot can measure ([`MAX_ABS_VALUE`](super::MAX_ABS_VALUE)):
    /// refused before it can overflow sums of squares in normalization or scoring.
    #[error("{field}[{index}] is implausible ({value}); values are at most {bound} in magnitude")]
    Implausible {
        /// The field holding the value.
        field: &'static str,
        /// Index within the field.
        index: usize,
        /// The offending value.
        value: f32,
        /// The bound in force.
        bound: f32,
    },
    /// A value is outside its allowed range.
    #[error("{field} is out of range: {detail}")]
    OutOfRange {
        /// The field holding the value.
        field: &'static str,
        /// What was expected and what arrived.
        detail: String,
    },
}

/// Why a payload could not be decoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    /// The payload is larger than the configured limit.
    #[error("payload of {size} bytes exceeds the limit of {limit} bytes")]
    Oversized {
        /// Payload size.
        size: usize,
        /// The limit in force.
        limit: usize,
    },
    /// The payload ended before the message did.
    #[error("{kind:?} payload is truncated after {len} bytes")]
    Truncated {
        /// The message type being decoded.
        kind: MessageKind,
        /// Bytes that were available.
        len: usize,
    },
    /// The payload does not start with [`super::MAGIC`].
    #[error(
        "payload starts with {found:02x?}, expected the Sentinel magic {:02x?}",
        super::MAGIC
    )]
    BadMagic {
        /// The first two bytes.
        found: [u8; 2],
    },
    /// The payload was written in a format this build cannot read (older than
    /// [`OLDEST_FORMAT`]).
    #[error("payload format version {found}, this build reads versions {oldest} to {newest} (and newer ones' known fields)")]
    UnsupportedVersion {
        /// Version in the payload.
        found: u8,
        /// [`OLDEST_FORMAT`].
        oldest: u8,
        /// [`FORMAT_VERSION`].
        newest: u8,
    },
    /// The header names another message type.
    #[error("payload holds message kind {found}, expected {expected:?}")]
    WrongKind {
        /// The type the caller asked for.
        expected: MessageKind,
        /// The kind byte in the header.
        found: u8,
    },
    /// Bytes remain after the message.
    #[error("{count} trailing bytes after a complete {kind:?}")]
    TrailingBytes {
        /// The message type decoded.
        kind: MessageKind,
        /// How many bytes were left over.
        count: usize,
    },
    /// The body is not a valid encoding of the message (bad varint, enum tag, UTF-8, id...).
    #[error("malformed {kind:?} body: {detail}")]
    Malformed {
        /// The message type being decoded.
        kind: MessageKind,
        /// The parser's description.
        detail: String,
    },
    /// The message parsed but breaks one of its invariants.
    #[error("invalid {kind:?}: {source}")]
    Invalid {
        /// The message type decoded.
        kind: MessageKind,
        /// The broken invariant.
        source: InvalidMessage,
    },
}

impl DecodeError {
    /// A fixed lowercase word for metric labels (`sentinel_*_rejected{reason=...}`).
    pub fn reason(&self) -> &'static str {
        match self {
            DecodeError::Oversized { .. } => "oversized",
            DecodeError::Truncated { .. } => "truncated",
            DecodeError::BadMagic { .. } => "magic",
            DecodeError::UnsupportedVersion { .. } => "version",
            DecodeError::WrongKind { .. } => "kind",
            DecodeError::TrailingBytes { .. } => "trailing",
            DecodeError::Malformed { .. } => "malformed",
            DecodeError::Invalid { source, .. } => match source {
                InvalidMessage::LengthMismatch { .. } => "length_mismatch",
                InvalidMessage::NonFinite { .. } => "non_finite",
                InvalidMessage::Implausible { .. } => "implausible",
                InvalidMessage::OutOfRange { .. } => "out_of_range",
                InvalidMessage::Channels(e) => e.reason(),
            },
        }
    }
}

/// Why a message cannot be written in the format a receiver asked for.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EncodeError {
    /// The message breaks one of its invariants: no receiver would accept it.
    #[error(transparent)]
    Invalid(#[from] InvalidMessage),
    /// This build cannot write that format at all.
    #[error("format version {target} cannot be written: this build writes {OLDEST_FORMAT} to {FORMAT_VERSION}")]
    UnsupportedVersion {
        /// The format asked for.
        target: u8,
    },
    /// The message says something a receiver of that format cannot read or act on.
    #[error("{kind:?} needs format {needs}, the receiver speaks {target}")]
    NeedsFormat {
        /// The message type.
        kind: MessageKind,
        /// [`super::Message::required_format`].
        needs: u8,
        /// The format asked for.
        target: u8,
    },
}
