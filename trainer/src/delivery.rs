//! Model delivery until acknowledged: which robots were sent a model they have not answered
//! yet, and when to send it again. Plain state; the service publishes what [`Deliveries::due`]
//! returns, on a tick, and tells it about acks and liveliness tokens.
//!
//! Rules: a published version waits for its agent's ack (accepted or rejected: either is an
//! answer). Without one it is sent again after [`FIRST_RETRY`], then at doubling intervals up
//! to [`MAX_RETRY`], for as long as it stays unanswered, and at once when the robot's
//! liveliness token appears (the agent came back). A newer version replaces an older one.

use std::collections::HashMap;
use std::time::Duration;

use sentinel_protocol::RobotId;
use tokio::time::Instant;

/// The first wait for an ack before a model is sent again.
pub const FIRST_RETRY: Duration = Duration::from_secs(15);
/// The longest wait between two sends.
pub const MAX_RETRY: Duration = Duration::from_secs(300);

#[derive(Debug, Clone, Copy)]
struct Waiting {
    version: u64,
    next: Instant,
    wait: Duration,
    sends: u32,
}

/// Models sent and not answered, per robot.
#[derive(Debug, Default)]
pub struct Deliveries {
    waiting: HashMap<RobotId, Waiting>,
}

impl Deliveries {
    /// `version` was just sent to `robot`.
    pub fn published(&mut self, robot: &RobotId, version: u64, now: Instant) {
        let entry = self.waiting.entry(robot.clone()).or_insert(Waiting {
            version,
            next: now,
            wait: FIRST_RETRY,
            sends: 0,
        });
        if entry.version != version {
            *entry = Waiting {
                version,
                next: now,
                wait: FIRST_RETRY,
                sends: 0,
            };
        }
        entry.sends += 1;
        entry.next = now + entry.wait;
        entry.wait = (entry.wait * 2).min(MAX_RETRY);
    }

    /// The agent answered about `version` (an older version's ack changes nothing).
    pub fn answered(&mut self, robot: &RobotId, version: u64) {
        if self
            .waiting
            .get(robot)
            .is_some_and(|w| w.version <= version)
        {
            self.waiting.remove(robot);
        }
    }

    /// The robot's agent is back (its liveliness token appeared): send at the next tick.
    pub fn appeared(&mut self, robot: &RobotId, now: Instant) {
        if let Some(w) = self.waiting.get_mut(robot) {
            w.next = now;
        }
    }

    /// What to send again now: `(robot, version)`.
    pub fn due(&self, now: Instant) -> Vec<(RobotId, u64)> {
        let mut due: Vec<(RobotId, u64)> = self
            .waiting
            .iter()
            .filter(|(_, w)| w.next <= now)
            .map(|(r, w)| (r.clone(), w.version))
            .collect();
        due.sort();
        due
    }

    /// Robots with a model not answered.
    pub fn unanswered(&self) -> usize {
        self.waiting.len()
    }

    /// How many times `robot`'s waiting version was sent.
    pub fn sends(&self, robot: &RobotId) -> u32 {
        self.waiting.get(robot).map_or(0, |w| w.sends)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robot() -> RobotId {
        RobotId::new("arm-01").unwrap()
    }

    #[tokio::test(start_paused = true)]
    async fn an_unanswered_model_is_sent_again_with_backoff_until_answered() {
        let mut d = Deliveries::default();
        let t0 = Instant::now();
        d.published(&robot(), 3, t0);
        assert!(d
            .due(t0 + FIRST_RETRY - Duration::from_millis(1))
            .is_empty());
        let first = t0 + FIRST_RETRY;
        assert_eq!(d.due(first), vec![(robot(), 3)]);
        d.published(&robot(), 3, first);
        assert!(d.due(first + FIRST_RETRY).is_empty(), "the wait doubled");
        assert_eq!(d.due(first + 2 * FIRST_RETRY).len(), 1);
        assert_eq!(d.sends(&robot()), 2);
        // Far on, the wait stops growing at MAX_RETRY.
        let mut t = first;
        for _ in 0..20 {
            t += MAX_RETRY;
            assert_eq!(d.due(t).len(), 1);
            d.published(&robot(), 3, t);
        }
        d.answered(&robot(), 2);
        assert_eq!(d.unanswered(), 1, "an older version's ack changes nothing");
        d.answered(&robot(), 3);
        assert_eq!(d.unanswered(), 0);
        assert!(d.due(t + MAX_RETRY).is_empty());
    }

    #[tokio::test(start_paused = true)]
    async fn a_returning_agent_gets_it_at_once_and_a_newer_version_replaces_the_older() {
        let mut d = Deliveries::default();
        let t0 = Instant::now();
        d.published(&robot(), 1, t0);
        d.appeared(&robot(), t0 + Duration::from_secs(1));
        assert_eq!(d.due(t0 + Duration::from_secs(1)), vec![(robot(), 1)]);
        d.published(&robot(), 2, t0 + Duration::from_secs(2));
        assert_eq!(d.sends(&robot()), 1, "a new version starts over");
        assert_eq!(
            d.due(t0 + Duration::from_secs(2) + FIRST_RETRY),
            vec![(robot(), 2)]
        );
        // An agent that is not waiting for anything is not sent anything when it appears.
        let other = RobotId::new("arm-02").unwrap();
        d.appeared(&other, t0);
        assert_eq!(d.due(t0 + Duration::from_secs(3)), vec![]);
    }
}
