//! The key-expression space. Every key Sentinel publishes, subscribes to, queries or declares a
//! liveliness token on is built here, so the layout is written exactly once.
//!
//! ```text
//! sentinel/v1/<fleet>/<robot>/<topic>
//! ```
//!
//! The `v1` chunk is the key-space version: a layout change that old agents would misread gets a
//! new prefix, so both generations can share one router during a rolling upgrade. It is
//! independent of the payload format version in [`crate::codec`].

use crate::ids::{FleetId, IdError, RobotId};

/// First two chunks of every key.
pub const PREFIX: &str = "sentinel/v1";

crate::vocabulary! {
    /// What a key carries. Its name is the key chunks after the robot id.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
    pub enum Topic("topic") {
        /// Torque frame chunks, agent → trainer ([`crate::TorqueChunk`]).
        Torque => "torque",
        /// What the trainer stored of them, trainer → agent ([`crate::StoredAck`]).
        TorqueAck => "torque/ack",
        /// Alarm raised/cleared events, agent → operators and trainer ([`crate::AlarmEvent`]).
        Alarm => "alarm",
        /// Periodic agent status ([`crate::AgentStatus`]).
        Status => "status",
        /// The agent's liveliness token (no payload).
        Alive => "alive",
        /// Signed model bundles, trainer → agent ([`crate::ModelBundle`]).
        ModelBundle => "model/bundle",
        /// The agent's verdict on a bundle, agent → trainer ([`crate::ModelAck`]).
        ModelAck => "model/ack",
        /// Queryable served by the trainer: the robot's current bundle.
        ModelCurrent => "model/current",
        /// Queryable served by the trainer: queue a retraining of the robot (query payload
        /// [`crate::RetrainRequest`], reply [`crate::ControlReply`]).
        ModelRetrain => "model/retrain",
        /// Queryable served by the trainer: republish an earlier version (query payload
        /// [`crate::RollbackRequest`], reply [`crate::ControlReply`]).
        ModelRollback => "model/rollback",
        /// A candidate bundle to shadow, or its withdrawal, trainer → agent
        /// ([`crate::shadow::CandidateOrder`]).
        ModelCandidate => "model/candidate",
        /// How the shadowed candidate compares with production, agent → trainer
        /// ([`crate::ShadowReport`]).
        Shadow => "shadow",
        /// Queryable served by the trainer: the robot's alarm clips (query payload
        /// [`crate::ClipRequest`], reply [`crate::ClipReply`]); operators only.
        Clips => "clips",
    }
}

/// The key of one robot's topic: `sentinel/v1/<fleet>/<robot>/<topic>`.
pub fn robot_key(fleet: &FleetId, robot: &RobotId, topic: Topic) -> String {
    format!("{PREFIX}/{fleet}/{robot}/{}", topic.name())
}

/// A key expression matching one topic of every robot of a fleet:
/// `sentinel/v1/<fleet>/*/<topic>`. Used by the trainer and by dashboards' bridges.
pub fn fleet_wildcard(fleet: &FleetId, topic: Topic) -> String {
    format!("{PREFIX}/{fleet}/*/{}", topic.name())
}

/// The chunk after the fleet of keys that belong to the whole fleet, not to one robot. A robot
/// named so would own no more than any other robot: access rules name each robot's topics, and
/// no robot topic is [`ROLLOUT_SUFFIX`].
pub const FLEET_CHUNK: &str = "_fleet";
/// The suffix of the trainer's rollout queryable, after [`FLEET_CHUNK`].
pub const ROLLOUT_SUFFIX: &str = "rollout";

/// The trainer's rollout queryable: `sentinel/v1/<fleet>/_fleet/rollout` (query payload
/// [`crate::RolloutRequest`], reply [`crate::RolloutReply`]).
pub fn rollout_key(fleet: &FleetId) -> String {
    format!("{PREFIX}/{fleet}/{FLEET_CHUNK}/{ROLLOUT_SUFFIX}")
}

/// A parsed robot key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParsedKey {
    /// The fleet chunk.
    pub fleet: FleetId,
    /// The robot chunk.
    pub robot: RobotId,
    /// The topic suffix.
    pub topic: Topic,
}

/// Why a key is not one of ours.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    /// The key does not start with [`PREFIX`].
    #[error("key {key:?} does not start with {PREFIX:?}")]
    Prefix {
        /// The rejected key.
        key: String,
    },
    /// The key has no fleet/robot/topic after the prefix.
    #[error("key {key:?} has no <fleet>/<robot>/<topic> after {PREFIX:?}")]
    Shape {
        /// The rejected key.
        key: String,
    },
    /// The fleet or robot chunk is not a valid id.
    #[error("key {key:?}: {source}")]
    Id {
        /// The rejected key.
        key: String,
        /// What is wrong with the id.
        source: IdError,
    },
    /// The suffix is not a known topic.
    #[error("key {key:?} has unknown topic {topic:?}")]
    Topic {
        /// The rejected key.
        key: String,
        /// The unknown suffix.
        topic: String,
    },
}

/// Splits a concrete key (as a subscriber sees it) into fleet, robot and topic.
pub fn parse_key(key: &str) -> Result<ParsedKey, KeyError> {
    let rest = key
        .strip_prefix(PREFIX)
        .and_then(|r| r.strip_prefix('/'))
        .ok_or_else(|| KeyError::Prefix { key: key.into() })?;
    let mut parts = rest.splitn(3, '/');
    let (Some(fleet), Some(robot), Some(topic)) = (parts.next(), parts.next(), parts.next()) else {
        return Err(KeyError::Shape { key: key.into() });
    };
    let id_err = |source| KeyError::Id {
        key: key.into(),
        source,
    };
    Ok(ParsedKey {
        fleet: FleetId::new(fleet).map_err(id_err)?,
        robot: RobotId::new(robot).map_err(id_err)?,
        topic: topic.parse::<Topic>().map_err(|_| KeyError::Topic {
            key: key.into(),
            topic: topic.into(),
        })?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ids() -> (FleetId, RobotId) {
        (
            FleetId::new("plant-a").unwrap(),
            RobotId::new("arm-07").unwrap(),
        )
    }

    #[test]
    fn every_key_parses_back() {
        let (fleet, robot) = ids();
        for topic in Topic::ALL {
            let key = robot_key(&fleet, &robot, topic);
            assert!(!key.contains('*'), "{key} must be concrete");
            let parsed = parse_key(&key).unwrap();
            assert_eq!(
                parsed,
                ParsedKey {
                    fleet: fleet.clone(),
                    robot: robot.clone(),
                    topic
                }
            );
        }
    }

    #[test]
    fn parse_rejects_foreign_and_malformed_keys() {
        assert!(matches!(
            parse_key("other/v1/f/r/torque"),
            Err(KeyError::Prefix { .. })
        ));
        assert!(matches!(
            parse_key("sentinel/v1/f/r"),
            Err(KeyError::Shape { .. })
        ));
        assert!(matches!(
            parse_key("sentinel/v1/f/r/bogus"),
            Err(KeyError::Topic { .. })
        ));
        assert!(matches!(
            parse_key("sentinel/v1/f/*/torque"),
            Err(KeyError::Id { .. })
        ));
        assert!(matches!(
            parse_key("sentinel/v10/f/r/torque"),
            Err(KeyError::Prefix { .. })
        ));
    }
}
