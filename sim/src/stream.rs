//! A robot as an endless stream of frames: the embedded default data source of the agent and
//! the demo. Cycles follow each other back to back; anomalies can be scheduled per cycle.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use crate::anomaly::Anomaly;
use crate::robot::RobotSim;
use crate::trajectory::CyclePlan;

/// How fast frames come out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// Each frame waits until its time has come on the wall clock (a live robot).
    RealTime,
    /// No waiting (replays, tests, benchmarks).
    AsFastAsPossible,
}

use sentinel_dataset::Kinematics;
pub use sentinel_dataset::StreamFrame;

/// Decides the anomaly of each upcoming cycle (cycle index from 0), seeing the robot and the
/// cycle's plan (whose carry segment places contact anomalies, see [`Anomaly::draw`]).
pub type AnomalySchedule = Box<dyn FnMut(u64, &RobotSim, &CyclePlan) -> Option<Anomaly> + Send>;

/// An endless frame source over a [`RobotSim`].
pub struct FrameStream {
    sim: RobotSim,
    schedule: AnomalySchedule,
    pacing: Pacing,
    rate_hz: f64,
    start_ns: u64,
    started: Option<Instant>,
    next_index: u64,
    cycle: u64,
    buffered: VecDeque<(StreamFrame, f64)>,
    current: Option<CycleStart>,
}

/// The cycle a stream's frames come from now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleStart {
    /// Index of its first frame.
    pub first_index: u64,
    /// Its frames.
    pub frames: u64,
    /// Its anomaly, if any.
    pub anomaly: Option<Anomaly>,
    /// When the anomaly first acts, seconds from the cycle's start
    /// ([`crate::robot::anomaly_onset_s`]; 0 for a normal cycle).
    pub onset_s: f64,
}

impl FrameStream {
    /// Streams `sim` at `rate_hz` (the simulator's native rate), starting the robot clock at
    /// `start_ns`. `schedule` picks each cycle's anomaly (return `None` for normal cycles).
    pub fn new(
        sim: RobotSim,
        rate_hz: f64,
        start_ns: u64,
        pacing: Pacing,
        schedule: AnomalySchedule,
    ) -> Self {
        FrameStream {
            sim,
            schedule,
            pacing,
            rate_hz,
            start_ns,
            started: None,
            next_index: 0,
            cycle: 0,
            buffered: VecDeque::new(),
            current: None,
        }
    }

    /// Only normal cycles.
    pub fn normal(sim: RobotSim, rate_hz: f64, start_ns: u64, pacing: Pacing) -> Self {
        Self::new(sim, rate_hz, start_ns, pacing, Box::new(|_, _, _| None))
    }

    /// The simulated robot (e.g. to read its operating hours).
    pub fn sim(&self) -> &RobotSim {
        &self.sim
    }

    /// The simulated robot, mutable (e.g. to add wear between cycles).
    pub fn sim_mut(&mut self) -> &mut RobotSim {
        &mut self.sim
    }

    /// Task cycles begun so far (the one the last frame came from included).
    pub fn cycles_begun(&self) -> u64 {
        self.cycle
    }

    /// The cycle the last frame came from (none before the first frame).
    pub fn current_cycle(&self) -> Option<&CycleStart> {
        self.current.as_ref()
    }

    fn refill(&mut self) {
        let plan = self.sim.next_plan();
        let anomaly = (self.schedule)(self.cycle, &self.sim, &plan);
        let sample = self.sim.run_plan(&plan, anomaly);
        self.cycle += 1;
        self.current = Some(CycleStart {
            first_index: self.next_index,
            frames: sample.frames.len() as u64,
            anomaly,
            onset_s: anomaly.map_or(0.0, |a| crate::robot::anomaly_onset_s(&plan, &a)),
        });
        for f in &sample.frames {
            let index = self.next_index;
            self.next_index += 1;
            let t_s = index as f64 / self.rate_hz;
            self.buffered.push_back((
                StreamFrame {
                    index,
                    timestamp_ns: self.start_ns + (t_s * 1e9).round() as u64,
                    torques: f.torques(),
                    kinematics: Some(Kinematics {
                        joint_position: f.q.map(|v| v as f32),
                        joint_velocity: f.qd.map(|v| v as f32),
                        target_torque: f.target_torque.map(|v| v as f32),
                    }),
                    action: f.action,
                    category: sample.category,
                },
                t_s,
            ));
        }
    }
}

impl Iterator for FrameStream {
    type Item = StreamFrame;

    fn next(&mut self) -> Option<StreamFrame> {
        if self.buffered.is_empty() {
            self.refill();
        }
        let (frame, t_s) = self.buffered.pop_front()?;
        if self.pacing == Pacing::RealTime {
            let started = *self.started.get_or_insert_with(Instant::now);
            let due = started + Duration::from_secs_f64(t_s);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        Some(frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::anomaly::Category;
    use crate::robot::{RobotProfile, SimOptions};
    use sentinel_protocol::RobotId;

    fn sim() -> RobotSim {
        RobotSim::new(
            RobotProfile::nominal(RobotId::new("arm-01").expect("valid id")),
            1,
            SimOptions::default(),
        )
    }

    #[test]
    fn frames_are_contiguous_across_cycles_with_regular_timestamps() {
        let frames: Vec<_> = FrameStream::normal(sim(), 100.0, 1_000, Pacing::AsFastAsPossible)
            .take(2500)
            .collect();
        for (i, f) in frames.iter().enumerate() {
            assert_eq!(f.index, i as u64);
            assert_eq!(f.timestamp_ns, 1_000 + i as u64 * 10_000_000);
            assert!(f.torques.iter().all(|v| v.is_finite()));
        }
    }

    #[test]
    fn the_schedule_decides_each_cycles_category() {
        let schedule: AnomalySchedule =
            Box::new(|cycle, _, _| (cycle == 1).then_some(Anomaly::MissCan));
        let frames: Vec<_> = FrameStream::new(sim(), 100.0, 0, Pacing::AsFastAsPossible, schedule)
            .take(3000)
            .collect();
        let categories: Vec<Category> = frames.iter().map(|f| f.category).collect();
        let first_anomalous = categories
            .iter()
            .position(|c| *c == Category::MissCan)
            .expect("cycle 1 is anomalous");
        assert!(first_anomalous > 700, "cycle 0 is normal");
        assert!(categories[..first_anomalous]
            .iter()
            .all(|c| *c == Category::Normal));
    }
}
