//! rosbag2 recordings in MCAP: the JointState messages of one topic, in file order.
//!
//! `ros2 bag record -s mcap` (and the Python `rosbags` writer) store each topic as an MCAP
//! channel named after it (`/joint_states`), with the schema `sensor_msgs/msg/JointState` and
//! the message encoding `cdr`; every message's data is the same CDR payload a live subscriber
//! receives ([`crate::decode_joint_state`]). A message that does not decode is counted by
//! reason and skipped, as a live source would; a file cut short (a recorder killed before it
//! wrote its footer) gives the messages of its whole records.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::{decode_joint_state, JointState};

/// The JointState topic a recording is read from when none is named.
pub const DEFAULT_TOPIC: &str = "/joint_states";

/// The schema name of a JointState channel.
pub const JOINT_STATE_SCHEMA: &str = "sensor_msgs/msg/JointState";

/// What reading a recording found.
#[derive(Debug, Default)]
pub struct RosbagJointStates {
    /// The topic's decoded messages, in file order.
    pub messages: Vec<JointState>,
    /// Messages of the topic that did not decode, by [`crate::JointStateError::label`].
    pub refused: BTreeMap<&'static str, u64>,
    /// Why the file ended early, if it did.
    pub truncated: Option<String>,
}

/// Why a recording could not be read at all.
#[derive(Debug, thiserror::Error)]
pub enum RosbagError {
    /// The file could not be read.
    #[error("reading {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Not an MCAP file.
    #[error("{path}: not an MCAP file ({detail})")]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// What the reader said.
        detail: String,
    },
    /// The topic is not in the file, or not as a CDR JointState.
    #[error("{path}: no channel {topic} of schema {JOINT_STATE_SCHEMA} in cdr encoding (channels: {found})")]
    NoTopic {
        /// The file.
        path: PathBuf,
        /// The topic asked for.
        topic: String,
        /// The file's channels, `topic (schema, encoding)`, comma-separated.
        found: String,
    },
}

/// Whether a file is an MCAP file that holds a ROS 2 JointState channel (how replay tells a
/// rosbag2 recording from Sentinel's own).
pub fn holds_joint_states(path: &Path) -> bool {
    std::fs::read(path).is_ok_and(|bytes| {
        bytes.starts_with(mcap::MAGIC)
            && mcap::MessageStream::new_with_options(
                &bytes,
                mcap::read::Options::IgnoreEndMagic.into(),
            )
            .is_ok_and(|stream| {
                stream.flatten().any(|m| {
                    m.channel.schema.as_ref().map(|s| s.name.as_str()) == Some(JOINT_STATE_SCHEMA)
                })
            })
    })
}

/// Reads the JointState messages of `topic` (e.g. `/joint_states`).
pub fn read_joint_states(path: &Path, topic: &str) -> Result<RosbagJointStates, RosbagError> {
    let bytes = std::fs::read(path).map_err(|source| RosbagError::Io {
        path: path.to_owned(),
        source,
    })?;
    let not_mcap = |detail: String| RosbagError::NotMcap {
        path: path.to_owned(),
        detail,
    };
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(not_mcap("no magic at its start".into()));
    }
    let stream =
        mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
            .map_err(|e| not_mcap(e.to_string()))?;
    let mut out = RosbagJointStates::default();
    let mut channels = BTreeMap::new();
    let mut matched = false;
    for message in stream {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                out.truncated = Some(e.to_string());
                break;
            }
        };
        let channel = &message.channel;
        let schema = channel.schema.as_ref().map_or("", |s| s.name.as_str());
        channels.entry(channel.topic.clone()).or_insert_with(|| {
            format!("{} ({schema}, {})", channel.topic, channel.message_encoding)
        });
        if channel.topic != topic
            || schema != JOINT_STATE_SCHEMA
            || channel.message_encoding != "cdr"
        {
            continue;
        }
        matched = true;
        match decode_joint_state(&message.data) {
            Ok(state) => out.messages.push(state),
            Err(e) => *out.refused.entry(e.label()).or_default() += 1,
        }
    }
    if !matched {
        return Err(RosbagError::NoTopic {
            path: path.to_owned(),
            topic: topic.to_owned(),
            found: channels.into_values().collect::<Vec<_>>().join(", "),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encode_joint_state;

    fn state(i: i64) -> JointState {
        JointState {
            stamp_ns: 1_000_000_000 + i * 4_000_000,
            frame_id: String::new(),
            names: vec!["a".into(), "b".into()],
            position: vec![0.1, 0.2],
            velocity: vec![0.0, 0.0],
            effort: vec![i as f64, 1.0],
        }
    }

    /// A rosbag2-like file: JointState on /joint_states, another topic beside it, and one
    /// message that is not CDR.
    fn write(path: &Path) {
        let mut w = mcap::Writer::new(std::io::BufWriter::new(
            std::fs::File::create(path).unwrap(),
        ))
        .unwrap();
        let schema = w
            .add_schema(
                JOINT_STATE_SCHEMA,
                "ros2msg",
                b"std_msgs/Header header\nstring[] name\n",
            )
            .unwrap();
        let js = w
            .add_channel(schema, "/joint_states", "cdr", &BTreeMap::new())
            .unwrap();
        let other = w
            .add_channel(0, "/rosout", "cdr", &BTreeMap::new())
            .unwrap();
        let header = |channel_id, sequence| mcap::records::MessageHeader {
            channel_id,
            sequence,
            log_time: u64::from(sequence),
            publish_time: u64::from(sequence),
        };
        for i in 0..5 {
            w.write_to_known_channel(&header(js, i as u32), &encode_joint_state(&state(i)))
                .unwrap();
            w.write_to_known_channel(&header(other, i as u32), b"xx")
                .unwrap();
        }
        w.write_to_known_channel(&header(js, 9), &[0, 1, 0, 0, 1])
            .unwrap();
        w.finish().unwrap();
    }

    #[test]
    fn the_topic_s_messages_are_read_and_bad_ones_counted() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rec.mcap");
        write(&path);
        assert!(holds_joint_states(&path));
        let read = read_joint_states(&path, "/joint_states").unwrap();
        assert_eq!(read.messages, (0..5).map(state).collect::<Vec<_>>());
        assert_eq!(read.refused.get("malformed"), Some(&1));
        assert!(read.truncated.is_none());
        let err = read_joint_states(&path, "/arm/joint_states").unwrap_err();
        assert!(
            err.to_string()
                .contains("/joint_states (sensor_msgs/msg/JointState, cdr)"),
            "{err}"
        );
    }

    #[test]
    fn a_file_cut_short_gives_its_whole_records_and_other_files_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rec.mcap");
        write(&path);
        let bytes = std::fs::read(&path).unwrap();
        let cut = dir.path().join("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
        let read = read_joint_states(&cut, "/joint_states");
        // Either the cut falls inside the one chunk (nothing whole: no channel seen) or after it.
        match read {
            Ok(r) => assert!(r.truncated.is_some() || r.messages.len() == 5),
            Err(e) => assert!(matches!(e, RosbagError::NoTopic { .. }), "{e}"),
        }
        let text = dir.path().join("x.mcap");
        std::fs::write(&text, "hello").unwrap();
        assert!(matches!(
            read_joint_states(&text, "/joint_states"),
            Err(RosbagError::NotMcap { .. })
        ));
        assert!(!holds_joint_states(&text));
    }
}
