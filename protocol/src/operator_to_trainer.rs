//! Requests an operator's tool (`sentinel-trainer retrain|rollback`) sends to the trainer, and
//! the trainer's typed reply. They travel as Zenoh query payloads on the robot's
//! [`Topic::ModelRetrain`](crate::keys::Topic::ModelRetrain) and
//! [`Topic::ModelRollback`](crate::keys::Topic::ModelRollback) keys, through the same strict,
//! versioned codec as every other message, so a malformed request is a typed refusal and not a
//! guess at free text.

use serde::{Deserialize, Serialize};

use crate::agent_to_trainer::MAX_TEXT_LEN;
use crate::codec::{check_text, InvalidMessage, Message, MessageKind};
use crate::ids::RobotId;

/// Queue a retraining of `robot` now.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RetrainRequest {
    /// The robot; must be the robot of the key it is sent on.
    pub robot: RobotId,
}

impl Message for RetrainRequest {
    const KIND: MessageKind = MessageKind::RetrainRequest;

    fn validate(&self) -> Result<(), InvalidMessage> {
        Ok(())
    }
}

/// Republish the weights and calibration of `to_version` as a new version of `robot` (versions
/// stay monotonic, so agents accept a rollback like any update).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RollbackRequest {
    /// The robot; must be the robot of the key it is sent on.
    pub robot: RobotId,
    /// The version whose weights to republish (>= 1).
    pub to_version: u64,
}

impl Message for RollbackRequest {
    const KIND: MessageKind = MessageKind::RollbackRequest;

    fn validate(&self) -> Result<(), InvalidMessage> {
        if self.to_version == 0 {
            return Err(InvalidMessage::OutOfRange {
                field: "to_version",
                detail: "0, versions start at 1".into(),
            });
        }
        Ok(())
    }
}

/// Why a request did not do what it asked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum ControlRefusal {
    /// A training of this robot is already queued or running.
    AlreadyQueued,
    /// The training queue is full.
    QueueFull,
    /// The request did not decode, or names another robot than its key.
    BadRequest,
    /// The version to roll back to is not in the registry.
    UnknownVersion,
    /// The rollback failed (re-signing, storing or publishing).
    Failed,
}

impl ControlRefusal {
    /// A fixed lowercase word for logs and metric labels.
    pub const fn as_str(self) -> &'static str {
        match self {
            ControlRefusal::AlreadyQueued => "already_queued",
            ControlRefusal::QueueFull => "queue_full",
            ControlRefusal::BadRequest => "bad_request",
            ControlRefusal::UnknownVersion => "unknown_version",
            ControlRefusal::Failed => "failed",
        }
    }
}

/// What the trainer did with a request.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum ControlOutcome {
    /// A retraining is queued.
    Queued,
    /// `version` was published with the weights of `weights_of`.
    RolledBack {
        /// The new version number.
        version: u64,
        /// The version whose weights it carries.
        weights_of: u64,
    },
    /// Nothing was done.
    Refused {
        /// Why, as a code.
        reason: ControlRefusal,
        /// Why, for a person, at most [`MAX_TEXT_LEN`] bytes.
        detail: String,
    },
}

/// The trainer's answer to a [`RetrainRequest`] or a [`RollbackRequest`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ControlReply {
    /// The robot the request was about (from its key).
    pub robot: RobotId,
    /// What happened.
    pub outcome: ControlOutcome,
}

impl ControlReply {
    /// A refusal, its detail cut to [`MAX_TEXT_LEN`] bytes on a character boundary.
    pub fn refused(robot: RobotId, reason: ControlRefusal, detail: impl Into<String>) -> Self {
        let mut detail = detail.into();
        if detail.len() > MAX_TEXT_LEN {
            let mut end = MAX_TEXT_LEN;
            while !detail.is_char_boundary(end) {
                end -= 1;
            }
            detail.truncate(end);
        }
        ControlReply {
            robot,
            outcome: ControlOutcome::Refused { reason, detail },
        }
    }
}

impl std::fmt::Display for ControlReply {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.outcome {
            ControlOutcome::Queued => write!(f, "queued a retraining of {}", self.robot),
            ControlOutcome::RolledBack {
                version,
                weights_of,
            } => write!(
                f,
                "published version {version} of {} with the weights of version {weights_of}",
                self.robot
            ),
            ControlOutcome::Refused { reason, detail } => {
                write!(f, "{}: refused ({}): {detail}", self.robot, reason.as_str())
            }
        }
    }
}

impl Message for ControlReply {
    const KIND: MessageKind = MessageKind::ControlReply;

    fn validate(&self) -> Result<(), InvalidMessage> {
        match &self.outcome {
            ControlOutcome::Refused { detail, .. } => check_text("detail", detail, MAX_TEXT_LEN),
            _ => Ok(()),
        }
    }
}
