//! The trainer's Prometheus metrics (`sentinel_trainer_*`).

use std::sync::atomic::AtomicU64;

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::registry::Registry;

use crate::admission::Refusal;

mod clips;
mod rollout;
pub use clips::{ClipFailure, ClipLabel, ClipMetrics, CLIP_FAILURES};
pub use rollout::{PhaseLabel, RolloutMetrics};

/// A `result`/`reason` label: a fixed word from the error types' own labels
/// ([`sentinel_protocol::DecodeError::reason`], [`crate::store::Refused::label`], …).
#[derive(Debug, Clone, Copy, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct Outcome {
    /// The outcome.
    pub result: &'static str,
}

/// A refused agent message other than a chunk: its `kind` (alarm, ack) and `reason`
/// ([`crate::admission::Refusal::label`], or `malformed`).
#[derive(Debug, Clone, Copy, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct MessageRefusal {
    /// alarm | ack
    pub kind: &'static str,
    /// Why it was refused.
    pub reason: &'static str,
}

/// A `robot` label: a validated robot id, bounded by the fleet.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct Robot {
    /// The robot.
    pub robot: String,
}

impl Robot {
    /// The label of `robot`.
    pub fn of(robot: &sentinel_protocol::RobotId) -> Robot {
        Robot {
            robot: robot.to_string(),
        }
    }
}

/// A `trigger` label.
#[derive(Debug, Clone, Copy, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct TriggerLabel {
    /// first | periodic | drift | request ([`crate::trigger::Trigger::name`]).
    pub trigger: &'static str,
}

sentinel_protocol::vocabulary! {
    /// What was moved aside because it could not be read.
    #[derive(Debug, Clone, Copy, Hash, PartialEq, Eq)]
    pub enum Quarantined("quarantined kind") {
        /// A store file (unreadable, or holding records that no longer decode).
        StoreFile => "store_file",
        /// `registry.json` (rebuilt from the bundle files).
        Registry => "registry",
    }
}

/// A `what` label ([`Quarantined::name`]).
#[derive(Debug, Clone, Copy, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct QuarantinedLabel {
    /// What was moved aside.
    pub what: &'static str,
}

sentinel_telemetry::metric_set! {
    /// Every metric the trainer exports.
    pub struct TrainerMetrics {
        /// Wall time of one training (fit and calibration).
        #[unit(Seconds)]
        pub training_duration: Histogram = Histogram::new([
                    1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0, 900.0, 1800.0, 3600.0,
                ]),
        /// Robots waiting for a training.
        pub queue_length: Gauge,
        /// Freed memory handed back to the OS by the periodic trim ([`sentinel_telemetry::allocator`]).
        #[unit(Bytes)]
        pub memory_released: Counter,
        /// Trainings running.
        pub trainings_running: Gauge,
        /// Trainings started, by trigger.
        pub trainings_started: Family<TriggerLabel, Counter>,
        /// Trainings that failed.
        pub training_failures: Counter,
        /// Retrain requests refused because the queue was full.
        pub queue_rejected: Counter,
        /// Model bundles published.
        pub models_published: Counter,
        /// Agent acks, by result.
        pub acks: Family<Outcome, Counter>,
        /// Torque chunks stored.
        pub chunks_stored: Counter,
        /// Torque chunks not stored, by reason.
        pub chunks_refused: Family<Outcome, Counter>,
        /// Alarm events and model acks not believed (malformed, under another robot's key, from a robot
        /// not enrolled), by kind and reason.
        pub messages_refused: Family<MessageRefusal, Counter>,
        /// Frames stored per robot.
        pub frames_stored: Family<Robot, Gauge>,
        /// Mean anomaly score of recent normal windows at the last drift check.
        pub drift_score: Family<Robot, Gauge<f64, AtomicU64>>,
        /// Current model version per robot.
        pub model_version: Family<Robot, Gauge>,
        /// Unix time the current model of a robot was published.
        #[unit(Seconds)]
        pub model_published_timestamp: Family<Robot, Gauge<f64, AtomicU64>>,
        /// Files moved aside at start-up because they could not be read, by what they were.
        pub quarantined_files: Family<QuarantinedLabel, Counter>,
        /// Stored records that no longer decoded (their file was quarantined).
        pub store_bad_records: Counter,
        /// Store writes that failed (e.g. a full disk); each abandoned its file.
        pub store_write_failures: Counter,
        /// Long-running trainer tasks that ended; the trainer then exits with an error.
        pub task_failures: Counter,
        /// Size of each robot's store files on disk.
        #[unit(Bytes)]
        pub store: Family<Robot, Gauge>,
        /// Store files deleted by the retention policy.
        pub store_files_deleted: Counter,
        /// Old versions' model bundles deleted from the registry by the retention policy.
        pub model_bundles_deleted: Counter,
        /// Free space on the file system of the data directory (for unprivileged use).
        #[unit(Bytes)]
        pub disk_free: Gauge,
        /// Size of the file system of the data directory.
        #[unit(Bytes)]
        pub disk_total: Gauge,
        /// Models sent again because their agent had not answered (ack timeout, agent back).
        pub models_redelivered: Counter,
        /// Robots whose agent has not answered the model last sent.
        pub models_unanswered: Gauge,
        /// Wire format each robot's agent speaks.
        pub agent_format: Family<Robot, Gauge>,
        /// Format a model refused by or withheld from the robot's agent needs (0: none; upgrade the
        /// agent).
        pub agent_needs_format: Family<Robot, Gauge>,
    }
    derived {
        /// Candidates in shadow and the rollout ([`RolloutMetrics`]).
        pub rollout: RolloutMetrics = |_: &TrainerMetrics| RolloutMetrics::new(),
        /// Alarm clips ([`ClipMetrics`]).
        pub clips: ClipMetrics = |_: &TrainerMetrics| ClipMetrics::new(),
    }
}

impl TrainerMetrics {
    /// Registers every metric in `registry` under `sentinel_trainer_`.
    pub fn register(registry: &mut Registry) -> TrainerMetrics {
        let r = registry.sub_registry_with_prefix("sentinel_trainer");
        let m = TrainerMetrics {
            rollout: RolloutMetrics::register(r),
            clips: ClipMetrics::register(r),
            ..TrainerMetrics::new()
        };
        m.register_in(r);
        // Series exist from the start (at 0), so rules and dashboards see them before the
        // first event, and `increase()` counts the first one.
        for trigger in ["first", "periodic", "drift", "request"] {
            drop(m.trainings_started.get_or_create(&TriggerLabel { trigger }));
        }
        for result in ["accepted", "bad_signature", "incompatible", "persist"] {
            drop(m.acks.get_or_create(&Outcome { result }));
        }
        for result in ["duplicate", "malformed", "store"]
            .into_iter()
            .chain(Refusal::LABELS)
        {
            drop(m.chunks_refused.get_or_create(&Outcome { result }));
        }
        for kind in ["alarm", "ack"] {
            for reason in ["malformed", "wrong_key", "not_enrolled"] {
                drop(
                    m.messages_refused
                        .get_or_create(&MessageRefusal { kind, reason }),
                );
            }
        }
        for what in [Quarantined::StoreFile, Quarantined::Registry] {
            drop(m.quarantined(what));
        }
        m
    }

    /// The counter of quarantined files of one kind.
    pub fn quarantined(&self, what: Quarantined) -> Counter {
        self.quarantined_files
            .get_or_create(&QuarantinedLabel { what: what.name() })
            .clone()
    }

    /// Counts a refused alarm event or ack.
    pub fn message_refused(&self, kind: &'static str, reason: &'static str) {
        self.messages_refused
            .get_or_create(&MessageRefusal { kind, reason })
            .inc();
    }

    /// Counts a refused chunk.
    pub fn refused(&self, reason: &'static str) {
        self.chunks_refused
            .get_or_create(&Outcome { result: reason })
            .inc();
    }
}
