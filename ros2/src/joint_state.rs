//! `sensor_msgs/msg/JointState` from its CDR serialization.
//!
//! The payload rmw_zenoh, zenoh-bridge-ros2dds and rosbag2 carry is a 4-byte encapsulation
//! header (representation id `0x0000` CDR big-endian or `0x0001` CDR little-endian, then two
//! option bytes), then the message in XCDR1, aligned relative to the end of that header:
//!
//! ```text
//! std_msgs/Header header   (builtin_interfaces/Time stamp {int32 sec, uint32 nanosec}, string frame_id)
//! string[]  name
//! float64[] position       (empty, or one per name)
//! float64[] velocity       (empty, or one per name)
//! float64[] effort         (empty, or one per name)
//! ```
//!
//! [`decode_joint_state`] refuses what Sentinel cannot score from as well as what is malformed:
//! an empty `effort` is legal ROS 2 (a robot that does not publish torques), and then the
//! robot cannot be monitored, so it is its own error ([`JointStateError::NoEffort`]) for the
//! caller to say so in status and metrics.

use byteorder::{BigEndian, LittleEndian};
use cdr_encoding::from_bytes;
use serde::{Deserialize, Serialize};

/// Encapsulation ids (the first two bytes of the header).
const CDR_BE: [u8; 2] = [0x00, 0x00];
const CDR_LE: [u8; 2] = [0x00, 0x01];
/// Length of the encapsulation header.
const ENCAPSULATION_LEN: usize = 4;

/// One JointState: the joints by name and, for each, its position (rad or m), velocity and
/// effort (N·m or N). `position` and `velocity` may be empty (not published); `effort` never
/// is (see [`JointStateError::NoEffort`]).
#[derive(Debug, Clone, PartialEq)]
pub struct JointState {
    /// `header.stamp` in ns since the Unix epoch (or the robot's clock).
    pub stamp_ns: i64,
    /// `header.frame_id`.
    pub frame_id: String,
    /// Joint names, in the publisher's order.
    pub names: Vec<String>,
    /// Positions, one per name, or empty.
    pub position: Vec<f64>,
    /// Velocities, one per name, or empty.
    pub velocity: Vec<f64>,
    /// Efforts, one per name.
    pub effort: Vec<f64>,
}

/// Why a payload is not a JointState Sentinel can use.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum JointStateError {
    /// Shorter than the encapsulation header.
    #[error("payload of {len} bytes has no CDR encapsulation header (4 bytes)")]
    NoHeader {
        /// The payload's length.
        len: usize,
    },
    /// An encapsulation other than plain CDR (e.g. XCDR2 or parameter lists).
    #[error("encapsulation {id:02x?} is not CDR (00 00 big-endian, 00 01 little-endian)")]
    UnsupportedEncapsulation {
        /// The two id bytes.
        id: [u8; 2],
    },
    /// The CDR body does not parse as a JointState (truncated, bad UTF-8, ...).
    #[error("not a sensor_msgs/msg/JointState: {detail}")]
    Malformed {
        /// What the CDR decoder said.
        detail: String,
    },
    /// Bytes left after the message.
    #[error("{extra} bytes after the JointState")]
    TrailingBytes {
        /// How many.
        extra: usize,
    },
    /// `nanosec` of the stamp is 1 s or more.
    #[error("header.stamp.nanosec is {nanosec}, not below 1e9")]
    BadStamp {
        /// The value.
        nanosec: u32,
    },
    /// No joint names.
    #[error("no joints: name[] is empty")]
    NoJoints,
    /// An array that is neither empty nor one value per name.
    #[error("{field}[] has {found} values for {names} joints")]
    LengthMismatch {
        /// `position`, `velocity` or `effort`.
        field: &'static str,
        /// Number of names.
        names: usize,
        /// Number of values.
        found: usize,
    },
    /// `effort[]` is empty: legal in ROS 2, but without torques the robot cannot be monitored.
    #[error("effort[] is empty: this robot publishes no joint torques and cannot be monitored")]
    NoEffort,
    /// A value is NaN or infinite.
    #[error("{field}[{index}] is not finite")]
    NonFinite {
        /// `position`, `velocity` or `effort`.
        field: &'static str,
        /// Index of the first bad value.
        index: usize,
    },
}

impl JointStateError {
    /// A fixed lowercase word for metric labels.
    pub fn label(&self) -> &'static str {
        match self {
            JointStateError::NoHeader { .. } | JointStateError::Malformed { .. } => "malformed",
            JointStateError::UnsupportedEncapsulation { .. } => "unsupported_encapsulation",
            JointStateError::TrailingBytes { .. } => "trailing_bytes",
            JointStateError::BadStamp { .. } => "bad_stamp",
            JointStateError::NoJoints => "no_joints",
            JointStateError::LengthMismatch { .. } => "length_mismatch",
            JointStateError::NoEffort => "no_effort",
            JointStateError::NonFinite { .. } => "non_finite",
        }
    }
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct Time {
    sec: i32,
    nanosec: u32,
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Header {
    stamp: Time,
    frame_id: String,
}

/// The message as CDR lays it out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Wire {
    header: Header,
    name: Vec<String>,
    position: Vec<f64>,
    velocity: Vec<f64>,
    effort: Vec<f64>,
}

/// Decodes and checks one JointState payload (encapsulation header included).
pub fn decode_joint_state(payload: &[u8]) -> Result<JointState, JointStateError> {
    if payload.len() < ENCAPSULATION_LEN {
        return Err(JointStateError::NoHeader { len: payload.len() });
    }
    let (header, body) = payload.split_at(ENCAPSULATION_LEN);
    let id = [header[0], header[1]];
    let decoded = match id {
        CDR_LE => from_bytes::<Wire, LittleEndian>(body),
        CDR_BE => from_bytes::<Wire, BigEndian>(body),
        _ => return Err(JointStateError::UnsupportedEncapsulation { id }),
    };
    let (wire, used) = decoded.map_err(|e| JointStateError::Malformed {
        detail: e.to_string(),
    })?;
    // CDR pads a message to a multiple of 4 bytes; anything beyond that is not ours.
    let extra = body.len() - used;
    if extra >= 4 || body[used..].iter().any(|b| *b != 0) {
        return Err(JointStateError::TrailingBytes { extra });
    }
    check(wire)
}

fn check(wire: Wire) -> Result<JointState, JointStateError> {
    let Time { sec, nanosec } = wire.header.stamp;
    if nanosec >= 1_000_000_000 {
        return Err(JointStateError::BadStamp { nanosec });
    }
    let names = wire.name.len();
    if names == 0 {
        return Err(JointStateError::NoJoints);
    }
    if wire.effort.is_empty() {
        return Err(JointStateError::NoEffort);
    }
    for (field, values) in [
        ("position", &wire.position),
        ("velocity", &wire.velocity),
        ("effort", &wire.effort),
    ] {
        if !values.is_empty() && values.len() != names {
            return Err(JointStateError::LengthMismatch {
                field,
                names,
                found: values.len(),
            });
        }
        if let Some(index) = values.iter().position(|v| !v.is_finite()) {
            return Err(JointStateError::NonFinite { field, index });
        }
    }
    Ok(JointState {
        stamp_ns: i64::from(sec) * 1_000_000_000 + i64::from(nanosec),
        frame_id: wire.header.frame_id,
        names: wire.name,
        position: wire.position,
        velocity: wire.velocity,
        effort: wire.effort,
    })
}

/// Encodes a JointState as a ROS 2 publisher would (little-endian CDR), for tests and tools.
pub fn encode_joint_state(state: &JointState) -> Vec<u8> {
    let wire = Wire {
        header: Header {
            stamp: Time {
                sec: state.stamp_ns.div_euclid(1_000_000_000) as i32,
                nanosec: state.stamp_ns.rem_euclid(1_000_000_000) as u32,
            },
            frame_id: state.frame_id.clone(),
        },
        name: state.names.clone(),
        position: state.position.clone(),
        velocity: state.velocity.clone(),
        effort: state.effort.clone(),
    };
    let mut payload = vec![CDR_LE[0], CDR_LE[1], 0, 0];
    payload.extend(
        cdr_encoding::to_vec::<_, LittleEndian>(&wire)
            .expect("CDR serializes a JointState of strings and f64 sequences"),
    );
    payload
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Written by hand from the CDR rules (XCDR1, little-endian, alignment counted from the
    /// end of the encapsulation header): stamp 1 s + 2 ns, frame_id "", name ["a"],
    /// position [1.0], velocity [], effort [2.0].
    const HAND_WRITTEN_LE: [u8; 60] = [
        0x00, 0x01, 0x00, 0x00, // encapsulation: CDR little-endian
        1, 0, 0, 0, 2, 0, 0, 0, // stamp.sec, stamp.nanosec
        1, 0, 0, 0, 0, 0, 0, 0, // frame_id: length 1 (the NUL), NUL, 3 bytes of padding
        1, 0, 0, 0, 2, 0, 0, 0, b'a', 0, 0, 0, // name: 1 string of length 2, "a\0", padding
        1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0xf0, 0x3f, // position: 1 value (8-aligned), 1.0
        0, 0, 0, 0, // velocity: empty
        1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x40, // effort: 1 value, 2.0
    ];

    fn state() -> JointState {
        JointState {
            stamp_ns: 1_000_000_002,
            frame_id: String::new(),
            names: vec!["a".into()],
            position: vec![1.0],
            velocity: vec![],
            effort: vec![2.0],
        }
    }

    #[test]
    fn a_hand_written_message_decodes_and_encodes_to_the_same_bytes() {
        assert_eq!(decode_joint_state(&HAND_WRITTEN_LE).unwrap(), state());
        assert_eq!(encode_joint_state(&state()), HAND_WRITTEN_LE);
    }

    #[test]
    fn big_endian_decodes_like_little_endian() {
        let wire = Wire {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: String::new(),
            },
            name: vec!["a".into()],
            position: vec![1.0],
            velocity: vec![],
            effort: vec![2.0],
        };
        let mut payload = vec![0x00, 0x00, 0x00, 0x00];
        payload.extend(cdr_encoding::to_vec::<_, BigEndian>(&wire).unwrap());
        assert_eq!(&payload[4..8], &[0, 0, 0, 1], "big-endian sec");
        assert_eq!(decode_joint_state(&payload).unwrap(), state());
    }

    #[test]
    fn every_malformed_message_is_its_own_typed_error() {
        let decode = |bytes: &[u8]| decode_joint_state(bytes).unwrap_err();
        assert_eq!(decode(&[0, 1]).label(), "malformed");
        assert_eq!(
            decode(&[0x00, 0x02, 0, 0, 1, 2, 3, 4]),
            JointStateError::UnsupportedEncapsulation { id: [0x00, 0x02] }
        );
        for cut in [5, 20, 40, HAND_WRITTEN_LE.len() - 1] {
            let error = decode(&HAND_WRITTEN_LE[..cut]);
            assert!(
                matches!(error, JointStateError::Malformed { .. }),
                "cut at {cut}: {error}"
            );
        }
        let mut longer = HAND_WRITTEN_LE.to_vec();
        longer.extend([0, 0, 0, 0, 9]);
        assert_eq!(decode(&longer).label(), "trailing_bytes");

        let with = |f: &dyn Fn(&mut JointState)| {
            let mut s = state();
            f(&mut s);
            decode_joint_state(&encode_joint_state(&s)).unwrap_err()
        };
        assert_eq!(with(&|s| s.effort.clear()), JointStateError::NoEffort);
        assert!(with(&|s| s.effort.clear())
            .to_string()
            .contains("cannot be monitored"));
        assert_eq!(with(&|s| s.names.clear()).label(), "no_joints");
        assert_eq!(
            with(&|s| s.position = vec![1.0, 2.0]),
            JointStateError::LengthMismatch {
                field: "position",
                names: 1,
                found: 2
            }
        );
        assert_eq!(
            with(&|s| s.effort[0] = f64::NAN),
            JointStateError::NonFinite {
                field: "effort",
                index: 0
            }
        );
        assert_eq!(
            with(&|s| s.velocity = vec![f64::INFINITY]).label(),
            "non_finite"
        );
        let mut bad_stamp = HAND_WRITTEN_LE;
        bad_stamp[8..12].copy_from_slice(&1_000_000_000u32.to_le_bytes());
        assert_eq!(
            decode(&bad_stamp),
            JointStateError::BadStamp {
                nanosec: 1_000_000_000
            }
        );
    }

    #[test]
    fn a_hostile_sequence_length_fails_without_allocating_it() {
        // name[] claims 2^32 - 1 strings in a 60-byte message.
        let mut hostile = HAND_WRITTEN_LE;
        hostile[20..24].copy_from_slice(&u32::MAX.to_le_bytes());
        assert_eq!(
            decode_joint_state(&hostile).unwrap_err().label(),
            "malformed"
        );
    }
}
