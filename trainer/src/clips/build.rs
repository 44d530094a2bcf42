//! One alarm's clip as MCAP bytes: the frames around the onset, what the robot's model made of
//! them window by window, and the alarm itself as metadata. A pure function of the alarm, the
//! bundle of the version that raised it and the stored frames.
//!
//! Scored with the same `sentinel-scorer` the agent runs, over windows on the agent's grid (one
//! ends on the alarm's last frame, the others a stride apart), so the clip shows the agent's
//! numbers, not an approximation. Channels (JSON schema, JSON messages, as Foxglove reads them):
//!
//! | topic | one message per | fields |
//! |---|---|---|
//! | `/torque` | frame | `measured.<channel>` for every model input (torques, then context) |
//! | `/reconstruction` | frame | `reconstructed.<channel>` for the scored channels: each frame from the first window that ends on or after it |
//! | `/window` | scored window, at its last frame | `score`, `window_score`, `threshold`, `is_anomalous`, `window_start_ns`, `window_end_ns`, `channel_contributions`, `joint_contributions.<joint>`; the alarm's own window also `reconstruction` (steps x channels) |
//!
//! Metadata `sentinel.alarm`: robot, model version, error rule, score, threshold, the alarm
//! window, the clip's span.

use std::collections::BTreeMap;
use std::io::Cursor;

use sentinel_protocol::channels::{JointMap, N_JOINTS};
use sentinel_protocol::{AlarmEvent, Manifest, VerifiedBundle};
use sentinel_scorer::{Scorer, ScorerError};
use serde_json::{json, Map, Value};

/// Frames around an onset, on the model's inputs (its reconstructed channels, then context).
#[derive(Debug, Clone, PartialEq)]
pub struct ClipFrames {
    /// Frame-major values, `inputs` per frame.
    pub values: Vec<f32>,
    /// Robot clock of the first frame, ns since the Unix epoch.
    pub first_ns: u64,
    /// Frame period, ns.
    pub period_ns: f64,
}

impl ClipFrames {
    fn timestamp_ns(&self, frame: usize) -> u64 {
        self.first_ns
            .saturating_add((frame as f64 * self.period_ns).round() as u64)
    }
}

/// A clip made.
#[derive(Debug, Clone, PartialEq)]
pub struct Clip {
    /// The MCAP file.
    pub bytes: Vec<u8>,
    /// Windows scored.
    pub windows: usize,
    /// Frames in it.
    pub frames: usize,
    /// The score recomputed for the alarm's own window (the agent's, when it saw the same
    /// history of windows before it).
    pub alarm_window_score: f32,
}

/// Why no clip could be made.
#[derive(Debug, thiserror::Error)]
pub enum ClipError {
    /// The stored frames do not have the model's width.
    #[error("frames have {found} values each, the model v{version} reads {expected}")]
    Shape {
        /// Values per frame stored.
        found: usize,
        /// What the model reads.
        expected: usize,
        /// The model version.
        version: u64,
    },
    /// The alarm's window is not among the frames (not stored, or deleted).
    #[error("the alarm's window (ending at {end_ns} ns) is not in the {frames} frames from {first_ns} ns")]
    OnsetOutside {
        /// The alarm window's last frame.
        end_ns: u64,
        /// The first frame held.
        first_ns: u64,
        /// Frames held.
        frames: usize,
    },
    /// The bundle's weights do not make a scorer.
    #[error("the model does not load: {0}")]
    Model(#[from] ScorerError),
    /// Writing the MCAP bytes failed.
    #[error("writing the clip: {0}")]
    Mcap(String),
}

impl ClipError {
    /// The `reason` label of the clip failure counter.
    pub fn label(&self) -> &'static str {
        match self {
            ClipError::Shape { .. } => "shape",
            ClipError::OnsetOutside { .. } => "frames_missing",
            ClipError::Model(_) => "model",
            ClipError::Mcap(_) => "write",
        }
    }
}

/// Topics of a clip.
pub const TORQUE_TOPIC: &str = "/torque";
/// See the module table.
pub const RECONSTRUCTION_TOPIC: &str = "/reconstruction";
/// See the module table.
pub const WINDOW_TOPIC: &str = "/window";
/// The alarm's metadata record.
pub const ALARM_METADATA: &str = "sentinel.alarm";

/// The frame index of the alarm window's last frame, if it is among `n` frames.
fn alarm_end_frame(alarm: &AlarmEvent, frames: &ClipFrames, n: usize) -> Option<usize> {
    let offset = alarm.window_end_ns.checked_sub(frames.first_ns)? as f64 / frames.period_ns;
    let index = offset.round();
    ((offset - index).abs() < 0.25 && index < n as f64).then_some(index as usize)
}

/// The last frames of every window on the agent's grid: one on `alarm_end`, the rest `stride`
/// apart, each with `length` frames before it.
fn window_ends(alarm_end: usize, length: usize, stride: usize, n: usize) -> Vec<usize> {
    let first = alarm_end - (alarm_end + 1 - length) / stride * stride;
    (first..n).step_by(stride).collect()
}

/// Makes the clip of `alarm` from `frames` with the bundle of the version that raised it.
pub fn build(
    alarm: &AlarmEvent,
    bundle: &VerifiedBundle,
    frames: &ClipFrames,
) -> Result<Clip, ClipError> {
    let m = &bundle.manifest;
    let inputs = m.channels.len() + m.context_channels.len();
    let n_scored = m.channels.len();
    let (length, stride) = (m.window.length as usize, m.window.stride.max(1) as usize);
    if inputs == 0 || !frames.values.len().is_multiple_of(inputs) {
        return Err(ClipError::Shape {
            found: frames.values.len(),
            expected: inputs,
            version: m.version,
        });
    }
    let n = frames.values.len() / inputs;
    let alarm_end = alarm_end_frame(alarm, frames, n)
        .filter(|&end| end + 1 >= length)
        .ok_or(ClipError::OnsetOutside {
            end_ns: alarm.window_end_ns,
            first_ns: frames.first_ns,
            frames: n,
        })?;
    let mut scorer = Scorer::from_bundle(bundle)?;
    let names: Vec<&str> = m
        .channels
        .iter()
        .chain(&m.context_channels)
        .map(String::as_str)
        .collect();
    let joints = JointMap::of(&m.channels);
    // A robot without its own joint names (the standard layout) gets joint_1..joint_6.
    let joint_names: Vec<String> = match m.joints.is_empty() {
        true => (1..=N_JOINTS).map(|j| format!("joint_{j}")).collect(),
        false => m.joints.clone(),
    };

    let mut mcap = Writer::new(&names, &names[..n_scored], &joint_names)?;
    for frame in 0..n {
        let measured = named(&names, &frames.values[frame * inputs..(frame + 1) * inputs]);
        mcap.message(
            TORQUE_TOPIC,
            frames.timestamp_ns(frame),
            json!({ "timestamp": stamp(frames.timestamp_ns(frame)), "measured": measured }),
        )?;
    }
    let mut reconstructed_through = 0usize;
    let mut alarm_window_score = f32::NAN;
    let ends = window_ends(alarm_end, length, stride, n);
    for &end in &ends {
        let start = end + 1 - length;
        let window = &frames.values[start * inputs..(end + 1) * inputs];
        let score = scorer.score(window)?;
        let raw: Vec<f32> = scorer
            .reconstruction()
            .iter()
            .enumerate()
            .map(|(i, x)| {
                x * m.normalization.std[i % n_scored] + m.normalization.mean[i % n_scored]
            })
            .collect();
        for frame in reconstructed_through.max(start)..=end {
            let values = named(
                &names,
                &raw[(frame - start) * n_scored..(frame - start + 1) * n_scored],
            );
            mcap.message(
                RECONSTRUCTION_TOPIC,
                frames.timestamp_ns(frame),
                json!({ "timestamp": stamp(frames.timestamp_ns(frame)), "reconstructed": values }),
            )?;
        }
        reconstructed_through = end + 1;
        if end == alarm_end {
            alarm_window_score = score.score;
        }
        let by_joint: Map<String, Value> = joint_names
            .iter()
            .zip(joints.shares(scorer.contributions()))
            .map(|(j, s)| (j.clone(), json!(s)))
            .collect();
        let end_ns = frames.timestamp_ns(end);
        let mut window = json!({
            "timestamp": stamp(end_ns),
            "window_start_ns": frames.timestamp_ns(start),
            "window_end_ns": end_ns,
            "score": score.score,
            "window_score": score.window_score,
            "threshold": scorer.threshold(),
            "is_anomalous": score.is_anomalous,
            "channel_contributions": scorer.contributions(),
            "joint_contributions": by_joint,
        });
        // The whole reconstruction only for the alarm's own window: the per-frame topic
        // already holds every frame's, and all of them would double the clip.
        if end == alarm_end {
            window["reconstruction"] = json!(raw.chunks_exact(n_scored).collect::<Vec<_>>());
        }
        mcap.message(WINDOW_TOPIC, end_ns, window)?;
    }
    let metadata = alarm_metadata(alarm, m, frames, n, alarm_window_score);
    Ok(Clip {
        bytes: mcap.finish(metadata)?,
        windows: ends.len(),
        frames: n,
        alarm_window_score,
    })
}

/// `names[i]: values[i]`, as a JSON object.
fn named(names: &[&str], values: &[f32]) -> Map<String, Value> {
    names
        .iter()
        .zip(values)
        .map(|(k, v)| ((*k).to_owned(), json!(v)))
        .collect()
}

/// The clip's `sentinel.alarm` metadata record.
fn alarm_metadata(
    alarm: &AlarmEvent,
    m: &Manifest,
    frames: &ClipFrames,
    n: usize,
    alarm_window_score: f32,
) -> BTreeMap<String, String> {
    BTreeMap::from([
        ("robot".to_owned(), alarm.robot.to_string()),
        ("model_version".to_owned(), m.version.to_string()),
        (
            "error_rule".to_owned(),
            m.calibration.error_score.name().to_owned(),
        ),
        (
            "threshold_rule".to_owned(),
            m.calibration.threshold_rule.clone(),
        ),
        ("score".to_owned(), alarm.score.to_string()),
        ("threshold".to_owned(), alarm.threshold.to_string()),
        (
            "window_start_ns".to_owned(),
            alarm.window_start_ns.to_string(),
        ),
        ("window_end_ns".to_owned(), alarm.window_end_ns.to_string()),
        ("clip_start_ns".to_owned(), frames.first_ns.to_string()),
        (
            "clip_end_ns".to_owned(),
            frames.timestamp_ns(n - 1).to_string(),
        ),
        (
            "recomputed_score".to_owned(),
            alarm_window_score.to_string(),
        ),
    ])
}

/// Foxglove's time: seconds and nanoseconds.
fn stamp(ns: u64) -> Value {
    json!({ "sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000 })
}

/// The MCAP writer of a clip: one JSON-schema channel per topic, zstd chunks, in memory.
struct Writer {
    mcap: mcap::Writer<Cursor<Vec<u8>>>,
    channels: BTreeMap<&'static str, u16>,
    sequence: u32,
}

fn mcap_err(e: mcap::McapError) -> ClipError {
    ClipError::Mcap(e.to_string())
}

impl Writer {
    /// A writer whose schemas name every field: `inputs` measured, `scored` reconstructed,
    /// `joints` in the windows' shares (Foxglove offers them as plot paths).
    fn new(inputs: &[&str], scored: &[&str], joints: &[String]) -> Result<Writer, ClipError> {
        let mut mcap = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .create(Cursor::new(Vec::new()))
            .map_err(mcap_err)?;
        let numbers = |names: &mut dyn Iterator<Item = &str>| -> Value {
            let properties: Map<String, Value> = names
                .map(|n| (n.to_owned(), json!({ "type": "number" })))
                .collect();
            json!({ "type": "object", "properties": properties })
        };
        let time = json!({
            "type": "object",
            "properties": { "sec": { "type": "integer" }, "nsec": { "type": "integer" } }
        });
        let window = json!({
            "timestamp": time,
            "window_start_ns": { "type": "integer" },
            "window_end_ns": { "type": "integer" },
            "score": { "type": "number" },
            "window_score": { "type": "number" },
            "threshold": { "type": "number" },
            "is_anomalous": { "type": "boolean" },
            "channel_contributions": { "type": "array", "items": { "type": "number" } },
            "joint_contributions": numbers(&mut joints.iter().map(String::as_str)),
            "reconstruction": {
                "type": "array",
                "items": { "type": "array", "items": { "type": "number" } }
            },
        });
        let mut channels = BTreeMap::new();
        for (topic, schema_name, properties) in [
            (
                TORQUE_TOPIC,
                "sentinel.clip.Measured",
                json!({ "timestamp": time, "measured": numbers(&mut inputs.iter().copied()) }),
            ),
            (
                RECONSTRUCTION_TOPIC,
                "sentinel.clip.Reconstructed",
                json!({ "timestamp": time, "reconstructed": numbers(&mut scored.iter().copied()) }),
            ),
            (WINDOW_TOPIC, "sentinel.clip.Window", window),
        ] {
            let schema = serde_json::to_vec(&json!({
                "title": schema_name,
                "type": "object",
                "properties": properties,
            }))
            .expect("a JSON value serializes");
            let schema_id = mcap
                .add_schema(schema_name, "jsonschema", &schema)
                .map_err(mcap_err)?;
            let channel = mcap
                .add_channel(schema_id, topic, "json", &BTreeMap::new())
                .map_err(mcap_err)?;
            channels.insert(topic, channel);
        }
        Ok(Writer {
            mcap,
            channels,
            sequence: 0,
        })
    }

    fn message(
        &mut self,
        topic: &'static str,
        log_time: u64,
        body: Value,
    ) -> Result<(), ClipError> {
        let header = mcap::records::MessageHeader {
            channel_id: self.channels[topic],
            sequence: self.sequence,
            log_time,
            publish_time: log_time,
        };
        self.sequence = self.sequence.wrapping_add(1);
        let data = serde_json::to_vec(&body).expect("a JSON value serializes");
        self.mcap
            .write_to_known_channel(&header, &data)
            .map_err(mcap_err)
    }

    fn finish(mut self, metadata: BTreeMap<String, String>) -> Result<Vec<u8>, ClipError> {
        self.mcap
            .write_metadata(&mcap::records::Metadata {
                name: ALARM_METADATA.to_owned(),
                metadata,
            })
            .map_err(mcap_err)?;
        self.mcap.finish().map_err(mcap_err)?;
        Ok(self.mcap.into_inner().into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_sit_on_the_agents_grid_through_the_alarms_last_frame() {
        // Length 10, stride 4; the alarm's window ends at frame 21.
        assert_eq!(window_ends(21, 10, 4, 30), vec![9, 13, 17, 21, 25, 29]);
        assert_eq!(window_ends(9, 10, 4, 12), vec![9]);
    }
}
