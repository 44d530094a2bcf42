//! The attachment rmw_zenoh puts on every published sample, and what its sequence numbers say
//! about messages lost on the way.
//!
//! rmw_zenoh serializes three fields with the zenoh-ext serializer (`attachment_helpers.cpp`):
//!
//! ```text
//! int64 sequence_number      8 bytes, little-endian, 1 for a publisher's first message
//! int64 source_timestamp     8 bytes, little-endian, ns since the Unix epoch
//! uint8[16] source_gid       LEB128 length (16), then the publisher's GID
//! ```
//!
//! Humble's first releases wrote each field's name before it (a LEB128-prefixed string:
//! `"sequence_number"`, `"source_timestamp"`, `"source_gid"`); both layouts are read.
//! zenoh-bridge-ros2dds sends no attachment, so a bridged robot's losses are not counted.

use std::collections::HashMap;

/// Length of a publisher GID.
pub const GID_LEN: usize = 16;

/// One sample's attachment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    /// The publisher's count of messages sent, from 1.
    pub sequence_number: i64,
    /// When the publisher sent it, ns since the Unix epoch.
    pub source_timestamp_ns: i64,
    /// Which publisher.
    pub publisher_gid: [u8; GID_LEN],
}

/// Why an attachment is not rmw_zenoh's.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AttachmentError {
    /// It ended before the named field.
    #[error("attachment of {len} bytes ends inside {field}")]
    Truncated {
        /// The field being read.
        field: &'static str,
        /// The attachment's length.
        len: usize,
    },
    /// The GID's length prefix is not 16.
    #[error("source_gid is {0} bytes, expected 16")]
    GidLength(u64),
    /// A field name (Humble's layout) is not the expected one.
    #[error("expected the field name {expected:?}")]
    FieldName {
        /// The name that should be there.
        expected: &'static str,
    },
    /// Bytes after the GID.
    #[error("{0} bytes after the attachment's fields")]
    TrailingBytes(usize),
}

impl AttachmentError {
    /// A fixed lowercase word for metric labels.
    pub fn label(&self) -> &'static str {
        "bad_attachment"
    }
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take(&mut self, n: usize, field: &'static str) -> Result<&[u8], AttachmentError> {
        let end = self.at.checked_add(n).filter(|e| *e <= self.bytes.len());
        let end = end.ok_or(AttachmentError::Truncated {
            field,
            len: self.bytes.len(),
        })?;
        let out = &self.bytes[self.at..end];
        self.at = end;
        Ok(out)
    }

    fn leb128(&mut self, field: &'static str) -> Result<u64, AttachmentError> {
        let mut value = 0u64;
        for shift in (0..64).step_by(7) {
            let byte = self.take(1, field)?[0];
            value |= u64::from(byte & 0x7f) << shift;
            if byte & 0x80 == 0 {
                return Ok(value);
            }
        }
        Err(AttachmentError::Truncated {
            field,
            len: self.bytes.len(),
        })
    }

    fn i64(&mut self, field: &'static str) -> Result<i64, AttachmentError> {
        let bytes = self.take(8, field)?;
        Ok(i64::from_le_bytes(bytes.try_into().expect("8 bytes taken")))
    }

    /// Humble's field name before each value.
    fn name(&mut self, expected: &'static str) -> Result<(), AttachmentError> {
        let len = self.leb128(expected)?;
        let name = self.take(usize::try_from(len).unwrap_or(usize::MAX), expected)?;
        if name != expected.as_bytes() {
            return Err(AttachmentError::FieldName { expected });
        }
        Ok(())
    }
}

/// Reads an rmw_zenoh attachment (either layout, see the module docs).
pub fn decode_attachment(bytes: &[u8]) -> Result<Attachment, AttachmentError> {
    const SEQUENCE: &str = "sequence_number";
    let named = bytes.len() > SEQUENCE.len()
        && usize::from(bytes[0]) == SEQUENCE.len()
        && &bytes[1..=SEQUENCE.len()] == SEQUENCE.as_bytes();
    let mut r = Reader { bytes, at: 0 };
    if named {
        r.name(SEQUENCE)?;
    }
    let sequence_number = r.i64(SEQUENCE)?;
    if named {
        r.name("source_timestamp")?;
    }
    let source_timestamp_ns = r.i64("source_timestamp")?;
    if named {
        r.name("source_gid")?;
    }
    let len = r.leb128("source_gid")?;
    if len != GID_LEN as u64 {
        return Err(AttachmentError::GidLength(len));
    }
    let publisher_gid = r.take(GID_LEN, "source_gid")?.try_into().expect("16 bytes");
    if r.at != bytes.len() {
        return Err(AttachmentError::TrailingBytes(bytes.len() - r.at));
    }
    Ok(Attachment {
        sequence_number,
        source_timestamp_ns,
        publisher_gid,
    })
}

/// The current (Jazzy) layout of an attachment: what rmw_zenoh publishers send.
pub fn encode_attachment(a: &Attachment) -> Vec<u8> {
    let mut out = Vec::with_capacity(33);
    out.extend_from_slice(&a.sequence_number.to_le_bytes());
    out.extend_from_slice(&a.source_timestamp_ns.to_le_bytes());
    out.push(GID_LEN as u8);
    out.extend_from_slice(&a.publisher_gid);
    out
}

/// Most publishers tracked at once: a topic has one or a few; beyond this the counter starts
/// over rather than grow without bound on a flood of made-up GIDs.
const MAX_PUBLISHERS: usize = 64;

/// What one attachment's sequence number says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sequence {
    /// The publisher's first message seen, or the one after the last seen.
    InOrder,
    /// This many messages of this publisher were never received before this one.
    AfterLoss(u64),
    /// Not after the last one seen (a restarted publisher starts again at 1, or a duplicate).
    Restarted,
}

/// Counts lost messages per publisher from the attachments' sequence numbers.
#[derive(Debug, Default)]
pub struct LossCounter {
    last: HashMap<[u8; GID_LEN], i64>,
    lost: u64,
}

impl LossCounter {
    /// Notes one received message.
    pub fn observe(&mut self, a: &Attachment) -> Sequence {
        if self.last.len() >= MAX_PUBLISHERS && !self.last.contains_key(&a.publisher_gid) {
            self.last.clear();
        }
        let previous = self.last.insert(a.publisher_gid, a.sequence_number);
        match previous {
            None => Sequence::InOrder,
            Some(p) if a.sequence_number <= p => Sequence::Restarted,
            Some(p) => {
                let missing = (a.sequence_number - p - 1) as u64;
                self.lost += missing;
                if missing == 0 {
                    Sequence::InOrder
                } else {
                    Sequence::AfterLoss(missing)
                }
            }
        }
    }

    /// Messages lost so far, all publishers together.
    pub fn lost(&self) -> u64 {
        self.lost
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn attachment(seq: i64, gid: u8) -> Attachment {
        Attachment {
            sequence_number: seq,
            source_timestamp_ns: 1_700_000_000_000_000_000,
            publisher_gid: [gid; GID_LEN],
        }
    }

    #[test]
    fn the_jazzy_layout_is_33_bytes_and_reads_back() {
        let a = attachment(7, 0xab);
        let bytes = encode_attachment(&a);
        assert_eq!(bytes.len(), 33);
        assert_eq!(&bytes[..8], &7i64.to_le_bytes());
        assert_eq!(bytes[16], 16);
        assert_eq!(decode_attachment(&bytes), Ok(a));
    }

    #[test]
    fn the_humble_layout_with_field_names_reads_too() {
        let mut bytes = Vec::new();
        let name = |out: &mut Vec<u8>, n: &str| {
            out.push(n.len() as u8);
            out.extend_from_slice(n.as_bytes());
        };
        name(&mut bytes, "sequence_number");
        bytes.extend_from_slice(&3i64.to_le_bytes());
        name(&mut bytes, "source_timestamp");
        bytes.extend_from_slice(&5i64.to_le_bytes());
        name(&mut bytes, "source_gid");
        bytes.push(16);
        bytes.extend_from_slice(&[1; 16]);
        let a = decode_attachment(&bytes).unwrap();
        assert_eq!((a.sequence_number, a.source_timestamp_ns), (3, 5));
    }

    #[test]
    fn malformed_attachments_are_typed() {
        let good = encode_attachment(&attachment(1, 1));
        assert!(matches!(
            decode_attachment(&good[..20]),
            Err(AttachmentError::Truncated {
                field: "source_gid",
                ..
            })
        ));
        let mut long_gid = good.clone();
        long_gid[16] = 24;
        assert_eq!(
            decode_attachment(&long_gid),
            Err(AttachmentError::GidLength(24))
        );
        let mut trailing = good.clone();
        trailing.push(0);
        assert_eq!(
            decode_attachment(&trailing),
            Err(AttachmentError::TrailingBytes(1))
        );
        assert!(decode_attachment(&[]).is_err());
        // A LEB128 length that never ends.
        let mut endless = good[..16].to_vec();
        endless.extend_from_slice(&[0xff; 12]);
        assert!(decode_attachment(&endless).is_err());
    }

    #[test]
    fn losses_are_counted_per_publisher_and_a_restart_is_not_a_loss() {
        let mut counter = LossCounter::default();
        assert_eq!(counter.observe(&attachment(1, 1)), Sequence::InOrder);
        assert_eq!(counter.observe(&attachment(2, 1)), Sequence::InOrder);
        assert_eq!(counter.observe(&attachment(5, 1)), Sequence::AfterLoss(2));
        // Another publisher on the same topic keeps its own count.
        assert_eq!(counter.observe(&attachment(10, 2)), Sequence::InOrder);
        assert_eq!(counter.observe(&attachment(12, 2)), Sequence::AfterLoss(1));
        assert_eq!(counter.observe(&attachment(1, 1)), Sequence::Restarted);
        assert_eq!(counter.observe(&attachment(2, 1)), Sequence::InOrder);
        assert_eq!(counter.lost(), 3);
    }
}
