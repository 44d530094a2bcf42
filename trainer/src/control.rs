//! Operators' control requests (`sentinel-trainer retrain|rollback`), without the network:
//! what a query's key and payload must be for the trainer to act, and the typed replies.
//! The service's queryables call these and only add the Zenoh round trip.

use sentinel_protocol::keys::parse_key;
use sentinel_protocol::{
    decode, ClipRequest, ControlOutcome, ControlRefusal, ControlReply, Message, RetrainRequest,
    RobotId, RollbackRequest,
};

/// A request that names the robot it is about.
pub trait ControlRequest: Message {
    /// The robot the request names.
    fn robot(&self) -> &RobotId;
}

impl ControlRequest for RetrainRequest {
    fn robot(&self) -> &RobotId {
        &self.robot
    }
}

impl ControlRequest for RollbackRequest {
    fn robot(&self) -> &RobotId {
        &self.robot
    }
}

impl ControlRequest for ClipRequest {
    fn robot(&self) -> &RobotId {
        &self.robot
    }
}

/// A request the trainer will not act on: the reply to send and the `reason` to count in
/// `sentinel_trainer_chunks_refused_total`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Refused {
    /// The typed refusal for the requester.
    pub reply: ControlReply,
    /// The metric label: a decode error's reason, `wrong_key` or `foreign_key`.
    pub reason: &'static str,
}

/// Decodes the request in `payload`, sent on `key`; it must decode strictly and name the
/// robot of its key.
pub fn decode_request<M: ControlRequest>(key: &str, payload: &[u8]) -> Result<M, Refused> {
    let robot = parse_key(key).map(|p| p.robot).map_err(|e| Refused {
        reply: ControlReply::refused(
            RobotId::new("unknown").expect("a valid literal id"),
            ControlRefusal::BadRequest,
            e.to_string(),
        ),
        reason: "foreign_key",
    })?;
    let request: M = decode(payload).map_err(|e| Refused {
        reply: ControlReply::refused(robot.clone(), ControlRefusal::BadRequest, e.to_string()),
        reason: e.reason(),
    })?;
    if request.robot() != &robot {
        return Err(Refused {
            reply: ControlReply::refused(
                robot,
                ControlRefusal::BadRequest,
                format!("the request names robot {}", request.robot()),
            ),
            reason: "wrong_key",
        });
    }
    Ok(request)
}

/// The reply to a retrain request that was queued, or refused for `refusal`.
pub fn retrain_reply(robot: RobotId, queued: Result<(), ControlRefusal>) -> ControlReply {
    match queued {
        Ok(()) => ControlReply {
            robot,
            outcome: ControlOutcome::Queued,
        },
        Err(refusal) => ControlReply::refused(
            robot,
            refusal,
            match refusal {
                ControlRefusal::QueueFull => "the training queue is full",
                _ => "a training of this robot is already queued or running",
            },
        ),
    }
}
