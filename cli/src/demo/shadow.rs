//! The demo's shadow scenario: it tells what each robot's candidate does (put in shadow,
//! promoted, dropped), starts a deliberately bad rollout and follows it.
//!
//! The bad change is a calibration on too few cycles with a loose threshold: its candidate
//! flags far more normal windows than production, so the promotion policy rejects it, the
//! rollout pauses and its canary is rolled back; production never stopped scoring, and the
//! candidate never raised an alarm.

use std::sync::atomic::Ordering;
use std::time::Duration;

use sentinel_protocol::keys::rollout_key;
use sentinel_protocol::{
    decode, encode, FleetId, RobotId, RolloutCommand, RolloutPhase, RolloutPlan, RolloutReply,
    RolloutRequest, RolloutView,
};

use sentinel_agent::LiveView;

/// The `[training]` settings of the bad rollout: three cycles (one to calibrate on) and a
/// threshold that 30 % of its calibration windows exceed.
pub const BAD_TRAINING: &str = "max_cycles = 3\nthreshold = \"far:0.3\"\n";

/// What the demo last saw of one robot's models.
#[derive(Debug, Default, Clone, Copy)]
pub struct Seen {
    model: u64,
    candidate: u64,
    /// Production alarms raised when the candidate was put in shadow.
    alarms_at_shadow: u64,
}

/// Events since the last look at `view`: a candidate in shadow, promoted or dropped.
pub fn candidate_events(robot: &RobotId, view: &LiveView, seen: &mut Seen) -> Vec<String> {
    let model = view.model_version.load(Ordering::Relaxed);
    let candidate = view.candidate_version.load(Ordering::Relaxed);
    let alarms = view.alarms_raised.load(Ordering::Relaxed);
    let mut events = Vec::new();
    if candidate != seen.candidate {
        if seen.candidate != 0 {
            if model == seen.candidate {
                events.push(format!(
                    "{robot}: candidate v{} promoted after its shadow period",
                    seen.candidate
                ));
            } else {
                events.push(format!(
                    "{robot}: candidate v{} dropped (rejected); production alarms while it shadowed: {}",
                    seen.candidate,
                    alarms - seen.alarms_at_shadow
                ));
            }
        }
        if candidate != 0 {
            events.push(format!(
                "{robot}: v{candidate} in shadow next to production v{model}"
            ));
            seen.alarms_at_shadow = alarms;
        }
    }
    seen.model = model;
    seen.candidate = candidate;
    events
}

/// The shadow half of the demo's scenario: candidate events of every robot, the bad rollout
/// once it is due, and its state every 5 s after.
pub struct ShadowScenario {
    seen: Vec<Seen>,
    bad_rollout_started: bool,
    rollout_seen: Option<(RolloutPhase, u32)>,
    ticks: u64,
}

impl ShadowScenario {
    /// For `robots` robots.
    pub fn new(robots: usize) -> ShadowScenario {
        ShadowScenario {
            seen: vec![Seen::default(); robots],
            bad_rollout_started: false,
            rollout_seen: None,
            ticks: 0,
        }
    }

    /// One second of the demo: what happened since the last tick. The bad rollout's canary
    /// is the last robot, neither the drifting one (the first) nor the first faulty one.
    pub async fn tick(
        &mut self,
        robots: &[(&RobotId, &LiveView)],
        bad_rollout_due: bool,
        session: &zenoh::Session,
        fleet: &FleetId,
    ) -> Vec<String> {
        self.ticks += 1;
        let mut events = Vec::new();
        for ((robot, view), seen) in robots.iter().zip(&mut self.seen) {
            events.extend(candidate_events(robot, view, seen));
        }
        if bad_rollout_due && !self.bad_rollout_started {
            self.bad_rollout_started = true;
            if let Some((canary, _)) = robots.last() {
                let start = bad_rollout((*canary).clone());
                if let Err(why) = rollout(session, fleet, start).await {
                    events.push(format!("the bad rollout was refused: {why}"));
                }
            }
        }
        if self.bad_rollout_started && self.ticks.is_multiple_of(5) {
            if let Ok(Some(view)) = rollout(session, fleet, RolloutCommand::Status).await {
                events.extend(rollout_event(&view, &mut self.rollout_seen));
            }
        }
        events
    }
}

/// Sends one rollout command through `session`; the trainer's view, or its refusal.
pub async fn rollout(
    session: &zenoh::Session,
    fleet: &FleetId,
    command: RolloutCommand,
) -> Result<Option<RolloutView>, String> {
    let payload = encode(&RolloutRequest { command }).map_err(|e| e.to_string())?;
    let answers = sentinel_net::session::query(
        session,
        &rollout_key(fleet),
        payload,
        Duration::from_secs(5),
    )
    .await
    .map_err(|e| e.to_string())?;
    let answer = answers.first().map(Vec::as_slice).unwrap_or_default();
    match decode::<RolloutReply>(answer).map_err(|e| e.to_string())? {
        RolloutReply::Status(view) => Ok(view),
        RolloutReply::Refused(why) => Err(why),
    }
}

/// The bad rollout, with `canary` as its only cohort.
pub fn bad_rollout(canary: RobotId) -> RolloutCommand {
    RolloutCommand::Start(RolloutPlan {
        description: "deliberately bad: calibrated on 3 cycles, threshold far:0.3".into(),
        training_toml: BAD_TRAINING.into(),
        canary: vec![canary],
        canary_count: 1,
        cohort_percents: vec![100],
    })
}

/// One line on a rollout's state change, if it changed.
pub fn rollout_event(view: &RolloutView, last: &mut Option<(RolloutPhase, u32)>) -> Option<String> {
    let now = (view.phase, view.cohort);
    if *last == Some(now) {
        return None;
    }
    *last = Some(now);
    let mut line = format!(
        "rollout {} ({}): {}, cohort {} of {}",
        view.id,
        view.description,
        view.phase.name(),
        view.cohort + 1,
        view.cohorts
    );
    if !view.reason.is_empty() {
        line.push_str(&format!(": {}", view.reason));
    }
    Some(line)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_candidate_s_life_reads_as_events() {
        let robot = RobotId::new("arm-01").unwrap();
        let view = LiveView::default();
        let mut seen = Seen::default();
        view.model_version.store(1, Ordering::Relaxed);
        assert!(candidate_events(&robot, &view, &mut seen).is_empty());
        view.candidate_version.store(2, Ordering::Relaxed);
        assert_eq!(
            candidate_events(&robot, &view, &mut seen),
            ["arm-01: v2 in shadow next to production v1"]
        );
        view.candidate_version.store(0, Ordering::Relaxed);
        view.model_version.store(2, Ordering::Relaxed);
        assert_eq!(
            candidate_events(&robot, &view, &mut seen),
            ["arm-01: candidate v2 promoted after its shadow period"]
        );
        view.candidate_version.store(3, Ordering::Relaxed);
        candidate_events(&robot, &view, &mut seen);
        view.candidate_version.store(0, Ordering::Relaxed);
        let dropped = candidate_events(&robot, &view, &mut seen);
        assert!(dropped[0].contains("v3 dropped (rejected)"), "{dropped:?}");
    }

    #[test]
    fn the_bad_rollout_is_a_valid_request() {
        let request = RolloutRequest {
            command: bad_rollout(RobotId::new("arm-02").unwrap()),
        };
        assert!(encode(&request).is_ok());
        let settings: sentinel_trainer::TrainingSettings = toml::from_str(BAD_TRAINING).unwrap();
        assert_eq!(settings.max_cycles, 3);
    }
}
