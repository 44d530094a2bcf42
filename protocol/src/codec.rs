//! The one place that turns messages into bytes and back.
//!
//! Every payload starts with a 4-byte header, then a postcard body:
//!
//! | bytes | field | value |
//! |---|---|---|
//! | 0..2 | magic | `b"SN"`: rejects payloads that are not ours before anything else is read |
//! | 2 | format version | [`FORMAT_VERSION`]; any other value is refused with both versions named |
//! | 3 | message kind | [`MessageKind`]: a bundle can never be mistaken for a status |
//! | 4.. | body | postcard (compact, varint lengths, little-endian floats) |
//!
//! Decoding is strict: oversized payloads are refused before parsing, the body must be consumed
//! exactly (trailing bytes are an error: they mean sender and receiver disagree about the
//! format, and silently ignoring them would hide it), and after parsing every message checks the
//! invariants postcard cannot express (lengths that must agree, floats that must be finite).
//! Call sites use [`encode`] and [`decode`] and never name the serializer.

use serde::de::DeserializeOwned;
use serde::Serialize;

/// Magic bytes at the start of every payload.
pub const MAGIC: [u8; 2] = *b"SN";

/// Version of the payload format. Bump it on any change to a message's fields or their
/// encoding; the golden vectors in `tests/wire_format.rs` fail first to remind you.
/// History: 6 — ROS 2 robots: a torque chunk's layout can be a `JointState` with its joint
/// names ([`crate::ChannelLayout::Joints`]), input set 3 is `joint-state`, the bundle
/// manifest names the joints it was trained on ([`crate::bundle::Manifest::joints`]) and an
/// agent's state can be `Unmonitorable` (a JointState without effort). Kinds 10-13 (shadow
/// reports, candidate withdrawals, rollout requests and replies) were added within version 6,
/// as kinds 6-8 were within 2.
/// 5 — the bundle manifest names its fleet ([`crate::bundle::Manifest::fleet`]),
/// which agents check, and a rejection can say `WrongFleet`.
/// 4 — a torque chunk says the oldest chunk its agent still holds
/// (`oldest_unacked_seq`), and the trainer acknowledges what it stored ([`crate::StoredAck`],
/// kind 9), so agents free buffered chunks only once they are stored.
/// 3 — the bundle manifest names context channels (`context_channels`, inputs that
/// condition the model and are never scored), and a torque chunk's layout can be a named input
/// set ([`crate::ChannelLayout::Set`]) so frames carry joint positions and velocities.
/// 2 — the bundle manifest's calibration gained `error_score` and
/// `smoothing_windows` (how window errors become scores). Message kinds 6-8 (retrain and
/// rollback requests, their reply) were added within version 2: no existing message changed,
/// and an older build refuses the new kinds by their kind byte.
pub const FORMAT_VERSION: u8 = 6;

/// Length of the header before the postcard body.
pub const HEADER_LEN: usize = 4;

/// Discriminates message types in the header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MessageKind {
    /// [`crate::TorqueChunk`].
    TorqueChunk = 1,
    /// [`crate::AlarmEvent`].
    AlarmEvent = 2,
    /// [`crate::AgentStatus`].
    AgentStatus = 3,
    /// [`crate::ModelAck`].
    ModelAck = 4,
    /// [`crate::ModelBundle`].
    ModelBundle = 5,
    /// [`crate::RetrainRequest`].
    RetrainRequest = 6,
    /// [`crate::RollbackRequest`].
    RollbackRequest = 7,
    /// [`crate::ControlReply`].
    ControlReply = 8,
    /// [`crate::StoredAck`].
    StoredAck = 9,
    /// [`crate::ShadowReport`].
    ShadowReport = 10,
    /// [`crate::CandidateWithdrawal`].
    CandidateWithdrawal = 11,
    /// [`crate::RolloutRequest`].
    RolloutRequest = 12,
    /// [`crate::RolloutReply`].
    RolloutReply = 13,
}

/// Size limits applied before a payload is parsed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DecodeLimits {
    /// Largest accepted payload, header included, in bytes.
    pub max_payload_bytes: usize,
}

impl DecodeLimits {
    /// Default for streaming messages: 1 MiB, about 430 s of 100 Hz frames in one chunk, far
    /// above any sane chunk and far below what would hurt a small agent.
    pub const MESSAGE: DecodeLimits = DecodeLimits {
        max_payload_bytes: 1 << 20,
    };
    /// Default for model bundles: 64 MiB. A window of 150 steps needs ~0.8 MB of weights; the
    /// MAF grows with T², so this leaves room for T ≈ 1300.
    pub const BUNDLE: DecodeLimits = DecodeLimits {
        max_payload_bytes: 64 << 20,
    };
}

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
    /// A finite value beyond what any robot can measure ([`crate::agent_to_trainer::MAX_ABS_VALUE`]):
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
    /// The payload does not start with [`MAGIC`].
    #[error("payload starts with {found:02x?}, expected the Sentinel magic {MAGIC:02x?}")]
    BadMagic {
        /// The first two bytes.
        found: [u8; 2],
    },
    /// The payload was written in another format version.
    #[error("payload format version {found}, this build speaks version {supported}")]
    UnsupportedVersion {
        /// Version in the payload.
        found: u8,
        /// [`FORMAT_VERSION`].
        supported: u8,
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

/// A type that travels on the wire.
pub trait Message: Serialize + DeserializeOwned {
    /// Its kind byte in the header.
    const KIND: MessageKind;
    /// Limits used by [`decode`].
    const LIMITS: DecodeLimits = DecodeLimits::MESSAGE;
    /// Checks what the encoding cannot: lengths that must agree, finite floats, ranges.
    fn validate(&self) -> Result<(), InvalidMessage>;
}

/// Encodes a message after checking its invariants, so a sender cannot put on the wire what every
/// receiver would reject.
pub fn encode<M: Message>(message: &M) -> Result<Vec<u8>, InvalidMessage> {
    message.validate()?;
    let header = vec![MAGIC[0], MAGIC[1], FORMAT_VERSION, M::KIND as u8];
    Ok(postcard::to_extend(message, header)
        .expect("postcard serializes our messages into a Vec without failure: no maps, no unsized sequences"))
}

/// The kind byte of a payload that starts with this format's header, if it does (for a key that
/// carries more than one kind; [`decode`] still checks everything).
pub fn kind_byte(bytes: &[u8]) -> Option<u8> {
    (bytes.len() >= HEADER_LEN && bytes[..2] == MAGIC && bytes[2] == FORMAT_VERSION)
        .then(|| bytes[3])
}

/// Decodes a message with its type's default [`Message::LIMITS`].
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    decode_with_limits(bytes, M::LIMITS)
}

/// Decodes a message under explicit limits.
pub fn decode_with_limits<M: Message>(
    bytes: &[u8],
    limits: DecodeLimits,
) -> Result<M, DecodeError> {
    let kind = M::KIND;
    if bytes.len() > limits.max_payload_bytes {
        return Err(DecodeError::Oversized {
            size: bytes.len(),
            limit: limits.max_payload_bytes,
        });
    }
    if bytes.len() < HEADER_LEN {
        if bytes.len() >= 2 && bytes[..2] != MAGIC {
            return Err(DecodeError::BadMagic {
                found: [bytes[0], bytes[1]],
            });
        }
        return Err(DecodeError::Truncated {
            kind,
            len: bytes.len(),
        });
    }
    let (header, body) = bytes.split_at(HEADER_LEN);
    if header[..2] != MAGIC {
        return Err(DecodeError::BadMagic {
            found: [header[0], header[1]],
        });
    }
    if header[2] != FORMAT_VERSION {
        return Err(DecodeError::UnsupportedVersion {
            found: header[2],
            supported: FORMAT_VERSION,
        });
    }
    if header[3] != kind as u8 {
        return Err(DecodeError::WrongKind {
            expected: kind,
            found: header[3],
        });
    }
    let (message, rest) = postcard::take_from_bytes::<M>(body).map_err(|err| match err {
        postcard::Error::DeserializeUnexpectedEnd => DecodeError::Truncated {
            kind,
            len: bytes.len(),
        },
        other => DecodeError::Malformed {
            kind,
            detail: other.to_string(),
        },
    })?;
    if !rest.is_empty() {
        return Err(DecodeError::TrailingBytes {
            kind,
            count: rest.len(),
        });
    }
    message
        .validate()
        .map_err(|source| DecodeError::Invalid { kind, source })?;
    Ok(message)
}

/// Checks that every value of a float field is finite.
pub(crate) fn check_finite(field: &'static str, values: &[f32]) -> Result<(), InvalidMessage> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(InvalidMessage::NonFinite {
            field,
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}

/// Checks that every value of a float field is finite and at most `bound` in magnitude.
pub(crate) fn check_plausible(
    field: &'static str,
    values: &[f32],
    bound: f32,
) -> Result<(), InvalidMessage> {
    check_finite(field, values)?;
    match values.iter().position(|v| v.abs() > bound) {
        Some(index) => Err(InvalidMessage::Implausible {
            field,
            index,
            value: values[index],
            bound,
        }),
        None => Ok(()),
    }
}

/// Checks that a wire counter (a sequence number, frame index or timestamp) stays at most
/// [`crate::agent_to_trainer::MAX_COUNTER`], so that the arithmetic receivers do on it
/// (a chunk's end, a window's span) cannot overflow.
pub(crate) fn check_counter(field: &'static str, value: u64) -> Result<(), InvalidMessage> {
    let max = crate::agent_to_trainer::MAX_COUNTER;
    if value <= max {
        Ok(())
    } else {
        Err(InvalidMessage::OutOfRange {
            field,
            detail: format!("{value}, expected at most {max} (2^62)"),
        })
    }
}

/// Checks a field's length.
pub(crate) fn check_len(
    field: &'static str,
    expected: usize,
    found: usize,
) -> Result<(), InvalidMessage> {
    if expected == found {
        Ok(())
    } else {
        Err(InvalidMessage::LengthMismatch {
            field,
            expected,
            found,
        })
    }
}

/// Checks that a free-text field stays short: such text ends up in logs and events, and an
/// unbounded one would let a peer flood them.
pub(crate) fn check_text(
    field: &'static str,
    text: &str,
    max: usize,
) -> Result<(), InvalidMessage> {
    if text.len() <= max {
        Ok(())
    } else {
        Err(InvalidMessage::OutOfRange {
            field,
            detail: format!("{} bytes, at most {max} allowed", text.len()),
        })
    }
}
