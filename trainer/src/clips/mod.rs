//! Alarm clips: for every alarm raised, an MCAP file a person opens in Foxglove, showing the
//! measured torques and context around the onset, the model's reconstruction of the scored
//! channels, the window scores against the threshold, each joint's share of the error, and the
//! alarm as metadata ([`build()`]).
//!
//! Made here, from the trainer's store, not on the robot: the trainer already holds the frames
//! before and after the onset and the bundle of the version that raised it, and the scorer is
//! the agent's own code, so the numbers are the agent's; the robot spends no CPU, memory or
//! uplink bytes on evidence, and a clip survives the agent restarting.

pub mod build;
pub mod store;

pub use build::{build, Clip, ClipError, ClipFrames};
pub use store::{ClipInfo, ClipLimits, ClipStore, ClipStoreError};

use sentinel_protocol::operator_to_trainer::MAX_LISTED_CLIPS;
use sentinel_protocol::{ClipCommand, ClipEntry, ClipReply, ClipRequest};

/// The answer to an operator's [`ClipRequest`] (already checked to name its key's robot).
pub fn reply(store: Option<&ClipStore>, request: &ClipRequest) -> ClipReply {
    let Some(store) = store else {
        return ClipReply::Refused("this trainer makes no clips ([clips] enabled = false)".into());
    };
    match &request.command {
        ClipCommand::List => match store.list(&request.robot) {
            Ok(clips) => {
                let skip = clips.len().saturating_sub(MAX_LISTED_CLIPS);
                ClipReply::List(
                    clips
                        .into_iter()
                        .skip(skip)
                        .map(|c| ClipEntry {
                            name: c.name,
                            window_end_ns: c.window_end_ns,
                            model_version: c.model_version,
                            bytes: c.bytes,
                        })
                        .collect(),
                )
            }
            Err(e) => ClipReply::Refused(e.to_string()),
        },
        ClipCommand::Get { name } => match store.read(&request.robot, name) {
            Ok(bytes) => ClipReply::Clip {
                name: name.clone(),
                bytes,
            },
            Err(e) => ClipReply::Refused(e.to_string()),
        },
    }
}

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

#[cfg(test)]
mod tests {
    use super::*;
    use sentinel_protocol::{AlarmEvent, AlarmState, RobotId};

    #[test]
    fn an_operators_request_lists_and_fetches_or_is_refused_with_the_reason() {
        let dir = tempfile::tempdir().unwrap();
        let store = ClipStore::open(dir.path(), ClipSettings::default().limits()).unwrap();
        let robot = RobotId::new("arm-05").unwrap();
        let alarm = AlarmEvent {
            robot: robot.clone(),
            state: AlarmState::Raised,
            window_start_ns: 1_000,
            window_end_ns: 2_000,
            score: 4.0,
            threshold: 3.0,
            channel_contributions: vec![],
            model_version: 7,
        };
        store.write(&alarm, b"an mcap file").unwrap();
        let ask = |command| ClipRequest {
            robot: robot.clone(),
            command,
        };
        let listed = reply(Some(&store), &ask(ClipCommand::List));
        let ClipReply::List(entries) = listed else {
            panic!("{listed:?}")
        };
        assert_eq!(entries.len(), 1);
        assert_eq!(
            (
                entries[0].name.as_str(),
                entries[0].model_version,
                entries[0].bytes
            ),
            ("2000-v7.mcap", 7, 12)
        );
        let got = reply(
            Some(&store),
            &ask(ClipCommand::Get {
                name: "2000-v7.mcap".into(),
            }),
        );
        assert_eq!(
            got,
            ClipReply::Clip {
                name: "2000-v7.mcap".into(),
                bytes: b"an mcap file".to_vec()
            }
        );
        for (store, command, says) in [
            (
                Some(&store),
                ClipCommand::Get {
                    name: "1-v1.mcap".into(),
                },
                "has no clip",
            ),
            (
                Some(&store),
                ClipCommand::Get {
                    name: "../registry.json".into(),
                },
                "not a clip name",
            ),
            (None, ClipCommand::List, "makes no clips"),
        ] {
            match reply(store, &ask(command)) {
                ClipReply::Refused(why) => assert!(why.contains(says), "{why}"),
                other => panic!("{other:?}"),
            }
        }
    }
}
