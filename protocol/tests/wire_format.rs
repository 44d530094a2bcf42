//! Golden vectors: the exact bytes of one message of each type, in this build's format.
//!
//! A failure here means the wire format changed. Bump `codec::FORMAT_VERSION`, add the change
//! to the format history (`protocol/README.md`), freeze the previous format's bytes in
//! `tests/golden/v<N>/` with a test like `wire_compat.rs`, then update these vectors in the
//! same commit. Never update a vector without bumping the version: deployed peers would
//! misread the new bytes.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

mod common;

use common::*;
use sentinel_protocol::codec::FORMAT_VERSION;
use sentinel_protocol::{encode, ClipCommand, ClipEntry, ClipReply, ClipRequest};

#[test]
fn format_version_is_pinned() {
    assert_eq!(
        FORMAT_VERSION, 7,
        "bumped the version? update the vectors below too"
    );
}

#[test]
fn torque_chunk_bytes() {
    assert_eq!(hex::encode(encode(&chunk()).unwrap()), GOLDEN_CHUNK);
    assert_eq!(
        hex::encode(encode(&chunk_with_kinematics()).unwrap()),
        GOLDEN_CHUNK_KINEMATICS
    );
    assert_eq!(
        hex::encode(encode(&chunk_with_joints()).unwrap()),
        GOLDEN_CHUNK_JOINTS
    );
}

#[test]
fn stored_ack_bytes() {
    assert_eq!(
        hex::encode(encode(&stored_ack()).unwrap()),
        GOLDEN_STORED_ACK
    );
}

#[test]
fn alarm_event_bytes() {
    assert_eq!(hex::encode(encode(&alarm()).unwrap()), GOLDEN_ALARM);
}

#[test]
fn agent_status_bytes() {
    assert_eq!(hex::encode(encode(&status()).unwrap()), GOLDEN_STATUS);
}

#[test]
fn model_ack_bytes() {
    assert_eq!(hex::encode(encode(&ack()).unwrap()), GOLDEN_ACK);
}

#[test]
fn control_message_bytes() {
    assert_eq!(hex::encode(encode(&retrain()).unwrap()), GOLDEN_RETRAIN);
    assert_eq!(hex::encode(encode(&rollback()).unwrap()), GOLDEN_ROLLBACK);
    let replies: Vec<String> = replies()
        .iter()
        .map(|r| hex::encode(encode(r).unwrap()))
        .collect();
    assert_eq!(replies, GOLDEN_REPLIES);
}

#[test]
fn shadow_and_rollout_message_bytes() {
    let bytes = [
        encode(&shadow_report()).unwrap(),
        encode(&withdrawal()).unwrap(),
        encode(&rollout_start()).unwrap(),
        encode(&rollout_abort()).unwrap(),
        encode(&rollout_status()).unwrap(),
    ]
    .map(hex::encode);
    assert_eq!(bytes, GOLDEN_SHADOW_AND_ROLLOUT);
}

#[test]
fn clip_message_bytes() {
    let robot = sentinel_protocol::RobotId::new("arm-01").unwrap();
    let request = ClipRequest {
        robot: robot.clone(),
        command: ClipCommand::Get {
            name: "1766000000000000000-v2.mcap".into(),
        },
    };
    let listing = ClipReply::List(vec![ClipEntry {
        name: "1766000000000000000-v2.mcap".into(),
        window_end_ns: 1_766_000_000_000_000_000,
        model_version: 2,
        bytes: 851_486,
    }]);
    let clip = ClipReply::Clip {
        name: "1-v1.mcap".into(),
        bytes: vec![0x89, b'M', b'C', b'A', b'P'],
    };
    let bytes = [
        encode(&request).unwrap(),
        encode(&listing).unwrap(),
        encode(&clip).unwrap(),
    ]
    .map(hex::encode);
    assert_eq!(bytes, GOLDEN_CLIPS);
}

#[test]
fn every_scoring_rule_has_pinned_bundle_bytes() {
    let rules = scoring_rules();
    let pinned: Vec<(usize, u64)> = rules
        .into_iter()
        .map(|rule| {
            let bytes = bundle_bytes_with(rule);
            (bytes.len(), fnv1a(&bytes))
        })
        .collect();
    assert_eq!(pinned, GOLDEN_BUNDLE_PER_RULE);
    // The default rule of a manifest is the paper's, pinned above as GOLDEN_BUNDLE.
    assert_eq!(pinned[0], GOLDEN_BUNDLE);
}

#[test]
fn model_bundle_bytes() {
    // ed25519 signatures are deterministic, so the whole signed bundle is reproducible.
    let bytes = bundle_bytes();
    assert_eq!((bytes.len(), fnv1a(&bytes)), GOLDEN_BUNDLE);
}

const GOLDEN_CHUNK: &str =
    "534e07010661726d2d3031888e98a8c0e08081012a28b4108080c2e4e0c4a2bf180000c8420000010c000000000000803f0000c0bf0000ea41000000c20000003f00000040000000c00000803e0000003e00002041000020c1";
const GOLDEN_CHUNK_KINEMATICS: &str =
    "534e07010661726d2d3031888e98a8c0e08081012a28b4108080c2e4e0c4a2bf180000c842000102300000c0c00000b0c00000a0c0000090c0000080c0000060c0000040c0000020c0000000c00000c0bf000080bf000000bf000000000000003f0000803f0000c03f0000004000002040000040400000604000008040000090400000a0400000b0400000c0400000d0400000e0400000f0400000004100000841000010410000184100002041000028410000304100003841000040410000484100005041000058410000604100006841000070410000784100008041000084410000884100008c41";
const GOLDEN_CHUNK_JOINTS: &str = "534e07010661726d2d3031888e98a8c0e08081012a28b4108080c2e4e0c4a2bf180000c84202020873686f756c64657205656c626f7701060000c03f000000c00000803e0000003f00000000000080bf";
const GOLDEN_STORED_ACK: &str = "534e07090661726d2d3031888e98a8c0e08081012b";
const GOLDEN_ALARM: &str =
    "534e07020661726d2d3031008094ebdc0380f28ba80900009040000040400c0000003f0000003f0000000000000000000000000000000000000000000000000000000000000000000000000000000003";
const GOLDEN_STATUS: &str =
    "534e07030661726d2d30318080c2e4e0c4a2bf18010103e8070001000000bfd0860302000005302e312e3000";
const GOLDEN_ACK: &str = "534e07040661726d2d30310401020874616d7065726564";
const GOLDEN_BUNDLE: (usize, u64) = (1794, 0xefc8_ca4b_3d5c_c53e);
const GOLDEN_RETRAIN: &str = "534e07060661726d2d3031";
const GOLDEN_ROLLBACK: &str = "534e07070661726d2d303103";
/// Kinds 10-13: a shadow report, a withdrawal, a rollout start and
/// abort, a rollout status.
const GOLDEN_CLIPS: [&str; 3] = [
    "534e070e0661726d2d3031011b313736363030303030303030303030303030302d76322e6d636170",
    "534e070f00011b313736363030303030303030303030303030302d76322e6d6361708080dc8acbf485c118029efc33",
    "534e070f0109312d76312e6d63617005894d434150",
];

const GOLDEN_SHADOW_AND_ROLLOUT: [&str; 5] = [
    "534e070a0661726d2d303103020a09080102020101040000803f000000400000204000000040010000",
    "534e070b0661726d2d30310303626164",
    "534e070c000265340a65706f636873203d2034010661726d2d303101023264",
    "534e070c04",
    "534e070d0001010265340101030172010661726d2d303100026f6b",
];
const GOLDEN_REPLIES: [&str; 3] = [
    "534e07080661726d2d303100",
    "534e07080661726d2d3031010903",
    "534e07080661726d2d30310203056e6f207633",
];
/// Total (the manifest default), WorstChannel, WorstChannelOrRipple, WorstChannelRippleOrBias,
/// WorstChannelRippleOrBand, WorstChannelRippleBandOrShape.
const GOLDEN_BUNDLE_PER_RULE: [(usize, u64); 6] = [
    (1794, 0xefc8_ca4b_3d5c_c53e),
    (1804, 0x8f61_c9a8_3f1b_40c0),
    (1814, 0x5d17_267c_04df_80c0),
    (1824, 0x5228_fbf4_443c_7bbd),
    (1824, 0x00fd_ecf8_998c_351f),
    (1834, 0x049d_b3df_14d6_c2d1),
];
