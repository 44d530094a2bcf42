//! Rolling upgrades: the exact bytes a format-6 peer sends and reads, frozen in
//! `tests/golden/v6/` (written by the format-6 codec and checked against its golden vectors
//! when they were frozen; never regenerate them).
//!
//! Both directions, without building an older binary: this build decodes every kind a format-6
//! agent, trainer or operator sends into the message it meant, and, answering such a peer
//! (`encode_as(.., 6)`), writes exactly the bytes a format-6 build wrote, so it reads them.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

mod common;

use std::fmt::Debug;

use common::*;
use sentinel_protocol::codec::{EncodeError, MessageKind};
use sentinel_protocol::{
    decode, encode, encode_as, format_of, reply_format, AckVerdict, Message, ModelAck, ModelBundle,
    RejectReason, TrainerKey, TrustedKeys, FORMAT_VERSION, OLDEST_FORMAT,
};

fn v6_file(name: &str) -> Vec<u8> {
    let path = format!("{}/tests/golden/v6/{name}.bin", env!("CARGO_MANIFEST_DIR"));
    std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// A format-6 peer's `name` reads as `expected`, and answering one in format 6 gives its bytes.
fn both_ways<M: Message + PartialEq + Debug>(name: &str, expected: M) {
    let bytes = v6_file(name);
    assert_eq!(format_of(&bytes), Some(6), "{name}");
    assert_eq!(
        decode::<M>(&bytes).unwrap(),
        expected,
        "{name}: decoding v6"
    );
    assert_eq!(
        encode_as(&expected, 6).unwrap(),
        bytes,
        "{name}: encoding for v6"
    );
}

#[test]
fn every_message_kind_of_format_6_is_read_and_written() {
    both_ways("torque_chunk", chunk());
    both_ways("torque_chunk_kinematics", chunk_with_kinematics());
    both_ways("torque_chunk_joints", chunk_with_joints());
    both_ways("stored_ack", stored_ack());
    both_ways("alarm_event", alarm());
    both_ways("agent_status", status());
    both_ways("model_ack", ack());
    both_ways("retrain_request", retrain());
    both_ways("rollback_request", rollback());
    let [queued, rolled_back, refused] = replies();
    both_ways("control_reply_queued", queued);
    both_ways("control_reply_rolled_back", rolled_back);
    both_ways("control_reply_refused", refused);
    both_ways("shadow_report", shadow_report());
    both_ways("candidate_withdrawal", withdrawal());
    both_ways("rollout_start", rollout_start());
    both_ways("rollout_abort", rollout_abort());
    both_ways("rollout_status", rollout_status());
}

#[test]
fn format_6_bundles_of_every_scoring_rule_verify_and_are_sent_back_unchanged() {
    let names = [
        "total",
        "worst_channel",
        "worst_channel_or_ripple",
        "worst_channel_ripple_or_bias",
        "worst_channel_ripple_or_band",
        "worst_channel_ripple_band_or_shape",
    ];
    let trusted = TrustedKeys::new([TrainerKey::from_seed([3; 32]).public_key()]);
    for (name, rule) in names.into_iter().zip(scoring_rules()) {
        let bytes = v6_file(&format!("model_bundle_{name}"));
        let bundle = ModelBundle::from_bytes(&bytes).unwrap();
        let verified = bundle.verify(&trusted, &Default::default()).unwrap();
        assert_eq!(verified.manifest.calibration.error_score, rule, "{name}");
        assert_eq!(verified.manifest.min_format, OLDEST_FORMAT, "{name}");
        assert_eq!(bundle.min_format().unwrap(), OLDEST_FORMAT);
        // This build's bundle of the same model is the same signed content: a trainer sends
        // a format-6 agent exactly what a format-6 trainer would have.
        let ours = ModelBundle::from_bytes(&bundle_bytes_with(rule)).unwrap();
        assert_eq!(ours, bundle, "{name}");
        assert_eq!(encode_as(&ours, 6).unwrap(), bytes, "{name}");
    }
}

#[test]
fn a_reply_goes_out_in_the_format_its_request_came_in() {
    let from_v6 = v6_file("torque_chunk");
    let answer = encode_as(&stored_ack(), reply_format(format_of(&from_v6).unwrap())).unwrap();
    assert_eq!(answer, v6_file("stored_ack"));
    let from_v7 = encode(&chunk()).unwrap();
    assert_eq!(reply_format(format_of(&from_v7).unwrap()), FORMAT_VERSION);
    // A newer peer is answered in ours, the newest this build can write.
    assert_eq!(reply_format(FORMAT_VERSION + 3), FORMAT_VERSION);
}

#[test]
fn what_format_6_cannot_say_is_refused_for_it_not_garbled() {
    let needs_upgrade = ModelAck {
        verdict: AckVerdict::Rejected {
            reason: RejectReason::NeedsUpgrade,
            detail: "model v9 needs format 8".into(),
        },
        ..ack()
    };
    assert_eq!(
        encode_as(&needs_upgrade, 6),
        Err(EncodeError::NeedsFormat {
            kind: MessageKind::ModelAck,
            needs: 7,
            target: 6
        })
    );
    assert!(encode_as(&needs_upgrade, 7).is_ok());
    // A status's format-7 field is left out for a format-6 trainer, which has no place for it.
    let flagged = sentinel_protocol::AgentStatus {
        needs_format: Some(8),
        ..status()
    };
    assert_eq!(encode_as(&flagged, 6).unwrap(), v6_file("agent_status"));
    let read: sentinel_protocol::AgentStatus = decode(&encode(&flagged).unwrap()).unwrap();
    assert_eq!(read.needs_format, Some(8));
    assert!(matches!(
        encode_as(&chunk(), OLDEST_FORMAT - 1),
        Err(EncodeError::UnsupportedVersion { .. })
    ));
    assert!(matches!(
        encode_as(&chunk(), FORMAT_VERSION + 1),
        Err(EncodeError::UnsupportedVersion { .. })
    ));
}
