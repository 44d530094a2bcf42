//! The pick-and-place task: joint-space waypoints joined by minimum-jerk segments, with an
//! `action` label per segment and small variation of pick/place positions between cycles.

use rand::Rng;

use crate::arm::DOF;

pub use sentinel_dataset::Action;

/// Joint angles, rad.
pub type Joints = [f64; DOF];

/// The rest pose between cycles. Chosen so its gravity torques resemble the voraus-AD excerpt
/// (axis 2 about +29 N m, axis 3 about -32 N m with the gripper): upper arm slightly past
/// vertical, forearm forward, wrist down.
pub const HOME: Joints = [0.0, -1.58, 1.45, -1.95, -std::f64::consts::FRAC_PI_2, 0.0];

/// One minimum-jerk segment.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// Phase label.
    pub action: Action,
    /// Start pose.
    pub from: Joints,
    /// End pose (equal to `from` for dwells).
    pub to: Joints,
    /// Duration, s.
    pub duration_s: f64,
}

/// Position, velocity and acceleration at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointState {
    /// rad
    pub q: Joints,
    /// rad/s
    pub qd: Joints,
    /// rad/s²
    pub qdd: Joints,
    /// Phase.
    pub action: Action,
}

/// A whole cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct CyclePlan {
    /// Segments in order.
    pub segments: Vec<Segment>,
    /// This cycle's can mass relative to the cell's usual can (cans are not identical).
    pub can_mass_factor: f64,
}

fn add(a: Joints, b: [f64; DOF]) -> Joints {
    std::array::from_fn(|i| a[i] + b[i])
}

/// A cell's program: where it picks and places, relative to [`HOME`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Program {
    /// The pose above the can, as an offset from home, rad.
    pub above_pick: Joints,
    /// The pose above the place, as an offset from home, rad.
    pub above_place: Joints,
    /// The descent from above to the can and to the place, rad.
    pub descent: Joints,
}

impl Program {
    /// The program the home simulator's cells run.
    pub const HOME: Program = Program {
        above_pick: [0.55, -0.15, 0.25, -0.10, 0.0, 0.3],
        above_place: [-0.60, -0.10, 0.20, -0.10, 0.0, -0.3],
        descent: [0.0, 0.22, -0.12, -0.10, 0.0, 0.0],
    };
}

impl CyclePlan {
    /// A cycle of the home program with pick/place positions jittered by up to `jitter_rad`
    /// per joint and durations scaled by `tempo` (1 = nominal, ~9.6 s).
    pub fn sample<R: Rng>(rng: &mut R, jitter_rad: f64, tempo: f64) -> CyclePlan {
        CyclePlan::of_program(&Program::HOME, rng, jitter_rad, tempo)
    }

    /// A cycle of `program`, jittered and timed as [`CyclePlan::sample`].
    pub fn of_program<R: Rng>(
        program: &Program,
        rng: &mut R,
        jitter_rad: f64,
        tempo: f64,
    ) -> CyclePlan {
        let mut j = |scale: f64| -> [f64; DOF] {
            std::array::from_fn(|i| {
                if i < 4 {
                    rng.gen_range(-1.0..=1.0) * jitter_rad * scale
                } else {
                    0.0
                }
            })
        };
        let above_pick = add(add(HOME, program.above_pick), j(1.0));
        let pick = add(above_pick, program.descent);
        let above_place = add(add(HOME, program.above_place), j(1.0));
        let place = add(above_place, program.descent);
        let can_mass_factor = rng.gen_range(0.85..1.15);
        let start_delay = rng.gen_range(0.01..0.4);
        let mut d = |nominal: f64| nominal * tempo * rng.gen_range(0.93..1.07);
        let seg = |action, from, to, duration_s| Segment {
            action,
            from,
            to,
            duration_s,
        };
        CyclePlan {
            can_mass_factor,
            segments: vec![
                // The cell's start signal arrives with some jitter: the arm idles at home first.
                seg(Action::MoveToPick, HOME, HOME, start_delay),
                seg(Action::MoveToPick, HOME, above_pick, d(1.6)),
                seg(Action::Descend, above_pick, pick, d(0.9)),
                seg(Action::Grasp, pick, pick, d(0.5)),
                seg(Action::Lift, pick, above_pick, d(0.9)),
                seg(Action::Carry, above_pick, above_place, d(1.9)),
                seg(Action::Place, above_place, place, d(0.9)),
                seg(Action::Release, place, place, d(0.5)),
                seg(Action::Retreat, place, above_place, d(0.8)),
                seg(Action::Return, above_place, HOME, d(1.6)),
            ],
        }
    }

    /// Total duration, s.
    pub fn duration_s(&self) -> f64 {
        self.segments.iter().map(|s| s.duration_s).sum()
    }

    /// Start and end time of the first segment with `action`.
    pub fn window_of(&self, action: Action) -> Option<(f64, f64)> {
        let mut t = 0.0;
        for s in &self.segments {
            if s.action == action {
                return Some((t, t + s.duration_s));
            }
            t += s.duration_s;
        }
        None
    }

    /// The state at time `t` (clamped to the cycle).
    pub fn state_at(&self, t: f64) -> JointState {
        let mut start = 0.0;
        let last = self.segments.len() - 1;
        for (k, s) in self.segments.iter().enumerate() {
            if t < start + s.duration_s || k == last {
                let tau = ((t - start) / s.duration_s).clamp(0.0, 1.0);
                // Minimum jerk: s = 10τ³ - 15τ⁴ + 6τ⁵.
                let p = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau));
                let v = 30.0 * tau * tau * (1.0 - tau) * (1.0 - tau) / s.duration_s;
                let a =
                    60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / (s.duration_s * s.duration_s);
                let delta: [f64; DOF] = std::array::from_fn(|i| s.to[i] - s.from[i]);
                return JointState {
                    q: std::array::from_fn(|i| s.from[i] + delta[i] * p),
                    qd: std::array::from_fn(|i| delta[i] * v),
                    qdd: std::array::from_fn(|i| delta[i] * a),
                    action: s.action,
                };
            }
            start += s.duration_s;
        }
        unreachable!("the loop returns at the last segment")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::SeedableRng;

    #[test]
    fn a_cycle_lasts_8_to_12_s_and_is_smooth() {
        let mut rng = StdRng::seed_from_u64(1);
        for _ in 0..20 {
            let plan = CyclePlan::sample(&mut rng, 0.03, 1.0);
            let d = plan.duration_s();
            assert!((8.0..=12.0).contains(&d), "{d}");
            // Continuous position, zero velocity at both ends.
            let dt = 1e-4;
            let mut prev = plan.state_at(0.0);
            assert!(prev.qd.iter().all(|v| v.abs() < 1e-12));
            let mut t = dt;
            while t < d {
                let s = plan.state_at(t);
                for i in 0..DOF {
                    assert!((s.q[i] - prev.q[i]).abs() < 1e-3, "jump at {t}");
                }
                prev = s;
                t += dt;
            }
            let end = plan.state_at(d).q;
            assert!(
                (0..DOF).all(|i| (end[i] - HOME[i]).abs() < 1e-12),
                "{end:?}"
            );
        }
    }

    #[test]
    fn velocity_and_acceleration_are_the_derivatives_of_position() {
        let plan = CyclePlan::sample(&mut StdRng::seed_from_u64(2), 0.03, 1.0);
        let h = 1e-6;
        for t in [0.3, 1.0, 2.2, 4.0, 6.5, 8.0] {
            let (a, b, c) = (plan.state_at(t - h), plan.state_at(t), plan.state_at(t + h));
            for i in 0..DOF {
                let qd = (c.q[i] - a.q[i]) / (2.0 * h);
                let qdd = (c.qd[i] - a.qd[i]) / (2.0 * h);
                assert!((qd - b.qd[i]).abs() < 1e-5, "qd t {t} joint {i}");
                assert!((qdd - b.qdd[i]).abs() < 1e-4, "qdd t {t} joint {i}");
            }
        }
    }
}
