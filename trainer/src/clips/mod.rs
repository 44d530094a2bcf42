//! Alarm clips: for every alarm raised, an MCAP file a person opens in Foxglove, showing the
//! measured torques and context around the onset, the model's reconstruction of the scored
//! channels, the window scores against the threshold, each joint's share of the error, and the
//! alarm as metadata ([`build`]).
//!
//! Made here, from the trainer's store, not on the robot: the trainer already holds the frames
//! before and after the onset and the bundle of the version that raised it, and the scorer is
//! the agent's own code, so the numbers are the agent's; the robot spends no CPU, memory or
//! uplink bytes on evidence, and a clip survives the agent restarting.

pub mod build;
pub mod store;

pub use build::{build, Clip, ClipError, ClipFrames};
pub use store::{ClipInfo, ClipLimits, ClipStore, ClipStoreError};

use serde::{Deserialize, Serialize};

use crate::invalid_setting::{check, InvalidSetting};

/// `[clips]`: what a clip covers and how many a robot keeps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClipSettings {
    /// Make a clip of every alarm raised.
    pub enabled: bool,
    /// Robot seconds before the alarm window's first frame.
    pub before_s: f64,
    /// Robot seconds after the alarm window's last frame.
    pub after_s: f64,
    /// Wall seconds to wait for the frames after the onset (an agent offline, a slow link)
    /// before the clip is made with what arrived.
    pub wait_s: f64,
    /// Clips kept per robot, oldest deleted first.
    pub max_per_robot: usize,
    /// Bytes of clips kept per robot, MiB.
    pub max_mib_per_robot: f64,
}

impl Default for ClipSettings {
    fn default() -> Self {
        ClipSettings {
            enabled: true,
            before_s: 10.0,
            after_s: 5.0,
            wait_s: 120.0,
            max_per_robot: 100,
            max_mib_per_robot: 256.0,
        }
    }
}

impl ClipSettings {
    /// The store limits these settings give.
    pub fn limits(&self) -> ClipLimits {
        ClipLimits {
            max_clips: self.max_per_robot,
            max_bytes: (self.max_mib_per_robot * 1048576.0) as u64,
        }
    }

    /// Checks ranges the type system cannot.
    pub fn validate(&self) -> Result<(), InvalidSetting> {
        for (setting, value, max) in [
            ("clips.before_s", self.before_s, 600.0),
            ("clips.after_s", self.after_s, 600.0),
            ("clips.wait_s", self.wait_s, 86_400.0),
        ] {
            check(
                value.is_finite() && (0.0..=max).contains(&value),
                setting,
                || format!("must be 0..={max} s, got {value}"),
            )?;
        }
        check(self.max_per_robot >= 1, "clips.max_per_robot", || {
            "must be >= 1".into()
        })?;
        check(
            self.max_mib_per_robot.is_finite() && self.max_mib_per_robot > 0.0,
            "clips.max_mib_per_robot",
            || format!("must be above 0, got {}", self.max_mib_per_robot),
        )
    }
}
