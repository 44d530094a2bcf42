//! Frame sources: parquet replay (voraus-AD format), MCAP replay (Sentinel's recordings and
//! rosbag2 JointState topics), a live ROS 2 robot ([`crate::ros2_source`]) and, with the `sim`
//! feature, the embedded simulator ([`crate::sim_source`]).
//!
//! A source hands out raw frames as they are, bad ones included: checking them is the
//! validator's job ([`crate::frames`]), so that every source is held to the same rules.

use std::path::Path;

use sentinel_dataset::{FrameSelector, Frames};
use sentinel_protocol::{ChannelError, InputChannels, Rate, RobotId};

use crate::config::SourceConfig;
pub use crate::sim_source::SimControl;
#[cfg(feature = "sim")]
pub use crate::sim_source::{SimCommands, SimSource};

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

/// A finite list of frames replayed in order (parquet and MCAP sources load their file once).
pub struct ReplaySource {
    frames: Frames,
    timestamps: Vec<u64>,
    /// Grid index of each frame, where the stream has gaps (rosbag2 replays); `None`:
    /// consecutive.
    indices: Option<Vec<u64>>,
    joints: Option<Vec<String>>,
    next: usize,
}

impl ReplaySource {
    /// Replays `frames` with the given timestamps.
    pub fn new(frames: Frames, timestamps: Vec<u64>) -> ReplaySource {
        ReplaySource {
            frames,
            timestamps,
            indices: None,
            joints: None,
            next: 0,
        }
    }

    /// The `topic` of a rosbag2 recording: its JointState messages mapped to `joints` (`None`:
    /// the first message's order) and resampled to `rate` exactly as a live ROS 2 source
    /// does, gaps included.
    pub fn rosbag(
        path: &Path,
        topic: &str,
        joints: Option<Vec<String>>,
        rate: Rate,
    ) -> Result<ReplaySource, SourceError> {
        let read = sentinel_ros2::rosbag::read_joint_states(path, topic)?;
        for (reason, count) in &read.refused {
            tracing::warn!(path = %path.display(), reason, count, "rosbag2 messages skipped");
        }
        let resampled = sentinel_ros2::sampling::resample(
            &read.messages,
            joints,
            sentinel_protocol::N_JOINTS,
            rate.hz(),
            sentinel_ros2::sampling::DEFAULT_MAX_GAP_NS,
        );
        for (reason, count) in &resampled.refused {
            tracing::warn!(path = %path.display(), reason, count, "rosbag2 messages not sampled");
        }
        let Some(joints) = resampled.joints.filter(|_| !resampled.frames.is_empty()) else {
            return Err(SourceError::Empty {
                path: path.display().to_string(),
                detail: format!(" on {topic} that can be sampled"),
            });
        };
        tracing::info!(path = %path.display(), topic, ?joints, frames = resampled.frames.len(), "rosbag2 replay: joints in axis order");
        let n = joints.len();
        let mut frames = Frames::new(n, 2 * n);
        let mut timestamps = Vec::with_capacity(resampled.frames.len());
        let mut indices = Vec::with_capacity(resampled.frames.len());
        for f in &resampled.frames {
            frames.push(&f.values);
            timestamps.push(f.timestamp_ns);
            indices.push(f.index);
        }
        Ok(ReplaySource {
            frames,
            timestamps,
            indices: Some(indices),
            joints: Some(joints),
            next: 0,
        })
    }

    /// The `inputs` of every sample of a voraus-AD-format file back to back at `rate`, the
    /// clock starting at `start_ns` (the file's per-sample times restart at 0, a live stream's
    /// do not).
    pub fn parquet(
        path: &Path,
        rate: Rate,
        inputs: &InputChannels,
        start_ns: u64,
    ) -> Result<ReplaySource, SourceError> {
        let samples = sentinel_dataset::voraus::read_inputs(path, rate, inputs)?;
        let mut frames = Frames::new(inputs.n_reconstructed(), inputs.n_context());
        for s in &samples {
            for f in s.frames.iter() {
                frames.push(f);
            }
        }
        if frames.is_empty() {
            return Err(SourceError::Empty {
                path: path.display().to_string(),
                detail: String::new(),
            });
        }
        let period = 1e9 / rate.hz() as f64;
        let timestamps = (0..frames.len())
            .map(|i| start_ns + (i as f64 * period).round() as u64)
            .collect();
        Ok(ReplaySource::new(frames, timestamps))
    }

    /// The `inputs` of the frames `robot` recorded in an MCAP file, with their recorded
    /// timestamps.
    pub fn mcap(
        path: &Path,
        robot: &RobotId,
        inputs: &InputChannels,
    ) -> Result<ReplaySource, SourceError> {
        let channels = |source| SourceError::Channels {
            path: path.display().to_string(),
            source,
        };
        let selector = FrameSelector::new(inputs).map_err(channels)?;
        let mut frames = Frames::new(inputs.n_reconstructed(), inputs.n_context());
        let mut timestamps = Vec::new();
        let mut values = Vec::with_capacity(inputs.width());
        let recording = sentinel_dataset::recording::read_recording(path)?;
        if let Some(why) = &recording.truncated {
            tracing::warn!(path = %path.display(), why, "the recording ends early; replaying its whole records");
        }
        for (_, f) in recording.frames.into_iter().filter(|(r, _)| r == robot) {
            selector.fill(&f, 1.0, &mut values).map_err(channels)?;
            frames.push(&values);
            timestamps.push(f.timestamp_ns);
        }
        if frames.is_empty() {
            return Err(SourceError::Empty {
                path: path.display().to_string(),
                detail: format!(" of robot {robot}"),
            });
        }
        Ok(ReplaySource::new(frames, timestamps))
    }
}

impl FrameSource for ReplaySource {
    fn next_frame(&mut self, out: &mut Vec<f32>) -> Next {
        let i = self.next;
        if i >= self.frames.len() {
            return Next::Ended;
        }
        out.clear();
        out.extend_from_slice(self.frames.frame(i));
        self.next += 1;
        let missing_before = match &self.indices {
            Some(indices) if i > 0 => indices[i] - indices[i - 1] - 1,
            _ => 0,
        };
        Next::Frame {
            timestamp_ns: self.timestamps[i],
            missing_before,
        }
    }

    fn joints(&self) -> Option<&[String]> {
        self.joints.as_deref()
    }
}

/// Opens the configured source delivering frames of `inputs`. `control` steers the simulator
/// (ignored by replays). A live ROS 2 source is opened by the runtime
/// ([`crate::ros2_source`]), which owns its network shell.
pub fn open(
    config: &SourceConfig,
    robot: &RobotId,
    rate: Rate,
    inputs: &InputChannels,
    start_ns: u64,
    control: SimControl,
) -> Result<Box<dyn FrameSource>, SourceError> {
    Ok(match config {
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
        SourceConfig::Ros2(_) => {
            return Err(SourceError::Ros2(
                "a live ROS 2 source is opened with its session (ros2_source::open)".into(),
            ))
        }
    })
}

#[cfg(test)]
mod tests {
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
