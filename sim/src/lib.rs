//! Physics simulator of a fleet of 6-axis arms doing pick-and-place, with the 12 voraus-AD
//! anomaly types.
//!
//! - [`arm`]: DH kinematics and recursive Newton-Euler inverse dynamics of a UR5e-class cobot.
//! - [`drive`]: friction (Coulomb, viscous, Stribeck), gear and motor, the two torque sensors.
//! - [`trajectory`]: the pick-and-place cycle (minimum-jerk segments, `action` labels).
//! - [`anomaly`]: the 12 categories as physical mechanisms with a severity.
//! - [`robot`]: one robot's build and the frame-by-frame simulation of its cycles.
//! - [`stream`]: a robot as an endless, optionally real-time, frame source (agent and demo).
//! - [`recording`]: MCAP recordings of a frame stream (JSON Schema, zstd), writer and reader.
//! - [`voraus`]: voraus-AD parquet writer and reader (loads the real files unchanged).
//! - [`dataset`]: voraus-AD-shaped train/test sets; [`baseline`]: the z-score baseline and AUROC.
//!
//! Everything is seeded: the same seed gives the same bytes.

pub mod anomaly;
pub mod arm;
pub mod baseline;
pub mod dataset;
pub mod drive;
pub mod recording;
pub mod robot;
pub mod stream;
pub mod trajectory;
pub mod voraus;

pub use anomaly::{Anomaly, Category};
pub use robot::{Frame, RobotProfile, RobotSim, Sample, SimOptions};
pub use stream::{FrameStream, Pacing, StreamFrame};
