//! The agent's Prometheus metrics. Every series carries a `robot` label so a fleet's agents
//! can be told apart however Prometheus discovers them.
//!
//! Label values are `&'static str` words taken from the error types' own labels
//! ([`crate::frames::FrameError::label`], [`sentinel_protocol::RejectReason::as_str`]) or small
//! integers: the scoring thread never allocates to count something.

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::registry::Registry;
use sentinel_protocol::{RobotId, N_JOINTS};
use std::sync::atomic::AtomicU64;

/// Bucket bounds of the scoring latency histogram, in seconds. 0.001 is a bound exactly, so
/// "windows scored in under 1 ms" is one bucket read.
pub const LATENCY_BUCKETS: [f64; 10] = [
    0.0001, 0.00025, 0.0005, 0.00075, 0.001, 0.0025, 0.005, 0.01, 0.05, 0.25,
];

/// A `reason` label.
#[derive(Debug, Clone, Copy, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct Reason {
    /// Why, as the error type's label.
    pub reason: &'static str,
}

/// A `result` label (accepted, or a rejection reason).
#[derive(Debug, Clone, Copy, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct UpdateResult {
    /// accepted | malformed | bad_signature | ...
    pub result: &'static str,
}

/// A `joint` label, 1..=6.
#[derive(Debug, Clone, Copy, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct Joint {
    /// Joint number.
    pub joint: u8,
}

/// A `version` label.
#[derive(Debug, Clone, Copy, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct Version {
    /// Model version.
    pub version: u64,
}

/// Why a window was not scored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SkipReason {
    /// No model yet.
    Learning,
}

impl SkipReason {
    /// The `reason` label value.
    pub const fn as_str(self) -> &'static str {
        match self {
            SkipReason::Learning => "learning",
        }
    }
}

/// Bucket bounds of a candidate's score relative to its threshold (1 = at the threshold).
pub const SCORE_RATIO_BUCKETS: [f64; 10] = [0.25, 0.5, 0.75, 0.9, 1.0, 1.1, 1.25, 1.5, 2.0, 5.0];

/// Whether the `nth` refusal of a kind is logged: the first five, then every 1000th, so a
/// broken sensor or publisher cannot flood the log (the metrics count every one).
pub(crate) fn worth_logging(nth: u64) -> bool {
    nth <= 5 || nth.is_multiple_of(1000)
}

/// Frame rejection reasons, as [`crate::frames::FrameError::label`] spells them.
pub const FRAME_REJECTIONS: [&str; 3] = ["channels", "non_finite", "time_backwards"];

/// Every metric the agent exports.
#[derive(Debug, Clone)]
pub struct AgentMetrics {
    /// Time to score one window (normalize, reconstruct, error, contributions).
    pub scoring_latency: Histogram,
    /// Windows scored.
    pub windows_scored: Counter,
    /// Windows not scored because a bad frame broke them or no model was loaded.
    pub windows_skipped: Family<Reason, Counter>,
    /// Alarms raised.
    pub alarms_raised: Counter,
    /// 1 while an alarm is active.
    pub alarm_active: Gauge,
    /// Anomaly score of the last window.
    pub last_score: Gauge<f64, AtomicU64>,
    /// Threshold of the model in use.
    pub threshold: Gauge<f64, AtomicU64>,
    /// Share of the last window's L1 error per joint.
    pub joint_contribution: Family<Joint, Gauge<f64, AtomicU64>>,
    /// The six joints' series of `joint_contribution`, looked up once.
    pub joint_contribution_gauges: [Gauge<f64, AtomicU64>; N_JOINTS],
    /// Version of the model in use (0: none, learning).
    pub model_version: Gauge,
    /// 1 for the version in use.
    pub model_info: Family<Version, Gauge>,
    /// Unix time the model in use was created by the trainer.
    pub model_created: Gauge<f64, AtomicU64>,
    /// Bundles received, by verdict.
    pub model_updates: Family<UpdateResult, Counter>,
    /// Candidate bundles and withdrawals received, by verdict (accepted, withdrawn or a
    /// rejection reason).
    pub candidate_orders: Family<UpdateResult, Counter>,
    /// Shadow reports, by result (sent, failed, invalid) and window notes the scoring thread
    /// dropped (dropped).
    pub shadow_reports: Family<UpdateResult, Counter>,
    /// Frames read from the source.
    pub frames_read: Counter,
    /// Frames rejected at the source, by reason.
    pub frames_invalid: Family<Reason, Counter>,
    /// Frames handed to Zenoh (each once).
    pub frames_published: Counter,
    /// Frames sent again after a lost link (the trainer drops the duplicates).
    pub frames_resent: Counter,
    /// Frames dropped because the offline buffer was full.
    pub frames_dropped: Counter,
    /// Frames held until a trainer acknowledges them (in memory and on disk).
    pub frames_buffered: Gauge,
    /// 1 while a trainer subscribes to this robot's torque key (through the router).
    pub zenoh_connected: Gauge,
    /// Times the trainer's subscription went away after it had been there: a router or
    /// trainer outage, or a dropped link. Zero on a healthy fleet.
    pub trainer_link_losses: Counter,
    /// 1 while scoring, 0 while learning (no model yet).
    pub scoring: Gauge,
    /// 1 once the fleet's Zenoh session is open (the agent scores without it).
    pub session_open: Gauge,
    /// Attempts to open the Zenoh session that failed (the agent retries for as long as it takes).
    pub session_open_failures: Counter,
    /// Alarm events dropped because too many waited for the network.
    pub alarms_dropped: Counter,
    /// Frames a trainer acknowledged it stored (the buffer then forgets them).
    pub frames_acknowledged: Counter,
    /// Chunks that could not be written to the spill directory (held in memory only).
    pub spill_failures: Counter,
    /// Spilled files of an earlier run that could not be read back (removed).
    pub spill_unreadable: Counter,
    /// Stored acknowledgements ignored, by reason (`malformed`, `other_robot`): nothing is
    /// freed on them.
    pub acks_refused: Family<Reason, Counter>,
    /// Version of the candidate in shadow (0: none).
    pub candidate_version: Gauge,
    /// Windows the candidate scored in shadow.
    pub candidate_windows: Counter,
    /// Of those, the ones above its threshold.
    pub candidate_flagged: Counter,
    /// Of those, the ones production called normal.
    pub candidate_flagged_on_normal: Counter,
    /// Windows the candidate called as production did.
    pub candidate_agreed: Counter,
    /// Alarms the candidate's hysteresis would have raised (none is).
    pub candidate_would_raise: Counter,
    /// The candidate's score over its threshold, per window.
    pub candidate_score_ratio: Histogram,
    /// Time to score one window with the candidate (after production's).
    pub candidate_latency: Histogram,
    /// Share of production-normal windows the candidate flagged, since it was loaded.
    pub candidate_would_alarm_rate: Gauge<f64, AtomicU64>,
    /// Share of windows the candidate called as production did, since it was loaded.
    pub candidate_agreement: Gauge<f64, AtomicU64>,
}

impl AgentMetrics {
    /// Registers every metric in `registry` under `sentinel_agent_`, labelled with `robot`.
    pub fn register(registry: &mut Registry, robot: &RobotId) -> AgentMetrics {
        let joint_contribution: Family<Joint, Gauge<f64, AtomicU64>> = Family::default();
        // Series exist from the start (at 0), so rules and dashboards see them before the
        // first event, and the hot loop sets them without a lookup.
        let joint_contribution_gauges = std::array::from_fn(|j| {
            (*joint_contribution.get_or_create(&Joint { joint: j as u8 + 1 })).clone()
        });
        let m = AgentMetrics {
            scoring_latency: Histogram::new(LATENCY_BUCKETS),
            windows_scored: Counter::default(),
            windows_skipped: Family::default(),
            alarms_raised: Counter::default(),
            alarm_active: Gauge::default(),
            last_score: Gauge::default(),
            threshold: Gauge::default(),
            joint_contribution,
            joint_contribution_gauges,
            model_version: Gauge::default(),
            model_info: Family::default(),
            model_created: Gauge::default(),
            model_updates: Family::default(),
            candidate_orders: Family::default(),
            shadow_reports: Family::default(),
            frames_read: Counter::default(),
            frames_invalid: Family::default(),
            frames_published: Counter::default(),
            frames_resent: Counter::default(),
            frames_dropped: Counter::default(),
            frames_buffered: Gauge::default(),
            zenoh_connected: Gauge::default(),
            trainer_link_losses: Counter::default(),
            scoring: Gauge::default(),
            session_open: Gauge::default(),
            session_open_failures: Counter::default(),
            alarms_dropped: Counter::default(),
            frames_acknowledged: Counter::default(),
            spill_failures: Counter::default(),
            spill_unreadable: Counter::default(),
            acks_refused: Family::default(),
            candidate_version: Gauge::default(),
            candidate_windows: Counter::default(),
            candidate_flagged: Counter::default(),
            candidate_flagged_on_normal: Counter::default(),
            candidate_agreed: Counter::default(),
            candidate_would_raise: Counter::default(),
            candidate_score_ratio: Histogram::new(SCORE_RATIO_BUCKETS),
            candidate_latency: Histogram::new(LATENCY_BUCKETS),
            candidate_would_alarm_rate: Gauge::default(),
            candidate_agreement: Gauge::default(),
        };
        let labels = [("robot".into(), robot.as_str().to_owned().into())];
        let r = registry
            .sub_registry_with_prefix("sentinel_agent")
            .sub_registry_with_labels(labels.into_iter());
        r.register_with_unit(
            "scoring_latency",
            "Time to score one window",
            prometheus_client::registry::Unit::Seconds,
            m.scoring_latency.clone(),
        );
        r.register("windows_scored", "Windows scored", m.windows_scored.clone());
        r.register(
            "windows_skipped",
            "Windows not scored (bad frame inside, or no model yet)",
            m.windows_skipped.clone(),
        );
        r.register("alarms_raised", "Alarms raised", m.alarms_raised.clone());
        r.register(
            "alarm_active",
            "1 while an alarm is active",
            m.alarm_active.clone(),
        );
        r.register(
            "last_score",
            "Anomaly score of the last window",
            m.last_score.clone(),
        );
        r.register(
            "threshold",
            "Alarm threshold of the model in use",
            m.threshold.clone(),
        );
        r.register(
            "joint_contribution",
            "Share of the last window's L1 error per joint",
            m.joint_contribution.clone(),
        );
        r.register(
            "model_version",
            "Version of the model in use (0 while learning)",
            m.model_version.clone(),
        );
        r.register(
            "model_info",
            "1 for the model version in use",
            m.model_info.clone(),
        );
        r.register_with_unit(
            "model_created_timestamp",
            "Unix time the model in use was created",
            prometheus_client::registry::Unit::Seconds,
            m.model_created.clone(),
        );
        r.register(
            "model_updates",
            "Model bundles received, by verdict",
            m.model_updates.clone(),
        );
        r.register(
            "candidate_orders",
            "Candidate bundles and withdrawals received, by verdict",
            m.candidate_orders.clone(),
        );
        r.register(
            "shadow_reports",
            "Shadow reports sent or failed, and window notes dropped, by result",
            m.shadow_reports.clone(),
        );
        r.register(
            "frames_read",
            "Frames read from the source",
            m.frames_read.clone(),
        );
        r.register(
            "frames_invalid",
            "Frames rejected at the source, by reason",
            m.frames_invalid.clone(),
        );
        r.register(
            "frames_published",
            "Frames handed to Zenoh",
            m.frames_published.clone(),
        );
        r.register(
            "frames_resent",
            "Frames sent again after a lost link (the trainer drops duplicates)",
            m.frames_resent.clone(),
        );
        r.register(
            "frames_dropped",
            "Frames dropped unacknowledged because the buffer was full or they were too old",
            m.frames_dropped.clone(),
        );
        r.register(
            "frames_buffered",
            "Frames held until a trainer acknowledges them (in memory and on disk)",
            m.frames_buffered.clone(),
        );
        r.register(
            "zenoh_connected",
            "1 while a trainer subscribes to this robot's torque key",
            m.zenoh_connected.clone(),
        );
        r.register(
            "trainer_link_losses",
            "Times the trainer's subscription went away after it had been there (outage or dropped link)",
            m.trainer_link_losses.clone(),
        );
        r.register(
            "scoring",
            "1 while scoring, 0 while learning",
            m.scoring.clone(),
        );
        r.register(
            "session_open",
            "1 once the fleet's Zenoh session is open (scoring does not wait for it)",
            m.session_open.clone(),
        );
        r.register(
            "session_open_failures",
            "Attempts to open the fleet's Zenoh session that failed; the agent keeps retrying",
            m.session_open_failures.clone(),
        );
        r.register(
            "frames_acknowledged",
            "Frames a trainer acknowledged it stored",
            m.frames_acknowledged.clone(),
        );
        r.register(
            "spill_failures",
            "Chunks that could not be written to the spill directory (held in memory only)",
            m.spill_failures.clone(),
        );
        r.register(
            "spill_unreadable",
            "Spilled files of an earlier run that could not be read back (removed)",
            m.spill_unreadable.clone(),
        );
        r.register(
            "acks_refused",
            "Stored acknowledgements ignored, by reason (malformed, other_robot); nothing is freed on them",
            m.acks_refused.clone(),
        );
        r.register(
            "alarms_dropped",
            "Alarm events dropped because too many waited for the network",
            m.alarms_dropped.clone(),
        );
        r.register(
            "candidate_version",
            "Version of the candidate model in shadow (0: none)",
            m.candidate_version.clone(),
        );
        r.register(
            "candidate_windows",
            "Windows the candidate scored in shadow, next to production",
            m.candidate_windows.clone(),
        );
        r.register(
            "candidate_flagged",
            "Candidate windows above its threshold (it raises no alarm)",
            m.candidate_flagged.clone(),
        );
        r.register(
            "candidate_flagged_on_normal",
            "Candidate windows above its threshold that production called normal",
            m.candidate_flagged_on_normal.clone(),
        );
        r.register(
            "candidate_agreed",
            "Windows the candidate called as production did",
            m.candidate_agreed.clone(),
        );
        r.register(
            "candidate_would_raise",
            "Alarms the candidate's hysteresis would have raised",
            m.candidate_would_raise.clone(),
        );
        r.register(
            "candidate_score_ratio",
            "The candidate's score over its threshold, per window",
            m.candidate_score_ratio.clone(),
        );
        r.register_with_unit(
            "candidate_scoring_latency",
            "Time to score one window with the candidate, after production",
            prometheus_client::registry::Unit::Seconds,
            m.candidate_latency.clone(),
        );
        r.register(
            "candidate_would_alarm_rate",
            "Share of production-normal windows the candidate flagged, since it was loaded",
            m.candidate_would_alarm_rate.clone(),
        );
        r.register(
            "candidate_agreement",
            "Share of windows the candidate called as production did, since it was loaded",
            m.candidate_agreement.clone(),
        );
        // Series exist from the start (at 0), so rules and dashboards see them before the
        // first event, and `increase()` counts the first one.
        for reason in FRAME_REJECTIONS {
            drop(m.frame_invalid(reason));
        }
        drop(m.window_skipped(SkipReason::Learning));
        for result in ["accepted", "bad_signature", "untrusted_key", "incompatible"] {
            drop(m.model_update(result));
        }
        for reason in ["malformed", "other_robot"] {
            drop(m.ack_refused(reason));
        }
        m
    }

    /// The counter of stored acknowledgements ignored for `reason`.
    pub fn ack_refused(&self, reason: &'static str) -> Counter {
        (*self.acks_refused.get_or_create(&Reason { reason })).clone()
    }

    /// The counter of frames rejected for `reason` (a [`crate::frames::FrameError::label`]).
    pub fn frame_invalid(&self, reason: &'static str) -> Counter {
        (*self.frames_invalid.get_or_create(&Reason { reason })).clone()
    }

    /// The counter of windows skipped for `reason`.
    pub fn window_skipped(&self, reason: SkipReason) -> Counter {
        (*self.windows_skipped.get_or_create(&Reason {
            reason: reason.as_str(),
        }))
        .clone()
    }

    /// The counter of bundles that ended with `result` (`accepted` or a rejection reason).
    pub fn model_update(&self, result: &'static str) -> Counter {
        (*self.model_updates.get_or_create(&UpdateResult { result })).clone()
    }

    /// The counter of candidate orders with this verdict.
    pub fn candidate_order(&self, result: &'static str) -> Counter {
        (*self
            .candidate_orders
            .get_or_create(&UpdateResult { result }))
        .clone()
    }

    /// The counter of shadow reports with this result.
    pub fn shadow_report(&self, result: &'static str) -> Counter {
        (*self.shadow_reports.get_or_create(&UpdateResult { result })).clone()
    }

    /// Frames rejected at the source, all reasons together.
    pub fn frames_invalid_total(&self) -> u64 {
        FRAME_REJECTIONS
            .iter()
            .map(|r| self.frame_invalid(r).get())
            .sum()
    }

    /// Counts one window the candidate scored in `seconds`, and its tally so far.
    pub fn candidate_window(
        &self,
        w: &crate::shadow::ShadowWindow,
        seconds: f64,
        tally: &sentinel_protocol::ShadowCounts,
    ) {
        self.candidate_windows.inc();
        if w.anomalous {
            self.candidate_flagged.inc();
            // Above its threshold and not agreeing: production called the window normal.
            if !w.agrees {
                self.candidate_flagged_on_normal.inc();
            }
        }
        if w.agrees {
            self.candidate_agreed.inc();
        }
        if w.would_raise {
            self.candidate_would_raise.inc();
        }
        if w.threshold.abs() > f32::EPSILON {
            self.candidate_score_ratio
                .observe(f64::from(w.score) / f64::from(w.threshold));
        }
        self.candidate_latency.observe(seconds);
        self.candidate_would_alarm_rate
            .set(tally.flagged_on_normal_rate());
        self.candidate_agreement.set(tally.agreement());
    }

    /// Records that `version` (created at `created_at_ns`, threshold `threshold`) is in use.
    pub fn model_in_use(&self, version: u64, created_at_ns: u64, threshold: f32) {
        self.model_info.clear();
        self.model_info.get_or_create(&Version { version }).set(1);
        self.model_version.set(version as i64);
        self.model_created.set(created_at_ns as f64 / 1e9);
        self.threshold.set(threshold as f64);
        self.scoring.set(1);
    }
}
