//! Requests an operator's tool (`sentinel-trainer retrain|rollback|rollout|clips`) sends to the
//! trainer, and the trainer's typed reply. They travel as Zenoh query payloads on the robot's
//! [`Topic::ModelRetrain`](crate::keys::Topic::ModelRetrain) and
//! [`Topic::ModelRollback`](crate::keys::Topic::ModelRollback) keys, through the same strict,
//! versioned codec as every other message, so a malformed request is a typed refusal and not a
//! guess at free text.

use serde::{Deserialize, Serialize};

use crate::agent_to_trainer::MAX_TEXT_LEN;
use crate::codec::{check_text, DecodeLimits, InvalidMessage, Message, MessageKind};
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

crate::vocabulary! {
    /// Why a request did not do what it asked.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
    pub enum ControlRefusal("control refusal") {
        /// A training of this robot is already queued or running.
        AlreadyQueued => "already_queued",
        /// The training queue is full.
        QueueFull => "queue_full",
        /// The request did not decode, or names another robot than its key.
        BadRequest => "bad_request",
        /// The version to roll back to is not in the registry.
        UnknownVersion => "unknown_version",
        /// The rollback failed (re-signing, storing or publishing).
        Failed => "failed",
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
        let detail = crate::agent_to_trainer::clip_text(detail.into());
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
                write!(f, "{}: refused ({}): {detail}", self.robot, reason.name())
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

/// Longest `[training]` table a rollout carries, bytes.
pub const MAX_TRAINING_TOML: usize = 16 * 1024;
/// Most cohorts after the canary.
pub const MAX_COHORTS: usize = 10;
/// Most robots a rollout status lists.
pub const MAX_ROLLOUT_ROBOTS: usize = 4096;

/// A fleet-wide change to roll out cohort by cohort.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RolloutPlan {
    /// What the change is, for people (at most [`MAX_TEXT_LEN`] bytes).
    pub description: String,
    /// The `[training]` keys (TOML) the rollout changes, on top of the trainer's own settings:
    /// a new model configuration or scoring rule. The trainer checks them before anything
    /// starts.
    pub training_toml: String,
    /// The canary robots, by name; empty: the first `canary_count` robots by name.
    pub canary: Vec<RobotId>,
    /// How many robots the canary cohort has when `canary` is empty (at least 1).
    pub canary_count: u32,
    /// After the canary, the share of the fleet each cohort brings the rollout to, in percent:
    /// increasing, the last 100 (e.g. `[50, 100]`).
    pub cohort_percents: Vec<u8>,
}

/// What an operator asks of the rollout.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum RolloutCommand {
    /// Start a rollout (refused while one is running or paused).
    Start(RolloutPlan),
    /// Say where the rollout stands.
    Status,
    /// Stop starting robots and cohorts; nothing is rolled back.
    Pause,
    /// Go on with a paused rollout: its current cohort starts over.
    Resume,
    /// Stop for good and roll back every robot the rollout changed.
    Abort,
}

/// A rollout request, the payload of a query on [`crate::keys::rollout_key`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RolloutRequest {
    /// What to do.
    pub command: RolloutCommand,
}

impl Message for RolloutRequest {
    const KIND: MessageKind = MessageKind::RolloutRequest;

    fn validate(&self) -> Result<(), InvalidMessage> {
        let RolloutCommand::Start(plan) = &self.command else {
            return Ok(());
        };
        check_text("description", &plan.description, MAX_TEXT_LEN)?;
        check_text("training_toml", &plan.training_toml, MAX_TRAINING_TOML)?;
        let out_of_range =
            |field, detail: String| Err(InvalidMessage::OutOfRange { field, detail });
        if plan.canary.len() > MAX_ROLLOUT_ROBOTS {
            return out_of_range("canary", format!("{} robots", plan.canary.len()));
        }
        if plan.canary.is_empty() && plan.canary_count == 0 {
            return out_of_range("canary_count", "0: a rollout starts with a canary".into());
        }
        let p = &plan.cohort_percents;
        if p.len() > MAX_COHORTS
            || p.windows(2).any(|w| w[0] >= w[1])
            || p.first().is_some_and(|&first| first == 0)
            || p.last().is_some_and(|&last| last != 100)
        {
            return out_of_range(
                "cohort_percents",
                format!(
                    "{p:?}: at most {MAX_COHORTS} increasing shares from 1 to 100, the last 100"
                ),
            );
        }
        Ok(())
    }
}

crate::vocabulary! {
    /// Where a rollout is.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
    pub enum RolloutPhase("rollout phase") {
        /// Working on its current cohort.
        Running => "running",
        /// Stopped by an error condition or an operator, waiting for `resume` or `abort`.
        Paused => "paused",
        /// Every cohort met its success condition.
        Completed => "completed",
        /// Aborted and rolled back.
        Aborted => "aborted",
    }
}

/// One robot of a rollout, for people.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RolloutRobotView {
    /// The robot.
    pub robot: RobotId,
    /// Its cohort (0: the canary).
    pub cohort: u32,
    /// What happened to it, e.g. `promoted v7 (was v3)` (at most [`MAX_TEXT_LEN`] bytes).
    pub state: String,
}

/// A rollout's state, for people.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RolloutView {
    /// The rollout's number (the trainer's first is 1).
    pub id: u64,
    /// The plan's description.
    pub description: String,
    /// Where it is.
    pub phase: RolloutPhase,
    /// The cohort it works on (or stopped at).
    pub cohort: u32,
    /// Its cohorts, the canary included.
    pub cohorts: u32,
    /// Why it paused or was aborted (empty otherwise).
    pub reason: String,
    /// Every robot of the rollout.
    pub robots: Vec<RolloutRobotView>,
}

/// The trainer's answer to a [`RolloutRequest`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum RolloutReply {
    /// Done; the rollout now (none: the trainer has never run one).
    Status(Option<RolloutView>),
    /// Nothing was done, and why (at most [`MAX_TEXT_LEN`] bytes).
    Refused(String),
}

impl Message for RolloutReply {
    const KIND: MessageKind = MessageKind::RolloutReply;

    fn validate(&self) -> Result<(), InvalidMessage> {
        match self {
            RolloutReply::Refused(detail) => check_text("detail", detail, MAX_TEXT_LEN),
            RolloutReply::Status(None) => Ok(()),
            RolloutReply::Status(Some(view)) => {
                check_text("description", &view.description, MAX_TEXT_LEN)?;
                check_text("reason", &view.reason, MAX_TEXT_LEN)?;
                if view.robots.len() > MAX_ROLLOUT_ROBOTS {
                    return Err(InvalidMessage::OutOfRange {
                        field: "robots",
                        detail: format!(
                            "{} robots, at most {MAX_ROLLOUT_ROBOTS}",
                            view.robots.len()
                        ),
                    });
                }
                view.robots
                    .iter()
                    .try_for_each(|r| check_text("robots.state", &r.state, MAX_TEXT_LEN))
            }
        }
    }
}

impl std::fmt::Display for RolloutView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "rollout {} ({}): {}, cohort {} of {}",
            self.id,
            self.description,
            self.phase.name(),
            self.cohort + 1,
            self.cohorts
        )?;
        if !self.reason.is_empty() {
            write!(f, ": {}", self.reason)?;
        }
        for r in &self.robots {
            let cohort = match r.cohort {
                0 => "canary".to_owned(),
                n => format!("cohort {}", n + 1),
            };
            write!(f, "\n  {:<16} {cohort:<9} {}", r.robot.as_str(), r.state)?;
        }
        Ok(())
    }
}

/// Most clips one [`ClipReply::List`] names (a robot keeps far fewer: `[clips] max_per_robot`).
pub const MAX_LISTED_CLIPS: usize = 10_000;
/// Longest clip name (`<window_end_ns>-v<version>.mcap`: at most 20 + 2 + 20 + 5 bytes).
pub const MAX_CLIP_NAME_LEN: usize = 64;

/// What an operator asks of a robot's alarm clips, on the robot's
/// [`Topic::Clips`](crate::keys::Topic::Clips) key (only operators' certificates may query it).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ClipRequest {
    /// The robot; must be the robot of the key it is sent on.
    pub robot: RobotId,
    /// List them, or fetch one.
    pub command: ClipCommand,
}

/// A [`ClipRequest`]'s command.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum ClipCommand {
    /// Every clip the trainer keeps of the robot, oldest first.
    List,
    /// One clip's MCAP bytes, by the name a listing gave.
    Get {
        /// `<window_end_ns>-v<version>.mcap`.
        name: String,
    },
}

/// One clip a trainer keeps.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ClipEntry {
    /// Its name, what [`ClipCommand::Get`] asks for.
    pub name: String,
    /// Robot clock of the alarm window's last frame, ns since the Unix epoch.
    pub window_end_ns: u64,
    /// The model version that raised the alarm.
    pub model_version: u64,
    /// Its size, bytes.
    pub bytes: u64,
}

/// The trainer's answer to a [`ClipRequest`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum ClipReply {
    /// The robot's clips, oldest first.
    List(Vec<ClipEntry>),
    /// One clip.
    Clip {
        /// Its name.
        name: String,
        /// The MCAP file.
        bytes: Vec<u8>,
    },
    /// Nothing to give, and why (at most [`MAX_TEXT_LEN`] bytes).
    Refused(String),
}

impl Message for ClipRequest {
    const KIND: MessageKind = MessageKind::ClipRequest;

    fn validate(&self) -> Result<(), InvalidMessage> {
        match &self.command {
            ClipCommand::List => Ok(()),
            ClipCommand::Get { name } => check_text("name", name, MAX_CLIP_NAME_LEN),
        }
    }
}

impl Message for ClipReply {
    const KIND: MessageKind = MessageKind::ClipReply;
    /// A clip is a file of up to a few MiB: the bundle limit, not a streaming message's.
    const LIMITS: DecodeLimits = DecodeLimits::BUNDLE;

    fn validate(&self) -> Result<(), InvalidMessage> {
        match self {
            ClipReply::Refused(detail) => check_text("detail", detail, MAX_TEXT_LEN),
            ClipReply::Clip { name, .. } => check_text("name", name, MAX_CLIP_NAME_LEN),
            ClipReply::List(entries) => {
                if entries.len() > MAX_LISTED_CLIPS {
                    return Err(InvalidMessage::OutOfRange {
                        field: "clips",
                        detail: format!("{} clips, at most {MAX_LISTED_CLIPS}", entries.len()),
                    });
                }
                entries
                    .iter()
                    .try_for_each(|e| check_text("name", &e.name, MAX_CLIP_NAME_LEN))
            }
        }
    }
}
