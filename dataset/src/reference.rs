//! The per-cycle rest reference: a torque sensor's offset wanders with temperature from cycle to
//! cycle, and an offset of a few tenths of a newton-metre hides the small faults (a can gripped
//! off-centre moves a joint's torque by about 0.1 N m). While the arm stands still the residual
//! against the controller's target torque is that offset alone (no velocity, no friction), so
//! it can be measured at every rest and taken off the frames that follow.
//!
//! [`RestReference`] does it causally, frame by frame, as an agent can online: the offset in
//! force is the mean residual of the latest complete rest (all joint speeds under
//! [`RestReference::REST_SPEED`] for at least [`RestReference::MIN_REST_FRAMES`] frames),
//! clamped to [`RestReference::MAX_OFFSET_NM`] so that a rest torque far off the model (a load
//! that should not be there) is never "referenced away". Before the first rest nothing is
//! subtracted.

use sentinel_protocol::{ChannelError, InputChannels};

use crate::frames::Frames;

/// Where the reference reads its inputs in a frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReferenceColumns {
    /// For each reconstructed channel, the index of its joint's `target_torque` column.
    target: Vec<usize>,
    /// The `joint_velocity` columns.
    velocity: Vec<usize>,
}

impl ReferenceColumns {
    /// The columns of `inputs`: every reconstructed channel must be a torque of a joint whose
    /// target torque is in the context, and the joint velocities must be there too.
    pub fn new(inputs: &InputChannels) -> Result<ReferenceColumns, ChannelError> {
        let names: Vec<&str> = inputs.all().collect();
        let find = |name: String| {
            names
                .iter()
                .position(|n| *n == name)
                .ok_or(ChannelError::Missing { name })
        };
        let target = inputs
            .reconstructed
            .iter()
            .map(|c| {
                let axis = c.rsplit_once('_').map_or("", |(_, a)| a);
                find(format!("target_torque_{axis}"))
            })
            .collect::<Result<_, _>>()?;
        let velocity: Vec<usize> = names
            .iter()
            .enumerate()
            .filter(|(_, n)| n.starts_with("joint_velocity_"))
            .map(|(i, _)| i)
            .collect();
        if velocity.is_empty() {
            return Err(ChannelError::Missing {
                name: "joint_velocity_1".into(),
            });
        }
        Ok(ReferenceColumns { target, velocity })
    }
}

/// The streaming rest reference (see the module docs).
#[derive(Debug, Clone)]
pub struct RestReference {
    columns: ReferenceColumns,
    /// The offset in force, per reconstructed channel.
    offset: Vec<f32>,
    /// Residual sums of the rest under way.
    sum: Vec<f64>,
    rest_frames: usize,
}

impl RestReference {
    /// Joint speed under which the arm counts as standing still, rad/s.
    pub const REST_SPEED: f32 = 1e-3;
    /// Frames of stillness a rest needs before its mean counts (0.2 s at 100 Hz).
    pub const MIN_REST_FRAMES: usize = 20;
    /// Largest offset taken off, N m: several times a strain gauge's thermal wander.
    pub const MAX_OFFSET_NM: f32 = 0.5;

    /// A reference over frames laid out as `columns` describes, nothing subtracted yet.
    pub fn new(columns: ReferenceColumns) -> RestReference {
        let n = columns.target.len();
        RestReference {
            columns,
            offset: vec![0.0; n],
            sum: vec![0.0; n],
            rest_frames: 0,
        }
    }

    /// Takes the offset in force off `frame`'s reconstructed channels (in place) after letting
    /// the frame update the rest under way.
    pub fn apply(&mut self, frame: &mut [f32]) {
        let still = self
            .columns
            .velocity
            .iter()
            .all(|v| frame[*v].abs() < Self::REST_SPEED);
        if still {
            for (c, s) in self.sum.iter_mut().enumerate() {
                *s += f64::from(frame[c] - frame[self.columns.target[c]]);
            }
            self.rest_frames += 1;
        } else {
            if self.rest_frames >= Self::MIN_REST_FRAMES {
                let n = self.rest_frames as f64;
                for (o, s) in self.offset.iter_mut().zip(&self.sum) {
                    *o = ((s / n) as f32).clamp(-Self::MAX_OFFSET_NM, Self::MAX_OFFSET_NM);
                }
            }
            self.sum.fill(0.0);
            self.rest_frames = 0;
        }
        for (v, o) in frame.iter_mut().zip(&self.offset) {
            *v -= o;
        }
    }

    /// The referenced copy of one recording, the reference starting fresh.
    pub fn referenced(columns: &ReferenceColumns, frames: &Frames) -> Frames {
        let mut reference = RestReference::new(columns.clone());
        let mut out = Frames::new(frames.n_reconstructed(), frames.n_context());
        let mut row = vec![0f32; frames.width()];
        for f in frames.iter() {
            row.copy_from_slice(f);
            reference.apply(&mut row);
            out.push(&row);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sentinel_protocol::InputSet;

    #[test]
    fn the_offset_measured_at_rest_comes_off_what_follows_and_is_clamped() {
        let inputs = InputSet::TorquesKinematicsTarget.channels();
        let columns = ReferenceColumns::new(&inputs).unwrap();
        let frame = |torque: f32, target: f32, speed: f32| {
            let mut f = vec![0f32; inputs.width()];
            f[..12].fill(torque);
            f[24..].fill(target);
            f[18..24].fill(speed);
            f
        };
        let mut frames = Frames::new(12, 18);
        for _ in 0..30 {
            frames.push(&frame(10.2, 10.0, 0.0)); // a rest: offset 0.2
        }
        frames.push(&frame(5.0, 5.0, 1.0)); // moving again
        for _ in 0..30 {
            frames.push(&frame(13.0, 10.0, 0.0)); // 3 N m off: not a drift
        }
        frames.push(&frame(5.0, 5.0, 1.0));
        frames.push(&frame(5.0, 5.0, 1.0));
        let out = RestReference::referenced(&columns, &frames);
        assert_eq!(out.frame(0)[0], 10.2, "nothing before the first rest ends");
        assert!(
            (out.frame(30)[0] - 4.8).abs() < 1e-5,
            "{}",
            out.frame(30)[0]
        );
        assert_eq!(out.frame(30)[12], 0.0, "context untouched");
        assert!((out.frame(62)[0] - 4.5).abs() < 1e-5, "clamped at 0.5");
        let torques = InputSet::Torques.channels();
        assert!(ReferenceColumns::new(&torques).is_err());
    }
}
