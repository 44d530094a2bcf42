//! Physics simulator of a fleet of 6-axis arms doing pick-and-place, with the 12 voraus-AD
//! anomaly types.
//!
//! - [`arm`]: DH kinematics and recursive Newton-Euler inverse dynamics of a UR5e-class cobot.
//! - [`drive`]: friction (Coulomb, viscous, Stribeck), gear and motor, the two torque sensors.
//! - [`fixture`]: the pedestal as a lightly damped spring (a build's resonance).
//! - [`trajectory`]: the pick-and-place cycle (minimum-jerk segments, `action` labels).
//! - [`anomaly`]: the 12 categories as physical mechanisms with a severity.
//! - [`robot`]: one robot's build and the frame-by-frame simulation of its cycles.
//! - [`fleet`]: how a simulated fleet's robots are named and seeded.
//! - [`preset`]: named spreads a fleet is drawn from (`home`, `builds`, `sensing`, `wide`).
//! - [`stream`]: a robot as an endless, optionally real-time, frame source (agent and demo).
//! - [`voraus`]: the voraus-AD signals of a simulated frame; simulated sets written as parquet.
//! - [`dataset`]: voraus-AD-shaped train/test sets.
//!
//! File formats, label codes and ranking metrics are `sentinel_dataset`'s.
//!
//! Everything is seeded: the same seed gives the same bytes.

pub mod anomaly;
pub mod arm;
pub mod dataset;
pub mod drive;
pub mod fixture;
pub mod fleet;
pub mod preset;
pub mod robot;
pub mod stream;
pub mod trajectory;
pub mod voraus;

pub use anomaly::{Anomaly, Category};
pub use fleet::{fleet_robot, FleetRobot};
pub use preset::Preset;
pub use robot::{Frame, RobotProfile, RobotSim, Sample, SimOptions};
pub use stream::{CycleStart, FrameStream, Pacing, StreamFrame};
