//! Messages an agent sends: torque data, alarms, status and its verdict on a model bundle.

use serde::{Deserialize, Serialize};

use crate::channels::{N_CHANNELS, N_JOINTS};
use crate::codec::{
    check_counter, check_finite, check_len, check_plausible, check_text, DecodeError,
    ExtensionReader, ExtensionWriter, InvalidMessage, Message, MessageKind,
};
use crate::ids::RobotId;
use crate::inputs::{
    is_known_channel, joint_state_channels, ChannelError, InputChannels, InputSet, MAX_AXES,
};

/// Which channels a chunk's frames hold, in order.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum ChannelLayout {
    /// The channels of a named input set, reconstructed then context
    /// ([`InputSet::channels`]): two bytes on the wire instead of ~220 (or ~500 with
    /// kinematics), which keeps a 0.5 s chunk within 2 % of the raw frame bytes.
    Set(InputSet),
    /// Any other set of channels, named in order (sources that are not a named set).
    Named(Vec<String>),
    /// A ROS 2 robot's `JointState` ([`joint_state_channels`]: efforts, positions, velocities),
    /// with its joints' names in axis order: axis 1 is the first name. The names travel so
    /// that the trainer's bundle can name them and an agent can refuse a model trained on
    /// another joint order.
    Joints(Vec<String>),
}

impl ChannelLayout {
    /// The 12 voraus-AD torque channels ([`crate::CHANNEL_NAMES`]).
    pub const STANDARD: ChannelLayout = ChannelLayout::Set(InputSet::Torques);

    /// Number of channels per frame.
    pub fn len(&self) -> usize {
        match self {
            ChannelLayout::Set(set) => set.channels().width(),
            ChannelLayout::Named(names) => names.len(),
            ChannelLayout::Joints(joints) => 3 * joints.len(),
        }
    }

    /// Whether the layout has no channels (never valid on the wire).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The channel names, in frame order.
    pub fn names(&self) -> Vec<String> {
        match self {
            ChannelLayout::Set(set) => set.channels().all().map(str::to_owned).collect(),
            ChannelLayout::Named(names) => names.clone(),
            ChannelLayout::Joints(joints) => joint_state_channels(joints.len())
                .all()
                .map(str::to_owned)
                .collect(),
        }
    }

    /// The robot's joint names, axis 1 first, where the source knows them (ROS 2).
    pub fn joints(&self) -> Option<&[String]> {
        match self {
            ChannelLayout::Joints(joints) => Some(joints),
            _ => None,
        }
    }

    /// The layout of frames holding `inputs` (a named set where there is one).
    pub fn of(inputs: &InputChannels) -> ChannelLayout {
        match InputSet::of(inputs) {
            Some(set) => ChannelLayout::Set(set),
            None => ChannelLayout::Named(inputs.all().map(str::to_owned).collect()),
        }
    }
}

/// Longest joint name, bytes (ROS 2 names are short identifiers like `shoulder_pan_joint`).
pub const MAX_JOINT_NAME_LEN: usize = 64;

/// Checks a list of joint names (a [`ChannelLayout::Joints`], a bundle's `joints`): 1 to
/// [`MAX_AXES`] names, each non-empty, at most [`MAX_JOINT_NAME_LEN`] bytes, none twice.
pub fn check_joint_names(field: &'static str, joints: &[String]) -> Result<(), InvalidMessage> {
    if joints.is_empty() || joints.len() > MAX_AXES {
        return Err(InvalidMessage::OutOfRange {
            field,
            detail: format!("{} joints, expected 1..={MAX_AXES}", joints.len()),
        });
    }
    let mut seen = std::collections::BTreeSet::new();
    for name in joints {
        check_text(field, name, MAX_JOINT_NAME_LEN)?;
        if name.is_empty() || !seen.insert(name) {
            return Err(InvalidMessage::OutOfRange {
                field,
                detail: format!("joint name {name:?} is empty or named twice"),
            });
        }
    }
    Ok(())
}

/// Most frames in one chunk: 60 s at 100 Hz. Agents send one stride (0.5 s) at a time; the
/// cap only bounds what a confused peer can make a trainer allocate per message.
pub const MAX_FRAMES_PER_CHUNK: u32 = 6000;

pub use crate::codec::{MAX_ABS_VALUE, MAX_COUNTER};

/// The highest sample rate a chunk may state, Hz (joint controllers run at 1-8 kHz).
pub const MAX_SAMPLE_RATE_HZ: f32 = 100_000.0;

/// Most channels a [`ChannelLayout::Named`] layout may have.
pub const MAX_CHANNELS: usize = 256;

/// Consecutive torque frames of one robot. Agents send each frame exactly once, in
/// stride-sized chunks; the trainer rebuilds overlapping windows from them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TorqueChunk {
    /// The robot that recorded the frames.
    pub robot: RobotId,
    /// Random id chosen when the agent process starts: `(stream, seq)` identifies a chunk
    /// across agent restarts, so the trainer's de-duplication never confuses two runs.
    pub stream: u64,
    /// Chunk sequence number within the stream, starting at 0, +1 per chunk.
    pub seq: u64,
    /// The lowest sequence number of this stream the agent still holds unacknowledged
    /// (at most `seq`). Every chunk below it was acknowledged by a trainer or dropped by the
    /// agent (and counted there), so the trainer's stored-through watermark
    /// ([`crate::StoredAck`]) may pass over what is missing below it.
    pub oldest_unacked_seq: u64,
    /// Index of the first frame in the robot's frame stream. Frames rejected at the source (NaN,
    /// wrong shape) are never sent, so a gap here tells the trainer where windows must not span.
    pub first_frame: u64,
    /// Robot clock at the first frame, in nanoseconds since the Unix epoch.
    pub timestamp_ns: u64,
    /// Sample rate of the frames, in Hz.
    pub sample_rate_hz: f32,
    /// The channels of each frame.
    pub channels: ChannelLayout,
    /// Number of frames; `frames.len() == frame_count * channels.len()`.
    pub frame_count: u32,
    /// Frame-major values: frame 0's channels, then frame 1's, and so on. Newton-metres.
    pub frames: Vec<f32>,
}

impl TorqueChunk {
    /// Frame `i` as a slice of `channels.len()` values.
    pub fn frame(&self, i: usize) -> Option<&[f32]> {
        let n = self.channels.len();
        self.frames.get(i * n..(i + 1) * n)
    }

    /// Iterates over the frames.
    pub fn iter_frames(&self) -> impl Iterator<Item = &[f32]> {
        self.frames.chunks_exact(self.channels.len().max(1))
    }
}

impl Message for TorqueChunk {
    const KIND: MessageKind = MessageKind::TorqueChunk;

    fn validate(&self) -> Result<(), InvalidMessage> {
        check_counter("seq", self.seq)?;
        if self.oldest_unacked_seq > self.seq {
            return Err(InvalidMessage::OutOfRange {
                field: "oldest_unacked_seq",
                detail: format!(
                    "{}, above the chunk's own seq {}",
                    self.oldest_unacked_seq, self.seq
                ),
            });
        }
        check_counter("first_frame", self.first_frame)?;
        check_counter("timestamp_ns", self.timestamp_ns)?;
        if !(self.sample_rate_hz > 0.0 && self.sample_rate_hz <= MAX_SAMPLE_RATE_HZ) {
            return Err(InvalidMessage::OutOfRange {
                field: "sample_rate_hz",
                detail: format!(
                    "{} Hz, expected above 0 and at most {MAX_SAMPLE_RATE_HZ}",
                    self.sample_rate_hz
                ),
            });
        }
        if let ChannelLayout::Named(names) = &self.channels {
            if names.is_empty() || names.len() > MAX_CHANNELS {
                return Err(InvalidMessage::OutOfRange {
                    field: "channels",
                    detail: format!("{} channels, expected 1..={MAX_CHANNELS}", names.len()),
                });
            }
            let mut seen = std::collections::BTreeSet::new();
            for name in names {
                check_text("channels", name, 64)?;
                if !is_known_channel(name) {
                    return Err(ChannelError::Unknown { name: name.clone() }.into());
                }
                if !seen.insert(name) {
                    return Err(ChannelError::Duplicate { name: name.clone() }.into());
                }
            }
        }
        if let ChannelLayout::Joints(joints) = &self.channels {
            check_joint_names("channels", joints)?;
        }
        if self.frame_count == 0 || self.frame_count > MAX_FRAMES_PER_CHUNK {
            return Err(InvalidMessage::OutOfRange {
                field: "frame_count",
                detail: format!(
                    "{} frames, expected 1..={MAX_FRAMES_PER_CHUNK}",
                    self.frame_count
                ),
            });
        }
        check_len(
            "frames",
            self.frame_count as usize * self.channels.len(),
            self.frames.len(),
        )?;
        check_plausible("frames", &self.frames, MAX_ABS_VALUE)
    }
}

/// Whether an alarm starts or ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum AlarmState {
    /// The score stayed above the threshold for the policy's number of windows.
    Raised,
    /// The score stayed below the threshold for the policy's number of windows.
    Cleared,
}

/// An alarm raised or cleared by an agent, for the window that decided it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlarmEvent {
    /// The robot.
    pub robot: RobotId,
    /// Raised or cleared.
    pub state: AlarmState,
    /// Robot clock at the window's first frame, ns since the Unix epoch.
    pub window_start_ns: u64,
    /// Robot clock at the window's last frame, ns since the Unix epoch.
    pub window_end_ns: u64,
    /// Anomaly score `(e - mu) / sigma` of the deciding window.
    pub score: f32,
    /// The threshold in force.
    pub threshold: f32,
    /// Each channel's share of the window's L1 error, in channel order; sums to 1 unless the
    /// error is zero. [`AlarmEvent::joint_contributions`] folds them per joint.
    pub channel_contributions: Vec<f32>,
    /// Version of the model that scored the window.
    pub model_version: u64,
}

impl AlarmEvent {
    /// Each joint's share of the error (its A and B channels added).
    pub fn joint_contributions(&self) -> [f32; N_JOINTS] {
        crate::channels::joint_shares(&self.channel_contributions)
    }
}

impl Message for AlarmEvent {
    const KIND: MessageKind = MessageKind::AlarmEvent;

    fn validate(&self) -> Result<(), InvalidMessage> {
        check_counter("window_end_ns", self.window_end_ns)?;
        if self.window_end_ns < self.window_start_ns {
            return Err(InvalidMessage::OutOfRange {
                field: "window_end_ns",
                detail: format!(
                    "window ends at {} ns, before it starts at {} ns",
                    self.window_end_ns, self.window_start_ns
                ),
            });
        }
        check_finite("score", &[self.score])?;
        check_finite("threshold", &[self.threshold])?;
        check_len(
            "channel_contributions",
            N_CHANNELS,
            self.channel_contributions.len(),
        )?;
        check_finite("channel_contributions", &self.channel_contributions)?;
        if let Some(bad) = self
            .channel_contributions
            .iter()
            .find(|s| !(0.0..=1.0).contains(*s))
        {
            return Err(InvalidMessage::OutOfRange {
                field: "channel_contributions",
                detail: format!("share {bad}, expected 0..=1"),
            });
        }
        Ok(())
    }
}

/// What an agent is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum AgentState {
    /// No model yet: the agent only streams data for the trainer.
    Learning,
    /// A verified model scores every window.
    Scoring,
    /// The source delivers data no model can score (a ROS 2 robot whose JointState has no
    /// effort): the robot is not monitored until it does.
    Unmonitorable,
}

/// Longest free-text field (agent version, rejection detail), in bytes.
pub const MAX_TEXT_LEN: usize = 1024;

/// `text` cut to [`MAX_TEXT_LEN`] bytes on a character boundary, so it fits any free-text
/// field (an error message may be longer, and may not be ASCII).
pub fn clip_text(mut text: String) -> String {
    if text.len() > MAX_TEXT_LEN {
        let mut end = MAX_TEXT_LEN;
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        text.truncate(end);
    }
    text
}

/// Periodic agent status, published next to the liveliness token.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentStatus {
    /// The robot.
    pub robot: RobotId,
    /// Robot clock when the status was taken, ns since the Unix epoch.
    pub timestamp_ns: u64,
    /// Learning or scoring.
    pub state: AgentState,
    /// Version of the model in use, if any.
    pub model_version: Option<u64>,
    /// Windows scored since the agent started.
    pub windows_scored: u64,
    /// Whether an alarm is active.
    pub alarm_active: bool,
    /// Score of the last window, if one was scored.
    pub last_score: Option<f32>,
    /// Frames published since start.
    pub frames_published: u64,
    /// Frames rejected at the source (NaN, wrong shape, time going backwards).
    pub frames_invalid: u64,
    /// Frames held in the offline buffer, waiting for the router.
    pub frames_buffered: u64,
    /// Frames dropped because the offline buffer was full.
    pub frames_dropped: u64,
    /// The agent's software version.
    pub agent_version: String,
    /// The format the agent would need to run the newest model it was offered, when that is
    /// newer than it speaks ("needs upgrade"); `None` when it runs what it is given. Format 7.
    #[serde(skip)]
    pub needs_format: Option<u8>,
}

impl Message for AgentStatus {
    const KIND: MessageKind = MessageKind::AgentStatus;

    fn validate(&self) -> Result<(), InvalidMessage> {
        if let Some(score) = self.last_score {
            check_finite("last_score", &[score])?;
        }
        check_text("agent_version", &self.agent_version, MAX_TEXT_LEN)
    }

    fn write_extensions(&self, fields: &mut ExtensionWriter) {
        fields.field(7, &self.needs_format);
    }

    fn read_extensions(&mut self, fields: &mut ExtensionReader<'_>) -> Result<(), DecodeError> {
        if let Some(needs_format) = fields.field()? {
            self.needs_format = needs_format;
        }
        Ok(())
    }
}

crate::vocabulary! {
    /// Why an agent refused a bundle. Mirrors [`crate::BundleError::reason`] plus the agent-side
    /// failures that happen after verification.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
    pub enum RejectReason("rejection reason") {
        /// The payload is not a well-formed bundle.
        Malformed => "malformed",
        /// Signed by a key the agent does not trust.
        UntrustedKey => "untrusted_key",
        /// The signature does not match manifest and weights.
        BadSignature => "bad_signature",
        /// Built for another robot.
        WrongRobot => "wrong_robot",
        /// Not newer than the agent's minimum version.
        StaleVersion => "stale_version",
        /// The manifest is inconsistent (channels, window, calibration).
        BadManifest => "bad_manifest",
        /// A required tensor is absent.
        MissingTensor => "missing_tensor",
        /// A tensor the architecture does not have.
        UnexpectedTensor => "unexpected_tensor",
        /// A tensor has the wrong shape or dtype.
        WrongShape => "wrong_shape",
        /// A MAF weight is non-zero where its mask is zero.
        MaskViolation => "mask_violation",
        /// A weight is NaN or infinite.
        NonFinite => "non_finite",
        /// Verified, but this agent cannot run it (e.g. another window length or rate).
        Incompatible => "incompatible",
        /// Verified, but the agent could not store it.
        Persist => "persist",
        /// Built for another fleet.
        WrongFleet => "wrong_fleet",
        /// Signed and for this robot, but its manifest needs a newer format than the agent
        /// speaks: the agent keeps the model it runs until it is upgraded. Format 7.
        NeedsUpgrade => "needs_upgrade",
    }
}

/// An agent's verdict on a bundle.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum AckVerdict {
    /// Verified, stored and swapped in.
    Accepted,
    /// Refused; the previous model keeps scoring.
    Rejected {
        /// Stable reason code.
        reason: RejectReason,
        /// Human-readable detail (the error message), at most [`MAX_TEXT_LEN`] bytes.
        detail: String,
    },
}

/// Sent by an agent for every bundle it receives.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelAck {
    /// The robot.
    pub robot: RobotId,
    /// The bundle version the verdict is about (0 when the bundle was too broken to read one).
    pub version: u64,
    /// Accepted or rejected with a reason.
    pub verdict: AckVerdict,
}

impl Message for ModelAck {
    const KIND: MessageKind = MessageKind::ModelAck;

    fn required_format(&self) -> u8 {
        match self.verdict {
            AckVerdict::Rejected {
                reason: RejectReason::NeedsUpgrade,
                ..
            } => 7,
            _ => crate::codec::OLDEST_FORMAT,
        }
    }

    fn validate(&self) -> Result<(), InvalidMessage> {
        match &self.verdict {
            AckVerdict::Accepted => Ok(()),
            AckVerdict::Rejected { detail, .. } => check_text("detail", detail, MAX_TEXT_LEN),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_clipped_on_a_character_boundary() {
        assert_eq!(clip_text("short".into()), "short");
        // 'é' is two bytes: 1023 of 'a' and then 'é' straddles the limit.
        let long = format!("{}é and more", "a".repeat(MAX_TEXT_LEN - 1));
        let clipped = clip_text(long);
        assert_eq!(clipped.len(), MAX_TEXT_LEN - 1);
        assert!(clipped.chars().all(|c| c == 'a'));
    }
}
