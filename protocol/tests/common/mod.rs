//! One message of every kind, built alike by the golden-vector tests of the current format
//! (`wire_format.rs`) and of the frozen older ones (`wire_compat.rs`).

#![allow(clippy::unwrap_used, dead_code, missing_docs)] // test fixtures; each test uses some

use std::collections::BTreeMap;

use sentinel_protocol::{
    AckVerdict, AgentState, AgentStatus, AlarmEvent, AlarmState, Architecture, Calibration,
    CandidateWithdrawal, ChannelLayout, ChannelStats, ControlOutcome, ControlRefusal, ControlReply,
    ErrorScore, InputSet, Manifest, ModelAck, ModelBundle, Normalization, RejectReason,
    RetrainRequest, RobotId, RollbackRequest, RolloutCommand, RolloutPhase, RolloutPlan,
    RolloutReply, RolloutRequest, RolloutRobotView, RolloutView, ShadowCounts, ShadowReport,
    ShadowSummary, StoredAck, TorqueChunk, TrainerKey, TrainingSummary, TrustedKeys,
    UnsignedBundle, Weights, WindowSpec,
};

pub fn robot() -> RobotId {
    RobotId::new("arm-01").unwrap()
}

pub fn chunk() -> TorqueChunk {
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
pub fn chunk_with_kinematics() -> TorqueChunk {
    TorqueChunk {
        channels: ChannelLayout::Set(InputSet::TorquesKinematics),
        frame_count: 2,
        frames: (0..48).map(|k| k as f32 * 0.5 - 6.0).collect(),
        ..chunk()
    }
}

/// A ROS 2 robot's chunk: 2 joints named in axis order, efforts then positions, velocities.
pub fn chunk_with_joints() -> TorqueChunk {
    TorqueChunk {
        channels: ChannelLayout::Joints(vec!["shoulder".into(), "elbow".into()]),
        frame_count: 1,
        frames: vec![1.5, -2.0, 0.25, 0.5, 0.0, -1.0],
        ..chunk()
    }
}

pub fn alarm() -> AlarmEvent {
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

pub fn status() -> AgentStatus {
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
        needs_format: None,
    }
}

pub fn ack() -> ModelAck {
    ModelAck {
        robot: robot(),
        version: 4,
        verdict: AckVerdict::Rejected {
            reason: RejectReason::BadSignature,
            detail: "tampered".into(),
        },
    }
}

pub fn retrain() -> RetrainRequest {
    RetrainRequest { robot: robot() }
}

pub fn rollback() -> RollbackRequest {
    RollbackRequest {
        robot: robot(),
        to_version: 3,
    }
}

pub fn replies() -> [ControlReply; 3] {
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
pub fn bundle_bytes_with(error_score: ErrorScore) -> Vec<u8> {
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

pub fn bundle_bytes() -> Vec<u8> {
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
        min_format: sentinel_protocol::OLDEST_FORMAT,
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

/// A shadow report with one window summary.
pub fn shadow_report() -> ShadowReport {
    ShadowReport {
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
    }
}

pub fn withdrawal() -> CandidateWithdrawal {
    CandidateWithdrawal {
        robot: robot(),
        version: 3,
        reason: "bad".into(),
    }
}

pub fn rollout_start() -> RolloutRequest {
    RolloutRequest {
        command: RolloutCommand::Start(RolloutPlan {
            description: "e4".into(),
            training_toml: "epochs = 4".into(),
            canary: vec![robot()],
            canary_count: 1,
            cohort_percents: vec![50, 100],
        }),
    }
}

pub fn rollout_abort() -> RolloutRequest {
    RolloutRequest {
        command: RolloutCommand::Abort,
    }
}

pub fn rollout_status() -> RolloutReply {
    RolloutReply::Status(Some(RolloutView {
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
    }))
}

pub fn stored_ack() -> StoredAck {
    StoredAck {
        robot: robot(),
        stream: 0x0102_0304_0506_0708,
        next_seq: 43,
    }
}

/// Total (the manifest default), WorstChannel, WorstChannelOrRipple, WorstChannelRippleOrBias,
/// WorstChannelRippleOrBand, WorstChannelRippleBandOrShape.
pub fn scoring_rules() -> [ErrorScore; 6] {
    let stats = |base: f32| ChannelStats {
        mu: vec![base],
        sigma: vec![base + 1.0],
    };
    [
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
    ]
}

/// FNV-1a, to pin a bundle (about 2 kB) without pasting all of it.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ *b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}
