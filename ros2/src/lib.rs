//! ROS 2 messages Sentinel reads, decoded from CDR by pure functions.
//!
//! | module | what |
//! |---|---|
//! | [`joint_state`] | `sensor_msgs/msg/JointState`: names, positions, velocities and efforts of a robot's joints at one stamp |

pub mod joint_state;

pub use joint_state::{decode_joint_state, encode_joint_state, JointState, JointStateError};
