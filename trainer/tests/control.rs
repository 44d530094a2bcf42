//! Operators' requests as the trainer's queryables see them: a key and a payload. Everything
//! that is not a well-formed request for the key's own robot is refused with a typed reply and
//! a metric reason; a good request decodes.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use sentinel_protocol::keys::{robot_key, Topic};
use sentinel_protocol::{
    encode, ControlOutcome, ControlRefusal, FleetId, RetrainRequest, RobotId, RollbackRequest,
};
use sentinel_trainer::control::{decode_request, retrain_reply, Refused};

fn robot(name: &str) -> RobotId {
    RobotId::new(name).unwrap()
}

fn key(name: &str, topic: Topic) -> String {
    robot_key(&FleetId::new("demo").unwrap(), &robot(name), topic)
}

fn refusal(refused: &Refused) -> ControlRefusal {
    match refused.reply.outcome {
        ControlOutcome::Refused { reason, .. } => reason,
        ref other => panic!("not a refusal: {other:?}"),
    }
}

#[test]
fn a_good_request_for_the_keys_robot_decodes() {
    let request = RollbackRequest {
        robot: robot("arm-02"),
        to_version: 3,
    };
    let payload = encode(&request).unwrap();
    let got: RollbackRequest =
        decode_request(&key("arm-02", Topic::ModelRollback), &payload).unwrap();
    assert_eq!(got, request);
}

#[test]
fn free_text_empty_and_wrong_kind_payloads_are_bad_requests() {
    let key = key("arm-02", Topic::ModelRetrain);
    let rollback = encode(&RollbackRequest {
        robot: robot("arm-02"),
        to_version: 1,
    })
    .unwrap();
    for (payload, reason) in [
        (&b"retrain arm-02 please"[..], "magic"),
        (&b""[..], "truncated"),
        (&rollback[..], "kind"),
    ] {
        let refused = decode_request::<RetrainRequest>(&key, payload).unwrap_err();
        assert_eq!(refusal(&refused), ControlRefusal::BadRequest);
        assert_eq!(refused.reason, reason);
        assert_eq!(
            refused.reply.robot,
            robot("arm-02"),
            "the reply names the key's robot"
        );
    }
}

#[test]
fn a_request_naming_another_robot_is_refused() {
    let payload = encode(&RetrainRequest {
        robot: robot("arm-07"),
    })
    .unwrap();
    let refused = decode_request::<RetrainRequest>(&key("arm-02", Topic::ModelRetrain), &payload)
        .unwrap_err();
    assert_eq!(refusal(&refused), ControlRefusal::BadRequest);
    assert_eq!(refused.reason, "wrong_key");
    assert!(
        refused.reply.to_string().contains("names robot arm-07"),
        "{}",
        refused.reply
    );
}

#[test]
fn a_rollback_to_version_0_and_a_foreign_key_are_refused() {
    // An encoder refuses version 0 itself, so build the bytes of a valid request and patch
    // the varint of its version (the last byte) to 0.
    let mut payload = encode(&RollbackRequest {
        robot: robot("arm-02"),
        to_version: 1,
    })
    .unwrap();
    assert!(encode(&RollbackRequest {
        robot: robot("arm-02"),
        to_version: 0,
    })
    .is_err());
    *payload.last_mut().unwrap() = 0;
    let refused = decode_request::<RollbackRequest>(&key("arm-02", Topic::ModelRollback), &payload)
        .unwrap_err();
    assert_eq!(refused.reason, "out_of_range");
    let good = encode(&RetrainRequest {
        robot: robot("arm-02"),
    })
    .unwrap();
    let refused = decode_request::<RetrainRequest>("other/app/key", &good).unwrap_err();
    assert_eq!(
        (refusal(&refused), refused.reason),
        (ControlRefusal::BadRequest, "foreign_key")
    );
}

#[test]
fn retrain_replies_say_queued_or_why_not() {
    assert_eq!(
        retrain_reply(robot("arm-01"), Ok(())).outcome,
        ControlOutcome::Queued
    );
    let full = retrain_reply(robot("arm-01"), Err(ControlRefusal::QueueFull));
    assert!(full.to_string().contains("refused (queue_full)"), "{full}");
}
