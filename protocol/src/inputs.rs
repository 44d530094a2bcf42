//! What a model reads: the channels it reconstructs and scores, and the context channels that
//! condition it at every time step but are never reconstructed nor scored.
//!
//! Every channel is named after its voraus-AD column, `<signal>_<axis>` with the axis counted
//! from 1 (`torque_sensor_a_1`, `joint_position_3`, …; the signals are [`AXIS_SIGNALS`]). A
//! model's inputs are one ordered list per role ([`InputChannels`]); the named sets of
//! [`InputSet`] are what the CLI, the trainer's config and the agents' sources agree on.

use serde::{Deserialize, Serialize};

use crate::channels::{CHANNEL_NAMES, N_JOINTS};

/// The per-axis signals of voraus-AD, the vocabulary channel names are built from.
pub const AXIS_SIGNALS: [&str; 21] = [
    "target_position",
    "target_velocity",
    "target_acceleration",
    "target_torque",
    "computed_inertia",
    "computed_torque",
    "motor_position",
    "motor_velocity",
    "joint_position",
    "joint_velocity",
    "motor_torque",
    "torque_sensor_a",
    "torque_sensor_b",
    "motor_iq",
    "motor_id",
    "power_motor_el",
    "power_motor_mech",
    "power_load_mech",
    "motor_voltage",
    "supply_voltage",
    "brake_voltage",
];

/// Per-axis signals beyond voraus-AD's: what a ROS 2 `sensor_msgs/JointState` carries that
/// voraus-AD names otherwise (its `effort`, the torque the joint's controller reports; a
/// voraus-AD arm's nearest column is `torque_sensor_a`, the joint-side sensor).
pub const JOINT_STATE_SIGNALS: [&str; 1] = ["joint_effort"];

/// Most axes a channel name may count (an arm with 7 joints, a gantry, a gripper axis …).
pub const MAX_AXES: usize = 16;

/// Most channels of one role (reconstructed or context).
pub const MAX_INPUT_CHANNELS: usize = 256;

/// Why a list of channel names cannot be a model's inputs.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ChannelError {
    /// A name is not `<voraus-AD axis signal>_<axis 1..=16>`.
    #[error("unknown channel {name:?}: expected <signal>_<axis> with a voraus-AD axis signal and axis 1..={MAX_AXES}")]
    Unknown {
        /// The name.
        name: String,
    },
    /// A name appears twice (within one role or in both).
    #[error("channel {name:?} is named twice")]
    Duplicate {
        /// The name.
        name: String,
    },
    /// Nothing to reconstruct, or more names than a model may have.
    #[error("{role} channels: {count}, expected {expected}")]
    Count {
        /// "reconstructed" or "context".
        role: &'static str,
        /// How many were named.
        count: usize,
        /// The allowed range.
        expected: &'static str,
    },
    /// The data (a file, a chunk, a source) lacks a channel the model reads.
    #[error("the data has no channel {name:?}")]
    Missing {
        /// The name.
        name: String,
    },
}

impl ChannelError {
    /// A fixed lowercase word for metric labels.
    pub fn reason(&self) -> &'static str {
        match self {
            ChannelError::Unknown { .. } => "unknown_channel",
            ChannelError::Duplicate { .. } => "duplicate_channel",
            ChannelError::Count { .. } => "channel_count",
            ChannelError::Missing { .. } => "missing_channel",
        }
    }
}

/// Whether `name` is a channel name Sentinel knows (see the module docs).
pub fn is_known_channel(name: &str) -> bool {
    let Some((signal, axis)) = name.rsplit_once('_') else {
        return false;
    };
    let axis_ok = axis
        .parse::<usize>()
        .is_ok_and(|a| (1..=MAX_AXES).contains(&a) && !axis.starts_with('0'));
    axis_ok && (AXIS_SIGNALS.contains(&signal) || JOINT_STATE_SIGNALS.contains(&signal))
}

/// The channels of signal `signal` for axes `1..=axes`.
pub fn per_axis(signal: &str, axes: usize) -> impl Iterator<Item = String> + '_ {
    (1..=axes).map(move |a| format!("{signal}_{a}"))
}

/// A model's inputs, in order: what it reconstructs and scores, then what conditions it.
/// Frames, windows, normalization and weights all hold the reconstructed channels first and
/// the context channels after them.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct InputChannels {
    /// Reconstructed and scored (normally the 12 torques).
    pub reconstructed: Vec<String>,
    /// Conditioning only (joint positions, velocities, …); may be empty.
    pub context: Vec<String>,
}

impl InputChannels {
    /// Checks that every name is known, none repeats and the counts are in range.
    pub fn validate(&self) -> Result<(), ChannelError> {
        if self.reconstructed.is_empty() || self.reconstructed.len() > MAX_INPUT_CHANNELS {
            return Err(ChannelError::Count {
                role: "reconstructed",
                count: self.reconstructed.len(),
                expected: "1..=256",
            });
        }
        if self.context.len() > MAX_INPUT_CHANNELS {
            return Err(ChannelError::Count {
                role: "context",
                count: self.context.len(),
                expected: "0..=256",
            });
        }
        let mut seen = std::collections::BTreeSet::new();
        for name in self.all() {
            if !is_known_channel(name) {
                return Err(ChannelError::Unknown { name: name.into() });
            }
            if !seen.insert(name) {
                return Err(ChannelError::Duplicate { name: name.into() });
            }
        }
        Ok(())
    }

    /// Reconstructed channels `N`.
    pub fn n_reconstructed(&self) -> usize {
        self.reconstructed.len()
    }

    /// Context channels `C`.
    pub fn n_context(&self) -> usize {
        self.context.len()
    }

    /// Values per frame, `N + C`.
    pub fn width(&self) -> usize {
        self.reconstructed.len() + self.context.len()
    }

    /// Every name in frame order.
    pub fn all(&self) -> impl Iterator<Item = &str> {
        self.reconstructed
            .iter()
            .chain(&self.context)
            .map(String::as_str)
    }

    /// For each of these channels, its index among `available` (a data source's channels):
    /// how to pick a frame of these inputs out of a frame of the source.
    pub fn indices_in<S: AsRef<str>>(&self, available: &[S]) -> Result<Vec<usize>, ChannelError> {
        self.all()
            .map(|name| {
                available
                    .iter()
                    .position(|a| a.as_ref() == name)
                    .ok_or_else(|| ChannelError::Missing { name: name.into() })
            })
            .collect()
    }
}

crate::vocabulary! {
    /// The named input sets (`--inputs`, the trainer's `inputs`), all for a 6-axis arm: two
    /// torque sensors per joint, or a ROS 2 JointState's one effort per joint. The
    /// discriminants are the wire encoding: append, never reorder.
    ///
    /// In config files and JSON a set is its name; on the wire (postcard) it is one byte, its
    /// index in [`InputSet::ALL`].
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
    pub enum InputSet("input set", serde) {
        /// The 12 torques alone: the paper's model and every bundle before context existed.
        Torques = 0 => "torques" (help = "the 12 torques only (the paper)"),
        /// The torques, conditioned on the 6 joint positions and the 6 joint velocities (what
        /// a ROS 2 `JointState` carries besides effort).
        TorquesKinematics = 1 => "torques+kinematics" (help = "12 torques reconstructed, conditioned on 6 joint positions and 6 velocities"),
        /// As [`InputSet::TorquesKinematics`], plus the controller's 6 target (feed-forward)
        /// torques as context, where the data has them (voraus-AD, the simulator). The
        /// default: the best on the validation set (`model/EXPERIMENTS.md`).
        #[default]
        TorquesKinematicsTarget = 2 => "torques+kinematics+target" (help = "as torques+kinematics, plus the 6 target torques as context"),
        /// What a ROS 2 arm's `sensor_msgs/JointState` carries for 6 joints: the 6 efforts
        /// reconstructed, conditioned on the 6 joint positions and the 6 velocities (one torque
        /// per joint, where voraus-AD arms have two sensors).
        JointState = 3 => "joint-state" (help = "a ROS 2 JointState: 6 efforts reconstructed, 6 positions and 6 velocities as context"),
    }
}

impl InputSet {
    /// The set's channels.
    pub fn channels(self) -> InputChannels {
        if self == InputSet::JointState {
            return joint_state_channels(N_JOINTS);
        }
        let mut context: Vec<String> = Vec::new();
        if self != InputSet::Torques {
            context.extend(per_axis("joint_position", N_JOINTS));
            context.extend(per_axis("joint_velocity", N_JOINTS));
        }
        if self == InputSet::TorquesKinematicsTarget {
            context.extend(per_axis("target_torque", N_JOINTS));
        }
        InputChannels {
            reconstructed: CHANNEL_NAMES.iter().map(|s| (*s).to_owned()).collect(),
            context,
        }
    }

    /// The set whose channels these are, if any.
    pub fn of(channels: &InputChannels) -> Option<InputSet> {
        InputSet::ALL
            .into_iter()
            .find(|s| s.channels() == *channels)
    }
}

/// The channels of a ROS 2 `JointState` of `joints` joints, in frame order: the efforts
/// (reconstructed), then the positions and the velocities (context), axis `i` being the `i`-th
/// joint of the robot's joint list.
pub fn joint_state_channels(joints: usize) -> InputChannels {
    let mut context: Vec<String> = per_axis("joint_position", joints).collect();
    context.extend(per_axis("joint_velocity", joints));
    InputChannels {
        reconstructed: per_axis("joint_effort", joints).collect(),
        context,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_signal_then_axis_from_one() {
        assert!(is_known_channel("torque_sensor_a_1"));
        assert!(is_known_channel("joint_velocity_7"));
        assert!(is_known_channel("target_torque_16"));
        for bad in [
            "joint_position_0",
            "joint_position_17",
            "joint_position_01",
            "joint_position",
            "elbow_angle_1",
            "",
        ] {
            assert!(!is_known_channel(bad), "{bad}");
        }
    }

    #[test]
    fn every_named_set_is_valid_and_starts_with_the_torques() {
        for set in InputSet::ALL {
            let c = set.channels();
            c.validate().unwrap();
            if set == InputSet::JointState {
                assert_eq!(c.reconstructed[5], "joint_effort_6");
                assert_eq!((c.n_reconstructed(), c.width()), (6, 18));
            } else {
                assert_eq!(c.reconstructed, crate::channels::standard_channel_names());
            }
            assert_eq!(InputSet::of(&c), Some(set));
            assert_eq!(set.name().parse::<InputSet>().unwrap(), set);
        }
        assert_eq!(InputSet::TorquesKinematics.channels().width(), 24);
        assert_eq!(InputSet::TorquesKinematicsTarget.channels().width(), 30);
    }

    #[test]
    fn unknown_duplicate_and_missing_names_are_typed() {
        let mut c = InputSet::TorquesKinematics.channels();
        c.context.push("joint_position_1".into());
        assert_eq!(
            c.validate(),
            Err(ChannelError::Duplicate {
                name: "joint_position_1".into()
            })
        );
        c.context.pop();
        c.context.push("elbow_1".into());
        assert!(matches!(c.validate(), Err(ChannelError::Unknown { .. })));
        let empty = InputChannels {
            reconstructed: vec![],
            context: vec![],
        };
        assert!(matches!(empty.validate(), Err(ChannelError::Count { .. })));
        let torques_only = crate::channels::standard_channel_names();
        assert_eq!(
            InputSet::TorquesKinematics
                .channels()
                .indices_in(&torques_only),
            Err(ChannelError::Missing {
                name: "joint_position_1".into()
            })
        );
        let idx = InputSet::Torques
            .channels()
            .indices_in(&torques_only)
            .unwrap();
        assert_eq!(idx, (0..12).collect::<Vec<_>>());
    }

    #[test]
    fn a_set_is_its_name_in_text_and_one_byte_on_the_wire() {
        let json = serde_json::to_string(&InputSet::TorquesKinematics).unwrap();
        assert_eq!(json, "\"torques+kinematics\"");
        assert_eq!(
            serde_json::from_str::<InputSet>(&json).unwrap(),
            InputSet::TorquesKinematics
        );
        let bytes = postcard::to_allocvec(&InputSet::TorquesKinematicsTarget).unwrap();
        assert_eq!(bytes, [2]);
        assert_eq!(postcard::to_allocvec(&InputSet::JointState).unwrap(), [3]);
        assert!(postcard::from_bytes::<InputSet>(&[4]).is_err());
    }

    #[test]
    fn unknown_set_names_list_the_valid_ones() {
        let e = "torques+pose".parse::<InputSet>().unwrap_err().to_string();
        assert!(e.contains("torques+kinematics"), "{e}");
    }
}
