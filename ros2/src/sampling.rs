//! JointState messages to model frames: joint names to axes, and the robot's message rate to
//! the model's frame rate by the messages' stamps.
//!
//! **Mapping.** Axis 1 of the model is the first joint of a list: the configured one, or else
//! the first message's order. Every message is read by name, so a publisher that lists its
//! joints in another order (or adds some) is read correctly; a message that lacks a joint of
//! the list is refused ([`SampleError::MissingJoint`]).
//!
//! **Resampling.** Frames sit on a fixed grid, `t_k = t_0 + k · period`, `t_0` being the first
//! message's stamp and `k` the frame index. Each frame is the linear interpolation, at `t_k`,
//! of the two messages whose stamps bracket it (no filter: above the model rate's Nyquist
//! frequency a faster robot's noise folds into the frames, as it does for any sampled torque
//! sensor). When two consecutive stamps are more than `max_gap` apart (messages lost, the robot
//! paused), no frame is made between them: their grid points are a gap in the frame indices,
//! so no window spans it, and the grid keeps its phase after it.

use std::collections::BTreeMap;

use crate::JointState;

/// The default `max_gap`: 50 ms, five frames at 100 Hz. A 125 Hz robot's messages are 8 ms
/// apart and an irregular one's rarely more than 20; a longer silence is a loss or a pause.
pub const DEFAULT_MAX_GAP_NS: u64 = 50_000_000;

/// A frame on the model's grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Sampled {
    /// Grid index `k` (frames missing in a gap are indices never returned).
    pub index: u64,
    /// `t_k`, ns on the robot's clock.
    pub timestamp_ns: u64,
    /// The efforts of the joints in axis order, then their positions, then their velocities
    /// (`sentinel_protocol::inputs::joint_state_channels`).
    pub values: Vec<f32>,
}

/// Why a message could not be sampled (it is dropped; the stream goes on).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SampleError {
    /// The message lacks a joint of the list (renamed or removed mid-stream).
    #[error("joint {name:?} of the joint list is missing from the message (joints: {found:?})")]
    MissingJoint {
        /// The missing joint.
        name: String,
        /// The message's joints.
        found: Vec<String>,
    },
    /// The model's context needs positions and velocities; the message has none.
    #[error("{field}[] is empty: the model's context needs joint positions and velocities")]
    NoKinematics {
        /// `position` or `velocity`.
        field: &'static str,
    },
    /// The stamp is not after the previous message's.
    #[error("header.stamp went backwards ({now} ns after {previous} ns)")]
    StampBackwards {
        /// The previous message's stamp, ns.
        previous: i64,
        /// This one's.
        now: i64,
    },
    /// A stamp before the epoch of the robot's clock.
    #[error("header.stamp is negative ({0} ns)")]
    NegativeStamp(i64),
    /// The first message (no joint list configured) lists another number of joints than the
    /// model reads: the joints to read must be named.
    #[error("the message lists {found} joints ({names:?}), the model reads {expected}: name the {expected} to read in [source] joints")]
    JointCount {
        /// Joints in the message.
        found: usize,
        /// Joints the model reads.
        expected: usize,
        /// The message's joints.
        names: Vec<String>,
    },
    /// A joint list that chunks and bundles cannot carry
    /// ([`sentinel_protocol::agent_to_trainer::check_joint_names`]: an empty name, one over 64
    /// bytes, one twice, or more than 16 joints).
    #[error("joint names {names:?}: {detail}")]
    BadJointNames {
        /// The list.
        names: Vec<String>,
        /// What the protocol's check said.
        detail: String,
    },
}

/// Checks a joint list by the protocol's rule for the joints chunks and bundles name.
pub fn check_joint_names(names: &[String]) -> Result<(), SampleError> {
    sentinel_protocol::agent_to_trainer::check_joint_names("joints", names).map_err(|e| {
        SampleError::BadJointNames {
            names: names.to_vec(),
            detail: e.to_string(),
        }
    })
}

impl SampleError {
    /// A fixed lowercase word for metric labels.
    pub fn label(&self) -> &'static str {
        match self {
            SampleError::MissingJoint { .. } => "missing_joint",
            SampleError::NoKinematics { .. } => "no_kinematics",
            SampleError::StampBackwards { .. } => "stamp_backwards",
            SampleError::NegativeStamp(_) => "bad_stamp",
            SampleError::JointCount { .. } => "joint_count",
            SampleError::BadJointNames { .. } => "bad_joint_names",
        }
    }
}

/// What an accepted message did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Accepted {
    /// Grid points skipped before this message's frames (a gap), 0 when none.
    pub gap_frames: u64,
    /// The joint list was taken from this message (the first one, with none configured).
    pub adopted_joints: bool,
    /// The message lists its joints otherwise than the previous one (another order or more
    /// joints), still holding every joint of the list.
    pub joints_reordered: bool,
}

/// Turns one robot's JointState stream into frames on the model's grid (see the module docs).
#[derive(Debug)]
pub struct JointStateSampler {
    joints: Option<Vec<String>>,
    /// How many joints the model reads, when the first message's list is adopted.
    axes: Option<usize>,
    /// The names of the last accepted message, and where each joint of the list is in them.
    last_names: Vec<String>,
    positions: Vec<usize>,
    period_ns: i64,
    max_gap_ns: i64,
    origin_ns: i64,
    previous: Option<(i64, Vec<f64>)>,
    next_index: u64,
    current: Vec<f64>,
}

impl JointStateSampler {
    /// A sampler onto a grid of `rate_hz` with the joint list `joints` (`None`: the first
    /// message's), making no frame across stamps more than `max_gap_ns` apart.
    pub fn new(joints: Option<Vec<String>>, rate_hz: u32, max_gap_ns: u64) -> JointStateSampler {
        JointStateSampler {
            joints,
            axes: None,
            last_names: Vec::new(),
            positions: Vec::new(),
            period_ns: 1_000_000_000 / i64::from(rate_hz.max(1)),
            max_gap_ns: i64::try_from(max_gap_ns).unwrap_or(i64::MAX),
            origin_ns: 0,
            previous: None,
            next_index: 0,
            current: Vec::new(),
        }
    }

    /// Adopts a first message's joint list only when it has `axes` joints (the model's); a
    /// message with another number is refused ([`SampleError::JointCount`]) until the joints
    /// are named.
    pub fn expecting_joints(mut self, axes: usize) -> JointStateSampler {
        self.axes = Some(axes);
        self
    }

    /// The joint list, axis 1 first, once known.
    pub fn joints(&self) -> Option<&[String]> {
        self.joints.as_deref()
    }

    /// Takes one message; appends the frames it completes to `out`.
    pub fn push(
        &mut self,
        message: &JointState,
        out: &mut Vec<Sampled>,
    ) -> Result<Accepted, SampleError> {
        let mut accepted = Accepted::default();
        let stamp = message.stamp_ns;
        if stamp < 0 {
            return Err(SampleError::NegativeStamp(stamp));
        }
        if let Some((previous, _)) = &self.previous {
            if stamp <= *previous {
                return Err(SampleError::StampBackwards {
                    previous: *previous,
                    now: stamp,
                });
            }
        }
        for (field, values) in [
            ("position", &message.position),
            ("velocity", &message.velocity),
        ] {
            if values.is_empty() {
                return Err(SampleError::NoKinematics { field });
            }
        }
        if self.joints.is_none() {
            if let Some(expected) = self.axes.filter(|a| *a != message.names.len()) {
                return Err(SampleError::JointCount {
                    found: message.names.len(),
                    expected,
                    names: message.names.clone(),
                });
            }
            check_joint_names(&message.names)?;
            accepted.adopted_joints = true;
            self.joints = Some(message.names.clone());
        }
        // Where each joint sits in the message, worked out again only when its list changes.
        if message.names != self.last_names {
            let joints = self.joints.as_deref().unwrap_or_default();
            self.positions = locate(joints, &message.names)?;
            accepted.joints_reordered = !self.last_names.is_empty();
            self.last_names = message.names.clone();
        }
        self.current.clear();
        for field in [&message.effort, &message.position, &message.velocity] {
            self.current
                .extend(self.positions.iter().map(|p| field[*p]));
        }

        let t = |k: u64| self.origin_ns + k as i64 * self.period_ns;
        let previous = self.previous.take();
        match &previous {
            None => {
                self.origin_ns = stamp;
                self.emit(0, stamp, None, out);
                self.next_index = 1;
            }
            Some((previous, _)) if stamp - previous > self.max_gap_ns => {
                // First grid point at or after the new stamp: those before it are the gap.
                let after = (stamp - self.origin_ns + self.period_ns - 1) / self.period_ns;
                let after = after as u64;
                accepted.gap_frames = after.saturating_sub(self.next_index);
                self.next_index = self.next_index.max(after);
                if t(self.next_index) == stamp {
                    self.emit(self.next_index, stamp, None, out);
                    self.next_index += 1;
                }
            }
            Some((previous, values)) => {
                while t(self.next_index) <= stamp {
                    let at = t(self.next_index);
                    let weight = (at - previous) as f64 / (stamp - previous) as f64;
                    self.emit(self.next_index, at, Some((values, weight)), out);
                    self.next_index += 1;
                }
            }
        }
        // This message's values become the previous ones; the old buffer is the next current.
        let spare = previous.map(|(_, values)| values).unwrap_or_default();
        self.previous = Some((stamp, std::mem::replace(&mut self.current, spare)));
        Ok(accepted)
    }

    /// One frame at `at`: the current message's values, or interpolated from `from` with
    /// `weight` on the current ones.
    fn emit(&self, index: u64, at: i64, from: Option<(&[f64], f64)>, out: &mut Vec<Sampled>) {
        let values = match from {
            None => self.current.iter().map(|v| *v as f32).collect(),
            Some((from, weight)) => from
                .iter()
                .zip(&self.current)
                .map(|(a, b)| (a + (b - a) * weight) as f32)
                .collect(),
        };
        out.push(Sampled {
            index,
            timestamp_ns: at as u64,
            values,
        });
    }
}

/// Where each joint of `joints` is in `names`, or the first one missing.
fn locate(joints: &[String], names: &[String]) -> Result<Vec<usize>, SampleError> {
    joints
        .iter()
        .map(|j| {
            names
                .iter()
                .position(|n| n == j)
                .ok_or_else(|| SampleError::MissingJoint {
                    name: j.clone(),
                    found: names.to_vec(),
                })
        })
        .collect()
}

/// A whole recording's messages on the grid: what [`resample`] made of them.
#[derive(Debug, Default)]
pub struct Resampled {
    /// The frames, in grid order (gaps are missing indices).
    pub frames: Vec<Sampled>,
    /// The joint list, axis 1 first (`None`: no message could be sampled).
    pub joints: Option<Vec<String>>,
    /// Messages refused, by [`SampleError::label`].
    pub refused: BTreeMap<&'static str, u64>,
}

/// Samples a whole recording's messages, as a live source would one by one.
pub fn resample(
    messages: &[JointState],
    joints: Option<Vec<String>>,
    axes: usize,
    rate_hz: u32,
    max_gap_ns: u64,
) -> Resampled {
    let mut sampler = JointStateSampler::new(joints, rate_hz, max_gap_ns).expecting_joints(axes);
    let mut out = Resampled::default();
    for message in messages {
        if let Err(e) = sampler.push(message, &mut out.frames) {
            *out.refused.entry(e.label()).or_default() += 1;
        }
    }
    out.joints = sampler.joints().map(<[String]>::to_vec);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    /// Joint `j` at time `t` (ms): effort `t + j`, position `10 j`, velocity `-t`.
    fn message(stamp_ms: f64, names: &[&str]) -> JointState {
        let t = stamp_ms;
        let index = |n: &str| n.trim_start_matches('j').parse::<f64>().unwrap();
        JointState {
            stamp_ns: (stamp_ms * MS as f64) as i64,
            frame_id: String::new(),
            names: names.iter().map(|n| (*n).to_owned()).collect(),
            position: names.iter().map(|n| 10.0 * index(n)).collect(),
            velocity: names.iter().map(|_| -t).collect(),
            effort: names.iter().map(|n| t + index(n)).collect(),
        }
    }

    #[test]
    fn a_250_hz_stream_becomes_100_hz_frames_interpolated_at_the_grid() {
        let mut sampler = JointStateSampler::new(None, 100, (50 * MS) as u64);
        let mut out = Vec::new();
        for i in 0..26 {
            sampler
                .push(&message(1000.0 + 4.0 * i as f64, &["j1", "j2"]), &mut out)
                .unwrap();
        }
        // 100 ms of messages: frames at 0, 10, ..., 100 ms.
        assert_eq!(out.len(), 11);
        for (k, f) in out.iter().enumerate() {
            let t = 1000.0 + 10.0 * k as f64;
            assert_eq!(f.index, k as u64);
            assert_eq!(f.timestamp_ns, (t * MS as f64) as u64);
            let expected = [
                t as f32 + 1.0,
                t as f32 + 2.0,
                10.0,
                20.0,
                -t as f32,
                -t as f32,
            ];
            for (got, want) in f.values.iter().zip(expected) {
                assert!((got - want).abs() < 1e-3, "frame {k}: {:?}", f.values);
            }
        }
        assert_eq!(sampler.joints().unwrap(), ["j1", "j2"]);
    }

    #[test]
    fn joints_are_read_by_name_in_the_configured_order() {
        let configured = vec!["j2".to_owned(), "j1".to_owned()];
        let mut sampler = JointStateSampler::new(Some(configured), 100, (50 * MS) as u64);
        let mut out = Vec::new();
        let first = sampler.push(&message(0.0, &["j1", "j3", "j2"]), &mut out);
        assert!(!first.unwrap().adopted_joints);
        // Axis 1 is j2: effort 2, position 20.
        assert_eq!(out[0].values, [2.0, 1.0, 20.0, 10.0, 0.0, 0.0]);
        let reordered = sampler
            .push(&message(10.0, &["j2", "j1"]), &mut out)
            .unwrap();
        assert!(reordered.joints_reordered);
        assert_eq!(out[1].values, [12.0, 11.0, 20.0, 10.0, -10.0, -10.0]);
        // A renamed joint: refused, and the stream goes on afterwards.
        assert!(matches!(
            sampler.push(&message(20.0, &["j2", "j9"]), &mut out),
            Err(SampleError::MissingJoint { name, .. }) if name == "j1"
        ));
        sampler
            .push(&message(20.0, &["j2", "j1"]), &mut out)
            .unwrap();
        assert_eq!(out.len(), 3);
    }

    #[test]
    fn a_first_message_with_another_joint_count_or_bad_names_is_not_adopted() {
        let mut sampler = JointStateSampler::new(None, 100, (50 * MS) as u64).expecting_joints(2);
        let mut out = Vec::new();
        // A gripper joint beside the arm's two: which two to read must be named.
        let err = sampler
            .push(&message(0.0, &["j1", "j2", "j3"]), &mut out)
            .unwrap_err();
        assert_eq!(err.label(), "joint_count");
        assert!(err.to_string().contains("[source] joints"), "{err}");
        assert!(sampler.joints().is_none());
        let mut twice = message(5.0, &["j1", "j1"]);
        twice.names = vec!["j1".into(), "j1".into()];
        assert_eq!(
            sampler.push(&twice, &mut out).unwrap_err().label(),
            "bad_joint_names"
        );
        assert!(
            sampler
                .push(&message(10.0, &["j1", "j2"]), &mut out)
                .unwrap()
                .adopted_joints
        );
        assert_eq!(out.len(), 1);
        assert!(check_joint_names(&["a".repeat(65)]).is_err());
        assert!(check_joint_names(&[]).is_err());
    }

    #[test]
    fn a_gap_skips_its_grid_points_and_the_grid_keeps_its_phase() {
        let mut sampler = JointStateSampler::new(None, 100, (30 * MS) as u64);
        let mut out = Vec::new();
        for t in [0.0, 10.0, 20.0, 75.0, 80.0, 90.0] {
            sampler
                .push(&message(t, &["j1"]), &mut out)
                .map(|a| {
                    if t == 75.0 {
                        // 30..70 ms are never made; 80 ms is the next frame.
                        assert_eq!(a.gap_frames, 5);
                    }
                })
                .unwrap();
        }
        let indices: Vec<u64> = out.iter().map(|f| f.index).collect();
        assert_eq!(indices, [0, 1, 2, 8, 9]);
        assert_eq!(out[3].timestamp_ns, (80 * MS) as u64);
    }

    #[test]
    fn stamps_going_back_and_missing_kinematics_are_refused_and_change_nothing() {
        let mut sampler = JointStateSampler::new(None, 100, (50 * MS) as u64);
        let mut out = Vec::new();
        sampler.push(&message(100.0, &["j1"]), &mut out).unwrap();
        assert_eq!(
            sampler.push(&message(90.0, &["j1"]), &mut out),
            Err(SampleError::StampBackwards {
                previous: 100 * MS,
                now: 90 * MS
            })
        );
        assert!(sampler.push(&message(100.0, &["j1"]), &mut out).is_err());
        let mut no_velocity = message(105.0, &["j1"]);
        no_velocity.velocity.clear();
        assert_eq!(
            sampler.push(&no_velocity, &mut out),
            Err(SampleError::NoKinematics { field: "velocity" })
        );
        let mut negative = message(0.0, &["j1"]);
        negative.stamp_ns = -1;
        assert_eq!(
            sampler.push(&negative, &mut out).unwrap_err().label(),
            "bad_stamp"
        );
        sampler.push(&message(110.0, &["j1"]), &mut out).unwrap();
        assert_eq!(out.len(), 2);
        assert_eq!(out[1].index, 1);
    }
}
