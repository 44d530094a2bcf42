//! rosbag2 recordings of a ROS 2 robot as samples to train and evaluate on.
//!
//! A recording's JointState topic is resampled onto the model's grid exactly as the agent's
//! live ROS 2 source does it (`sentinel_ros2::sampling`: joints by name, linear interpolation
//! by stamp, no frame across a gap), and the frames are the `joint-state` inputs: the efforts,
//! then the positions and velocities. A continuous stretch is cut into samples of
//! `segment_s` seconds (a task cycle, as voraus-AD's samples are); a stretch never spans a gap.
//!
//! **Labels** (for `sentinel eval`) come from a set file in TOML, beside the recordings:
//!
//! ```toml
//! topic = "/joint_states"      # optional, the default
//! segment_s = 10.0             # optional, the default
//! joints = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
//!           "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]   # optional: the first message's order
//!
//! [[recordings]]
//! path = "normal-01.mcap"      # relative to the set file
//! split = "train"              # train | test
//! label = "normal"             # normal, or a voraus-AD category: collision_foam, miss_can, ...
//!
//! [[recordings]]
//! path = "collision-01.mcap"
//! split = "test"
//! label = "collision_foam"
//! ```
//!
//! Every sample of a recording takes its recording's split and label.

use std::path::{Path, PathBuf};

use sentinel_protocol::{InputSet, Rate};
use sentinel_ros2::rosbag::{read_joint_states, RosbagError};
use sentinel_ros2::sampling::{resample, DEFAULT_MAX_GAP_NS};
use serde::Deserialize;

use crate::voraus::{VorausSample, TRAIN_SETTING};
use crate::{Category, Frames};

/// The `setting` of test samples read from recordings (voraus-AD's test normals' setting;
/// only [`TRAIN_SETTING`] means anything to a reader).
pub const TEST_SETTING: i64 = 73;

pub use sentinel_ros2::rosbag::DEFAULT_TOPIC;

/// The default sample length, s.
pub const DEFAULT_SEGMENT_S: f64 = 10.0;

/// Why recordings could not be read as samples.
#[derive(Debug, thiserror::Error)]
pub enum RosbagSetError {
    /// A recording could not be read.
    #[error(transparent)]
    Rosbag(#[from] RosbagError),
    /// The set file could not be read or parsed.
    #[error("{path}: {detail}")]
    SetFile {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// A recording gave no sample.
    #[error("{path}: no sample of at least half of {segment_s} s on {topic} ({refused})")]
    NoSamples {
        /// The recording.
        path: PathBuf,
        /// Its topic.
        topic: String,
        /// Sample length.
        segment_s: f64,
        /// Messages refused, by reason.
        refused: String,
    },
    /// A recording's joints are not the set's.
    #[error("{path}: joints {found:?}, the set's are {expected:?}")]
    Joints {
        /// The recording.
        path: PathBuf,
        /// Its joints.
        found: Vec<String>,
        /// The set's (the first recording's or the configured ones).
        expected: Vec<String>,
    },
}

/// Split of a labelled recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Training (normal recordings only are trained on).
    Train,
    /// Evaluation.
    Test,
}

/// One `[[recordings]]` entry.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelledRecording {
    /// The file, relative to the set file.
    pub path: PathBuf,
    /// Train or test.
    pub split: Split,
    /// `normal` or a voraus-AD anomaly category name.
    pub label: String,
}

/// A labelled set file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelledSet {
    /// The JointState topic of every recording.
    #[serde(default = "default_topic")]
    pub topic: String,
    /// Sample length, s.
    #[serde(default = "default_segment")]
    pub segment_s: f64,
    /// Joint names in axis order (`None`: the first recording's first message's).
    #[serde(default)]
    pub joints: Option<Vec<String>>,
    /// The recordings.
    pub recordings: Vec<LabelledRecording>,
}

fn default_topic() -> String {
    DEFAULT_TOPIC.into()
}

fn default_segment() -> f64 {
    DEFAULT_SEGMENT_S
}

/// Samples of one recording, and the joints they were mapped with.
#[derive(Debug)]
pub struct RecordingSamples {
    /// The samples (ids from `first_id`), all of one split and label.
    pub samples: Vec<VorausSample>,
    /// Joint names in axis order.
    pub joints: Vec<String>,
}

/// Reads `topic` of the rosbag2 recording `path` as samples of `segment_s` seconds at `rate`,
/// labelled `category` in `setting`, numbered from `first_id`.
#[allow(clippy::too_many_arguments)] // each is one independent property of the samples
pub fn read_recording(
    path: &Path,
    topic: &str,
    rate: Rate,
    joints: Option<Vec<String>>,
    segment_s: f64,
    category: Category,
    setting: i64,
    first_id: i64,
) -> Result<RecordingSamples, RosbagSetError> {
    let read = read_joint_states(path, topic)?;
    let axes = InputSet::JointState.channels().n_reconstructed();
    let resampled = resample(&read.messages, joints, axes, rate.hz(), DEFAULT_MAX_GAP_NS);
    let segment = ((segment_s * f64::from(rate.hz())).round() as usize).max(1);
    let width = InputSet::JointState.channels().width();
    let mut samples = Vec::new();
    let mut run: Vec<&sentinel_ros2::Sampled> = Vec::new();
    let flush = |run: &mut Vec<&sentinel_ros2::Sampled>, samples: &mut Vec<VorausSample>| {
        for part in run.chunks(segment).filter(|p| 2 * p.len() >= segment) {
            let mut frames = Frames::new(width / 3, 2 * width / 3);
            for f in part {
                frames.push(&f.values);
            }
            let t0 = part[0].timestamp_ns;
            samples.push(VorausSample {
                id: first_id + samples.len() as i64,
                category: category as i64,
                anomaly: category != Category::Normal,
                setting,
                time: part
                    .iter()
                    .map(|f| (f.timestamp_ns - t0) as f64 / 1e9)
                    .collect(),
                action: vec![0; part.len()],
                frames,
            });
        }
        run.clear();
    };
    for f in &resampled.frames {
        if run.last().is_some_and(|last| f.index != last.index + 1) {
            flush(&mut run, &mut samples);
        }
        run.push(f);
    }
    flush(&mut run, &mut samples);
    let refused = || {
        let mut all = read.refused.clone();
        for (k, v) in &resampled.refused {
            *all.entry(k).or_default() += v;
        }
        format!("refused: {all:?}")
    };
    match resampled.joints {
        Some(joints) if !samples.is_empty() && joints.len() * 3 == width => {
            Ok(RecordingSamples { samples, joints })
        }
        _ => Err(RosbagSetError::NoSamples {
            path: path.to_owned(),
            topic: topic.to_owned(),
            segment_s,
            refused: refused(),
        }),
    }
}

/// Reads a labelled set file (see the module docs): every recording's samples with its split
/// and label, and the joints (the same for all).
pub fn read_labelled_set(path: &Path, rate: Rate) -> Result<RecordingSamples, RosbagSetError> {
    let bad = |detail: String| RosbagSetError::SetFile {
        path: path.to_owned(),
        detail,
    };
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    let set: LabelledSet = toml::from_str(&text).map_err(|e| bad(e.to_string()))?;
    if set.recordings.is_empty() {
        return Err(bad("no [[recordings]]".into()));
    }
    let base = path.parent().unwrap_or(Path::new("."));
    let mut joints = set.joints.clone();
    let mut samples = Vec::new();
    for r in &set.recordings {
        let category = Category::ANOMALIES
            .into_iter()
            .chain([Category::Normal])
            .find(|c| c.name() == r.label)
            .ok_or_else(|| {
                bad(format!(
                    "{}: label {:?} is not `normal` or a voraus-AD category ({})",
                    r.path.display(),
                    r.label,
                    Category::ANOMALIES.map(Category::name).join(", ")
                ))
            })?;
        let setting = match r.split {
            Split::Train => TRAIN_SETTING,
            Split::Test => TEST_SETTING,
        };
        let file = base.join(&r.path);
        let read = read_recording(
            &file,
            &set.topic,
            rate,
            joints.clone(),
            set.segment_s,
            category,
            setting,
            samples.len() as i64,
        )?;
        match &joints {
            Some(expected) if *expected != read.joints => {
                return Err(RosbagSetError::Joints {
                    path: file,
                    found: read.joints,
                    expected: expected.clone(),
                })
            }
            _ => joints = Some(read.joints),
        }
        samples.extend(read.samples);
    }
    Ok(RecordingSamples {
        samples,
        joints: joints.unwrap_or_default(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use sentinel_ros2::{encode_joint_state, JointState};
    use std::collections::BTreeMap;

    const JOINTS: [&str; 6] = ["a", "b", "c", "d", "e", "f"];

    /// `seconds` of 250 Hz messages, with a 1 s hole after 5 s.
    fn write(path: &Path, seconds: f64, reversed: bool) {
        let mut w = mcap::Writer::new(std::io::BufWriter::new(
            std::fs::File::create(path).unwrap(),
        ))
        .unwrap();
        let schema = w
            .add_schema("sensor_msgs/msg/JointState", "ros2msg", b"")
            .unwrap();
        let ch = w
            .add_channel(schema, "/joint_states", "cdr", &BTreeMap::new())
            .unwrap();
        let mut names: Vec<String> = JOINTS.map(String::from).to_vec();
        if reversed {
            names.reverse();
        }
        let mut seq = 0;
        for i in 0..(seconds * 250.0) as i64 {
            let t = i as f64 * 0.004;
            if !(1250..1500).contains(&i) {
                let msg = JointState {
                    stamp_ns: 1_000_000_000 + i * 4_000_000,
                    frame_id: String::new(),
                    names: names.clone(),
                    position: vec![t.sin(); 6],
                    velocity: vec![t.cos(); 6],
                    // Each joint's effort by its name, whatever the order it is listed in.
                    effort: names
                        .iter()
                        .map(|n| JOINTS.iter().position(|j| j == n).unwrap() as f64 + t)
                        .collect(),
                };
                let header = mcap::records::MessageHeader {
                    channel_id: ch,
                    sequence: seq,
                    log_time: seq as u64,
                    publish_time: seq as u64,
                };
                w.write_to_known_channel(&header, &encode_joint_state(&msg))
                    .unwrap();
                seq += 1;
            }
        }
        w.finish().unwrap();
    }

    #[test]
    fn a_recording_is_cut_into_samples_that_never_span_a_gap() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rec.mcap");
        write(&path, 12.0, false);
        let read = read_recording(
            &path,
            DEFAULT_TOPIC,
            Rate::Hz100,
            None,
            2.0,
            Category::Normal,
            TRAIN_SETTING,
            0,
        )
        .unwrap();
        // 0..5 s: two samples of 2 s and one of 1 s (half: kept); 6..12 s: three of 2 s.
        let lengths: Vec<usize> = read.samples.iter().map(|s| s.frames.len()).collect();
        assert_eq!(lengths, [200, 200, 100, 200, 200, 200]);
        assert_eq!(read.joints, JOINTS);
        assert!(read.samples.iter().all(|s| s.is_train() && !s.anomaly));
        assert_eq!(read.samples[0].frames.n_reconstructed(), 6);
    }

    #[test]
    fn a_labelled_set_gives_each_recording_its_split_and_label() {
        let dir = tempfile::tempdir().unwrap();
        write(&dir.path().join("normal.mcap"), 4.0, false);
        // The joints listed in another order: read by name, the same axes.
        write(&dir.path().join("fault.mcap"), 4.0, true);
        let set = dir.path().join("set.toml");
        std::fs::write(
            &set,
            "segment_s = 2.0\n\
             [[recordings]]\npath = \"normal.mcap\"\nsplit = \"train\"\nlabel = \"normal\"\n\
             [[recordings]]\npath = \"fault.mcap\"\nsplit = \"test\"\nlabel = \"collision_foam\"\n",
        )
        .unwrap();
        let read = read_labelled_set(&set, Rate::Hz100).unwrap();
        assert_eq!(read.samples.len(), 4);
        let test: Vec<&VorausSample> = read.samples.iter().filter(|s| !s.is_train()).collect();
        assert_eq!(test.len(), 2);
        assert!(test
            .iter()
            .all(|s| s.anomaly && s.category == Category::CollisionFoam as i64));
        assert_eq!(
            read.samples[0].frames.frame(10),
            read.samples[2].frames.frame(10)
        );
        std::fs::write(
            &set,
            "[[recordings]]\npath = \"normal.mcap\"\nsplit = \"train\"\nlabel = \"broken\"\n",
        )
        .unwrap();
        let err = read_labelled_set(&set, Rate::Hz100)
            .unwrap_err()
            .to_string();
        assert!(err.contains("collision_foam"), "{err}");
    }
}
