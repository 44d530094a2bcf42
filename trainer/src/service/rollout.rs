//! The staged rollout's shell: the operator's requests on the rollout queryable, the driver
//! asking [`Rollout::advance`] every second, and the actions it returns (trainings queued,
//! cohorts rolled back). Every change of the rollout is in `rollout.json` before it acts.

use sentinel_protocol::clock::unix_now_ns;
use std::collections::VecDeque;

use sentinel_protocol::{RolloutCommand, RolloutReply, RolloutRequest};

use super::requests::{do_rollback, RollbackError};
use super::*;
use crate::promotion::RejectionReason;
use crate::registry::ShadowOutcome;
use crate::rollout::{self, Action, Fate, Observe, Rollout};

/// How often the rollout is driven.
pub(super) const ROLLOUT_TICK: Duration = Duration::from_secs(1);
/// Alarm times kept per robot for the alarm-rate condition.
pub(super) const ALARMS_KEPT: usize = 10_000;

/// How the registry records a `NeedsUpgrade` answer (the agent's, or the trainer's own for a
/// model it withheld from a format-6 agent).
const NEEDS_UPGRADE: &str = "rejected: needs_upgrade";

/// What the trainer knows of its fleet, as the rollout reads it.
struct FleetView<'a> {
    registry: &'a Registry,
    alarms: &'a HashMap<RobotId, VecDeque<u64>>,
}

impl Observe for FleetView<'_> {
    fn fate(&self, robot: &RobotId, version: u64) -> Fate {
        let Some(record) = self.registry.robot(robot) else {
            return Fate::Unanswered;
        };
        let Some(v) = record.versions.iter().find(|v| v.version == version) else {
            return Fate::Unanswered;
        };
        if let Some(ShadowOutcome::Rejected { reason, .. }) = &v.shadow {
            return Fate::Rejected(reason.clone());
        }
        match v.ack.as_deref() {
            Some(ack) if ack.starts_with(NEEDS_UPGRADE) => Fate::Rejected(format!(
                "needs upgrade: {}",
                ack[NEEDS_UPGRADE.len()..].trim_start_matches(": ")
            )),
            Some(ack) if ack.starts_with("rejected") => Fate::Rejected(format!("the agent {ack}")),
            Some("accepted") if record.current == Some(version) => Fate::Live,
            Some(_) => Fate::Shadowing,
            None => Fate::Unanswered,
        }
    }

    fn alarms(&self, robot: &RobotId, from_ns: u64, to_ns: u64) -> u64 {
        self.alarms.get(robot).map_or(0, |times| {
            times
                .iter()
                .filter(|t| (from_ns..to_ns).contains(*t))
                .count() as u64
        })
    }
}

impl Shared {
    /// Notes an alarm raised by `robot` now (the alarm-rate condition reads them).
    pub(super) fn alarm_raised(&self, robot: &RobotId) {
        let mut alarms = lock(&self.alarm_times);
        let times = alarms.entry(robot.clone()).or_default();
        if times.len() == ALARMS_KEPT {
            times.pop_front();
        }
        times.push_back(unix_now_ns());
    }

    /// Writes the rollout (first) and its metrics.
    fn save_rollout(&self, r: &Rollout) {
        if let Err(e) = rollout::save(&rollout::file(&self.config.data_dir), r) {
            tracing::error!(error = %format!("{e:#}"), "writing rollout.json");
        }
        self.metrics.rollout.rollout(r.phase, r.cohort, r.cohorts);
    }

    /// The rollout's settings when `robot`'s next training is the rollout's.
    pub(super) fn rollout_training(&self, robot: &RobotId) -> Option<TrainingSettings> {
        let guard = lock(&self.rollout);
        let r = guard.as_ref()?;
        r.is_training(robot).then(|| r.training.clone())
    }

    /// The rollout's training of `robot` made `version`: whether to publish it.
    pub(super) fn rollout_trained(&self, robot: &RobotId, version: u64) -> bool {
        let mut guard = lock(&self.rollout);
        let Some(r) = guard.as_mut() else {
            return false;
        };
        let publish = r.trained(robot, version, unix_now_ns());
        self.save_rollout(r);
        publish
    }

    /// The rollout's training of `robot` failed.
    pub(super) fn rollout_training_failed(&self, robot: &RobotId, reason: String) {
        let mut guard = lock(&self.rollout);
        if let Some(r) = guard.as_mut().filter(|r| r.is_training(robot)) {
            r.training_failed(robot, reason);
            self.save_rollout(r);
        }
    }

    /// Carries out what the rollout decided.
    async fn act(&self, actions: Vec<Action>) {
        for action in actions {
            match action {
                Action::Train(robot) => match self.enqueue(&robot, Trigger::Rollout) {
                    // A training already queued for the robot reads the rollout's settings.
                    Ok(()) | Err(ControlRefusal::AlreadyQueued) => {}
                    Err(refusal) => self.rollout_training_failed(&robot, refusal.name().into()),
                },
                Action::RollBack {
                    robot,
                    version,
                    to,
                    reason,
                } => {
                    self.metrics.rollout.rollout_rollbacks.inc();
                    let current = lock(&self.registry).robot(&robot).and_then(|r| r.current);
                    let Some(version) = version else { continue };
                    if lock(&self.registry).candidate(&robot).map(|c| c.0) == Some(version) {
                        self.reject(&robot, version, RejectionReason::Withdrawn(reason))
                            .await;
                    } else if current == Some(version) {
                        match do_rollback(self, &robot, to).await {
                            Ok(v) => {
                                tracing::warn!(%robot, version = v, weights_of = to, %reason, "rollout: robot rolled back")
                            }
                            Err(RollbackError::Unknown(e)) => {
                                tracing::error!(%robot, error = %e, "rollout: rolling back failed")
                            }
                            Err(RollbackError::Failed(e)) => {
                                tracing::error!(%robot, error = %format!("{e:#}"), "rollout: rolling back failed")
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Reads `rollout.json` at start-up; a rollout that was running goes on.
pub(super) fn restore_rollout(shared: &Shared) -> Result<(), ServiceError> {
    let Some(mut r) = rollout::load(&rollout::file(&shared.config.data_dir))? else {
        return Ok(());
    };
    if r.is_open() {
        tracing::info!(
            id = r.id,
            phase = r.phase.name(),
            cohort = r.cohort + 1,
            "resuming the rollout"
        );
        r.after_restart();
    }
    shared.save_rollout(&r);
    *lock(&shared.rollout) = Some(r);
    Ok(())
}

/// Every second: one step of the rollout, and what it decided.
pub(super) async fn rollout_driver(shared: Arc<Shared>) {
    let mut tick = tokio::time::interval(ROLLOUT_TICK);
    loop {
        tick.tick().await;
        let actions = {
            let mut guard = lock(&shared.rollout);
            let Some(r) = guard.as_mut().filter(|r| r.phase == RolloutPhase::Running) else {
                continue;
            };
            let before = r.clone();
            let registry = lock(&shared.registry);
            let alarms = lock(&shared.alarm_times);
            let view = FleetView {
                registry: &registry,
                alarms: &alarms,
            };
            let actions = r.advance(&shared.config.rollout, &view, unix_now_ns());
            if *r != before {
                if r.phase == RolloutPhase::Paused {
                    shared.metrics.rollout.rollout_paused.inc();
                    tracing::error!(id = r.id, reason = %r.reason, "rollout paused");
                } else if r.cohort != before.cohort || r.phase != before.phase {
                    tracing::info!(
                        id = r.id,
                        cohort = r.cohort + 1,
                        phase = r.phase.name(),
                        "rollout moved on"
                    );
                }
                shared.save_rollout(r);
            }
            actions
        };
        shared.act(actions).await;
    }
}

/// Answers one rollout request.
pub(super) async fn rollout_reply(shared: &Arc<Shared>, query: &Query) -> RolloutReply {
    let payload = query
        .payload()
        .map(|p| p.to_bytes().into_owned())
        .unwrap_or_default();
    let request: RolloutRequest = match decode(&payload) {
        Ok(r) => r,
        Err(e) => {
            shared.metrics.refused(e.reason());
            return RolloutReply::Refused(format!("a malformed rollout request: {e}"));
        }
    };
    let outcome = {
        let mut guard = lock(&shared.rollout);
        command(shared, &mut guard, request.command)
    };
    match outcome {
        Ok(actions) => {
            shared.act(actions).await;
            RolloutReply::Status(lock(&shared.rollout).as_ref().map(Rollout::view))
        }
        Err(why) => {
            tracing::warn!(%why, "rollout request refused");
            RolloutReply::Refused(sentinel_protocol::agent_to_trainer::clip_text(why))
        }
    }
}

/// The trainer's `[training]` settings with the rollout's keys in place of theirs.
fn changed_training(base: &TrainingSettings, change: &str) -> Result<TrainingSettings, String> {
    let bad = |e: &dyn std::fmt::Display| format!("the rollout's [training] settings: {e}");
    let mut table = toml::Table::try_from(base).map_err(|e| bad(&e))?;
    let change: toml::Table = toml::from_str(change).map_err(|e| bad(&e))?;
    table.extend(change);
    table.try_into().map_err(|e: toml::de::Error| bad(&e))
}

/// Applies one command to the rollout slot; the actions to carry out.
fn command(
    shared: &Shared,
    slot: &mut Option<Rollout>,
    command: RolloutCommand,
) -> Result<Vec<Action>, String> {
    let no_rollout = || "no rollout has been started on this trainer".to_owned();
    let actions = match command {
        RolloutCommand::Status => return Ok(Vec::new()),
        RolloutCommand::Start(plan) => {
            if let Some(r) = slot.as_ref().filter(|r| r.is_open()) {
                return Err(format!(
                    "rollout {} is {}: abort it first",
                    r.id,
                    r.phase.name()
                ));
            }
            let training = changed_training(&shared.config.training, &plan.training_toml)?;
            let config = shared
                .config
                .with_training(&training)
                .map_err(|e| format!("the rollout's [training] settings: {e:#}"))?;
            let robots: Vec<(RobotId, u64)> = lock(&shared.registry)
                .robots()
                .filter_map(|(robot, record)| Some((robot.clone(), record.current?)))
                .collect();
            let id = slot.as_ref().map_or(1, |r| r.id + 1);
            let mut r = Rollout::plan(id, &plan, config.training, robots, unix_now_ns())?;
            {
                let (registry, alarms) = (lock(&shared.registry), lock(&shared.alarm_times));
                let fleet = FleetView {
                    registry: &registry,
                    alarms: &alarms,
                };
                r.note_baseline(&shared.config.rollout, &fleet);
            }
            tracing::info!(id, description = %r.description, cohorts = r.cohorts, robots = r.robots.len(), "rollout started");
            *slot = Some(r);
            Vec::new()
        }
        RolloutCommand::Pause => {
            slot.as_mut()
                .ok_or_else(no_rollout)?
                .pause("paused by an operator")?;
            Vec::new()
        }
        RolloutCommand::Resume => {
            slot.as_mut().ok_or_else(no_rollout)?.resume()?;
            Vec::new()
        }
        RolloutCommand::Abort => slot
            .as_mut()
            .ok_or_else(no_rollout)?
            .abort("aborted by an operator")?,
    };
    if let Some(r) = slot.as_ref() {
        shared.save_rollout(r);
    }
    Ok(actions)
}
