//! Where a ROS 2 topic lives on Zenoh, for the two ways a robot's graph reaches it.
//!
//! - **rmw_zenoh** (ROS 2 Jazzy and later, Humble with the backport) publishes each topic on
//!   `<domain_id>/<namespace>/<topic>/<type name>/<type hash>`, e.g.
//!   `0/joint_states/sensor_msgs::msg::dds_::JointState_/RIHS01_<64 hex digits>`. Humble has no
//!   type hash (its last chunk is a placeholder), so Sentinel matches the last chunk with `*`.
//! - **zenoh-bridge-ros2dds** (any DDS robot) publishes the topic's name without its leading
//!   slash (`joint_states`), under the bridge's own namespace if it runs with one.

use serde::{Deserialize, Serialize};

/// The DDS type name rmw_zenoh puts in the key of a `sensor_msgs/msg/JointState` topic.
pub const JOINT_STATE_TYPE: &str = "sensor_msgs::msg::dds_::JointState_";

/// Which bridge between the robot's ROS 2 graph and Zenoh names the keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum KeyLayout {
    /// The robot runs rmw_zenoh: keys carry the domain, the type name and the type hash.
    #[default]
    RmwZenoh,
    /// The robot runs DDS and a zenoh-bridge-ros2dds: keys are the topic names.
    Bridge,
}

impl KeyLayout {
    /// The layout's name in config files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            KeyLayout::RmwZenoh => "rmw-zenoh",
            KeyLayout::Bridge => "bridge",
        }
    }
}

/// One JointState topic of a robot's ROS 2 graph: the `[source]` options that say where it is.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TopicAddress {
    /// Which bridge names the keys.
    pub layout: KeyLayout,
    /// `ROS_DOMAIN_ID` (rmw_zenoh only: the first key chunk).
    pub domain_id: u32,
    /// The robot's ROS namespace, e.g. `/arm7` (empty: none).
    pub namespace: String,
    /// The topic, relative to the namespace, e.g. `joint_states` or `/joint_states`.
    pub topic: String,
    /// The bridge's own namespace, if it runs with one (bridge layout only).
    pub bridge_namespace: String,
}

impl Default for TopicAddress {
    fn default() -> Self {
        TopicAddress {
            layout: KeyLayout::RmwZenoh,
            domain_id: 0,
            namespace: String::new(),
            topic: "joint_states".into(),
            bridge_namespace: String::new(),
        }
    }
}

/// Why a topic address cannot name a key.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TopicError {
    /// The topic is empty.
    #[error("the topic is empty")]
    EmptyTopic,
    /// A name holds a character ROS 2 names may not (only letters, digits, `_` and `/`
    /// separators), which on Zenoh could also be a wildcard (`*`) or a reserved `$`.
    #[error("{field} {value:?}: ROS 2 names hold only letters, digits, '_' and '/' separators")]
    BadName {
        /// `topic`, `namespace` or `bridge_namespace`.
        field: &'static str,
        /// The name.
        value: String,
    },
    /// The domain id is beyond what ROS 2 allows (0..=232).
    #[error("domain_id {0}: ROS 2 domains are 0..=232")]
    BadDomain(u32),
}

/// `name`'s tokens without empty ones: `/a/b/` -> `a/b`; refuses what is not a ROS name.
fn tokens(field: &'static str, name: &str) -> Result<String, TopicError> {
    let bad = || TopicError::BadName {
        field,
        value: name.to_owned(),
    };
    let trimmed = name.trim_matches('/');
    if trimmed.is_empty() {
        return Ok(String::new());
    }
    for token in trimmed.split('/') {
        let first_ok = token.chars().next().is_some_and(|c| !c.is_ascii_digit());
        if !first_ok || !token.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return Err(bad());
        }
    }
    Ok(trimmed.to_owned())
}

fn joined(parts: &[String]) -> String {
    parts
        .iter()
        .filter(|p| !p.is_empty())
        .cloned()
        .collect::<Vec<_>>()
        .join("/")
}

impl TopicAddress {
    /// The fully qualified topic name, e.g. `/arm7/joint_states`.
    pub fn fully_qualified(&self) -> Result<String, TopicError> {
        let topic = tokens("topic", &self.topic)?;
        if topic.is_empty() {
            return Err(TopicError::EmptyTopic);
        }
        Ok(format!(
            "/{}",
            joined(&[tokens("namespace", &self.namespace)?, topic])
        ))
    }

    /// The key expression to subscribe to.
    pub fn key_expr(&self) -> Result<String, TopicError> {
        let name = self.fully_qualified()?;
        let name = name.trim_start_matches('/').to_owned();
        Ok(match self.layout {
            KeyLayout::RmwZenoh => {
                if self.domain_id > 232 {
                    return Err(TopicError::BadDomain(self.domain_id));
                }
                format!("{}/{name}/{JOINT_STATE_TYPE}/*", self.domain_id)
            }
            KeyLayout::Bridge => {
                joined(&[tokens("bridge_namespace", &self.bridge_namespace)?, name])
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn address(layout: KeyLayout, namespace: &str, topic: &str) -> TopicAddress {
        TopicAddress {
            layout,
            namespace: namespace.into(),
            topic: topic.into(),
            ..TopicAddress::default()
        }
    }

    #[test]
    fn rmw_zenoh_keys_carry_the_domain_and_type_and_match_any_hash() {
        let a = TopicAddress::default();
        assert_eq!(
            a.key_expr().unwrap(),
            "0/joint_states/sensor_msgs::msg::dds_::JointState_/*"
        );
        let a = TopicAddress {
            domain_id: 42,
            ..address(KeyLayout::RmwZenoh, "/arm7", "/joint_states")
        };
        assert_eq!(
            a.key_expr().unwrap(),
            "42/arm7/joint_states/sensor_msgs::msg::dds_::JointState_/*"
        );
        assert_eq!(a.fully_qualified().unwrap(), "/arm7/joint_states");
    }

    #[test]
    fn bridge_keys_are_the_topic_without_its_leading_slash() {
        assert_eq!(
            address(KeyLayout::Bridge, "", "/joint_states")
                .key_expr()
                .unwrap(),
            "joint_states"
        );
        let a = TopicAddress {
            bridge_namespace: "cell3".into(),
            ..address(KeyLayout::Bridge, "arm7", "joint_states")
        };
        assert_eq!(a.key_expr().unwrap(), "cell3/arm7/joint_states");
    }

    #[test]
    fn names_that_are_not_ros_names_or_would_be_wildcards_are_refused() {
        for topic in ["joint*", "$admin", "a//b?", "joint states", "9lives"] {
            assert!(
                matches!(
                    address(KeyLayout::RmwZenoh, "", topic).key_expr(),
                    Err(TopicError::BadName { field: "topic", .. })
                ),
                "{topic}"
            );
        }
        assert_eq!(
            address(KeyLayout::Bridge, "", "/").key_expr(),
            Err(TopicError::EmptyTopic)
        );
        let a = TopicAddress {
            domain_id: 300,
            ..TopicAddress::default()
        };
        assert_eq!(a.key_expr(), Err(TopicError::BadDomain(300)));
    }
}
