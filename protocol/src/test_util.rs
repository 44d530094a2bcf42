//! Helpers for tests across the workspace (feature `test-util`): random message constructors,
//! manifests and weights, and forged bundles for tests that play an attacker. The loopback Zenoh
//! router lives in `sentinel-net`'s `test_util`.

use std::collections::BTreeMap;

use rand::Rng;

use crate::agent_to_trainer::{
    AckVerdict, AgentState, AgentStatus, AlarmEvent, AlarmState, ChannelLayout, ModelAck,
    RejectReason, TorqueChunk,
};
use crate::bundle::{
    expected_tensors, Architecture, Calibration, Manifest, Normalization, TrainingSummary, Weights,
    WindowSpec,
};
use crate::channels::{standard_channel_names, N_CHANNELS};
use crate::ids::RobotId;
use crate::operator_to_trainer::{
    ControlOutcome, ControlRefusal, ControlReply, RetrainRequest, RollbackRequest,
};

/// A robot id from a small pool.
pub fn robot<R: Rng>(rng: &mut R) -> RobotId {
    RobotId::new(format!("arm-{:02}", rng.gen_range(0..100))).expect("valid id")
}

/// A finite f32 that is sometimes an edge case (zero, negative zero, subnormal, huge).
pub fn finite_f32<R: Rng>(rng: &mut R) -> f32 {
    match rng.gen_range(0..20) {
        0 => 0.0,
        1 => -0.0,
        2 => f32::MIN_POSITIVE / 2.0,
        3 => f32::MAX,
        4 => f32::MIN,
        _ => rng.gen_range(-200.0..200.0),
    }
}

/// A random frame value, edge cases included: zeros, a subnormal, the plausible extremes
/// ([`crate::agent_to_trainer::MAX_ABS_VALUE`]).
pub fn frame_value<R: Rng>(rng: &mut R) -> f32 {
    let max = crate::agent_to_trainer::MAX_ABS_VALUE;
    match rng.gen_range(0..20) {
        0 => 0.0,
        1 => -0.0,
        2 => f32::MIN_POSITIVE / 2.0,
        3 => max,
        4 => -max,
        _ => rng.gen_range(-200.0..200.0),
    }
}

/// A random wire counter, edge cases included (0 and [`crate::agent_to_trainer::MAX_COUNTER`]).
pub fn counter<R: Rng>(rng: &mut R) -> u64 {
    let max = crate::agent_to_trainer::MAX_COUNTER;
    match rng.gen_range(0..10) {
        0 => 0,
        1 => max,
        _ => rng.gen_range(0..=max),
    }
}

/// A random valid torque chunk, mostly with the standard layout.
pub fn torque_chunk<R: Rng>(rng: &mut R) -> TorqueChunk {
    let channels = match rng.gen_range(0..10) {
        0..=5 => ChannelLayout::STANDARD,
        6 | 7 => ChannelLayout::Set(crate::InputSet::TorquesKinematics),
        _ => ChannelLayout::Named(
            (0..rng.gen_range(1..6))
                .map(|i| format!("joint_position_{}", i + 1))
                .collect(),
        ),
    };
    let frame_count = rng.gen_range(1..80u32);
    let frames = (0..frame_count as usize * channels.len())
        .map(|_| frame_value(rng))
        .collect();
    let seq = counter(rng);
    TorqueChunk {
        robot: robot(rng),
        stream: rng.gen(),
        seq,
        oldest_unacked_seq: rng.gen_range(0..=seq),
        first_frame: counter(rng),
        timestamp_ns: counter(rng),
        sample_rate_hz: [100.0, 50.0, 25.0, 10.0][rng.gen_range(0..4)],
        channels,
        frame_count,
        frames,
    }
}

/// A random valid alarm event.
pub fn alarm_event<R: Rng>(rng: &mut R) -> AlarmEvent {
    let start: u64 = rng.gen_range(0..crate::agent_to_trainer::MAX_COUNTER / 2);
    AlarmEvent {
        robot: robot(rng),
        state: if rng.gen() {
            AlarmState::Raised
        } else {
            AlarmState::Cleared
        },
        window_start_ns: start,
        window_end_ns: start + rng.gen_range(0..10_000_000_000),
        score: finite_f32(rng),
        threshold: rng.gen_range(0.0..10.0),
        channel_contributions: (0..N_CHANNELS).map(|_| rng.gen_range(0.0..=1.0)).collect(),
        model_version: rng.gen(),
    }
}

/// A random valid agent status.
pub fn agent_status<R: Rng>(rng: &mut R) -> AgentStatus {
    AgentStatus {
        robot: robot(rng),
        timestamp_ns: rng.gen(),
        state: if rng.gen() {
            AgentState::Learning
        } else {
            AgentState::Scoring
        },
        model_version: rng.gen::<bool>().then(|| rng.gen()),
        windows_scored: rng.gen(),
        alarm_active: rng.gen(),
        last_score: rng.gen::<bool>().then(|| finite_f32(rng)),
        frames_published: rng.gen(),
        frames_invalid: rng.gen(),
        frames_buffered: rng.gen(),
        frames_dropped: rng.gen(),
        agent_version: format!("0.{}.{}", rng.gen_range(0..9), rng.gen_range(0..99)),
        needs_format: rng.gen::<bool>().then(|| rng.gen_range(7..=20)),
    }
}

/// A random valid stored-through acknowledgement.
pub fn stored_ack<R: Rng>(rng: &mut R) -> crate::StoredAck {
    crate::StoredAck {
        robot: robot(rng),
        stream: rng.gen(),
        next_seq: counter(rng),
    }
}

/// A random valid model ack.
pub fn model_ack<R: Rng>(rng: &mut R) -> ModelAck {
    const REASONS: [RejectReason; 5] = [
        RejectReason::BadSignature,
        RejectReason::StaleVersion,
        RejectReason::WrongShape,
        RejectReason::Persist,
        RejectReason::NeedsUpgrade,
    ];
    ModelAck {
        robot: robot(rng),
        version: rng.gen(),
        verdict: if rng.gen() {
            AckVerdict::Accepted
        } else {
            AckVerdict::Rejected {
                reason: REASONS[rng.gen_range(0..REASONS.len())],
                detail: "bundle signature does not verify".into(),
            }
        },
    }
}

/// A random valid retrain request.
pub fn retrain_request<R: Rng>(rng: &mut R) -> RetrainRequest {
    RetrainRequest { robot: robot(rng) }
}

/// A random valid rollback request.
pub fn rollback_request<R: Rng>(rng: &mut R) -> RollbackRequest {
    RollbackRequest {
        robot: robot(rng),
        to_version: rng.gen_range(1..u64::MAX),
    }
}

/// A random valid control reply, of every outcome.
pub fn control_reply<R: Rng>(rng: &mut R) -> ControlReply {
    const REFUSALS: [ControlRefusal; 5] = [
        ControlRefusal::AlreadyQueued,
        ControlRefusal::QueueFull,
        ControlRefusal::BadRequest,
        ControlRefusal::UnknownVersion,
        ControlRefusal::Failed,
    ];
    let robot = robot(rng);
    match rng.gen_range(0..3) {
        0 => ControlReply {
            robot,
            outcome: ControlOutcome::Queued,
        },
        1 => ControlReply {
            robot,
            outcome: ControlOutcome::RolledBack {
                version: rng.gen(),
                weights_of: rng.gen(),
            },
        },
        _ => ControlReply::refused(
            robot,
            REFUSALS[rng.gen_range(0..REFUSALS.len())],
            "version 9 is not in the registry",
        ),
    }
}

/// A random valid shadow report.
pub fn shadow_report<R: Rng>(rng: &mut R) -> crate::ShadowReport {
    let windows = rng.gen_range(0..1_000_000u64);
    let production_flagged = rng.gen_range(0..=windows);
    let production_normal = windows - production_flagged;
    let counts = crate::ShadowCounts {
        windows,
        agreed: rng.gen_range(0..=windows),
        production_normal,
        flagged_on_normal: rng.gen_range(0..=production_normal),
        production_flagged,
        flagged_with_production: rng.gen_range(0..=production_flagged),
        would_raise: rng.gen_range(0..=windows),
    };
    let summaries = (0..rng.gen_range(0..12))
        .map(|_| crate::ShadowSummary {
            index: counter(rng),
            production_score: finite_f32(rng),
            production_threshold: finite_f32(rng),
            score: finite_f32(rng),
            threshold: finite_f32(rng),
            would_alarm: rng.gen(),
            agrees: rng.gen(),
        })
        .collect();
    crate::ShadowReport {
        robot: robot(rng),
        candidate_version: counter(rng),
        production_version: counter(rng),
        counts,
        windows: summaries,
        windows_left_out: counter(rng),
    }
}

/// A random valid candidate withdrawal.
pub fn candidate_withdrawal<R: Rng>(rng: &mut R) -> crate::CandidateWithdrawal {
    crate::CandidateWithdrawal {
        robot: robot(rng),
        version: counter(rng),
        reason: "flagged 4.1 % of the windows production calls normal".into(),
    }
}

/// A random valid rollout request, every command included.
pub fn rollout_request<R: Rng>(rng: &mut R) -> crate::RolloutRequest {
    use crate::RolloutCommand as C;
    // Half are plans: the other commands are one byte long, too short for most mutations to
    // spare their header.
    let command = match rng.gen_range(0..8) {
        0 => C::Status,
        1 => C::Pause,
        2 => C::Resume,
        3 => C::Abort,
        _ => C::Start(crate::RolloutPlan {
            description: "scoring rule worst-channel".into(),
            training_toml: "error_score = \"worst-channel\"\nepochs = 4\n".into(),
            canary: (0..rng.gen_range(0..3)).map(|_| robot(rng)).collect(),
            canary_count: rng.gen_range(1..5),
            cohort_percents: if rng.gen() { vec![50, 100] } else { vec![100] },
        }),
    };
    crate::RolloutRequest { command }
}

/// A random valid rollout reply.
pub fn rollout_reply<R: Rng>(rng: &mut R) -> crate::RolloutReply {
    match rng.gen_range(0..3) {
        0 => crate::RolloutReply::Refused("a rollout is already running".into()),
        1 => crate::RolloutReply::Status(None),
        _ => crate::RolloutReply::Status(Some(crate::RolloutView {
            id: rng.gen(),
            description: "epochs 4".into(),
            phase: crate::RolloutPhase::Paused,
            cohort: rng.gen_range(0..3),
            cohorts: 3,
            reason: "arm-04 did not answer".into(),
            robots: (0..rng.gen_range(0..5))
                .map(|i| crate::RolloutRobotView {
                    robot: robot(rng),
                    cohort: i,
                    state: "promoted v4 (was v2)".into(),
                })
                .collect(),
        })),
    }
}

/// A random valid clip request.
pub fn clip_request<R: Rng>(rng: &mut R) -> crate::ClipRequest {
    crate::ClipRequest {
        robot: robot(rng),
        command: match rng.gen() {
            true => crate::ClipCommand::List,
            false => crate::ClipCommand::Get {
                name: format!("{}-v{}.mcap", counter(rng), rng.gen_range(1..100u64)),
            },
        },
    }
}

/// A random valid clip reply.
pub fn clip_reply<R: Rng>(rng: &mut R) -> crate::ClipReply {
    match rng.gen_range(0..3) {
        0 => crate::ClipReply::Refused("arm-02 has no clip 17-v3.mcap".into()),
        1 => crate::ClipReply::List(
            (0..rng.gen_range(0..6))
                .map(|i| crate::ClipEntry {
                    name: format!("{}-v{i}.mcap", counter(rng)),
                    window_end_ns: counter(rng),
                    model_version: i,
                    bytes: rng.gen_range(0..1u64 << 24),
                })
                .collect(),
        ),
        _ => crate::ClipReply::Clip {
            name: "1766000000000000000-v2.mcap".into(),
            bytes: (0..rng.gen_range(0..2000)).map(|_| rng.gen()).collect(),
        },
    }
}

/// A manifest for `robot` of fleet `demo` (the default fleet) with the published
/// architecture over the standard channels (no context; [`with_inputs`] gives it others).
pub fn manifest(robot: RobotId, version: u64, window_len: u32) -> Manifest {
    Manifest {
        robot,
        version,
        fleet: crate::FleetId::new("demo").expect("a valid fleet id"),
        created_at_ns: 1_765_000_000_000_000_000,
        architecture: Architecture::sparse_maf_aae(N_CHANNELS),
        window: WindowSpec {
            length: window_len,
            stride: (window_len / 3).max(1),
            rate_hz: 100.0,
        },
        channels: standard_channel_names(),
        context_channels: Vec::new(),
        joints: Vec::new(),
        normalization: Normalization {
            mean: vec![0.5; N_CHANNELS],
            std: vec![2.0; N_CHANNELS],
        },
        calibration: Calibration {
            mu: 120.0,
            sigma: 15.0,
            threshold: 3.0,
            threshold_rule: "0.1 % false alarms on calibration windows".into(),
            windows: 400,
            error_score: Default::default(),
            smoothing_windows: 1,
        },
        training: TrainingSummary {
            samples: 300,
            windows: 5400,
            data_start_ns: 1_764_000_000_000_000_000,
            data_end_ns: 1_764_900_000_000_000_000,
            epochs: 15,
            duration_s: 120.0,
            backend: "flex".into(),
        },
        metrics: BTreeMap::from([("calibration_false_alarm_rate".to_owned(), 0.001)]),
        min_format: crate::codec::OLDEST_FORMAT,
    }
}

/// `manifest` reading `inputs`, its normalization and per-channel statistics resized to match.
pub fn with_inputs(mut manifest: Manifest, inputs: &crate::InputChannels) -> Manifest {
    let (n, width) = (inputs.n_reconstructed(), inputs.width());
    manifest.channels = inputs.reconstructed.clone();
    manifest.context_channels = inputs.context.clone();
    manifest.normalization = Normalization {
        mean: vec![0.5; width],
        std: vec![2.0; width],
    };
    manifest.calibration.error_score = match manifest.calibration.error_score {
        crate::ErrorScore::Total => crate::ErrorScore::Total,
        _ => crate::ErrorScore::WorstChannel(crate::ChannelStats {
            mu: vec![1.0; n],
            sigma: vec![0.5; n],
        }),
    };
    manifest
}

/// Random generator weights for a manifest's architecture, PyTorch-style uniform
/// `±1/sqrt(hidden)`, with the MADE masks applied (zeros where a mask forbids).
pub fn random_weights<R: Rng>(manifest: &Manifest, rng: &mut R) -> Weights {
    let bound = 1.0 / (manifest.architecture.hidden_size as f32).sqrt();
    let mut weights = Weights::new();
    for spec in expected_tensors(
        &manifest.architecture,
        manifest.channels.len(),
        manifest.context_channels.len(),
        manifest.window.length as usize,
    ) {
        let cols = *spec
            .shape
            .last()
            .expect("tensors have at least one dimension");
        let data = (0..spec.shape.iter().product::<usize>())
            .map(|k| match spec.mask {
                Some(mask) if !mask.allows(k / cols, k % cols) => 0.0,
                _ => rng.gen_range(-bound..bound),
            })
            .collect();
        weights
            .insert(spec.name, spec.shape, data)
            .expect("generated data matches its shape");
    }
    weights
}

/// A bundle as an attacker forges it: `manifest` (any bytes), no weights, `signer`'s key
/// (public, so anyone can name it) and a signature of zeros. Encoded for the wire.
pub fn forged_bundle(manifest: Vec<u8>, signer: &crate::PublicKey) -> Vec<u8> {
    crate::ModelBundle::from_raw_parts(manifest, Vec::new(), signer.to_bytes(), [0; 64]).to_bytes()
}

/// A hostile manifest of about `bytes` bytes: valid fields up to the channel names, then a
/// list length claiming nearly `bytes` names and one zero byte for each, which a full decode
/// reads as that many empty strings (about 24 bytes of memory each: 1.5 GiB for 64 MiB). A
/// verifier that checks the signature first never decodes it.
pub fn empty_names_manifest(robot: &RobotId, version: u64, bytes: usize) -> Vec<u8> {
    let fleet = crate::FleetId::new("demo").expect("a valid fleet id");
    let window = WindowSpec {
        length: 30,
        stride: 10,
        rate_hz: 100.0,
    };
    let architecture = Architecture::sparse_maf_aae(N_CHANNELS);
    // The fields before `channels`, in the manifest's order (postcard writes a struct as
    // its fields in sequence).
    let mut manifest = postcard::to_stdvec(&(robot, version, fleet, 0u64, architecture, window))
        .expect("postcard serializes a tuple");
    let names = bytes.saturating_sub(manifest.len() + 10);
    let mut length = [0u8; 10];
    let used = postcard::to_slice(&(names as u64), &mut length)
        .expect("a u64 varint fits in 10 bytes")
        .len();
    manifest.extend_from_slice(&length[..used]);
    manifest.resize(manifest.len() + names, 0);
    manifest
}
