//! The agent's configuration: a TOML file, overridden by command-line flags. Where frames
//! come from is the `source` module's ([`SourceConfig`]); everything else, and the checks, are here.

mod source;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use sentinel_net::ZenohArgs;
pub use sentinel_protocol::alarm::AlarmPolicy;
use sentinel_protocol::{ChannelLayout, FleetId, InputSet, Rate, RobotId};

pub use source::{Ros2Source, SourceConfig};

use crate::placement::ScoringPlacement;
use serde::{Deserialize, Serialize};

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
mod tests;
