//! Where an agent's frames come from: a replayed file, the embedded simulator or a live ROS 2
//! robot.

use std::path::PathBuf;

use sentinel_net::ZenohArgs;
use sentinel_ros2::{KeyLayout, TopicAddress};
use serde::{Deserialize, Serialize};

/// Where frames come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum SourceConfig {
    /// The embedded simulator: an endless stream of pick-and-place cycles.
    Sim {
        /// Seed of the simulated robot (its profile, plans and noise).
        #[serde(default = "default_seed")]
        seed: u64,
        /// Operating hours the arm starts with (wear).
        #[serde(default)]
        wear_hours: f64,
        /// Run an anomaly every this many cycles (none: only normal cycles, unless the demo
        /// injects some).
        #[serde(default)]
        anomaly_every_cycles: Option<u64>,
    },
    /// Replays the samples of a voraus-AD-format parquet file in order, then stops.
    Parquet {
        /// The file.
        path: PathBuf,
    },
    /// Replays an MCAP recording, then stops: Sentinel's own (`sentinel sim --record-s`), or a
    /// rosbag2 recording's `sensor_msgs/msg/JointState` topic (`cdr`), resampled like a live
    /// ROS 2 source.
    Mcap {
        /// The file.
        path: PathBuf,
        /// The JointState topic of a rosbag2 recording (e.g. `/joint_states`); `None` for a
        /// Sentinel recording. A rosbag2 recording without one reads `/joint_states`
        /// ([`SourceConfig::resolve_recording`]).
        #[serde(default)]
        topic: Option<String>,
        /// Joint names in axis order (rosbag2 only; `None`: the first message's order).
        #[serde(default)]
        joints: Option<Vec<String>>,
    },
    /// A live ROS 2 robot: `sensor_msgs/msg/JointState` over Zenoh from the robot's own
    /// router (rmw_zenoh) or a zenoh-bridge-ros2dds, on a session apart from the fleet's.
    Ros2(Box<Ros2Source>),
}

/// The `[source]` table of `kind = "ros2"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Source {
    /// The robot graph's Zenoh session: its router, e.g. `tcp/127.0.0.1:7447` (rmw_zenoh's
    /// default; plain TCP is allowed here by default because a robot's router listens on the
    /// robot itself; say `allow_plain_tcp = false` and give `[source.zenoh.tls]` otherwise).
    pub zenoh: ZenohArgs,
    /// `rmw-zenoh` or `bridge` (zenoh-bridge-ros2dds).
    pub layout: KeyLayout,
    /// `ROS_DOMAIN_ID` (rmw_zenoh).
    pub domain_id: u32,
    /// The robot's ROS namespace, e.g. `/arm7`.
    pub namespace: String,
    /// The JointState topic.
    pub topic: String,
    /// The bridge's own namespace (bridge layout), if it runs with one.
    pub bridge_namespace: String,
    /// Joint names in axis order: axis 1 of the model is the first (`None`: the first
    /// message's order, written to the log). Name them in a deployment, so that a model is
    /// refused by a robot whose joints it was not trained on.
    pub joints: Option<Vec<String>>,
    /// Stamps further apart than this (ms) are a gap: no frame is made across it.
    pub max_gap_ms: f64,
    /// Messages waiting for the scoring thread at most (beyond, new ones are dropped and
    /// counted).
    pub queue: usize,
}

impl Default for Ros2Source {
    fn default() -> Self {
        let address = TopicAddress::default();
        Ros2Source {
            zenoh: ZenohArgs {
                connect: vec!["tcp/127.0.0.1:7447".into()],
                allow_plain_tcp: true,
                ..ZenohArgs::default()
            },
            layout: address.layout,
            domain_id: address.domain_id,
            namespace: address.namespace,
            topic: address.topic,
            bridge_namespace: address.bridge_namespace,
            joints: None,
            max_gap_ms: 50.0,
            queue: 4096,
        }
    }
}

impl Ros2Source {
    /// Where the topic is.
    pub fn address(&self) -> TopicAddress {
        TopicAddress {
            layout: self.layout,
            domain_id: self.domain_id,
            namespace: self.namespace.clone(),
            topic: self.topic.clone(),
            bridge_namespace: self.bridge_namespace.clone(),
        }
    }
}

impl SourceConfig {
    /// Tells a rosbag2 recording from a Sentinel one, once, when the config names no topic
    /// (the file is read here, not again by the checks that follow).
    pub fn resolve_recording(&mut self) {
        if let SourceConfig::Mcap {
            path,
            topic: topic @ None,
            ..
        } = self
        {
            if sentinel_ros2::rosbag::holds_joint_states(path) {
                *topic = Some(sentinel_ros2::rosbag::DEFAULT_TOPIC.into());
            }
        }
    }
}

fn default_seed() -> u64 {
    1
}

impl Default for SourceConfig {
    fn default() -> Self {
        SourceConfig::Sim {
            seed: default_seed(),
            wear_hours: 0.0,
            anomaly_every_cycles: None,
        }
    }
}
