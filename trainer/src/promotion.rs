//! The promotion policy: when a candidate in shadow becomes the robot's production model, and
//! when it is rejected, as a pure function of the agent's newest [`ShadowCounts`] and how long
//! it has shadowed.
//!
//! The default rule, and why:
//! - **Shadow period**: at least `min_windows` windows (600: 5 minutes at 100 Hz, a window
//!   every half second) and `min_seconds` (600). A candidate is judged on live data it was not calibrated
//!   on, long enough to see several work cycles.
//! - **False-alarm budget**: of the windows production calls normal, the candidate may flag
//!   at most `max_flagged_on_normal` (1 %). The calibration aims at 0.01 % of normal windows
//!   (`tail:0.0001`); 100 times that leaves room for live data being less tidy than the
//!   calibration set, while a candidate over it alarms every few minutes on a healthy robot
//!   (the fast preset's small calibration sets are how such models happen).
//! - **It flags what production flags**: once production has flagged `min_production_flags`
//!   windows (20), the candidate must flag at least `min_flags_caught` (50 %) of them. A
//!   candidate that stays quiet where production alarms was likely trained on the fault (a
//!   drift that was really wear). An operator whose retrains are meant to silence production's
//!   false alarms sets it to 0.
//! - The budget is checked as soon as it cannot be met any more (early rejection): a candidate
//!   already over it after the shadow period's first windows is not kept shadowing.
//! - **Time out**: no decision after `max_seconds` (3600) means the agent is not reporting;
//!   the candidate is rejected, and the reason says so.

use std::fmt;

use sentinel_protocol::{RobotId, ShadowCounts};
use serde::{Deserialize, Serialize};

use crate::invalid_setting::{check, InvalidSetting};

/// The `[shadow]` settings: whether retrains go to shadow first, and the promotion rule, for
/// the fleet, with per-robot exceptions (`[shadow.robots.arm-09]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShadowPolicy {
    /// Retrains of a robot that has a model go to shadow first (a first model, with nothing
    /// to compare with, and a rollback, an operator's decision, go straight to production).
    pub enabled: bool,
    /// Windows shadowed before a promotion.
    pub min_windows: u64,
    /// Seconds shadowed before a promotion.
    pub min_seconds: f64,
    /// Largest share of production-normal windows the candidate may flag.
    pub max_flagged_on_normal: f64,
    /// Smallest share of production's flagged windows the candidate must flag too...
    pub min_flags_caught: f64,
    /// ...once production has flagged this many.
    pub min_production_flags: u64,
    /// Seconds after which a candidate with no decision is rejected.
    pub max_seconds: f64,
    /// Robots whose rule differs from the fleet's in the keys given (e.g. a robot with a
    /// noisier process gets a larger budget).
    pub robots: std::collections::BTreeMap<RobotId, ShadowOverride>,
}

/// A robot's exceptions to the fleet's `[shadow]` rule: each key given replaces the fleet's.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShadowOverride {
    /// See [`ShadowPolicy::enabled`].
    pub enabled: Option<bool>,
    /// See [`ShadowPolicy::min_windows`].
    pub min_windows: Option<u64>,
    /// See [`ShadowPolicy::min_seconds`].
    pub min_seconds: Option<f64>,
    /// See [`ShadowPolicy::max_flagged_on_normal`].
    pub max_flagged_on_normal: Option<f64>,
    /// See [`ShadowPolicy::min_flags_caught`].
    pub min_flags_caught: Option<f64>,
    /// See [`ShadowPolicy::min_production_flags`].
    pub min_production_flags: Option<u64>,
    /// See [`ShadowPolicy::max_seconds`].
    pub max_seconds: Option<f64>,
}

impl Default for ShadowPolicy {
    fn default() -> Self {
        ShadowPolicy {
            enabled: true,
            min_windows: 600,
            min_seconds: 600.0,
            max_flagged_on_normal: 0.01,
            min_flags_caught: 0.5,
            min_production_flags: 20,
            max_seconds: 3600.0,
            robots: Default::default(),
        }
    }
}

impl ShadowPolicy {
    /// The rule for `robot`: the fleet's, with its exceptions.
    pub fn for_robot(&self, robot: &RobotId) -> ShadowPolicy {
        let fleet = ShadowPolicy {
            robots: Default::default(),
            ..self.clone()
        };
        let Some(o) = self.robots.get(robot) else {
            return fleet;
        };
        ShadowPolicy {
            enabled: o.enabled.unwrap_or(fleet.enabled),
            min_windows: o.min_windows.unwrap_or(fleet.min_windows),
            min_seconds: o.min_seconds.unwrap_or(fleet.min_seconds),
            max_flagged_on_normal: o
                .max_flagged_on_normal
                .unwrap_or(fleet.max_flagged_on_normal),
            min_flags_caught: o.min_flags_caught.unwrap_or(fleet.min_flags_caught),
            min_production_flags: o.min_production_flags.unwrap_or(fleet.min_production_flags),
            max_seconds: o.max_seconds.unwrap_or(fleet.max_seconds),
            robots: Default::default(),
        }
    }

    /// Checks the fleet's settings and every robot's.
    pub fn validate(&self) -> Result<(), InvalidSetting> {
        self.check()?;
        for robot in self.robots.keys() {
            self.for_robot(robot)
                .check()
                .map_err(|e| e.within(&format!("[shadow.robots.{robot}]")))?;
        }
        Ok(())
    }

    fn check(&self) -> Result<(), InvalidSetting> {
        for (name, v) in [
            ("max_flagged_on_normal", self.max_flagged_on_normal),
            ("min_flags_caught", self.min_flags_caught),
        ] {
            check(
                (0.0..=1.0).contains(&v),
                &format!("[shadow] {name}"),
                || format!("= {v}: a share, 0 to 1"),
            )?;
        }
        check(
            self.min_seconds >= 0.0 && self.max_seconds > self.min_seconds,
            "[shadow] max_seconds",
            || {
                format!(
                    "({}) must be above min_seconds ({})",
                    self.max_seconds, self.min_seconds
                )
            },
        )
    }
}

/// Why a candidate was rejected; its text is what an operator reads.
#[derive(Debug, Clone, PartialEq)]
pub enum RejectionReason {
    /// It flagged too many windows production calls normal.
    FalseAlarms {
        /// Windows it flagged of those production called normal.
        flagged: u64,
        /// Windows production called normal.
        normal: u64,
        /// The budget.
        budget: f64,
    },
    /// It missed what production flags.
    MissedFlags {
        /// Production's flagged windows it flagged too.
        caught: u64,
        /// Windows production flagged.
        flagged: u64,
        /// The share required.
        required: f64,
    },
    /// No decision within the time allowed (the agent is not reporting).
    TimedOut {
        /// Windows reported.
        windows: u64,
        /// Seconds shadowed.
        seconds: f64,
    },
    /// The agent refused the bundle.
    RefusedByAgent(String),
    /// A rollout or an operator withdrew it.
    Withdrawn(String),
}

impl RejectionReason {
    /// A fixed word for metric labels.
    pub fn label(&self) -> &'static str {
        match self {
            RejectionReason::FalseAlarms { .. } => "false_alarms",
            RejectionReason::MissedFlags { .. } => "missed_flags",
            RejectionReason::TimedOut { .. } => "timed_out",
            RejectionReason::RefusedByAgent(_) => "refused_by_agent",
            RejectionReason::Withdrawn(_) => "withdrawn",
        }
    }
}

impl fmt::Display for RejectionReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let pct = |part: u64, whole: u64| 100.0 * part as f64 / whole.max(1) as f64;
        match self {
            RejectionReason::FalseAlarms {
                flagged,
                normal,
                budget,
            } => write!(
                f,
                "it flagged {flagged} of the {normal} windows production calls normal ({:.2} %), over the budget of {:.2} %",
                pct(*flagged, *normal),
                budget * 100.0
            ),
            RejectionReason::MissedFlags {
                caught,
                flagged,
                required,
            } => write!(
                f,
                "it flagged only {caught} of the {flagged} windows production flagged ({:.0} %), {:.0} % are required",
                pct(*caught, *flagged),
                required * 100.0
            ),
            RejectionReason::TimedOut { windows, seconds } => write!(
                f,
                "no decision after {seconds:.0} s: the agent reported {windows} windows (is it reporting?)"
            ),
            RejectionReason::RefusedByAgent(detail) => write!(f, "the agent refused it: {detail}"),
            RejectionReason::Withdrawn(why) => write!(f, "withdrawn: {why}"),
        }
    }
}

/// What to do with a candidate now.
#[derive(Debug, Clone, PartialEq)]
pub enum Decision {
    /// Keep shadowing.
    Wait,
    /// Make it production.
    Promote,
    /// Drop it.
    Reject(RejectionReason),
}

/// The policy applied to the newest tally after `seconds` in shadow.
pub fn decide(policy: &ShadowPolicy, counts: &ShadowCounts, seconds: f64) -> Decision {
    let budget_spent = counts.production_normal > 0
        && counts.flagged_on_normal_rate() > policy.max_flagged_on_normal;
    // Early: once even a perfect rest of the period could not bring the rate under the
    // budget, waiting only delays the verdict.
    let hopeless = counts.flagged_on_normal as f64
        > policy.max_flagged_on_normal * counts.production_normal.max(policy.min_windows) as f64;
    if hopeless || (budget_spent && counts.windows >= policy.min_windows) {
        return Decision::Reject(RejectionReason::FalseAlarms {
            flagged: counts.flagged_on_normal,
            normal: counts.production_normal,
            budget: policy.max_flagged_on_normal,
        });
    }
    let period_over = counts.windows >= policy.min_windows && seconds >= policy.min_seconds;
    if !period_over {
        return if seconds >= policy.max_seconds {
            Decision::Reject(RejectionReason::TimedOut {
                windows: counts.windows,
                seconds,
            })
        } else {
            Decision::Wait
        };
    }
    if counts.production_flagged >= policy.min_production_flags.max(1)
        && counts.production_flags_caught() < policy.min_flags_caught
    {
        return Decision::Reject(RejectionReason::MissedFlags {
            caught: counts.flagged_with_production,
            flagged: counts.production_flagged,
            required: policy.min_flags_caught,
        });
    }
    Decision::Promote
}

#[cfg(test)]
mod tests {
    use super::*;

    fn policy() -> ShadowPolicy {
        ShadowPolicy {
            min_windows: 100,
            min_seconds: 10.0,
            max_seconds: 100.0,
            ..ShadowPolicy::default()
        }
    }

    fn counts(normal: u64, false_flags: u64, flagged: u64, caught: u64) -> ShadowCounts {
        ShadowCounts {
            windows: normal + flagged,
            agreed: normal - false_flags + caught,
            production_normal: normal,
            flagged_on_normal: false_flags,
            production_flagged: flagged,
            flagged_with_production: caught,
            would_raise: 0,
        }
    }

    #[test]
    fn a_quiet_candidate_is_promoted_only_after_its_shadow_period() {
        let p = policy();
        assert_eq!(
            decide(&p, &counts(50, 0, 0, 0), 60.0),
            Decision::Wait,
            "too few windows"
        );
        assert_eq!(
            decide(&p, &counts(200, 0, 0, 0), 5.0),
            Decision::Wait,
            "too soon"
        );
        assert_eq!(decide(&p, &counts(200, 1, 0, 0), 10.0), Decision::Promote);
        assert_eq!(
            decide(&p, &counts(200, 2, 0, 0), 10.0),
            Decision::Promote,
            "1 % is in the budget"
        );
    }

    #[test]
    fn a_candidate_over_the_false_alarm_budget_is_rejected_as_soon_as_it_cannot_recover() {
        let p = policy();
        // 2 of 100 possible: over 1 % of the shadow period's windows already.
        let Decision::Reject(reason) = decide(&p, &counts(20, 2, 0, 0), 1.0) else {
            panic!("not rejected early");
        };
        assert_eq!(reason.label(), "false_alarms");
        let text = reason.to_string();
        assert!(
            text.contains("flagged 2 of the 20 windows production calls normal"),
            "{text}"
        );
        assert!(text.contains("budget of 1.00 %"), "{text}");
        assert_eq!(
            decide(&p, &counts(20, 1, 0, 0), 1.0),
            Decision::Wait,
            "1 in 100 may still pass"
        );
    }

    #[test]
    fn a_candidate_that_misses_what_production_flags_is_rejected() {
        let p = policy();
        let missed = decide(&p, &counts(200, 0, 40, 10), 20.0);
        let Decision::Reject(reason) = missed else {
            panic!("{missed:?}")
        };
        assert_eq!(reason.label(), "missed_flags");
        assert!(reason.to_string().contains("only 10 of the 40"), "{reason}");
        assert_eq!(
            decide(&p, &counts(200, 0, 40, 20), 20.0),
            Decision::Promote,
            "half is enough"
        );
        assert_eq!(
            decide(&p, &counts(200, 0, 10, 0), 20.0),
            Decision::Promote,
            "too few production flags to judge"
        );
    }

    #[test]
    fn a_candidate_nobody_reports_on_times_out() {
        let p = policy();
        let Decision::Reject(reason) = decide(&p, &ShadowCounts::default(), 100.0) else {
            panic!("no time out");
        };
        assert_eq!(reason.label(), "timed_out");
        assert!(
            reason.to_string().contains("reported 0 windows"),
            "{reason}"
        );
    }

    #[test]
    fn a_robot_s_exceptions_replace_the_fleet_s_rule_key_by_key() {
        let text = "max_flagged_on_normal = 0.02\n[robots.arm-09]\nmax_flagged_on_normal = 0.05\nenabled = false\n";
        let p: ShadowPolicy = toml::from_str(text).unwrap();
        let arm9 = p.for_robot(&RobotId::new("arm-09").unwrap());
        assert_eq!((arm9.max_flagged_on_normal, arm9.enabled), (0.05, false));
        assert_eq!(
            arm9.min_windows, 600,
            "what it does not give stays the fleet's"
        );
        let other = p.for_robot(&RobotId::new("arm-01").unwrap());
        assert_eq!((other.max_flagged_on_normal, other.enabled), (0.02, true));
        let bad: ShadowPolicy =
            toml::from_str("[robots.arm-09]\nmin_flags_caught = 3.0\n").unwrap();
        assert!(bad.validate().unwrap_err().to_string().contains("arm-09"));
    }

    #[test]
    fn the_settings_are_checked() {
        assert!(ShadowPolicy::default().validate().is_ok());
        let bad = ShadowPolicy {
            max_flagged_on_normal: 2.0,
            ..ShadowPolicy::default()
        };
        assert!(bad.validate().is_err());
    }
}
