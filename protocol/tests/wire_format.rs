//! Golden vectors: the exact bytes of one message of each type.
//!
//! A failure here means the wire format changed. That is a protocol break: bump
//! `codec::FORMAT_VERSION` (and update these vectors in the same commit, saying why). Never
//! update a vector without bumping the version: deployed agents would misread the new bytes.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use std::collections::BTreeMap;

use sentinel_protocol::codec::FORMAT_VERSION;
use sentinel_protocol::{
    encode, AckVerdict, AgentState, AgentStatus, AlarmEvent, AlarmState, Architecture, Calibration,
    CandidateWithdrawal, ChannelLayout, ChannelStats, ControlOutcome, ControlRefusal, ControlReply,
    ErrorScore, InputSet, Manifest, ModelAck, ModelBundle, Normalization, RejectReason,
    RetrainRequest, RobotId, RollbackRequest, RolloutCommand, RolloutPhase, RolloutPlan,
    RolloutReply, RolloutRequest, RolloutRobotView, RolloutView, ShadowCounts, ShadowReport,
    ShadowSummary, StoredAck, TorqueChunk, TrainerKey, TrainingSummary, TrustedKeys,
    UnsignedBundle, Weights, WindowSpec,
};

fn robot() -> RobotId {
    RobotId::new("arm-01").unwrap()
}

fn chunk() -> TorqueChunk {
    TorqueChunk {
        robot: robot(),
        stream: 0x0102_0304_0506_0708,
        seq: 42,
        oldest_unacked_seq: 40,
        first_frame: 2100,
        timestamp_ns: 1_765_000_000_000_000_000,
        sample_rate_hz: 100.0,
        channels: ChannelLayout::STANDARD,
        frame_count: 1,
        frames: vec![
            0.0, 1.0, -1.5, 29.25, -32.0, 0.5, 2.0, -2.0, 0.25, 0.125, 10.0, -10.0,
        ],
    }
}

/// Two frames of the torques with joint positions and velocities (24 values each).
fn chunk_with_kinematics() -> TorqueChunk {
    TorqueChunk {
        channels: ChannelLayout::Set(InputSet::TorquesKinematics),
        frame_count: 2,
        frames: (0..48).map(|k| k as f32 * 0.5 - 6.0).collect(),
        ..chunk()
    }
}

/// A ROS 2 robot's chunk: 2 joints named in axis order, efforts then positions, velocities.
fn chunk_with_joints() -> TorqueChunk {
    TorqueChunk {
        channels: ChannelLayout::Joints(vec!["shoulder".into(), "elbow".into()]),
        frame_count: 1,
        frames: vec![1.5, -2.0, 0.25, 0.5, 0.0, -1.0],
        ..chunk()
    }
}

fn alarm() -> AlarmEvent {
    AlarmEvent {
        robot: robot(),
        state: AlarmState::Raised,
        window_start_ns: 1_000_000_000,
        window_end_ns: 2_500_000_000,
        score: 4.5,
        threshold: 3.0,
        channel_contributions: vec![0.5, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        model_version: 3,
    }
}

fn status() -> AgentStatus {
    AgentStatus {
        robot: robot(),
        timestamp_ns: 1_765_000_000_000_000_000,
        state: AgentState::Scoring,
        model_version: Some(3),
        windows_scored: 1000,
        alarm_active: false,
        last_score: Some(-0.5),
        frames_published: 50_000,
        frames_invalid: 2,
        frames_buffered: 0,
        frames_dropped: 0,
        agent_version: "0.1.0".into(),
    }
}

fn ack() -> ModelAck {
    ModelAck {
        robot: robot(),
        version: 4,
        verdict: AckVerdict::Rejected {
            reason: RejectReason::BadSignature,
            detail: "tampered".into(),
        },
    }
}

fn retrain() -> RetrainRequest {
    RetrainRequest { robot: robot() }
}

fn rollback() -> RollbackRequest {
    RollbackRequest {
        robot: robot(),
        to_version: 3,
    }
}

fn replies() -> [ControlReply; 3] {
    [
        ControlReply {
            robot: robot(),
            outcome: ControlOutcome::Queued,
        },
        ControlReply {
            robot: robot(),
            outcome: ControlOutcome::RolledBack {
                version: 9,
                weights_of: 3,
            },
        },
        ControlReply::refused(robot(), ControlRefusal::UnknownVersion, "no v3"),
    ]
}

/// The bundle of [`bundle_bytes`] with `error_score` as its scoring rule.
fn bundle_bytes_with(error_score: ErrorScore) -> Vec<u8> {
    let bundle = ModelBundle::from_bytes(&bundle_bytes()).unwrap();
    let key = TrainerKey::from_seed([3; 32]);
    let verified = bundle
        .verify(&TrustedKeys::new([key.public_key()]), &Default::default())
        .unwrap();
    let mut manifest = verified.manifest.clone();
    manifest.calibration.error_score = error_score;
    UnsignedBundle::new(manifest, verified.weights.clone())
        .unwrap()
        .sign(&key)
        .to_bytes()
}

fn bundle_bytes() -> Vec<u8> {
    let architecture = Architecture {
        hidden_size: 1,
        latent_size: 1,
        flows: 1,
        lstm_layers: 1,
    };
    let manifest = Manifest {
        robot: robot(),
        version: 7,
        fleet: sentinel_protocol::FleetId::new("plant-a").unwrap(),
        created_at_ns: 1_765_000_000_000_000_000,
        architecture,
        window: WindowSpec {
            length: 2,
            stride: 1,
            rate_hz: 100.0,
        },
        channels: vec!["torque_sensor_a_1".into()],
        context_channels: vec!["joint_position_1".into()],
        joints: vec!["shoulder_pan_joint".into()],
        normalization: Normalization {
            mean: vec![1.0, 0.5],
            std: vec![2.0, 0.25],
        },
        calibration: Calibration {
            mu: 10.0,
            sigma: 2.0,
            threshold: 3.0,
            threshold_rule: "fixed".into(),
            windows: 100,
            error_score: Default::default(),
            smoothing_windows: 1,
        },
        training: TrainingSummary {
            samples: 1,
            windows: 10,
            data_start_ns: 0,
            data_end_ns: 1,
            epochs: 1,
            duration_s: 1.0,
            backend: "flex".into(),
        },
        metrics: BTreeMap::from([("auroc".to_owned(), 0.5)]),
    };
    let mut weights = Weights::new();
    for spec in sentinel_protocol::expected_tensors(&architecture, 1, 1, 2) {
        let n: usize = spec.shape.iter().product();
        let data = (0..n)
            .map(|k| match spec.mask {
                Some(mask) if !mask.allows(k / 2, k % 2) => 0.0,
                _ => 0.25 * (k as f32 + 1.0),
            })
            .collect();
        weights.insert(spec.name, spec.shape, data).unwrap();
    }
    UnsignedBundle::new(manifest, weights)
        .unwrap()
        .sign(&TrainerKey::from_seed([3; 32]))
        .to_bytes()
}

// On a failure, assert_eq! prints the new bytes next to the pinned ones.

/// FNV-1a, to pin a bundle (about 2 kB) without pasting all of it.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ *b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

#[test]
fn format_version_is_pinned() {
    assert_eq!(
        FORMAT_VERSION, 6,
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
    let ack = StoredAck {
        robot: robot(),
        stream: 0x0102_0304_0506_0708,
        next_seq: 43,
    };
    assert_eq!(hex::encode(encode(&ack).unwrap()), GOLDEN_STORED_ACK);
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
    let report = ShadowReport {
        robot: robot(),
        candidate_version: 3,
        production_version: 2,
        counts: ShadowCounts {
            windows: 10,
            agreed: 9,
            production_normal: 8,
            flagged_on_normal: 1,
            production_flagged: 2,
            flagged_with_production: 2,
            would_raise: 1,
        },
        windows: vec![ShadowSummary {
            index: 4,
            production_score: 1.0,
            production_threshold: 2.0,
            score: 2.5,
            threshold: 2.0,
            would_alarm: true,
            agrees: false,
        }],
        windows_left_out: 0,
    };
    let withdrawal = CandidateWithdrawal {
        robot: robot(),
        version: 3,
        reason: "bad".into(),
    };
    let start = RolloutRequest {
        command: RolloutCommand::Start(RolloutPlan {
            description: "e4".into(),
            training_toml: "epochs = 4".into(),
            canary: vec![robot()],
            canary_count: 1,
            cohort_percents: vec![50, 100],
        }),
    };
    let status = RolloutReply::Status(Some(RolloutView {
        id: 1,
        description: "e4".into(),
        phase: RolloutPhase::Paused,
        cohort: 1,
        cohorts: 3,
        reason: "r".into(),
        robots: vec![RolloutRobotView {
            robot: robot(),
            cohort: 0,
            state: "ok".into(),
        }],
    }));
    let bytes = [
        encode(&report).unwrap(),
        encode(&withdrawal).unwrap(),
        encode(&start).unwrap(),
        encode(&RolloutRequest {
            command: RolloutCommand::Abort,
        })
        .unwrap(),
        encode(&status).unwrap(),
    ]
    .map(hex::encode);
    assert_eq!(bytes, GOLDEN_SHADOW_AND_ROLLOUT);
}

#[test]
fn every_scoring_rule_has_pinned_bundle_bytes() {
    let stats = |base: f32| ChannelStats {
        mu: vec![base],
        sigma: vec![base + 1.0],
    };
    let rules = [
        ErrorScore::Total,
        ErrorScore::WorstChannel(stats(1.0)),
        ErrorScore::WorstChannelOrRipple {
            l1: stats(1.0),
            ripple: stats(0.5),
        },
        ErrorScore::WorstChannelRippleOrBias {
            l1: stats(1.0),
            ripple: stats(0.5),
            bias: stats(0.25),
        },
        ErrorScore::WorstChannelRippleOrBand {
            l1: stats(1.0),
            ripple: stats(0.5),
            band: stats(0.125),
        },
        ErrorScore::WorstChannelRippleBandOrShape {
            l1: stats(1.0),
            ripple: stats(0.5),
            band: stats(0.125),
            shape: stats(0.0625),
        },
    ];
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
    "534e06010661726d2d3031888e98a8c0e08081012a28b4108080c2e4e0c4a2bf180000c8420000010c000000000000803f0000c0bf0000ea41000000c20000003f00000040000000c00000803e0000003e00002041000020c1";
const GOLDEN_CHUNK_KINEMATICS: &str =
    "534e06010661726d2d3031888e98a8c0e08081012a28b4108080c2e4e0c4a2bf180000c842000102300000c0c00000b0c00000a0c0000090c0000080c0000060c0000040c0000020c0000000c00000c0bf000080bf000000bf000000000000003f0000803f0000c03f0000004000002040000040400000604000008040000090400000a0400000b0400000c0400000d0400000e0400000f0400000004100000841000010410000184100002041000028410000304100003841000040410000484100005041000058410000604100006841000070410000784100008041000084410000884100008c41";
const GOLDEN_CHUNK_JOINTS: &str = "534e06010661726d2d3031888e98a8c0e08081012a28b4108080c2e4e0c4a2bf180000c84202020873686f756c64657205656c626f7701060000c03f000000c00000803e0000003f00000000000080bf";
const GOLDEN_STORED_ACK: &str = "534e06090661726d2d3031888e98a8c0e08081012b";
const GOLDEN_ALARM: &str =
    "534e06020661726d2d3031008094ebdc0380f28ba80900009040000040400c0000003f0000003f0000000000000000000000000000000000000000000000000000000000000000000000000000000003";
const GOLDEN_STATUS: &str =
    "534e06030661726d2d30318080c2e4e0c4a2bf18010103e8070001000000bfd0860302000005302e312e30";
const GOLDEN_ACK: &str = "534e06040661726d2d30310401020874616d7065726564";
const GOLDEN_BUNDLE: (usize, u64) = (1794, 0x427b_7bd8_89f6_c447);
const GOLDEN_RETRAIN: &str = "534e06060661726d2d3031";
const GOLDEN_ROLLBACK: &str = "534e06070661726d2d303103";
/// Kinds 10-13, added within version 6: a shadow report, a withdrawal, a rollout start and
/// abort, a rollout status.
const GOLDEN_SHADOW_AND_ROLLOUT: [&str; 5] = [
    "534e060a0661726d2d303103020a09080102020101040000803f000000400000204000000040010000",
    "534e060b0661726d2d30310303626164",
    "534e060c000265340a65706f636873203d2034010661726d2d303101023264",
    "534e060c04",
    "534e060d0001010265340101030172010661726d2d303100026f6b",
];
const GOLDEN_REPLIES: [&str; 3] = [
    "534e06080661726d2d303100",
    "534e06080661726d2d3031010903",
    "534e06080661726d2d30310203056e6f207633",
];
/// Total (the manifest default), WorstChannel, WorstChannelOrRipple, WorstChannelRippleOrBias,
/// WorstChannelRippleOrBand, WorstChannelRippleBandOrShape.
const GOLDEN_BUNDLE_PER_RULE: [(usize, u64); 6] = [
    (1794, 0x427b_7bd8_89f6_c447),
    (1804, 0x5d6c_9333_61d3_4f09),
    (1814, 0x5ee7_10ba_8684_5f61),
    (1824, 0x96b5_518b_6839_b5dc),
    (1824, 0x0a79_006b_0159_72b2),
    (1834, 0xc1c2_7d0a_ddd2_f424),
];
