//! The agent's configuration: a TOML file, overridden by command-line flags.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use sentinel_net::ZenohArgs;
pub use sentinel_protocol::alarm::AlarmPolicy;
use sentinel_protocol::{ChannelLayout, FleetId, InputSet, Rate, RobotId};
use sentinel_ros2::{KeyLayout, TopicAddress};

use crate::placement::ScoringPlacement;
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

/// Everything an agent needs to run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentConfig {
    /// Fleet name (the second key segment).
    pub fleet: FleetId,
    /// This robot's id.
    pub robot: RobotId,
    /// Zenoh role and endpoints.
    pub zenoh: ZenohArgs,
    /// Data source.
    pub source: SourceConfig,
    /// Frame rate the agent scores at, Hz: 100, 50, 25 or 10 (sources at 100 Hz are thinned).
    pub rate_hz: Rate,
    /// The channels the source delivers and the agent publishes, a named input set
    /// (`torques`, `torques+kinematics`, `torques+kinematics+target`). A model may read any of
    /// them: a torque-only model runs on frames with kinematics, a conditioned model is refused
    /// by an agent whose frames lack its context.
    pub inputs: InputSet,
    /// Replay speed relative to real time (1 = live; the simulator and replays are paced).
    pub speed: f64,
    /// Alarm hysteresis.
    pub alarm: AlarmPolicy,
    /// Where the scoring thread runs: a core, a nice level, `SCHED_FIFO` (none by default).
    pub scoring: ScoringPlacement,
    /// Address of the `/metrics` endpoint (`None`: no endpoint).
    pub metrics_addr: Option<SocketAddr>,
    /// Directory of the model store (the last good bundle).
    pub model_dir: PathBuf,
    /// Hex ed25519 public keys of the trainers whose bundles this agent accepts.
    pub trusted_keys: Vec<String>,
    /// How many minutes of frames are held (in memory and in `model_dir/outbox`) until a
    /// trainer acknowledges them; beyond that the oldest are dropped and counted.
    pub buffer_minutes: f64,
    /// The longest a frame is held waiting for an acknowledgement, seconds.
    pub buffer_max_age_s: f64,
    /// Seconds between status messages.
    pub status_interval_s: f64,
    /// Stop after this many frames (`None`: run until the source ends or the process is
    /// stopped). Tests and benchmarks use it to stream an exact amount.
    pub max_frames: Option<u64>,
}

impl Default for AgentConfig {
    fn default() -> Self {
        AgentConfig {
            fleet: FleetId::new("demo").expect("a valid literal id"),
            robot: RobotId::new("arm-01").expect("a valid literal id"),
            zenoh: ZenohArgs {
                connect: vec!["tcp/127.0.0.1:7447".into()],
                ..ZenohArgs::default()
            },
            source: SourceConfig::default(),
            rate_hz: Rate::Hz100,
            inputs: InputSet::default(),
            speed: 1.0,
            alarm: AlarmPolicy::default(),
            scoring: ScoringPlacement::default(),
            metrics_addr: Some(SocketAddr::from(([127, 0, 0, 1], 9101))),
            model_dir: PathBuf::from("sentinel-agent-models"),
            trusted_keys: Vec::new(),
            buffer_minutes: 10.0,
            buffer_max_age_s: 86_400.0,
            status_interval_s: 2.0,
            max_frames: None,
        }
    }
}

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("reading {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is not a valid agent config.
    #[error("{path}: {detail}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The TOML error.
        detail: String,
    },
    /// A value is out of range.
    #[error("{field}: {detail}")]
    Invalid {
        /// The field.
        field: &'static str,
        /// What is wrong.
        detail: String,
    },
}

impl AgentConfig {
    /// Reads a TOML file (missing fields take their defaults).
    pub fn from_file(path: &Path) -> Result<AgentConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        let mut config: AgentConfig = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: path.to_owned(),
            detail: e.to_string(),
        })?;
        config.source.resolve_recording();
        config.validate()?;
        Ok(config)
    }

    /// The window (length, stride) the agent cuts at its rate: the paper's
    /// ([`Rate::paper_window`]). A bundle with another window is refused as incompatible.
    pub fn window(&self) -> (usize, usize) {
        let spec = self.rate_hz.paper_window();
        (spec.length as usize, spec.stride as usize)
    }

    /// The layout of this agent's frames and chunks (a ROS 2 source's names its joints once
    /// they are known: [`crate::scoring::ScoringCore::name_joints`]).
    pub fn layout(&self) -> ChannelLayout {
        match self.configured_joints() {
            Some(joints) => ChannelLayout::Joints(joints.to_vec()),
            None => ChannelLayout::Set(self.inputs),
        }
    }

    /// Whether the source is a ROS 2 JointState stream (live, or a rosbag2 replay).
    pub fn reads_joint_states(&self) -> bool {
        match &self.source {
            SourceConfig::Ros2(_) => true,
            SourceConfig::Mcap { topic, .. } => topic.is_some(),
            _ => false,
        }
    }

    /// The joint list the config names, if any.
    pub fn configured_joints(&self) -> Option<&[String]> {
        match &self.source {
            SourceConfig::Ros2(r) => r.joints.as_deref(),
            SourceConfig::Mcap { joints, .. } => joints.as_deref(),
            _ => None,
        }
    }

    /// Checks ranges the type system cannot.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |field, detail: String| Err(ConfigError::Invalid { field, detail });
        if !(self.speed.is_finite() && self.speed > 0.0) {
            return invalid(
                "speed",
                format!("{}; expected a factor above 0", self.speed),
            );
        }
        if self.alarm.raise_after == 0 || self.alarm.clear_after == 0 {
            return invalid("alarm", "raise_after and clear_after must be >= 1".into());
        }
        if !(self.buffer_minutes.is_finite() && self.buffer_minutes >= 0.0) {
            return invalid("buffer_minutes", format!("{}", self.buffer_minutes));
        }
        if !(self.buffer_max_age_s.is_finite() && self.buffer_max_age_s > 0.0) {
            return invalid("buffer_max_age_s", format!("{}", self.buffer_max_age_s));
        }
        if !(self.status_interval_s.is_finite() && self.status_interval_s > 0.0) {
            return invalid("status_interval_s", format!("{}", self.status_interval_s));
        }
        self.scoring.validate().map_err(|e| ConfigError::Invalid {
            field: "scoring",
            detail: e.to_string(),
        })?;
        if let SourceConfig::Ros2(r) = &self.source {
            r.address().key_expr().map_err(|e| ConfigError::Invalid {
                field: "source",
                detail: e.to_string(),
            })?;
            if !(r.max_gap_ms.is_finite() && r.max_gap_ms > 0.0) || r.queue == 0 {
                return invalid(
                    "source",
                    format!(
                        "max_gap_ms {} and queue {} must be above 0",
                        r.max_gap_ms, r.queue
                    ),
                );
            }
        }
        if let Some(joints) = self.configured_joints() {
            sentinel_ros2::sampling::check_joint_names(joints).map_err(|e| {
                ConfigError::Invalid {
                    field: "source.joints",
                    detail: e.to_string(),
                }
            })?;
            if joints.len() != sentinel_protocol::N_JOINTS {
                return invalid(
                    "source.joints",
                    format!(
                        "{} joints named; the joint-state input set has {}",
                        joints.len(),
                        sentinel_protocol::N_JOINTS
                    ),
                );
            }
        }
        if self.reads_joint_states() && self.inputs != InputSet::JointState {
            return invalid(
                "inputs",
                format!(
                    "a ROS 2 JointState source delivers `joint-state` (efforts, positions, velocities), not `{}`",
                    self.inputs
                ),
            );
        }
        sentinel_protocol::TrustedKeys::from_hex(&self.trusted_keys).map_err(|e| {
            ConfigError::Invalid {
                field: "trusted_keys",
                detail: e.to_string(),
            }
        })?;
        Ok(())
    }

    /// Frames the offline buffer holds at most.
    pub fn buffer_frames(&self) -> usize {
        (self.buffer_minutes * 60.0 * self.rate_hz.hz() as f64).round() as usize
    }
}

/// The largest clock offset accepted: a robot whose clock is years off is misconfigured, not
/// a fault to model.
const MAX_CLOCK_OFFSET_S: f64 = 10.0 * 365.0 * 86_400.0;

/// `--clock-offset-s` as nanoseconds: this process's clock set off the host's (a robot without
/// time sync, as the soak injects). Finite and within ten years.
pub fn clock_offset_ns(offset_s: f64) -> Result<i64, ConfigError> {
    if !(offset_s.is_finite() && offset_s.abs() <= MAX_CLOCK_OFFSET_S) {
        return Err(ConfigError::Invalid {
            field: "clock_offset_s",
            detail: format!("{offset_s} s: must be finite and within ten years"),
        });
    }
    Ok((offset_s * 1e9).round() as i64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_clock_offset_is_finite_and_within_ten_years() {
        assert_eq!(clock_offset_ns(-7200.0).unwrap(), -7_200_000_000_000);
        assert_eq!(clock_offset_ns(0.25).unwrap(), 250_000_000);
        for bad in [
            f64::NAN,
            f64::INFINITY,
            -f64::INFINITY,
            3.2e8,
            -3.2e8,
            f64::MAX,
        ] {
            let refused = clock_offset_ns(bad).unwrap_err();
            assert!(
                refused.to_string().contains("clock_offset_s"),
                "{bad}: {refused}"
            );
        }
    }

    #[test]
    fn a_partial_file_takes_defaults_and_unknown_keys_are_refused() {
        let config: AgentConfig = toml::from_str(
            "robot = \"arm-07\"\n[source]\nkind = \"parquet\"\npath = \"x.parquet\"\n",
        )
        .unwrap();
        assert_eq!(config.robot.as_str(), "arm-07");
        assert_eq!(config.rate_hz, Rate::Hz100);
        assert!(matches!(config.source, SourceConfig::Parquet { .. }));
        assert!(toml::from_str::<AgentConfig>("robt = \"x\"").is_err());
    }

    #[test]
    fn a_ros2_source_reads_joint_states_and_says_what_it_needs() {
        let config: AgentConfig = toml::from_str(
            "inputs = \"joint-state\"\n[source]\nkind = \"ros2\"\nlayout = \"bridge\"\ntopic = \"/arm/joint_states\"\n",
        )
        .unwrap();
        config.validate().unwrap();
        assert_eq!(config.layout(), ChannelLayout::Set(InputSet::JointState));
        // The default inputs (torques with target torques) are not in a JointState.
        let torques: AgentConfig = toml::from_str("[source]\nkind = \"ros2\"\n").unwrap();
        let err = torques.validate().unwrap_err().to_string();
        assert!(err.contains("joint-state"), "{err}");
        let wildcard: AgentConfig = toml::from_str(
            "inputs = \"joint-state\"\n[source]\nkind = \"ros2\"\ntopic = \"joint*\"\n",
        )
        .unwrap();
        assert!(wildcard.validate().is_err());
        let five: AgentConfig = toml::from_str(
            "inputs = \"joint-state\"\n[source]\nkind = \"ros2\"\njoints = [\"a\", \"b\", \"c\", \"d\", \"e\"]\n",
        )
        .unwrap();
        assert!(five
            .validate()
            .unwrap_err()
            .to_string()
            .contains("5 joints"));
    }

    #[test]
    fn bad_values_are_typed_errors() {
        let err = toml::from_str::<AgentConfig>("rate_hz = 33").unwrap_err();
        assert!(
            err.to_string().contains("expected one of 100, 50, 25, 10"),
            "{err}"
        );
        let config = AgentConfig {
            speed: 0.0,
            ..AgentConfig::default()
        };
        assert!(matches!(
            config.validate(),
            Err(ConfigError::Invalid { field: "speed", .. })
        ));
        let config = AgentConfig {
            trusted_keys: vec!["zz".into()],
            ..AgentConfig::default()
        };
        assert!(config.validate().is_err());
    }
}

#[cfg(test)]
mod deploy_files {
    /// The example in deploy/ is what the docs point to: it must keep loading.
    #[test]
    fn the_deploy_example_loads() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/agent.toml");
        let config = super::AgentConfig::from_file(&path).unwrap();
        assert_eq!(config.robot.as_str(), "arm-07");
        assert_eq!(config.trusted_keys.len(), 1);
        let metrics = config.metrics_addr.expect("the example serves /metrics");
        assert!(metrics.ip().is_loopback(), "shipped on loopback: {metrics}");
        let zenoh = &config.zenoh;
        assert!(zenoh.is_mutual_tls_only(), "mutual TLS: {zenoh:?}");
    }

    /// The ROS 2 example: the robot graph's session apart from the fleet's, joints named.
    #[test]
    fn the_ros2_deploy_example_loads() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/agent-ros2.toml");
        let config = super::AgentConfig::from_file(&path).unwrap();
        assert!(
            config.zenoh.is_mutual_tls_only(),
            "the fleet's link stays mutual TLS"
        );
        let super::SourceConfig::Ros2(ros2) = &config.source else {
            panic!("a ros2 source: {:?}", config.source);
        };
        assert_eq!(
            ros2.address().key_expr().unwrap(),
            "0/joint_states/sensor_msgs::msg::dds_::JointState_/*"
        );
        assert_eq!(config.configured_joints().unwrap().len(), 6);
        assert_eq!(ros2.zenoh.connect, ["tcp/127.0.0.1:7447"]);
        ros2.zenoh.to_config().unwrap();
    }
}
