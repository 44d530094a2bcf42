//! Sentinel's data sets: the files robots' data is kept in and the measures every detector is
//! judged by. Depends on `sentinel-protocol` and `sentinel-ros2`; the simulator, the model, the agent's replay
//! sources and the CLI read and write data through it.
//!
//! - [`voraus`]: voraus-AD parquet, reader ([`voraus::read`] loads the real files unchanged) and
//!   writer (any [`voraus::SignalSource`]); [`VorausSample`], the sample type every consumer uses.
//! - [`frames`]: [`Frames`], a recording's frames of reconstructed and context channels.
//! - [`recording`]: MCAP recordings of a robot's labelled frame stream ([`StreamFrame`]).
//! - [`rosbag`]: a ROS 2 robot's rosbag2 recordings as samples, and labelled sets of them.
//! - [`mod@reference`]: the per-cycle rest reference that takes sensor offset drift off torques.
//! - [`labels`]: the anomaly [`Category`] codes and the task phase [`Action`] codes.
//! - [`ranking`]: AUROC, average precision, ROC points.
//! - [`baseline`]: the per-time-step z-score baseline the model must beat.
//!
//! # Example
//! ```no_run
//! use sentinel_dataset::{baseline, voraus, Rate};
//!
//! let samples = voraus::read("arm-01.parquet".as_ref(), Rate::Hz100)?;
//! println!("z-score baseline: {:.1} % mean AUROC", 100.0 * baseline::evaluate(&samples).mean());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod baseline;
pub mod frames;
pub mod labels;
pub mod ranking;
pub mod recording;
pub mod reference;
pub mod rosbag;
pub mod voraus;

pub use frames::Frames;
pub use labels::{Action, Category};
pub use recording::{FrameSelector, Kinematics, StreamFrame};
pub use sentinel_protocol::Rate;
pub use voraus::{VorausError, VorausSample};
