//! The agent's Prometheus metrics. Every series carries a `robot` label so a fleet's agents
//! can be told apart however Prometheus discovers them.
//!
//! Label values are `&'static str` words taken from the error types' own labels
//! ([`crate::frames::FrameError::label`], [`sentinel_protocol::RejectReason::name`]) or small
//! integers: the scoring thread never allocates to count something.

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::registry::Registry;
use sentinel_protocol::{RobotId, N_JOINTS};
use std::sync::atomic::AtomicU64;

use crate::placement::PlacementPart;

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

/// A `part` label: a part of the scoring thread's placement.
#[derive(Debug, Clone, Copy, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct Part {
    /// cpu | nice | realtime
    pub part: &'static str,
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

sentinel_protocol::vocabulary! {
    /// Why a window was not scored.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum SkipReason("skip reason") {
        /// No model yet.
        Learning => "learning",
    }
}

/// Bucket bounds of a candidate's score relative to its threshold (1 = at the threshold).
pub const SCORE_RATIO_BUCKETS: [f64; 10] = [0.25, 0.5, 0.75, 0.9, 1.0, 1.1, 1.25, 1.5, 2.0, 5.0];

pub(crate) use sentinel_telemetry::log_budget::worth_logging;

/// Frame rejection reasons, as [`crate::frames::FrameError::label`] spells them.
pub const FRAME_REJECTIONS: [&str; 3] = ["channels", "non_finite", "time_backwards"];

sentinel_telemetry::metric_set! {
    /// Every metric the agent exports.
    pub struct AgentMetrics {
        /// Time to score one window.
        #[unit(Seconds)]
        pub scoring_latency: Histogram = Histogram::new(LATENCY_BUCKETS),
        /// Windows scored.
        pub windows_scored: Counter,
        /// Core the scoring thread is pinned to (`[scoring] cpu`; -1: not pinned).
        pub scoring_cpu: Gauge,
        /// Parts of the scoring thread's placement the host refused (cpu, nice, realtime):
        /// the agent scores without them.
        pub scoring_placement_refused: Family<Part, Counter>,
        /// Windows not scored (bad frame inside, or no model yet).
        pub windows_skipped: Family<Reason, Counter>,
        /// Alarms raised.
        pub alarms_raised: Counter,
        /// 1 while an alarm is active.
        pub alarm_active: Gauge,
        /// Anomaly score of the last window.
        pub last_score: Gauge<f64, AtomicU64>,
        /// Alarm threshold of the model in use.
        pub threshold: Gauge<f64, AtomicU64>,
        /// Share of the last window's L1 error per joint.
        pub joint_contribution: Family<Joint, Gauge<f64, AtomicU64>>,
        /// Version of the model in use (0 while learning).
        pub model_version: Gauge,
        /// 1 for the model version in use.
        pub model_info: Family<Version, Gauge>,
        /// Unix time the model in use was created.
        #[unit(Seconds)]
        pub model_created_timestamp: Gauge<f64, AtomicU64>,
        /// Model bundles received, by verdict.
        pub model_updates: Family<UpdateResult, Counter>,
        /// Format the newest offered model needs when newer than this agent speaks (0: none; upgrade
        /// the agent).
        pub needs_format: Gauge,
        /// Candidate bundles and withdrawals received, by verdict.
        pub candidate_orders: Family<UpdateResult, Counter>,
        /// Shadow reports sent or failed, and window notes dropped, by result.
        pub shadow_reports: Family<UpdateResult, Counter>,
        /// Freed memory handed back to the OS by the periodic trim ([`sentinel_telemetry::allocator`]).
        #[unit(Bytes)]
        pub memory_released: Counter,
        /// Frames read from the source.
        pub frames_read: Counter,
        /// Frames rejected at the source, by reason.
        pub frames_invalid: Family<Reason, Counter>,
        /// Frames handed to Zenoh.
        pub frames_published: Counter,
        /// Frames sent again after a lost link (the trainer drops duplicates).
        pub frames_resent: Counter,
        /// Frames dropped unacknowledged because the buffer was full or they were too old.
        pub frames_dropped: Counter,
        /// Frames held until a trainer acknowledges them (in memory and on disk).
        pub frames_buffered: Gauge,
        /// 1 while a trainer subscribes to this robot's torque key.
        pub zenoh_connected: Gauge,
        /// Times the trainer's subscription went away after it had been there (outage or dropped link).
        pub trainer_link_losses: Counter,
        /// 1 while scoring, 0 while learning.
        pub scoring: Gauge,
        /// 1 once the fleet's Zenoh session is open (scoring does not wait for it).
        pub session_open: Gauge,
        /// Attempts to open the fleet's Zenoh session that failed; the agent keeps retrying.
        pub session_open_failures: Counter,
        /// Alarm events dropped because too many waited for the network.
        pub alarms_dropped: Counter,
        /// Frames a trainer acknowledged it stored.
        pub frames_acknowledged: Counter,
        /// Chunks that could not be written to the spill directory (held in memory only).
        pub spill_failures: Counter,
        /// Spilled files of an earlier run that could not be read back (removed).
        pub spill_unreadable: Counter,
        /// Stored acknowledgements ignored, by reason (malformed, other_robot); nothing is freed on
        /// them.
        pub acks_refused: Family<Reason, Counter>,
        /// Version of the candidate model in shadow (0: none).
        pub candidate_version: Gauge,
        /// Windows the candidate scored in shadow, next to production.
        pub candidate_windows: Counter,
        /// Candidate windows above its threshold (it raises no alarm).
        pub candidate_flagged: Counter,
        /// Candidate windows above its threshold that production called normal.
        pub candidate_flagged_on_normal: Counter,
        /// Windows the candidate called as production did.
        pub candidate_agreed: Counter,
        /// Alarms the candidate's hysteresis would have raised.
        pub candidate_would_raise: Counter,
        /// The candidate's score over its threshold, per window.
        pub candidate_score_ratio: Histogram = Histogram::new(SCORE_RATIO_BUCKETS),
        /// Time to score one window with the candidate, after production.
        #[unit(Seconds)]
        pub candidate_scoring_latency: Histogram = Histogram::new(LATENCY_BUCKETS),
        /// Share of production-normal windows the candidate flagged, since it was loaded.
        pub candidate_would_alarm_rate: Gauge<f64, AtomicU64>,
        /// Share of windows the candidate called as production did, since it was loaded.
        pub candidate_agreement: Gauge<f64, AtomicU64>,
    }
    derived {
        /// The six joints' series of `joint_contribution`, looked up once.
        pub joint_contribution_gauges: [Gauge<f64, AtomicU64>; N_JOINTS] = |m: &AgentMetrics| {
            std::array::from_fn(|j| {
                (*m.joint_contribution.get_or_create(&Joint { joint: j as u8 + 1 })).clone()
            })
        },
    }
}

impl AgentMetrics {
    /// Registers every metric in `registry` under `sentinel_agent_`, labelled with `robot`.
    pub fn register(registry: &mut Registry, robot: &RobotId) -> AgentMetrics {
        // The joint series exist from the start (at 0), so rules and dashboards see them
        // before the first event, and the hot loop sets them without a lookup.
        let m = AgentMetrics::new();
        let labels = [("robot".into(), robot.as_str().to_owned().into())];
        m.register_in(
            registry
                .sub_registry_with_prefix("sentinel_agent")
                .sub_registry_with_labels(labels.into_iter()),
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
        for part in PlacementPart::ALL {
            drop(m.placement_refused(part));
        }
        m.scoring_cpu.set(-1);
        m
    }

    /// The counter of refused `part`s of the scoring thread's placement.
    pub fn placement_refused(&self, part: PlacementPart) -> Counter {
        (*self
            .scoring_placement_refused
            .get_or_create(&Part { part: part.name() }))
        .clone()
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
            reason: reason.name(),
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
        self.candidate_scoring_latency.observe(seconds);
        self.candidate_would_alarm_rate
            .set(tally.flagged_on_normal_rate());
        self.candidate_agreement.set(tally.agreement());
    }

    /// Records that `version` (created at `created_at_ns`, threshold `threshold`) is in use.
    pub fn model_in_use(&self, version: u64, created_at_ns: u64, threshold: f32) {
        self.model_info.clear();
        self.model_info.get_or_create(&Version { version }).set(1);
        self.model_version.set(version as i64);
        self.model_created_timestamp.set(created_at_ns as f64 / 1e9);
        self.threshold.set(threshold as f64);
        self.scoring.set(1);
    }
}
