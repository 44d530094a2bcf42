//! Frame sources, each opened by [`open`]: parquet replay (voraus-AD format), MCAP replay
//! (Sentinel's recordings and rosbag2 JointState topics) in [`replay`](ReplaySource), a live
//! ROS 2 robot ([`ros2`]: its subscription task comes with it) and, with the `sim` feature, the
//! embedded simulator ([`sim`]).
//!
//! A source hands out raw frames as they are, bad ones included: checking them is the
//! validator's job ([`crate::frames`]), so that every source is held to the same rules.

use std::sync::Arc;

use sentinel_protocol::{ChannelError, InputChannels, Rate, RobotId};

use crate::config::SourceConfig;
use crate::live::LiveView;

mod replay;
pub mod ros2;
pub mod sim;

pub use replay::ReplaySource;
pub use ros2::{Ros2Metrics, Ros2Source};
pub use sim::SimControl;
#[cfg(feature = "sim")]
pub use sim::{SimCommands, SimSource};

/// Why a source could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The parquet file could not be read.
    #[error("parquet source: {0}")]
    Parquet(#[from] sentinel_dataset::VorausError),
    /// The MCAP file could not be read.
    #[error("mcap source: {0}")]
    Mcap(#[from] sentinel_dataset::recording::RecordingError),
    /// The file holds no frames for this robot.
    #[error("{path}: no frames{detail}")]
    Empty {
        /// The file.
        path: String,
        /// Which robot was looked for, if that mattered.
        detail: String,
    },
    /// The file lacks a channel the agent's inputs name (e.g. a recording without kinematics).
    #[error("{path}: {source}")]
    Channels {
        /// The file.
        path: String,
        /// Which channel.
        source: ChannelError,
    },
    /// The rosbag2 recording could not be read.
    #[error("rosbag2 source: {0}")]
    Rosbag(#[from] sentinel_ros2::rosbag::RosbagError),
    /// The ROS 2 source's topic or session config is unusable.
    #[error("ros2 source: {0}")]
    Ros2(String),
    /// The config asks for the simulator, but this agent was built without it.
    #[error("source kind `sim` needs an agent built with the `sim` feature (the default)")]
    NoSimulator,
}

/// What a source has next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    /// A frame (its values written to the caller's buffer).
    Frame {
        /// Robot clock, ns.
        timestamp_ns: u64,
        /// Frames of the stream's grid missing right before it (a gap in a ROS 2 robot's
        /// messages): no window may span them.
        missing_before: u64,
    },
    /// Nothing yet (a live source waiting for its robot); ask again.
    Idle,
    /// The source has ended.
    Ended,
}

impl Next {
    /// A frame right after the previous one.
    pub fn frame(timestamp_ns: u64) -> Next {
        Next::Frame {
            timestamp_ns,
            missing_before: 0,
        }
    }
}

/// A stream of raw frames.
pub trait FrameSource: Send {
    /// Writes the next frame's values into `out` (cleared first) and says what it is. A live
    /// source returns [`Next::Idle`] after a short wait rather than block for ever.
    fn next_frame(&mut self, out: &mut Vec<f32>) -> Next;

    /// Whether frames arrive at the robot's own pace (a live robot): not paced by the agent.
    fn is_live(&self) -> bool {
        false
    }

    /// The robot's joint names in axis order, once the source knows them (ROS 2 sources).
    fn joints(&self) -> Option<&[String]> {
        None
    }
}

/// A source, and for a live ROS 2 robot the task that feeds it from its Zenoh subscription
/// (whoever runs the source aborts it at shutdown).
pub struct Opened {
    /// The frames.
    pub frames: Box<dyn FrameSource>,
    /// A live source's subscription task.
    pub feed: Option<tokio::task::JoinHandle<()>>,
}

/// What opening a source needs besides its config.
pub struct SourceContext<'a> {
    /// The robot.
    pub robot: &'a RobotId,
    /// The frame rate frames are delivered at.
    pub rate: Rate,
    /// The channels every frame holds.
    pub inputs: &'a InputChannels,
    /// The simulator's first timestamp, ns.
    pub start_ns: u64,
    /// Steers the simulator (replays ignore it).
    pub control: SimControl,
    /// A live ROS 2 source's metrics and the view it reports unmonitorable data to (`None`
    /// for other sources).
    pub ros2: Option<(Ros2Metrics, Arc<LiveView>)>,
}

/// Opens the configured source delivering frames of `ctx.inputs`. A live ROS 2 source starts
/// its subscription task here, so it must be called inside the agent's tokio runtime.
pub fn open(config: &SourceConfig, ctx: &SourceContext<'_>) -> Result<Opened, SourceError> {
    if let SourceConfig::Ros2(ros2) = config {
        return ros2::open(ros2, ctx);
    }
    let (robot, rate, inputs, start_ns) = (ctx.robot, ctx.rate, ctx.inputs, ctx.start_ns);
    let control = ctx.control.clone();
    let frames: Box<dyn FrameSource> = match config {
        #[cfg(feature = "sim")]
        SourceConfig::Sim {
            seed,
            wear_hours,
            anomaly_every_cycles,
        } => Box::new(
            SimSource::new(
                robot,
                *seed,
                *wear_hours,
                *anomaly_every_cycles,
                rate,
                inputs,
                start_ns,
                control,
            )
            .map_err(|source| SourceError::Channels {
                path: "the simulator".into(),
                source,
            })?,
        ),
        #[cfg(not(feature = "sim"))]
        SourceConfig::Sim { .. } => {
            let _ = (control, inputs);
            return Err(SourceError::NoSimulator);
        }
        SourceConfig::Parquet { path } => {
            Box::new(ReplaySource::parquet(path, rate, inputs, start_ns)?)
        }
        SourceConfig::Mcap {
            path,
            topic,
            joints,
        } => match topic {
            // A rosbag2 recording (named, or told apart by `SourceConfig::resolve_recording`).
            Some(topic) => Box::new(ReplaySource::rosbag(path, topic, joints.clone(), rate)?),
            None => Box::new(ReplaySource::mcap(path, robot, inputs)?),
        },
        SourceConfig::Ros2(_) => unreachable!("opened above"),
    };
    Ok(Opened { frames, feed: None })
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use sentinel_dataset::recording::Recorder;
    use sentinel_dataset::{Action, Category, Kinematics, StreamFrame};
    use sentinel_protocol::InputSet;

    fn record(path: &Path, robot: &RobotId, kinematics: Option<Kinematics>) {
        let mut recorder = Recorder::create(path, robot).unwrap();
        for i in 0..5u64 {
            recorder
                .record(&StreamFrame {
                    index: i,
                    timestamp_ns: i * 10_000_000,
                    torques: [i as f32; 12],
                    kinematics,
                    action: Action::Carry,
                    category: Category::Normal,
                })
                .unwrap();
        }
        recorder.finish().unwrap();
    }

    #[test]
    fn an_mcap_replay_delivers_the_inputs_or_names_what_the_recording_lacks() {
        let dir = tempfile::tempdir().unwrap();
        let robot = RobotId::new("arm-01").unwrap();
        let old = dir.path().join("torques-only.mcap");
        record(&old, &robot, None);
        let inputs = InputSet::TorquesKinematicsTarget.channels();
        assert!(matches!(
            ReplaySource::mcap(&old, &robot, &inputs),
            Err(SourceError::Channels {
                source: ChannelError::Missing { .. },
                ..
            })
        ));
        // The same recording serves a torque-only agent.
        let mut source = ReplaySource::mcap(&old, &robot, &InputSet::Torques.channels()).unwrap();
        let mut frame = Vec::new();
        assert_eq!(source.next_frame(&mut frame), Next::frame(0));
        assert_eq!(frame.len(), 12);

        let new = dir.path().join("with-kinematics.mcap");
        let kinematics = Kinematics {
            joint_position: [1.0; 6],
            joint_velocity: [2.0; 6],
            target_torque: [3.0; 6],
        };
        record(&new, &robot, Some(kinematics));
        // Cut short (no footer, as a recorder killed before it finished leaves it): the
        // agent replays what is whole, like the trainer reading its own store.
        let cut = dir.path().join("cut.mcap");
        let bytes = std::fs::read(&new).unwrap();
        std::fs::write(&cut, &bytes[..bytes.len() - 40]).unwrap();
        let mut source = ReplaySource::mcap(&cut, &robot, &inputs).unwrap();
        assert_eq!(source.next_frame(&mut frame), Next::frame(0));
        let mut source = ReplaySource::mcap(&new, &robot, &inputs).unwrap();
        source.next_frame(&mut frame);
        source.next_frame(&mut frame);
        assert_eq!(frame.len(), 30);
        assert_eq!(
            (frame[0], frame[12], frame[18], frame[29]),
            (1.0, 1.0, 2.0, 3.0)
        );
    }
}
