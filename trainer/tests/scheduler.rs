//! The retrain policy and the training queue, on tokio's paused clock: first model, periodic
//! retraining, drift with its cooldown, and the queue's refusals.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use std::time::Duration;

use sentinel_protocol::{ControlRefusal, RobotId};
use sentinel_trainer::scheduler::{next_trigger, restored_instant, Next, Schedule, TrainingQueue};
use sentinel_trainer::trigger::Trigger;
use sentinel_trainer::Triggers;
use tokio::time::{advance, Instant};

fn triggers() -> Triggers {
    Triggers {
        first_model_after_cycles: 12,
        periodic_s: None,
        drift_bound: 1.5,
        drift_check_s: 30.0,
        cooldown_s: 120.0,
        ..Triggers::default()
    }
}

fn robot(n: u8) -> RobotId {
    RobotId::new(format!("arm-{n:02}")).unwrap()
}

/// A robot trained just now, its drift last measured just now.
fn trained_now() -> Schedule {
    Schedule {
        has_model: true,
        last_trained: Some(Instant::now()),
        last_drift_check: Some(Instant::now()),
        ..Schedule::default()
    }
}

#[tokio::test(start_paused = true)]
async fn the_first_model_waits_for_enough_cycles() {
    let t = triggers();
    let new = Schedule::default();
    assert_eq!(next_trigger(&new, 11, None, Instant::now(), &t), Next::Wait);
    assert_eq!(
        next_trigger(&new, 12, None, Instant::now(), &t),
        Next::Train(Trigger::First)
    );
    // Queued or training: nothing more, however much data arrives.
    let busy = Schedule {
        queued: true,
        ..new
    };
    assert_eq!(
        next_trigger(&busy, 500, None, Instant::now(), &t),
        Next::Wait
    );
}

#[tokio::test(start_paused = true)]
async fn periodic_retraining_fires_once_the_period_has_passed() {
    let t = Triggers {
        periodic_s: Some(600.0),
        ..triggers()
    };
    let s = trained_now();
    advance(Duration::from_secs(599)).await;
    // Not yet periodic; the drift check (30 s) is due instead.
    assert_eq!(
        next_trigger(&s, 0, None, Instant::now(), &t),
        Next::MeasureDrift
    );
    advance(Duration::from_secs(1)).await;
    assert_eq!(
        next_trigger(&s, 0, None, Instant::now(), &t),
        Next::Train(Trigger::Periodic)
    );
}

#[tokio::test(start_paused = true)]
async fn a_weekly_retrain_still_fires_when_the_trainer_restarts_every_day() {
    const DAY_NS: u64 = 86_400 * 1_000_000_000;
    const DAY: Duration = Duration::from_secs(86_400);
    let t = Triggers {
        periodic_s: Some(7.0 * 86_400.0),
        ..triggers()
    };
    // Wall clock of the last training, then one restart a day: each restart restores
    // `last_trained` from the registry's record, as the service does.
    let trained_at_ns = 1_800_000_000 * 1_000_000_000;
    advance(10 * DAY).await; // a monotonic clock that has run for a while
    let mut fired_on = None;
    for day in 1..=8u64 {
        let wall_now_ns = trained_at_ns + day * DAY_NS;
        let restored = Schedule {
            has_model: true,
            last_trained: restored_instant(trained_at_ns, wall_now_ns, Instant::now()),
            last_drift_check: Some(Instant::now()),
            ..Schedule::default()
        };
        if next_trigger(&restored, 0, None, Instant::now(), &t) == Next::Train(Trigger::Periodic) {
            fired_on = Some(day);
            break;
        }
        advance(DAY).await;
    }
    assert_eq!(fired_on, Some(7));
    // Long before the monotonic clock started (here: 57 years) still restores as that old.
    let long_ago = restored_instant(0, trained_at_ns, Instant::now());
    assert!(long_ago.is_none_or(|t| Instant::now() - t > Duration::from_secs(365 * 86_400)));
    // A model whose training time is unknown is older than any period.
    let unknown = Schedule {
        has_model: true,
        last_drift_check: Some(Instant::now()),
        ..Schedule::default()
    };
    assert_eq!(
        next_trigger(&unknown, 0, None, Instant::now(), &t),
        Next::Train(Trigger::Periodic)
    );
}

#[tokio::test(start_paused = true)]
async fn drift_is_measured_every_check_interval_and_retrains_only_after_the_cooldown() {
    let t = triggers();
    let mut s = trained_now();
    advance(Duration::from_secs(29)).await;
    assert_eq!(next_trigger(&s, 0, None, Instant::now(), &t), Next::Wait);
    advance(Duration::from_secs(1)).await;
    assert_eq!(
        next_trigger(&s, 0, None, Instant::now(), &t),
        Next::MeasureDrift
    );
    s.last_drift_check = Some(Instant::now());
    // A high score 30 s after a training: still cooling down.
    assert_eq!(
        next_trigger(&s, 0, Some(4.0), Instant::now(), &t),
        Next::Wait
    );
    advance(Duration::from_secs(90)).await;
    // 120 s after the training: a high score retrains, a normal one does not.
    assert_eq!(
        next_trigger(&s, 0, Some(1.4), Instant::now(), &t),
        Next::Wait
    );
    assert_eq!(
        next_trigger(&s, 0, Some(4.0), Instant::now(), &t),
        Next::Train(Trigger::Drift)
    );
}

#[tokio::test(start_paused = true)]
async fn the_queue_takes_each_robot_once_and_refuses_when_full() {
    let mut queue = TrainingQueue::new(2);
    assert_eq!(queue.enqueue(&robot(1), Trigger::First), Ok(1));
    assert_eq!(
        queue.enqueue(&robot(1), Trigger::Request),
        Err(ControlRefusal::AlreadyQueued)
    );
    assert_eq!(queue.enqueue(&robot(2), Trigger::First), Ok(2));
    assert_eq!(
        queue.enqueue(&robot(3), Trigger::First),
        Err(ControlRefusal::QueueFull)
    );
    // First come, first served; a robot in training is still busy.
    assert_eq!(queue.start_next(), Some((robot(1), Trigger::First)));
    assert!(queue.schedule(&robot(1)).training);
    assert_eq!(
        queue.enqueue(&robot(1), Trigger::Drift),
        Err(ControlRefusal::AlreadyQueued)
    );
    assert_eq!(queue.enqueue(&robot(3), Trigger::First), Ok(2));
    queue.finished(&robot(1), Instant::now(), true);
    let s = queue.schedule(&robot(1));
    assert!(!s.is_busy() && s.has_model && s.last_trained == Some(Instant::now()));
    // A failed training leaves a robot without a model waiting for its first.
    assert_eq!(queue.start_next(), Some((robot(2), Trigger::First)));
    queue.finished(&robot(2), Instant::now(), false);
    assert!(!queue.schedule(&robot(2)).has_model);
    assert_eq!(queue.len(), 1);
}
