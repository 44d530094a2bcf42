//! The one place that turns messages into bytes and back.
//!
//! Every payload starts with a 4-byte header, then a postcard body:
//!
//! | bytes | field | value |
//! |---|---|---|
//! | 0..2 | magic | `b"SN"`: rejects payloads that are not ours before anything else is read |
//! | 2 | format version | the sender's format: [`OLDEST_FORMAT`] to [`FORMAT_VERSION`] (or newer) |
//! | 3 | message kind | [`MessageKind`]: a bundle can never be mistaken for a status |
//! | 4.. | body | postcard (compact, varint lengths, little-endian floats): base fields, then, from format 7, extension fields |
//!
//! **Versions.** A fleet upgrades one process at a time, so peers of two formats talk. The base
//! fields of every message are frozen (the layout of format 6); what a later format adds is an
//! extension field appended after them ([`extensions`]). So this build reads every format from
//! [`OLDEST_FORMAT`] on: an older sender's message lacks the newer fields (they read as their
//! defaults), a newer sender's carries fields this build skips. It writes any of those formats
//! too ([`encode_as`]): a trainer answers each agent in the format the agent speaks (the version
//! byte of what it sent, [`format_of`]), and refuses ([`EncodeError::NeedsFormat`]) a message
//! that format cannot carry ([`Message::required_format`]). A format-6 build reads only 6:
//! upgrade the trainer first. The history of every format is in `protocol/README.md`.
//!
//! Decoding is otherwise strict: oversized payloads are refused before parsing, the body must be
//! consumed exactly when the sender's format is not newer than ours (trailing bytes then mean
//! sender and receiver disagree about the format, and silently ignoring them would hide it), and
//! after parsing every message checks the invariants postcard cannot express (lengths that must
//! agree, floats that must be finite). Call sites use [`encode`], [`encode_as`] and [`decode`]
//! and never name the serializer.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

mod checks;
mod error;
pub mod extensions;
mod limits;

pub(crate) use checks::{check_counter, check_finite, check_len, check_plausible, check_text};
pub use error::{DecodeError, EncodeError, InvalidMessage};
pub use extensions::{ExtensionReader, ExtensionWriter};
pub use limits::{DecodeLimits, MAX_ABS_VALUE, MAX_COUNTER};

/// Magic bytes at the start of every payload.
pub const MAGIC: [u8; 2] = *b"SN";

/// The format this build writes by default, and the newest whose fields it knows. Bump it when a
/// message gains a field (an extension field, never a change to the base fields) or a kind or
/// enum variant is added; the golden vectors in `tests/wire_format.rs` fail first to remind you,
/// and `tests/golden/v<N>/` keeps the previous format's bytes readable forever.
pub const FORMAT_VERSION: u8 = 7;

/// The oldest format this build reads and writes: 6, whose base fields every later format keeps.
pub const OLDEST_FORMAT: u8 = 6;

/// The first format with extension fields (and so the first whose readers skip a newer
/// sender's fields, and read a manifest's `min_format`).
pub const EXTENSIBLE_FORMAT: u8 = 7;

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
    /// [`crate::ClipRequest`].
    ClipRequest = 14,
    /// [`crate::ClipReply`].
    ClipReply = 15,
}

/// A type that travels on the wire.
pub trait Message: Serialize + DeserializeOwned {
    /// Its kind byte in the header.
    const KIND: MessageKind;
    /// Limits used by [`decode`].
    const LIMITS: DecodeLimits = DecodeLimits::MESSAGE;
    /// Checks what the encoding cannot: lengths that must agree, finite floats, ranges.
    fn validate(&self) -> Result<(), InvalidMessage>;
    /// The oldest format whose receivers can read this message and act on it as meant: 6
    /// unless it uses something a later format added (a new enum variant, a field whose
    /// absence would change its meaning).
    fn required_format(&self) -> u8 {
        OLDEST_FORMAT
    }
    /// Writes the fields added after format 6 ([`extensions`]), each with the format that
    /// added it. Messages without such fields write nothing.
    fn write_extensions(&self, _fields: &mut ExtensionWriter) {}
    /// Reads those fields back, in the same order; a field absent from an older sender keeps
    /// the value `Deserialize` gave it (its default).
    fn read_extensions(&mut self, _fields: &mut ExtensionReader<'_>) -> Result<(), DecodeError> {
        Ok(())
    }
}

/// What [`decode_with_limits`] needs of what it decodes: every [`Message`], and a borrowed
/// view of one whose fields point into the payload (a bundle's 64 MiB of weights is then
/// checked where it lies, not copied first).
pub trait Decode<'a>: Deserialize<'a> {
    /// The kind byte expected in the header.
    const KIND: MessageKind;
    /// [`Message::validate`].
    fn validate(&self) -> Result<(), InvalidMessage>;
    /// [`Message::read_extensions`].
    fn read_extensions(&mut self, fields: &mut ExtensionReader<'_>) -> Result<(), DecodeError>;
}

impl<'a, M: Message> Decode<'a> for M {
    const KIND: MessageKind = <M as Message>::KIND;

    fn validate(&self) -> Result<(), InvalidMessage> {
        Message::validate(self)
    }

    fn read_extensions(&mut self, fields: &mut ExtensionReader<'_>) -> Result<(), DecodeError> {
        Message::read_extensions(self, fields)
    }
}

/// Encodes a message in this build's format ([`FORMAT_VERSION`]) after checking its
/// invariants, so a sender cannot put on the wire what every receiver would reject.
pub fn encode<M: Message>(message: &M) -> Result<Vec<u8>, InvalidMessage> {
    encode_as(message, FORMAT_VERSION).map_err(|err| match err {
        EncodeError::Invalid(invalid) => invalid,
        // Only a message built to need a future format gets here (a test's).
        other => InvalidMessage::OutOfRange {
            field: "format",
            detail: other.to_string(),
        },
    })
}

/// Encodes a message for a receiver of format `target` (from [`OLDEST_FORMAT`] to
/// [`FORMAT_VERSION`]): extension fields its format lacks are left out, and a message it could
/// not act on ([`Message::required_format`] above `target`) is refused.
pub fn encode_as<M: Message>(message: &M, target: u8) -> Result<Vec<u8>, EncodeError> {
    if !(OLDEST_FORMAT..=FORMAT_VERSION).contains(&target) {
        return Err(EncodeError::UnsupportedVersion { target });
    }
    Message::validate(message)?;
    let needs = message.required_format();
    if needs > target {
        return Err(EncodeError::NeedsFormat {
            kind: <M as Message>::KIND,
            needs,
            target,
        });
    }
    let header = vec![MAGIC[0], MAGIC[1], target, <M as Message>::KIND as u8];
    let body = postcard::to_extend(message, header)
        .expect("postcard serializes our messages into a Vec without failure: no maps, no unsized sequences");
    if target < EXTENSIBLE_FORMAT {
        return Ok(body);
    }
    let mut fields = ExtensionWriter::new(body, target);
    message.write_extensions(&mut fields);
    Ok(fields.finish())
}

/// The format a payload was written in, if it starts with our magic and a format this build
/// reads: what a reply to its sender should be encoded as (capped at [`FORMAT_VERSION`]).
pub fn format_of(bytes: &[u8]) -> Option<u8> {
    (bytes.len() >= HEADER_LEN && bytes[..2] == MAGIC && bytes[2] >= OLDEST_FORMAT)
        .then(|| bytes[2])
}

/// The format to answer a sender of `sender_format` in: its own, or ours if it is newer.
pub fn reply_format(sender_format: u8) -> u8 {
    sender_format.clamp(OLDEST_FORMAT, FORMAT_VERSION)
}

/// The kind byte of a payload that starts with a header this build reads, if it does (for a key
/// that carries more than one kind; [`decode`] still checks everything).
pub fn kind_byte(bytes: &[u8]) -> Option<u8> {
    format_of(bytes).map(|_| bytes[3])
}

/// Decodes a message with its type's default [`Message::LIMITS`].
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    decode_with_limits(bytes, M::LIMITS)
}

/// Checks a message's size and header, of which `start` holds at least the first
/// [`HEADER_LEN`] bytes when the message has them (`len` is the whole message's): the sender's
/// format. Shared by [`decode_with_limits`] and readers of messages still in pieces.
pub(crate) fn check_header(
    start: &[u8],
    len: usize,
    kind: MessageKind,
    limits: DecodeLimits,
) -> Result<u8, DecodeError> {
    if len > limits.max_payload_bytes {
        return Err(DecodeError::Oversized {
            size: len,
            limit: limits.max_payload_bytes,
        });
    }
    if start.len() < HEADER_LEN {
        if start.len() >= 2 && start[..2] != MAGIC {
            return Err(DecodeError::BadMagic {
                found: [start[0], start[1]],
            });
        }
        return Err(DecodeError::Truncated { kind, len });
    }
    if start[..2] != MAGIC {
        return Err(DecodeError::BadMagic {
            found: [start[0], start[1]],
        });
    }
    let sender = start[2];
    if sender < OLDEST_FORMAT {
        return Err(DecodeError::UnsupportedVersion {
            found: sender,
            oldest: OLDEST_FORMAT,
            newest: FORMAT_VERSION,
        });
    }
    if start[3] != kind as u8 {
        return Err(DecodeError::WrongKind {
            expected: kind,
            found: start[3],
        });
    }
    Ok(sender)
}

/// Decodes a message (or a view borrowing from `bytes`, [`Decode`]) under explicit limits.
pub fn decode_with_limits<'a, M: Decode<'a>>(
    bytes: &'a [u8],
    limits: DecodeLimits,
) -> Result<M, DecodeError> {
    let kind = <M as Decode<'a>>::KIND;
    let sender = check_header(bytes, bytes.len(), kind, limits)?;
    let body = &bytes[HEADER_LEN..];
    let (mut message, rest) = postcard::take_from_bytes::<M>(body).map_err(|err| match err {
        postcard::Error::DeserializeUnexpectedEnd => DecodeError::Truncated {
            kind,
            len: bytes.len(),
        },
        other => DecodeError::Malformed {
            kind,
            detail: other.to_string(),
        },
    })?;
    if sender < EXTENSIBLE_FORMAT {
        if !rest.is_empty() {
            return Err(DecodeError::TrailingBytes {
                kind,
                count: rest.len(),
            });
        }
    } else {
        let mut fields = ExtensionReader::new(rest, sender, kind, bytes.len());
        message.read_extensions(&mut fields)?;
        fields.finish()?;
    }
    message
        .validate()
        .map_err(|source| DecodeError::Invalid { kind, source })?;
    Ok(message)
}
