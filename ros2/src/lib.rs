//! ROS 2 robots for Sentinel: `sensor_msgs/msg/JointState` from CDR, where a robot's topic is
//! on Zenoh, what rmw_zenoh's attachments say about lost messages, JointState messages turned
//! into model frames, and rosbag2 MCAP recordings. All of it pure functions and small structs;
//! the agent's ROS 2 source is the thin network shell around them.
//!
//! | module | what |
//! |---|---|
//! | [`joint_state`] | `sensor_msgs/msg/JointState`: names, positions, velocities and efforts of a robot's joints at one stamp |
//! | [`keys`] | the key expression of a topic under rmw_zenoh or zenoh-bridge-ros2dds |
//! | [`attachment`] | rmw_zenoh's per-sample attachment (sequence number, source timestamp, publisher GID) and the loss count from it |
//! | [`sampling`] | joint names to axes, and the robot's message rate to the model's frame grid by the stamps (gaps stay gaps) |
//! | [`rosbag`] | the JointState messages of one topic of a rosbag2 MCAP recording |

pub mod attachment;
pub mod joint_state;
pub mod keys;
pub mod rosbag;
pub mod sampling;

pub use attachment::{decode_attachment, encode_attachment, Attachment, LossCounter};
pub use joint_state::{decode_joint_state, encode_joint_state, JointState, JointStateError};
pub use keys::{KeyLayout, TopicAddress, TopicError};
pub use sampling::{Accepted, JointStateSampler, SampleError, Sampled};
