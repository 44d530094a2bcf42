//! The channel order every crate agrees on, stated once.
//!
//! Sentinel scores the voraus-AD "torques" signal group: two torque sensors per joint, A (joint
//! side) and B (motor side), interleaved per joint:
//! `A1, B1, A2, B2, …, A6, B6`. Frames on the wire, windows in the model and tensors in a bundle
//! all use this order; column names are voraus-AD's.

/// Number of joints of the arm.
pub const N_JOINTS: usize = 6;

/// Number of torque channels per frame (two sensors per joint).
pub const N_CHANNELS: usize = 2 * N_JOINTS;

/// voraus-AD column names in Sentinel's channel order.
pub const CHANNEL_NAMES: [&str; N_CHANNELS] = [
    "torque_sensor_a_1",
    "torque_sensor_b_1",
    "torque_sensor_a_2",
    "torque_sensor_b_2",
    "torque_sensor_a_3",
    "torque_sensor_b_3",
    "torque_sensor_a_4",
    "torque_sensor_b_4",
    "torque_sensor_a_5",
    "torque_sensor_b_5",
    "torque_sensor_a_6",
    "torque_sensor_b_6",
];

/// The joint (0-based) a channel index belongs to.
pub fn joint_of_channel(channel: usize) -> usize {
    channel / 2
}

/// Each joint's share from per-channel shares of the standard channels (its A and B channels
/// added).
pub fn joint_shares(channel_shares: &[f32]) -> [f32; N_JOINTS] {
    let mut joints = [0.0; N_JOINTS];
    for (c, share) in channel_shares.iter().enumerate() {
        if let Some(j) = joints.get_mut(joint_of_channel(c)) {
            *j += share;
        }
    }
    joints
}

/// Which joint each of a model's reconstructed channels belongs to, read off its name's axis
/// (`torque_sensor_b_3` is joint 2, 0-based), resolved once; channels of axes past
/// [`N_JOINTS`] count for no joint.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JointMap(Vec<Option<usize>>);

impl JointMap {
    /// The map of `names`, in order.
    pub fn of<S: AsRef<str>>(names: &[S]) -> JointMap {
        JointMap(
            names
                .iter()
                .map(|n| {
                    let axis = n.as_ref().rsplit_once('_')?.1.parse::<usize>().ok()?;
                    axis.checked_sub(1).filter(|j| *j < N_JOINTS)
                })
                .collect(),
        )
    }

    /// Each joint's share from per-channel shares in the map's channel order.
    pub fn shares(&self, channel_shares: &[f32]) -> [f32; N_JOINTS] {
        let mut joints = [0.0; N_JOINTS];
        for (joint, share) in self.0.iter().zip(channel_shares) {
            if let Some(j) = joint {
                joints[*j] += share;
            }
        }
        joints
    }
}

/// The standard channel names as owned strings, e.g. for a bundle manifest.
pub fn standard_channel_names() -> Vec<String> {
    CHANNEL_NAMES.iter().map(|s| (*s).to_owned()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_joint_map_reads_the_axis_of_each_name() {
        let standard = JointMap::of(&CHANNEL_NAMES);
        let shares = [0.1f32; N_CHANNELS];
        assert_eq!(standard.shares(&shares), joint_shares(&shares));
        // One sensor per joint, joints listed backwards, and a 7th axis that no gauge shows.
        let map = JointMap::of(&[
            "torque_sensor_a_6",
            "torque_sensor_a_1",
            "torque_sensor_a_7",
        ]);
        assert_eq!(map.shares(&[0.5, 0.3, 0.2]), [0.3, 0.0, 0.0, 0.0, 0.0, 0.5]);
    }

    #[test]
    fn order_is_a_then_b_per_joint() {
        for (i, name) in CHANNEL_NAMES.iter().enumerate() {
            let sensor = if i % 2 == 0 { 'a' } else { 'b' };
            assert_eq!(
                *name,
                format!("torque_sensor_{sensor}_{}", joint_of_channel(i) + 1)
            );
        }
    }
}
