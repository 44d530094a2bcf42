//! Every way a payload can be wrong gets its own typed error.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_protocol::agent_to_trainer::{MAX_ABS_VALUE, MAX_COUNTER};
use sentinel_protocol::codec::{InvalidMessage, FORMAT_VERSION, HEADER_LEN, OLDEST_FORMAT};
use sentinel_protocol::test_util;
use sentinel_protocol::{
    decode, decode_with_limits, encode, AgentStatus, AlarmEvent, ChannelLayout, DecodeError,
    DecodeLimits, ModelAck, TorqueChunk,
};

fn chunk() -> TorqueChunk {
    test_util::torque_chunk(&mut StdRng::seed_from_u64(1))
}

#[test]
fn a_format_older_than_the_oldest_is_refused_naming_the_range() {
    let mut bytes = encode(&chunk()).unwrap();
    bytes[2] = OLDEST_FORMAT - 1;
    let err = decode::<TorqueChunk>(&bytes).unwrap_err();
    assert_eq!(
        err,
        DecodeError::UnsupportedVersion {
            found: OLDEST_FORMAT - 1,
            oldest: OLDEST_FORMAT,
            newest: FORMAT_VERSION
        }
    );
    assert_eq!(err.reason(), "version");
    assert!(err
        .to_string()
        .contains(&format!("version {}", OLDEST_FORMAT - 1)));
}

#[test]
fn a_newer_format_is_read_and_its_added_fields_skipped_but_not_from_an_equal_or_older_one() {
    let chunk = chunk();
    let mut bytes = encode(&chunk).unwrap();
    bytes.extend_from_slice(&[0x05, 0xaa, 0xbb]); // fields a later format appended
    bytes[2] = FORMAT_VERSION + 1;
    assert_eq!(decode::<TorqueChunk>(&bytes).unwrap(), chunk);
    for sender in [FORMAT_VERSION, OLDEST_FORMAT] {
        bytes[2] = sender;
        assert!(
            matches!(
                decode::<TorqueChunk>(&bytes),
                Err(DecodeError::TrailingBytes { count: 3, .. })
            ),
            "format {sender}"
        );
    }
}

#[test]
fn bad_magic_and_wrong_kind() {
    let mut bytes = encode(&chunk()).unwrap();
    bytes[0] = b'X';
    assert!(matches!(
        decode::<TorqueChunk>(&bytes),
        Err(DecodeError::BadMagic { .. })
    ));
    let status = encode(&test_util::agent_status(&mut StdRng::seed_from_u64(2))).unwrap();
    assert!(matches!(
        decode::<TorqueChunk>(&status),
        Err(DecodeError::WrongKind { found: 3, .. })
    ));
}

#[test]
fn every_truncation_is_an_error_and_mostly_truncated() {
    let bytes = encode(&chunk()).unwrap();
    for len in 0..bytes.len() {
        let err = decode::<TorqueChunk>(&bytes[..len]).unwrap_err();
        // Cutting inside the body can also leave a length prefix that no longer fits: both are
        // rejections; a pure cut at the end of data must say "truncated".
        assert!(
            matches!(
                err,
                DecodeError::Truncated { .. }
                    | DecodeError::Invalid { .. }
                    | DecodeError::Malformed { .. }
            ),
            "len {len}: {err:?}"
        );
    }
    assert!(matches!(
        decode::<TorqueChunk>(&bytes[..bytes.len() - 1]),
        Err(DecodeError::Truncated { .. })
    ));
    assert!(matches!(
        decode::<TorqueChunk>(&bytes[..HEADER_LEN - 1]),
        Err(DecodeError::Truncated { .. })
    ));
}

#[test]
fn trailing_bytes_are_rejected() {
    let mut bytes = encode(&chunk()).unwrap();
    bytes.push(0);
    assert!(matches!(
        decode::<TorqueChunk>(&bytes),
        Err(DecodeError::TrailingBytes { count: 1, .. })
    ));
}

#[test]
fn oversized_payloads_are_refused_before_parsing() {
    let bytes = encode(&chunk()).unwrap();
    let limits = DecodeLimits {
        max_payload_bytes: bytes.len() - 1,
    };
    let err = decode_with_limits::<TorqueChunk>(&bytes, limits).unwrap_err();
    assert_eq!(
        err,
        DecodeError::Oversized {
            size: bytes.len(),
            limit: bytes.len() - 1
        }
    );
    // Even garbage is refused by size first.
    let garbage = vec![0xffu8; DecodeLimits::MESSAGE.max_payload_bytes + 1];
    assert!(matches!(
        decode::<ModelAck>(&garbage),
        Err(DecodeError::Oversized { .. })
    ));
}

/// Encodes a message without the sender-side validation, to play a broken or hostile peer.
fn encode_unchecked<M: sentinel_protocol::Message>(m: &M) -> Vec<u8> {
    let mut bytes = vec![b'S', b'N', FORMAT_VERSION, M::KIND as u8];
    bytes.extend(postcard_bytes(m));
    bytes
}

fn postcard_bytes<M: serde::Serialize>(m: &M) -> Vec<u8> {
    // Same serializer as the codec; kept local so the test plays a peer that skips validation.
    postcard::to_stdvec(m).unwrap()
}

#[test]
fn length_mismatch_between_frame_count_and_frames() {
    let mut c = chunk();
    c.frame_count += 1;
    let err = decode::<TorqueChunk>(&encode_unchecked(&c)).unwrap_err();
    assert!(
        matches!(
            err,
            DecodeError::Invalid {
                source: InvalidMessage::LengthMismatch {
                    field: "frames",
                    ..
                },
                ..
            }
        ),
        "{err:?}"
    );
    assert_eq!(err.reason(), "length_mismatch");
    // The sender side refuses to encode it in the first place.
    assert!(matches!(
        encode(&c),
        Err(InvalidMessage::LengthMismatch { .. })
    ));
}

#[test]
fn counters_beyond_the_documented_limit_are_refused_by_field() {
    // A crafted chunk near u64::MAX once overflowed the trainer's frame arithmetic.
    let over = MAX_COUNTER + 1;
    type SetCounter = fn(&mut TorqueChunk, u64);
    let cases: [(&str, SetCounter); 3] = [
        ("seq", |c, v| c.seq = v),
        ("first_frame", |c, v| c.first_frame = v),
        ("timestamp_ns", |c, v| c.timestamp_ns = v),
    ];
    for (field, set) in cases {
        let mut c = chunk();
        set(&mut c, MAX_COUNTER);
        assert!(
            decode::<TorqueChunk>(&encode(&c).unwrap()).is_ok(),
            "{field} at the limit"
        );
        for value in [over, u64::MAX] {
            set(&mut c, value);
            let err = decode::<TorqueChunk>(&encode_unchecked(&c)).unwrap_err();
            match &err {
                DecodeError::Invalid {
                    source: InvalidMessage::OutOfRange { field: f, detail },
                    ..
                } => {
                    assert_eq!(*f, field);
                    assert!(detail.contains(&value.to_string()), "{detail}");
                }
                other => panic!("{field} = {value}: {other:?}"),
            }
            assert_eq!(err.reason(), "out_of_range");
            assert!(encode(&c).is_err(), "the sender refuses it too");
        }
    }
    let mut a = test_util::alarm_event(&mut StdRng::seed_from_u64(5));
    a.window_end_ns = u64::MAX;
    assert!(matches!(
        decode::<AlarmEvent>(&encode_unchecked(&a)),
        Err(DecodeError::Invalid {
            source: InvalidMessage::OutOfRange {
                field: "window_end_ns",
                ..
            },
            ..
        })
    ));
}

#[test]
fn an_oldest_unacked_seq_above_the_chunks_own_seq_is_refused() {
    let mut c = chunk();
    c.seq = 10;
    c.oldest_unacked_seq = 10;
    assert!(decode::<TorqueChunk>(&encode(&c).unwrap()).is_ok());
    c.oldest_unacked_seq = 11;
    let err = decode::<TorqueChunk>(&encode_unchecked(&c)).unwrap_err();
    assert!(
        matches!(
            err,
            DecodeError::Invalid {
                source: InvalidMessage::OutOfRange {
                    field: "oldest_unacked_seq",
                    ..
                },
                ..
            }
        ),
        "{err:?}"
    );
    assert!(encode(&c).is_err());
}

#[test]
fn finite_but_implausible_values_and_rates_are_refused() {
    let mut c = chunk();
    c.frames[0] = MAX_ABS_VALUE;
    assert!(decode::<TorqueChunk>(&encode(&c).unwrap()).is_ok());
    for bad in [f32::MAX, -f32::MAX, MAX_ABS_VALUE * 1.5] {
        c.frames[0] = bad;
        let err = decode::<TorqueChunk>(&encode_unchecked(&c)).unwrap_err();
        assert!(
            matches!(
                err,
                DecodeError::Invalid {
                    source: InvalidMessage::Implausible {
                        field: "frames",
                        index: 0,
                        ..
                    },
                    ..
                }
            ),
            "{err:?}"
        );
        assert_eq!(err.reason(), "implausible");
    }
    let mut r = chunk();
    for rate in [0.0, -100.0, 1e9] {
        r.sample_rate_hz = rate;
        assert!(matches!(
            decode::<TorqueChunk>(&encode_unchecked(&r)),
            Err(DecodeError::Invalid {
                source: InvalidMessage::OutOfRange {
                    field: "sample_rate_hz",
                    ..
                },
                ..
            })
        ));
    }
}

#[test]
fn non_finite_floats_are_rejected_in_every_float_field() {
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut c = chunk();
        let last = c.frames.len() - 1;
        c.frames[last] = bad;
        let err = decode::<TorqueChunk>(&encode_unchecked(&c)).unwrap_err();
        assert!(
            matches!(
                err,
                DecodeError::Invalid {
                    source: InvalidMessage::NonFinite { field: "frames", index, .. },
                    ..
                } if index == last
            ),
            "{err:?}"
        );
        assert_eq!(err.reason(), "non_finite");

        let mut a = test_util::alarm_event(&mut StdRng::seed_from_u64(3));
        a.score = bad;
        assert!(matches!(
            decode::<AlarmEvent>(&encode_unchecked(&a)),
            Err(DecodeError::Invalid {
                source: InvalidMessage::NonFinite { field: "score", .. },
                ..
            })
        ));
        let mut s = test_util::agent_status(&mut StdRng::seed_from_u64(4));
        s.last_score = Some(bad);
        assert!(matches!(
            decode::<AgentStatus>(&encode_unchecked(&s)),
            Err(DecodeError::Invalid {
                source: InvalidMessage::NonFinite { .. },
                ..
            })
        ));
        let mut r = chunk();
        r.sample_rate_hz = bad;
        assert!(matches!(
            decode::<TorqueChunk>(&encode_unchecked(&r)),
            Err(DecodeError::Invalid {
                source: InvalidMessage::OutOfRange {
                    field: "sample_rate_hz",
                    ..
                },
                ..
            })
        ));
    }
}

#[test]
fn alarm_contributions_must_cover_every_channel() {
    let mut a = test_util::alarm_event(&mut StdRng::seed_from_u64(5));
    a.channel_contributions.pop();
    assert!(matches!(
        decode::<AlarmEvent>(&encode_unchecked(&a)),
        Err(DecodeError::Invalid {
            source: InvalidMessage::LengthMismatch {
                field: "channel_contributions",
                expected: 12,
                found: 11
            },
            ..
        })
    ));
}

#[test]
fn malformed_ids_and_enum_tags_are_rejected() {
    let mut bytes = encode(&chunk()).unwrap();
    // Body starts with the robot id: a varint length then UTF-8. Put a '/' in it.
    bytes[HEADER_LEN + 1] = b'/';
    assert!(matches!(
        decode::<TorqueChunk>(&bytes),
        Err(DecodeError::Malformed { .. })
    ));
    // An enum tag past the last variant: AlarmState has two.
    let alarm = test_util::alarm_event(&mut StdRng::seed_from_u64(8));
    let mut bytes = encode(&alarm).unwrap();
    let state_at = HEADER_LEN + 1 + alarm.robot.as_str().len();
    bytes[state_at] = 7;
    let err = decode::<AlarmEvent>(&bytes).unwrap_err();
    assert!(matches!(err, DecodeError::Malformed { .. }), "{err:?}");
    assert_eq!(err.reason(), "malformed");
}

#[test]
fn empty_and_oversized_text_fields() {
    let mut ack = test_util::model_ack(&mut StdRng::seed_from_u64(6));
    ack.verdict = sentinel_protocol::AckVerdict::Rejected {
        reason: sentinel_protocol::RejectReason::Malformed,
        detail: "x".repeat(2000),
    };
    assert!(matches!(
        decode::<ModelAck>(&encode_unchecked(&ack)),
        Err(DecodeError::Invalid {
            source: InvalidMessage::OutOfRange {
                field: "detail",
                ..
            },
            ..
        })
    ));
    let mut c = chunk();
    c.channels = ChannelLayout::Named(vec![]);
    c.frames.clear();
    assert!(matches!(
        decode::<TorqueChunk>(&encode_unchecked(&c)),
        Err(DecodeError::Invalid {
            source: InvalidMessage::OutOfRange {
                field: "channels",
                ..
            },
            ..
        })
    ));
}

#[test]
fn a_joint_state_layout_names_its_joints_once_each() {
    let joints = |names: &[&str]| {
        let mut c = chunk();
        c.channels = ChannelLayout::Joints(names.iter().map(|n| (*n).to_owned()).collect());
        c.frame_count = 1;
        c.frames = vec![0.5; 3 * names.len()];
        c
    };
    let good = joints(&["shoulder_pan_joint", "elbow_joint"]);
    let back = decode::<TorqueChunk>(&encode_unchecked(&good)).unwrap();
    assert_eq!(back.channels.names()[1], "joint_effort_2");
    assert_eq!(back.channels.names()[5], "joint_velocity_2");
    assert_eq!(back.channels.joints().unwrap()[0], "shoulder_pan_joint");
    let long = "j".repeat(65);
    let seventeen: Vec<String> = (0..17).map(|i| format!("j{i}")).collect();
    let seventeen: Vec<&str> = seventeen.iter().map(String::as_str).collect();
    for bad in [
        joints(&["elbow", "elbow"]),
        joints(&[""]),
        joints(&[long.as_str()]),
        joints(&seventeen),
        joints(&[]),
    ] {
        assert!(
            matches!(
                decode::<TorqueChunk>(&encode_unchecked(&bad)),
                Err(DecodeError::Invalid {
                    source: InvalidMessage::OutOfRange {
                        field: "channels",
                        ..
                    },
                    ..
                })
            ),
            "{:?}",
            bad.channels
        );
    }
}
