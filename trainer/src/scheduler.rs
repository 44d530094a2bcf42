//! When a robot is trained: the retrain trigger policy and the training queue, as plain state
//! and functions of it. The service's scheduler task asks [`next_trigger`] for every robot on
//! each tick and acts on the answer; tests drive both with tokio's paused clock
//! (`trainer/tests/scheduler.rs`).
//!
//! Policy, in order:
//! 1. a robot whose training is queued or running waits;
//! 2. a robot without a model gets its first once `first_model_after_cycles` cycles are stored;
//! 3. with `periodic_s` set, a robot trained that long ago is retrained (a restarted trainer
//!    knows when from the registry, [`restored_instant`]);
//! 4. every `drift_check_s` its recent normal windows are scored by its model (the scheduler
//!    measures; [`next_trigger`] only says when) and a score above `drift_bound` retrains it,
//!    unless it was trained less than `cooldown_s` ago.

use std::collections::{HashMap, VecDeque};

use sentinel_protocol::{ControlRefusal, RobotId};
use tokio::time::Instant;

use crate::config::Triggers;
use crate::trigger::Trigger;

/// One robot's scheduling state.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Schedule {
    /// A training is waiting in the queue.
    pub queued: bool,
    /// A training is running.
    pub training: bool,
    /// The robot has a current model (drift checks need one).
    pub has_model: bool,
    /// When its last training ended.
    pub last_trained: Option<Instant>,
    /// When its drift was last measured.
    pub last_drift_check: Option<Instant>,
}

impl Schedule {
    /// Queued or running.
    pub fn is_busy(&self) -> bool {
        self.queued || self.training
    }
}

/// What to do for a robot now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Next {
    /// Nothing yet.
    Wait,
    /// Queue a training.
    Train(Trigger),
    /// A drift check is due: measure the drift score and ask again with it.
    MeasureDrift,
}

/// The policy of the module docs for one robot: `stored_cycles` normal cycles are in its
/// store; `drift` is the drift score just measured (`None`: not measured on this tick).
pub fn next_trigger(
    schedule: &Schedule,
    stored_cycles: usize,
    drift: Option<f32>,
    now: Instant,
    triggers: &Triggers,
) -> Next {
    if schedule.is_busy() {
        return Next::Wait;
    }
    if !schedule.has_model {
        return if stored_cycles >= triggers.first_model_after_cycles {
            Next::Train(Trigger::First)
        } else {
            Next::Wait
        };
    }
    let since = |t: Option<Instant>| t.map(|t| now.saturating_duration_since(t).as_secs_f64());
    if let Some(period) = triggers.periodic_s {
        // A model whose training time is unknown (restored, older than the monotonic clock)
        // is as old as any period.
        if since(schedule.last_trained).is_none_or(|elapsed| elapsed >= period) {
            return Next::Train(Trigger::Periodic);
        }
    }
    match drift {
        None => {
            let due = since(schedule.last_drift_check).is_none_or(|e| e >= triggers.drift_check_s);
            if due {
                Next::MeasureDrift
            } else {
                Next::Wait
            }
        }
        Some(score) => {
            // The score is measured whenever due (the dashboard shows it); only the trigger
            // waits for the cooldown.
            let cooled = since(schedule.last_trained).is_none_or(|e| e >= triggers.cooldown_s);
            if score > triggers.drift_bound && cooled {
                Next::Train(Trigger::Drift)
            } else {
                Next::Wait
            }
        }
    }
}

/// When a training that ended at wall-clock `ended_at_ns` ended, on the monotonic clock whose
/// present is `now` (wall clock `wall_now_ns`): how a restarted trainer restores each robot's
/// `last_trained` from the registry, so periodic retraining survives restarts. A time in the
/// future (a clock step) counts as now; `None` when the monotonic clock cannot go back that far
/// (it starts at boot), which [`next_trigger`] treats as "longer ago than any period".
pub fn restored_instant(ended_at_ns: u64, wall_now_ns: u64, now: Instant) -> Option<Instant> {
    now.checked_sub(std::time::Duration::from_nanos(
        wall_now_ns.saturating_sub(ended_at_ns),
    ))
}

/// Robots waiting for a training, first come first served, at most one entry per robot.
#[derive(Debug)]
pub struct TrainingQueue {
    waiting: VecDeque<(RobotId, Trigger)>,
    schedules: HashMap<RobotId, Schedule>,
    capacity: usize,
}

impl TrainingQueue {
    /// An empty queue of at most `capacity` robots.
    pub fn new(capacity: usize) -> TrainingQueue {
        TrainingQueue {
            waiting: VecDeque::new(),
            schedules: HashMap::new(),
            capacity,
        }
    }

    /// A robot's schedule (the default for a robot never seen).
    pub fn schedule(&self, robot: &RobotId) -> Schedule {
        self.schedules.get(robot).copied().unwrap_or_default()
    }

    /// Changes a robot's schedule.
    pub fn schedule_mut(&mut self, robot: &RobotId) -> &mut Schedule {
        self.schedules.entry(robot.clone()).or_default()
    }

    /// Queues a training of `robot`; returns the queue's new length. Refused while the robot is
    /// queued or training, and when the queue is full.
    pub fn enqueue(&mut self, robot: &RobotId, trigger: Trigger) -> Result<usize, ControlRefusal> {
        if self.schedule(robot).is_busy() {
            return Err(ControlRefusal::AlreadyQueued);
        }
        if self.waiting.len() >= self.capacity {
            return Err(ControlRefusal::QueueFull);
        }
        self.schedule_mut(robot).queued = true;
        self.waiting.push_back((robot.clone(), trigger));
        Ok(self.waiting.len())
    }

    /// Takes the next job off the queue and marks its robot as training.
    pub fn start_next(&mut self) -> Option<(RobotId, Trigger)> {
        let (robot, trigger) = self.waiting.pop_front()?;
        let s = self.schedule_mut(&robot);
        s.queued = false;
        s.training = true;
        Some((robot, trigger))
    }

    /// Records that `robot`'s training ended at `now`, with a new model or not.
    pub fn finished(&mut self, robot: &RobotId, now: Instant, has_model: bool) {
        let s = self.schedule_mut(robot);
        s.training = false;
        s.last_trained = Some(now);
        s.has_model |= has_model;
    }

    /// Robots waiting.
    pub fn len(&self) -> usize {
        self.waiting.len()
    }

    /// Whether none waits.
    pub fn is_empty(&self) -> bool {
        self.waiting.is_empty()
    }
}
