//! Fields added to a message after format 6: written after its base fields, read in order, each
//! one absent when the sender's format predates it.
//!
//! From format 7 on, a message is its base fields (frozen: the layout format 6 defined) followed
//! by its extension fields, each a postcard value, in the order of the format that added them.
//! A reader takes the fields it knows one by one: a field the sender's format did not have yet
//! reads as `None` (the end of the payload came first); fields after the last one it knows come
//! from a newer format and are skipped. Bytes left over from a sender of the reader's own format
//! or an older one are still an error ([`DecodeError::TrailingBytes`]): strictness is kept
//! between peers that should agree.

use serde::de::DeserializeOwned;
use serde::Serialize;

use super::{DecodeError, MessageKind, FORMAT_VERSION};

/// Writes a message's extension fields for a receiver of format `target`.
#[derive(Debug)]
pub struct ExtensionWriter {
    out: Vec<u8>,
    target: u8,
    last_since: u8,
}

impl ExtensionWriter {
    pub(super) fn new(out: Vec<u8>, target: u8) -> Self {
        Self {
            out,
            target,
            last_since: 0,
        }
    }

    /// Writes `value`, a field added in format `since`, if the receiver's format has it.
    /// Fields must be written in the order of the formats that added them (each format appends).
    pub fn field<T: Serialize + ?Sized>(&mut self, since: u8, value: &T) {
        debug_assert!(
            since >= self.last_since,
            "extension fields are written in the order of their formats"
        );
        self.last_since = since;
        if self.target >= since {
            let out = std::mem::take(&mut self.out);
            self.out = postcard::to_extend(value, out)
                .expect("postcard writes sized values into a Vec without failure");
        }
    }

    pub(super) fn finish(self) -> Vec<u8> {
        self.out
    }
}

/// Reads a message's extension fields, as written by a sender of format `sender`.
#[derive(Debug)]
pub struct ExtensionReader<'a> {
    rest: &'a [u8],
    sender: u8,
    kind: MessageKind,
    len: usize,
}

impl<'a> ExtensionReader<'a> {
    pub(super) fn new(rest: &'a [u8], sender: u8, kind: MessageKind, len: usize) -> Self {
        Self {
            rest,
            sender,
            kind,
            len,
        }
    }

    /// The sender's format version.
    pub fn sender_format(&self) -> u8 {
        self.sender
    }

    /// The next field, or `None` when the sender's format ends before it.
    pub fn field<T: DeserializeOwned>(&mut self) -> Result<Option<T>, DecodeError> {
        if self.rest.is_empty() {
            return Ok(None);
        }
        let (value, rest) = postcard::take_from_bytes::<T>(self.rest).map_err(|err| match err {
            postcard::Error::DeserializeUnexpectedEnd => DecodeError::Truncated {
                kind: self.kind,
                len: self.len,
            },
            other => DecodeError::Malformed {
                kind: self.kind,
                detail: format!("extension field: {other}"),
            },
        })?;
        self.rest = rest;
        Ok(Some(value))
    }

    /// Ends reading: what remains must be a newer format's fields.
    pub(super) fn finish(self) -> Result<(), DecodeError> {
        if self.rest.is_empty() || self.sender > FORMAT_VERSION {
            Ok(())
        } else {
            Err(DecodeError::TrailingBytes {
                kind: self.kind,
                count: self.rest.len(),
            })
        }
    }
}
