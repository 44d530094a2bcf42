//! Replays of recorded files: voraus-AD parquet, Sentinel's MCAP recordings and rosbag2
//! JointState topics, each loaded once and handed out frame by frame.

use std::path::Path;

use sentinel_dataset::{FrameSelector, Frames};
use sentinel_protocol::{InputChannels, Rate, RobotId};

use super::{FrameSource, Next, SourceError};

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
