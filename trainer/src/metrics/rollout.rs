//! The shadow and rollout series (`sentinel_trainer_candidate_*`, `sentinel_trainer_rollout_*`).

use std::sync::atomic::AtomicU64;

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;
use sentinel_protocol::{RolloutPhase, ShadowCounts};

use super::{Outcome, Robot};
use crate::promotion::RejectionReason;

/// A `phase` label ([`RolloutPhase::name`]).
#[derive(Debug, Clone, Copy, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct PhaseLabel {
    /// running | paused | completed | aborted
    pub phase: &'static str,
}

const PHASES: [RolloutPhase; 4] = [
    RolloutPhase::Running,
    RolloutPhase::Paused,
    RolloutPhase::Completed,
    RolloutPhase::Aborted,
];

sentinel_telemetry::metric_set! {
    /// Candidates in shadow, their decisions, and the rollout's state.
    pub struct RolloutMetrics {
        /// Version of the robot's candidate in shadow (0: none).
        pub candidate_version: Family<Robot, Gauge>,
        /// Windows the robot's candidate shadowed.
        pub candidate_windows: Family<Robot, Gauge>,
        /// Share of the windows production calls normal that the candidate flagged.
        pub candidate_flagged_on_normal_ratio: Family<Robot, Gauge<f64, AtomicU64>>,
        /// Share of production's flagged windows the candidate flagged too.
        pub candidate_flags_caught_ratio: Family<Robot, Gauge<f64, AtomicU64>>,
        /// Share of windows the candidate called as production did.
        pub candidate_agreement_ratio: Family<Robot, Gauge<f64, AtomicU64>>,
        /// Candidates promoted, or rejected by reason.
        pub candidate_decisions: Family<Outcome, Counter>,
        /// Shadow reports, by result.
        pub shadow_reports: Family<Outcome, Counter>,
        /// 1 for the phase of the newest rollout.
        pub rollout_phase: Family<PhaseLabel, Gauge>,
        /// The cohort the rollout works on (0: the canary).
        pub rollout_cohort: Gauge,
        /// Cohorts of the rollout, the canary included.
        pub rollout_cohorts: Gauge,
        /// Times a rollout paused on an error condition.
        pub rollout_paused: Counter,
        /// Robots a rollout rolled back.
        pub rollout_rollbacks: Counter,
    }
}

impl RolloutMetrics {
    /// Registers every series under `r` (already prefixed `sentinel_trainer`).
    pub fn register(r: &mut Registry) -> RolloutMetrics {
        let m = RolloutMetrics::new();
        m.register_in(r);
        for result in [
            "promoted",
            "false_alarms",
            "missed_flags",
            "timed_out",
            "refused_by_agent",
            "withdrawn",
        ] {
            drop(m.candidate_decisions.get_or_create(&Outcome { result }));
        }
        for result in ["taken", "stale", "malformed", "refused"] {
            drop(m.shadow_reports.get_or_create(&Outcome { result }));
        }
        for phase in PHASES {
            drop(m.rollout_phase.get_or_create(&PhaseLabel {
                phase: phase.name(),
            }));
        }
        m
    }

    /// The newest report on `robot`'s candidate `version`.
    pub fn candidate(&self, robot: &Robot, version: u64, counts: &ShadowCounts) {
        self.candidate_version
            .get_or_create(robot)
            .set(version as i64);
        self.candidate_windows
            .get_or_create(robot)
            .set(counts.windows as i64);
        self.candidate_flagged_on_normal_ratio
            .get_or_create(robot)
            .set(counts.flagged_on_normal_rate());
        self.candidate_flags_caught_ratio
            .get_or_create(robot)
            .set(counts.production_flags_caught());
        self.candidate_agreement_ratio
            .get_or_create(robot)
            .set(counts.agreement());
    }

    /// `robot`'s candidate was decided (`None`: promoted).
    pub fn decided(&self, robot: &Robot, rejected: Option<&RejectionReason>) {
        let result = rejected.map_or("promoted", RejectionReason::label);
        self.candidate_decisions
            .get_or_create(&Outcome { result })
            .inc();
        self.candidate_version.get_or_create(robot).set(0);
    }

    /// The rollout's phase and cohort.
    pub fn rollout(&self, phase: RolloutPhase, cohort: usize, cohorts: usize) {
        for p in PHASES {
            self.rollout_phase
                .get_or_create(&PhaseLabel { phase: p.name() })
                .set(i64::from(p == phase));
        }
        self.rollout_cohort.set(cohort as i64);
        self.rollout_cohorts.set(cohorts as i64);
    }
}
