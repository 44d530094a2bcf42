//! Staged rollout of a fleet-wide change (new `[training]` settings: a model configuration or
//! a scoring rule), cohort by cohort, as a pure state machine the service drives.
//!
//! - The robots with a model are split into cohorts ([`Rollout::plan`]): the canary first,
//!   then the shares of the fleet the operator set (`--cohorts 50,100`).
//! - A cohort's robots are retrained with the rollout's settings; each new version goes
//!   through shadow and the promotion policy like any retrain (or straight to production when
//!   `[shadow] enabled = false`).
//! - **Success condition**: every robot of the cohort runs its new version, and `soak_s`
//!   passed since the last one went live with no error. Then the next cohort starts.
//! - **Error condition**: a robot's new version was rejected (by its agent or by the promotion
//!   policy), or its agent did not answer within `ack_timeout_s`, or the cohort's alarm rate
//!   since its robots went live jumped over `max_alarm_rate_jump` times the same robots' rate
//!   before the rollout (with at least `min_alarms_for_jump` alarms). The rollout pauses and
//!   that cohort, and only it, is rolled back: candidates withdrawn, promoted versions replaced
//!   by their previous weights (a rollback, as `sentinel-trainer rollback` does).
//! - The state is written to `rollout.json` after every change (by the service), so a trainer
//!   restart resumes where it was: a training that was running is started again.
//!
//! [`Rollout::advance`] reads what the trainer knows of each robot through [`Observe`] and
//! returns the [`Action`]s to take, so tests drive every path without a network.

use std::collections::BTreeMap;

use sentinel_protocol::{RobotId, RolloutPhase, RolloutPlan, RolloutRobotView, RolloutView};
use serde::{Deserialize, Serialize};

use crate::config::TrainingSettings;

mod file;
pub use file::{file, load, save, RolloutFileError};

pub use crate::config::RolloutSettings;

/// What became of a version the rollout delivered, as far as the trainer knows.
#[derive(Debug, Clone, PartialEq)]
pub enum Fate {
    /// Published, no answer from the agent yet.
    Unanswered,
    /// The agent took it as a candidate; the promotion policy has not decided.
    Shadowing,
    /// It is the robot's production model and its agent accepted it.
    Live,
    /// Rejected (by the agent or the promotion policy), and why.
    Rejected(String),
}

/// What the rollout needs to know of the fleet.
pub trait Observe {
    /// The fate of `robot`'s `version`.
    fn fate(&self, robot: &RobotId, version: u64) -> Fate;
    /// Alarms `robot` raised between two wall-clock times, ns.
    fn alarms(&self, robot: &RobotId, from_ns: u64, to_ns: u64) -> u64;
}

/// What the service is to do.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Retrain the robot with the rollout's settings.
    Train(RobotId),
    /// Undo the robot's step: withdraw `version` if it is still a candidate, or republish the
    /// weights of `to` if it went live.
    RollBack {
        /// The robot.
        robot: RobotId,
        /// The rollout's version (none: its training had not finished).
        version: Option<u64>,
        /// The version it ran before the rollout.
        to: u64,
        /// Why.
        reason: String,
    },
}

/// Where one robot is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Step {
    /// Its cohort has not started.
    Pending,
    /// Its retraining is queued or running.
    Training {
        /// Since when, ns.
        since_ns: u64,
    },
    /// Its new version was published; waiting for the agent and the promotion policy.
    Delivered {
        /// The new version.
        version: u64,
        /// When it was published, ns.
        since_ns: u64,
        /// Whether the agent answered.
        answered: bool,
    },
    /// Its new version runs in production.
    Live {
        /// The new version.
        version: u64,
        /// Since when, ns.
        since_ns: u64,
    },
    /// Its step failed.
    Failed {
        /// The new version, if there was one.
        version: Option<u64>,
        /// Why.
        reason: String,
    },
    /// Its step was undone.
    RolledBack {
        /// The rollout's version, if there was one.
        version: Option<u64>,
        /// Why.
        reason: String,
    },
}

/// One robot of the rollout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotStep {
    /// The robot.
    pub robot: RobotId,
    /// Its cohort (0: the canary).
    pub cohort: usize,
    /// The version it ran when the rollout started.
    pub before: u64,
    /// Where it is.
    pub step: Step,
}

/// A rollout, as `rollout.json` holds it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Rollout {
    /// Its number (one more than the previous rollout's).
    pub id: u64,
    /// The plan's description.
    pub description: String,
    /// The settings its robots are retrained with.
    pub training: TrainingSettings,
    /// Where it is.
    pub phase: RolloutPhase,
    /// The cohort it works on.
    pub cohort: usize,
    /// How many cohorts, the canary included.
    pub cohorts: usize,
    /// Why it paused or was aborted.
    pub reason: String,
    /// When it started, ns.
    pub started_ns: u64,
    /// Every robot, in cohort order.
    pub robots: Vec<RobotStep>,
    /// Alarms each robot raised in the `baseline_s` before the start ([`Rollout::note_baseline`]),
    /// kept here so that a restarted trainer, whose alarm history starts empty, judges the
    /// alarm-rate condition against the same baseline. `None` in a file written before it was
    /// kept: the live history is read then.
    #[serde(default)]
    pub baseline_alarms: Option<BTreeMap<RobotId, u64>>,
}

impl Rollout {
    /// Splits `robots` (each with the version it runs) into cohorts as `plan` says; refuses a
    /// plan that names an unknown canary or leaves a cohort empty of purpose.
    pub fn plan(
        id: u64,
        plan: &RolloutPlan,
        training: TrainingSettings,
        mut robots: Vec<(RobotId, u64)>,
        now_ns: u64,
    ) -> Result<Rollout, String> {
        robots.sort_by(|a, b| a.0.cmp(&b.0));
        if robots.is_empty() {
            return Err("no robot has a model yet: there is nothing to roll out to".into());
        }
        let (canary, rest): (Vec<_>, Vec<_>) = if plan.canary.is_empty() {
            let n = (plan.canary_count as usize).min(robots.len());
            let rest = robots.split_off(n);
            (robots, rest)
        } else {
            if let Some(unknown) = plan
                .canary
                .iter()
                .find(|c| !robots.iter().any(|(r, _)| r == *c))
            {
                return Err(format!(
                    "canary robot {unknown} has no model on this trainer"
                ));
            }
            robots
                .into_iter()
                .partition(|(r, _)| plan.canary.contains(r))
        };
        let total = canary.len() + rest.len();
        let mut steps: Vec<RobotStep> = canary
            .into_iter()
            .map(|(robot, before)| RobotStep {
                robot,
                cohort: 0,
                before,
                step: Step::Pending,
            })
            .collect();
        let mut rest = rest.into_iter();
        let mut cohort = 0;
        for percent in &plan.cohort_percents {
            let target = (total * *percent as usize).div_ceil(100);
            let take = target.saturating_sub(steps.len());
            if take == 0 {
                continue;
            }
            cohort += 1;
            steps.extend(rest.by_ref().take(take).map(|(robot, before)| RobotStep {
                robot,
                cohort,
                before,
                step: Step::Pending,
            }));
        }
        let left: Vec<_> = rest.collect();
        if !left.is_empty() {
            cohort += 1;
            steps.extend(left.into_iter().map(|(robot, before)| RobotStep {
                robot,
                cohort,
                before,
                step: Step::Pending,
            }));
        }
        Ok(Rollout {
            id,
            description: plan.description.clone(),
            training,
            phase: RolloutPhase::Running,
            cohort: 0,
            cohorts: cohort + 1,
            reason: String::new(),
            started_ns: now_ns,
            robots: steps,
            baseline_alarms: None,
        })
    }

    /// Whether the rollout still acts (running or paused).
    pub fn is_open(&self) -> bool {
        matches!(self.phase, RolloutPhase::Running | RolloutPhase::Paused)
    }

    /// The step of `robot`, if it is in the rollout.
    pub fn step_of(&self, robot: &RobotId) -> Option<&RobotStep> {
        self.robots.iter().find(|s| &s.robot == robot)
    }

    fn step_mut(&mut self, robot: &RobotId) -> Option<&mut RobotStep> {
        self.robots.iter_mut().find(|s| &s.robot == robot)
    }

    /// Whether a training of `robot` now is the rollout's (and reads its settings).
    pub fn is_training(&self, robot: &RobotId) -> bool {
        self.is_open()
            && self
                .step_of(robot)
                .is_some_and(|s| matches!(s.step, Step::Training { .. }))
    }

    /// The rollout's training of `robot` made `version`: whether to publish it (not when the
    /// step was rolled back meanwhile).
    pub fn trained(&mut self, robot: &RobotId, version: u64, now_ns: u64) -> bool {
        let open = self.is_open();
        match self.step_mut(robot) {
            Some(s) if open && matches!(s.step, Step::Training { .. }) => {
                s.step = Step::Delivered {
                    version,
                    since_ns: now_ns,
                    answered: false,
                };
                true
            }
            _ => false,
        }
    }

    /// The rollout's training of `robot` failed.
    pub fn training_failed(&mut self, robot: &RobotId, reason: String) {
        if let Some(s) = self.step_mut(robot) {
            if matches!(s.step, Step::Training { .. }) {
                s.step = Step::Failed {
                    version: None,
                    reason: format!("training failed: {reason}"),
                };
            }
        }
    }

    /// After a trainer restart: trainings that were running are lost; start them again.
    pub fn after_restart(&mut self) {
        for s in &mut self.robots {
            if matches!(s.step, Step::Training { .. }) {
                s.step = Step::Pending;
            }
        }
    }

    /// Operator: stop starting robots and cohorts.
    pub fn pause(&mut self, reason: &str) -> Result<(), String> {
        match self.phase {
            RolloutPhase::Running => {
                self.phase = RolloutPhase::Paused;
                self.reason = reason.into();
                Ok(())
            }
            other => Err(format!(
                "rollout {} is {}, not running",
                self.id,
                other.name()
            )),
        }
    }

    /// Operator: go on; the current cohort's failed and rolled-back robots start over.
    pub fn resume(&mut self) -> Result<(), String> {
        if self.phase != RolloutPhase::Paused {
            return Err(format!(
                "rollout {} is {}, not paused",
                self.id,
                self.phase.name()
            ));
        }
        self.phase = RolloutPhase::Running;
        self.reason.clear();
        let cohort = self.cohort;
        for s in self.robots.iter_mut().filter(|s| s.cohort == cohort) {
            if matches!(s.step, Step::Failed { .. } | Step::RolledBack { .. }) {
                s.step = Step::Pending;
            }
        }
        Ok(())
    }

    /// Operator: stop for good and undo every robot the rollout changed.
    pub fn abort(&mut self, reason: &str) -> Result<Vec<Action>, String> {
        if !self.is_open() {
            return Err(format!(
                "rollout {} is already {}",
                self.id,
                self.phase.name()
            ));
        }
        self.phase = RolloutPhase::Aborted;
        self.reason = reason.into();
        Ok(self.roll_back(|_| true, reason))
    }

    /// Rolls back every robot of the cohorts `which` selects that the rollout changed.
    fn roll_back(&mut self, which: impl Fn(usize) -> bool, reason: &str) -> Vec<Action> {
        let mut actions = Vec::new();
        for s in self.robots.iter_mut().filter(|s| which(s.cohort)) {
            let version = match &s.step {
                Step::Training { .. } => None,
                Step::Delivered { version, .. } | Step::Live { version, .. } => Some(*version),
                Step::Failed { version, .. } => *version,
                Step::Pending | Step::RolledBack { .. } => continue,
            };
            actions.push(Action::RollBack {
                robot: s.robot.clone(),
                version,
                to: s.before,
                reason: reason.into(),
            });
            s.step = Step::RolledBack {
                version,
                reason: reason.into(),
            };
        }
        actions
    }

    /// One step of the state machine at `now_ns`: starts the cohort's trainings, takes in what
    /// became of its versions, checks the error and success conditions.
    pub fn advance(
        &mut self,
        settings: &RolloutSettings,
        fleet: &impl Observe,
        now_ns: u64,
    ) -> Vec<Action> {
        if self.phase != RolloutPhase::Running {
            return Vec::new();
        }
        let cohort = self.cohort;
        let mut actions = Vec::new();
        let timeout_ns = (settings.ack_timeout_s * 1e9) as u64;
        for s in self.robots.iter_mut().filter(|s| s.cohort == cohort) {
            match s.step.clone() {
                Step::Pending => {
                    s.step = Step::Training { since_ns: now_ns };
                    actions.push(Action::Train(s.robot.clone()));
                }
                Step::Delivered {
                    version,
                    since_ns,
                    answered,
                } => match fleet.fate(&s.robot, version) {
                    Fate::Live => {
                        s.step = Step::Live {
                            version,
                            since_ns: now_ns,
                        }
                    }
                    Fate::Rejected(why) => {
                        s.step = Step::Failed {
                            version: Some(version),
                            reason: format!("v{version} rejected: {why}"),
                        }
                    }
                    Fate::Shadowing if !answered => {
                        s.step = Step::Delivered {
                            version,
                            since_ns,
                            answered: true,
                        }
                    }
                    Fate::Unanswered
                        if !answered && now_ns.saturating_sub(since_ns) > timeout_ns =>
                    {
                        s.step = Step::Failed {
                            version: Some(version),
                            reason: format!(
                                "no answer from its agent to v{version} within {:.0} s",
                                settings.ack_timeout_s
                            ),
                        }
                    }
                    Fate::Shadowing | Fate::Unanswered => {}
                },
                Step::Training { .. }
                | Step::Live { .. }
                | Step::Failed { .. }
                | Step::RolledBack { .. } => {}
            }
        }
        if let Some(error) = self.cohort_error(settings, fleet, now_ns) {
            self.phase = RolloutPhase::Paused;
            self.reason = format!("cohort {} failed: {error}; it was rolled back", cohort + 1);
            actions.extend(self.roll_back(|c| c == cohort, &error));
            return actions;
        }
        let steps: Vec<&RobotStep> = self.robots.iter().filter(|s| s.cohort == cohort).collect();
        let live_since: Option<Vec<u64>> = steps
            .iter()
            .map(|s| match s.step {
                Step::Live { since_ns, .. } => Some(since_ns),
                _ => None,
            })
            .collect();
        let soaked = live_since.is_some_and(|since| {
            since
                .iter()
                .all(|t| now_ns.saturating_sub(*t) as f64 >= settings.soak_s * 1e9)
        });
        if soaked {
            if cohort + 1 >= self.cohorts {
                self.phase = RolloutPhase::Completed;
            } else {
                self.cohort += 1;
                return [actions, self.advance(settings, fleet, now_ns)].concat();
            }
        }
        actions
    }

    /// Counts every robot's alarms in the `baseline_s` before the start, once, so that the
    /// alarm-rate condition keeps its baseline across trainer restarts.
    pub fn note_baseline(&mut self, settings: &RolloutSettings, fleet: &impl Observe) {
        let from = self
            .started_ns
            .saturating_sub((settings.baseline_s * 1e9) as u64);
        let counts = self
            .robots
            .iter()
            .map(|s| {
                (
                    s.robot.clone(),
                    fleet.alarms(&s.robot, from, self.started_ns),
                )
            })
            .collect();
        self.baseline_alarms = Some(counts);
    }

    /// The first error condition of the current cohort, if one holds.
    fn cohort_error(
        &self,
        settings: &RolloutSettings,
        fleet: &impl Observe,
        now_ns: u64,
    ) -> Option<String> {
        let steps = self.robots.iter().filter(|s| s.cohort == self.cohort);
        let mut after = (0u64, 0f64);
        let mut before = (0u64, 0f64);
        let baseline_ns = (settings.baseline_s * 1e9) as u64;
        for s in steps {
            match &s.step {
                Step::Failed { reason, .. } => return Some(format!("{}: {reason}", s.robot)),
                Step::Live { since_ns, .. } => {
                    after.0 += fleet.alarms(&s.robot, *since_ns, now_ns);
                    after.1 += now_ns.saturating_sub(*since_ns) as f64 / 3.6e12;
                    let from = self.started_ns.saturating_sub(baseline_ns);
                    let noted = self.baseline_alarms.as_ref().map(|b| b.get(&s.robot));
                    before.0 += match noted {
                        Some(count) => count.copied().unwrap_or(0),
                        None => fleet.alarms(&s.robot, from, self.started_ns),
                    };
                    before.1 += self.started_ns.saturating_sub(from) as f64 / 3.6e12;
                }
                _ => {}
            }
        }
        if after.0 < settings.min_alarms_for_jump || after.1 <= 0.0 {
            return None;
        }
        let rate_after = after.0 as f64 / after.1;
        // A fleet with no alarm before counts as one alarm per robot-day, so that a quiet
        // baseline does not make every alarm a jump.
        let rate_before = (before.0 as f64 / before.1.max(1e-9)).max(1.0 / 24.0);
        (rate_after > settings.max_alarm_rate_jump * rate_before).then(|| {
            format!(
                "{} alarms since going live, {rate_after:.1} per robot-hour, over {:.0} times the {rate_before:.2} before the rollout",
                after.0, settings.max_alarm_rate_jump
            )
        })
    }

    /// The rollout for people.
    pub fn view(&self) -> RolloutView {
        RolloutView {
            id: self.id,
            description: self.description.clone(),
            phase: self.phase,
            cohort: self.cohort as u32,
            cohorts: self.cohorts as u32,
            reason: self.reason.clone(),
            robots: self
                .robots
                .iter()
                .map(|s| RolloutRobotView {
                    robot: s.robot.clone(),
                    cohort: s.cohort as u32,
                    state: s.describe(),
                })
                .collect(),
        }
    }
}

impl RobotStep {
    /// One line for the status view.
    fn describe(&self) -> String {
        let before = self.before;
        let text = match &self.step {
            Step::Pending => format!("pending (runs v{before})"),
            Step::Training { .. } => format!("training (runs v{before})"),
            Step::Delivered {
                version, answered, ..
            } => match answered {
                true => format!("v{version} in shadow (runs v{before})"),
                false => format!("v{version} sent, no answer yet (runs v{before})"),
            },
            Step::Live { version, .. } => format!("runs v{version} (was v{before})"),
            Step::Failed { reason, .. } => format!("failed: {reason}"),
            Step::RolledBack { version, reason } => match version {
                Some(v) => format!("v{v} rolled back to the weights of v{before}: {reason}"),
                None => format!("rolled back before its training ended (runs v{before}): {reason}"),
            },
        };
        sentinel_protocol::agent_to_trainer::clip_text(text)
    }
}

#[cfg(test)]
mod tests;
