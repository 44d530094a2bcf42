//! MCAP recordings of a robot's frame stream.
//!
//! Schema: JSON Schema (`jsonschema` schema encoding, `json` message encoding), one message per
//! frame on topic `/sentinel/<robot>/torques`, zstd-compressed chunks. Why JSON rather than ROS 2
//! `sensor_msgs/JointState` CDR: our frame is 12 torque channels (two sensors per joint), which
//! JointState can only carry by abusing `effort` with 12 made-up joint names, and CDR needs a ROS
//! message definition to decode. JSON with a schema is self-describing: Foxglove plots
//! `torques[3]` directly and any MCAP reader decodes it with a JSON parser; zstd takes most of
//! the text overhead back. Joint positions, velocities and target torques ride along as optional
//! arrays (the model's context channels); recordings without them still read. The channel order is stored in the channel metadata
//! (`channel_order`) and in the schema's description.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use sentinel_protocol::{
    ChannelError, InputChannels, RobotId, CHANNEL_NAMES, N_CHANNELS, N_JOINTS,
};
use serde::{Deserialize, Serialize};

use crate::labels::{Action, Category};

/// One labelled frame of a robot's stream: what a recording holds and the simulator streams.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamFrame {
    /// Index in the robot's stream, from 0.
    pub index: u64,
    /// Robot clock, ns since the stream's epoch (the stream's `start_ns`).
    pub timestamp_ns: u64,
    /// The 12 torque channels (A1, B1, …, A6, B6), N m.
    pub torques: [f32; N_CHANNELS],
    /// Joint positions, velocities and target torques, where the stream has them (recordings
    /// made before they existed do not).
    pub kinematics: Option<Kinematics>,
    /// Task phase.
    pub action: Action,
    /// Category of the cycle the frame belongs to (12 = normal).
    pub category: Category,
}

/// What the controller knows besides the torques: the context a model can be conditioned on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Kinematics {
    /// Joint positions, rad, joints 1..6.
    pub joint_position: [f32; N_JOINTS],
    /// Joint velocities, rad/s.
    pub joint_velocity: [f32; N_JOINTS],
    /// The controller's target (feed-forward) torques, N m.
    pub target_torque: [f32; N_JOINTS],
}

/// Where one input channel sits in a [`StreamFrame`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Column {
    Torque(usize),
    Position(usize),
    Velocity(usize),
    Target(usize),
}

/// Picks a model's input channels out of stream frames, by name, resolved once.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameSelector {
    columns: Vec<Column>,
    n_reconstructed: usize,
}

impl FrameSelector {
    /// A selector for `inputs`; a channel a stream frame never carries is
    /// [`ChannelError::Missing`].
    pub fn new(inputs: &InputChannels) -> Result<FrameSelector, ChannelError> {
        let columns = inputs
            .all()
            .map(|name| {
                let missing = || ChannelError::Missing { name: name.into() };
                if let Some(c) = CHANNEL_NAMES.iter().position(|n| *n == name) {
                    return Ok(Column::Torque(c));
                }
                let (signal, axis) = name.rsplit_once('_').ok_or_else(missing)?;
                let joint = axis
                    .parse::<usize>()
                    .ok()
                    .and_then(|a| a.checked_sub(1))
                    .filter(|j| *j < N_JOINTS)
                    .ok_or_else(missing)?;
                match signal {
                    "joint_position" => Ok(Column::Position(joint)),
                    "joint_velocity" => Ok(Column::Velocity(joint)),
                    "target_torque" => Ok(Column::Target(joint)),
                    // A ROS 2 JointState's effort is the joint's torque: of a voraus-AD arm's
                    // two sensors, the joint-side one (A).
                    "joint_effort" => Ok(Column::Torque(2 * joint)),
                    _ => Err(missing()),
                }
            })
            .collect::<Result<_, _>>()?;
        Ok(FrameSelector {
            columns,
            n_reconstructed: inputs.n_reconstructed(),
        })
    }

    /// Whether it reads anything besides the torques.
    pub fn needs_kinematics(&self) -> bool {
        self.columns.iter().any(|c| !matches!(c, Column::Torque(_)))
    }

    /// Writes the selected values of `frame` into `out` (cleared first), scaling the
    /// reconstructed channels by `gain` (the simulator's sensor drift); `Missing` when the
    /// frame has no kinematics but the selection needs them.
    pub fn fill(
        &self,
        frame: &StreamFrame,
        gain: f32,
        out: &mut Vec<f32>,
    ) -> Result<(), ChannelError> {
        out.clear();
        for (i, column) in self.columns.iter().enumerate() {
            let kinematics = || {
                frame.kinematics.as_ref().ok_or(ChannelError::Missing {
                    name: "joint_position/joint_velocity/target_torque".into(),
                })
            };
            let v = match *column {
                Column::Torque(c) => frame.torques[c],
                Column::Position(j) => kinematics()?.joint_position[j],
                Column::Velocity(j) => kinematics()?.joint_velocity[j],
                Column::Target(j) => kinematics()?.target_torque[j],
            };
            out.push(if i < self.n_reconstructed {
                v * gain
            } else {
                v
            });
        }
        Ok(())
    }
}

/// Schema name of a frame message.
pub const SCHEMA_NAME: &str = "sentinel.TorqueFrame";

/// One frame as written to MCAP.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FrameMessage {
    robot: String,
    index: u64,
    timestamp_ns: u64,
    action: u8,
    category: u8,
    torques: [f32; N_CHANNELS],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    joint_position: Option<[f32; N_JOINTS]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    joint_velocity: Option<[f32; N_JOINTS]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    target_torque: Option<[f32; N_JOINTS]>,
}

/// The JSON Schema of one frame message (the JSON each MCAP message holds).
pub fn frame_schema() -> serde_json::Value {
    serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": SCHEMA_NAME,
        "description": format!(
            "One 100 Hz frame of a Sentinel robot. torques are N m in channel order {}.",
            CHANNEL_NAMES.join(", ")
        ),
        "type": "object",
        "additionalProperties": false,
        "required": ["robot", "index", "timestamp_ns", "action", "category", "torques"],
        "properties": {
            "robot": {"type": "string", "description": "robot id"},
            "index": {"type": "integer", "minimum": 0, "description": "frame index in the robot's stream"},
            "timestamp_ns": {"type": "integer", "minimum": 0, "description": "robot clock, ns since the Unix epoch"},
            "action": {"type": "integer", "minimum": 0, "maximum": 8, "description": "task phase (sentinel_dataset::Action)"},
            "category": {"type": "integer", "minimum": 0, "maximum": 12, "description": "voraus-AD category of the cycle, 12 = normal"},
            "torques": {"type": "array", "items": {"type": "number"}, "minItems": N_CHANNELS, "maxItems": N_CHANNELS},
            "joint_position": {"type": "array", "items": {"type": "number"}, "minItems": N_JOINTS, "maxItems": N_JOINTS, "description": "rad, joints 1..6 (optional)"},
            "joint_velocity": {"type": "array", "items": {"type": "number"}, "minItems": N_JOINTS, "maxItems": N_JOINTS, "description": "rad/s (optional)"},
            "target_torque": {"type": "array", "items": {"type": "number"}, "minItems": N_JOINTS, "maxItems": N_JOINTS, "description": "the controller's feed-forward torque, N m (optional)"}
        }
    })
}

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// File system.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The MCAP layer.
    #[error("{path}: mcap: {detail}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// What failed.
        detail: String,
    },
    /// A message on our topic is not a valid frame.
    #[error("{path}: message {sequence} is not a {SCHEMA_NAME}: {detail}")]
    Message {
        /// The file.
        path: PathBuf,
        /// Its sequence number.
        sequence: u32,
        /// What is wrong.
        detail: String,
    },
}

/// Writes one robot's frames to an MCAP file.
pub struct Recorder {
    writer: mcap::Writer<BufWriter<File>>,
    channel: u16,
    robot: RobotId,
    sequence: u32,
    path: PathBuf,
}

impl Recorder {
    /// Creates `path` for `robot`'s frames.
    pub fn create(path: &Path, robot: &RobotId) -> Result<Recorder, RecordingError> {
        let mcap_err = |e: mcap::McapError| RecordingError::Mcap {
            path: path.to_owned(),
            detail: e.to_string(),
        };
        let file = File::create(path).map_err(|source| RecordingError::Io {
            path: path.to_owned(),
            source,
        })?;
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .create(BufWriter::new(file))
            .map_err(mcap_err)?;
        let schema = serde_json::to_vec(&frame_schema()).expect("a JSON value serializes");
        let schema_id = writer
            .add_schema(SCHEMA_NAME, "jsonschema", &schema)
            .map_err(mcap_err)?;
        let metadata = BTreeMap::from([
            ("robot".to_owned(), robot.to_string()),
            ("channel_order".to_owned(), CHANNEL_NAMES.join(",")),
        ]);
        let channel = writer
            .add_channel(schema_id, &topic(robot), "json", &metadata)
            .map_err(mcap_err)?;
        Ok(Recorder {
            writer,
            channel,
            robot: robot.clone(),
            sequence: 0,
            path: path.to_owned(),
        })
    }

    /// Appends a frame.
    pub fn record(&mut self, frame: &StreamFrame) -> Result<(), RecordingError> {
        let message = FrameMessage {
            robot: self.robot.to_string(),
            index: frame.index,
            timestamp_ns: frame.timestamp_ns,
            action: frame.action as u8,
            category: frame.category as u8,
            torques: frame.torques,
            joint_position: frame.kinematics.map(|k| k.joint_position),
            joint_velocity: frame.kinematics.map(|k| k.joint_velocity),
            target_torque: frame.kinematics.map(|k| k.target_torque),
        };
        let data = serde_json::to_vec(&message).expect("a frame message serializes");
        let header = mcap::records::MessageHeader {
            channel_id: self.channel,
            sequence: self.sequence,
            log_time: frame.timestamp_ns,
            publish_time: frame.timestamp_ns,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.writer
            .write_to_known_channel(&header, &data)
            .map_err(|e| RecordingError::Mcap {
                path: self.path.clone(),
                detail: e.to_string(),
            })
    }

    /// Writes the summary and closes the file.
    pub fn finish(mut self) -> Result<(), RecordingError> {
        self.writer.finish().map_err(|e| RecordingError::Mcap {
            path: self.path.clone(),
            detail: e.to_string(),
        })?;
        Ok(())
    }
}

/// The topic of a robot's frames.
pub fn topic(robot: &RobotId) -> String {
    format!("/sentinel/{robot}/torques")
}

/// What [`read_recording`] found.
#[derive(Debug)]
pub struct Recording {
    /// Every frame (any robot, in file order).
    pub frames: Vec<(RobotId, StreamFrame)>,
    /// Why the file ended early, if it did (a recorder killed before it finished): the frames
    /// are those of its whole records, as the trainer's store reads its own files.
    pub truncated: Option<String>,
}

/// Reads every frame of a recording (any robot, in file order); a file cut short gives the
/// frames of its whole records ([`read_recording`] says whether it was).
pub fn read(path: &Path) -> Result<Vec<(RobotId, StreamFrame)>, RecordingError> {
    Ok(read_recording(path)?.frames)
}

/// Reads a recording, accepting a file that ends early (no summary, a partial last record).
pub fn read_recording(path: &Path) -> Result<Recording, RecordingError> {
    let bytes = std::fs::read(path).map_err(|source| RecordingError::Io {
        path: path.to_owned(),
        source,
    })?;
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(RecordingError::Mcap {
            path: path.to_owned(),
            detail: "not an MCAP file (no magic at its start)".into(),
        });
    }
    let options = mcap::read::Options::IgnoreEndMagic.into();
    let stream = mcap::MessageStream::new_with_options(&bytes, options).map_err(|e| {
        RecordingError::Mcap {
            path: path.to_owned(),
            detail: e.to_string(),
        }
    })?;
    let mut frames = Vec::new();
    let mut truncated = None;
    for message in stream {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                truncated = Some(e.to_string());
                break;
            }
        };
        let schema = message.channel.schema.as_ref().map(|s| s.name.as_str());
        if schema != Some(SCHEMA_NAME) {
            continue; // other topics may share the file
        }
        let bad = |detail: String| RecordingError::Message {
            path: path.to_owned(),
            sequence: message.sequence,
            detail,
        };
        let data: Cow<'_, [u8]> = message.data;
        let m: FrameMessage = serde_json::from_slice(&data).map_err(|e| bad(e.to_string()))?;
        let robot = RobotId::new(m.robot).map_err(|e| bad(e.to_string()))?;
        let action = Action::from_code(m.action)
            .ok_or_else(|| bad(format!("unknown action {}", m.action)))?;
        let category = Category::from_code(m.category as i64)
            .ok_or_else(|| bad(format!("unknown category {}", m.category)))?;
        if let Some(v) = m.torques.iter().find(|v| !v.is_finite()) {
            return Err(bad(format!("non-finite torque {v}")));
        }
        let kinematics = match (m.joint_position, m.joint_velocity, m.target_torque) {
            (None, None, None) => None,
            (Some(joint_position), Some(joint_velocity), Some(target_torque)) => Some(Kinematics {
                joint_position,
                joint_velocity,
                target_torque,
            }),
            _ => {
                return Err(bad(
                    "joint_position, joint_velocity and target_torque come together or not at all"
                        .into(),
                ))
            }
        };
        if let Some(v) = kinematics
            .iter()
            .flat_map(|k| {
                k.joint_position
                    .iter()
                    .chain(&k.joint_velocity)
                    .chain(&k.target_torque)
            })
            .find(|v| !v.is_finite())
        {
            return Err(bad(format!("non-finite kinematics value {v}")));
        }
        frames.push((
            robot,
            StreamFrame {
                index: m.index,
                timestamp_ns: m.timestamp_ns,
                torques: m.torques,
                kinematics,
                action,
                category,
            },
        ));
    }
    Ok(Recording { frames, truncated })
}
