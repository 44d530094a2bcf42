//! The trainer's Prometheus metrics (`sentinel_trainer_*`).

use std::sync::atomic::AtomicU64;

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::registry::{Registry, Unit};

use crate::admission::Refusal;

mod rollout;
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
    /// first | periodic | drift | request ([`crate::jobs::Trigger::as_str`]).
    pub trigger: &'static str,
}

/// What was moved aside because it could not be read.
#[derive(Debug, Clone, Copy, Hash, PartialEq, Eq)]
pub enum Quarantined {
    /// A store file (unreadable, or holding records that no longer decode).
    StoreFile,
    /// `registry.json` (rebuilt from the bundle files).
    Registry,
}

impl Quarantined {
    /// Its `what` label.
    pub fn as_str(self) -> &'static str {
        match self {
            Quarantined::StoreFile => "store_file",
            Quarantined::Registry => "registry",
        }
    }
}

/// A `what` label ([`Quarantined::as_str`]).
#[derive(Debug, Clone, Copy, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct QuarantinedLabel {
    /// What was moved aside.
    pub what: &'static str,
}

/// Every metric the trainer exports.
#[derive(Debug, Clone)]
pub struct TrainerMetrics {
    /// Wall time of a training (fit + calibration), seconds.
    pub training_duration: Histogram,
    /// Robots waiting for a training.
    pub queue_length: Gauge,
    /// Trainings running.
    pub trainings_running: Gauge,
    /// Trainings started, by trigger.
    pub trainings_started: Family<TriggerLabel, Counter>,
    /// Trainings that failed.
    pub training_failures: Counter,
    /// Retrain requests refused because the queue was full.
    pub queue_rejected: Counter,
    /// Bundles published.
    pub models_published: Counter,
    /// Agent acks, by result (accepted or a rejection reason).
    pub acks: Family<Outcome, Counter>,
    /// Chunks stored.
    pub chunks_stored: Counter,
    /// Chunks not stored, by reason (duplicate, malformed, wrong_key, not_enrolled,
    /// rate_limited, store, ...).
    pub chunks_refused: Family<Outcome, Counter>,
    /// Alarm events and model acks not believed, by kind and reason.
    pub messages_refused: Family<MessageRefusal, Counter>,
    /// Frames stored per robot.
    pub frames_stored: Family<Robot, Gauge>,
    /// Mean anomaly score of a robot's recent normal windows at the last drift check.
    pub drift_score: Family<Robot, Gauge<f64, AtomicU64>>,
    /// Current model version per robot.
    pub model_version: Family<Robot, Gauge>,
    /// Unix time the current model of a robot was published.
    pub model_published: Family<Robot, Gauge<f64, AtomicU64>>,
    /// Files moved aside at start-up, by what they were.
    pub quarantined_files: Family<QuarantinedLabel, Counter>,
    /// Stored records that no longer decoded (read once, then quarantined with their file).
    pub store_bad_records: Counter,
    /// Store writes that failed (e.g. a full disk); each abandoned its file.
    pub store_write_failures: Counter,
    /// Long-running tasks that ended (a panic among them); the trainer then stops with an error.
    pub task_failures: Counter,
    /// Bytes of each robot's store files on disk.
    pub store_bytes: Family<Robot, Gauge>,
    /// Store files deleted by the retention policy.
    pub store_files_deleted: Counter,
    /// Free bytes on the file system of the data directory (for unprivileged use).
    pub disk_free: Gauge,
    /// Size of that file system, bytes.
    pub disk_total: Gauge,
    /// Candidates in shadow and the rollout ([`RolloutMetrics`]).
    pub rollout: RolloutMetrics,
    /// Models sent again because their agent had not answered.
    pub models_redelivered: Counter,
    /// Robots whose agent has not answered the model last sent.
    pub models_unanswered: Gauge,
}

impl TrainerMetrics {
    /// Registers every metric in `registry` under `sentinel_trainer_`.
    pub fn register(registry: &mut Registry) -> TrainerMetrics {
        let m = TrainerMetrics {
            training_duration: Histogram::new([
                1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0, 900.0, 1800.0, 3600.0,
            ]),
            queue_length: Gauge::default(),
            trainings_running: Gauge::default(),
            trainings_started: Family::default(),
            training_failures: Counter::default(),
            queue_rejected: Counter::default(),
            models_published: Counter::default(),
            acks: Family::default(),
            chunks_stored: Counter::default(),
            chunks_refused: Family::default(),
            messages_refused: Family::default(),
            frames_stored: Family::default(),
            drift_score: Family::default(),
            model_version: Family::default(),
            model_published: Family::default(),
            quarantined_files: Family::default(),
            store_bad_records: Counter::default(),
            store_write_failures: Counter::default(),
            task_failures: Counter::default(),
            models_redelivered: Counter::default(),
            models_unanswered: Gauge::default(),
            store_bytes: Family::default(),
            store_files_deleted: Counter::default(),
            disk_free: Gauge::default(),
            disk_total: Gauge::default(),
            rollout: RolloutMetrics::default(),
        };
        let r = registry.sub_registry_with_prefix("sentinel_trainer");
        let m = TrainerMetrics {
            rollout: RolloutMetrics::register(r),
            ..m
        };
        r.register_with_unit(
            "training_duration",
            "Wall time of one training (fit and calibration)",
            Unit::Seconds,
            m.training_duration.clone(),
        );
        r.register(
            "queue_length",
            "Robots waiting for a training",
            m.queue_length.clone(),
        );
        r.register(
            "trainings_running",
            "Trainings running",
            m.trainings_running.clone(),
        );
        r.register(
            "trainings_started",
            "Trainings started, by trigger",
            m.trainings_started.clone(),
        );
        r.register(
            "training_failures",
            "Trainings that failed",
            m.training_failures.clone(),
        );
        r.register(
            "queue_rejected",
            "Retrain requests refused because the queue was full",
            m.queue_rejected.clone(),
        );
        r.register(
            "models_published",
            "Model bundles published",
            m.models_published.clone(),
        );
        r.register("acks", "Agent acks, by result", m.acks.clone());
        r.register(
            "chunks_stored",
            "Torque chunks stored",
            m.chunks_stored.clone(),
        );
        r.register(
            "chunks_refused",
            "Torque chunks not stored, by reason",
            m.chunks_refused.clone(),
        );
        r.register(
            "messages_refused",
            "Alarm events and model acks not believed (malformed, under another robot's key, from a robot not enrolled), by kind and reason",
            m.messages_refused.clone(),
        );
        r.register(
            "frames_stored",
            "Frames stored per robot",
            m.frames_stored.clone(),
        );
        r.register(
            "drift_score",
            "Mean anomaly score of recent normal windows at the last drift check",
            m.drift_score.clone(),
        );
        r.register(
            "model_version",
            "Current model version per robot",
            m.model_version.clone(),
        );
        r.register_with_unit(
            "model_published_timestamp",
            "Unix time the current model of a robot was published",
            Unit::Seconds,
            m.model_published.clone(),
        );
        r.register(
            "quarantined_files",
            "Files moved aside at start-up because they could not be read, by what they were",
            m.quarantined_files.clone(),
        );
        r.register(
            "store_bad_records",
            "Stored records that no longer decoded (their file was quarantined)",
            m.store_bad_records.clone(),
        );
        r.register(
            "store_write_failures",
            "Store writes that failed (e.g. a full disk); each abandoned its file",
            m.store_write_failures.clone(),
        );
        r.register(
            "task_failures",
            "Long-running trainer tasks that ended; the trainer then exits with an error",
            m.task_failures.clone(),
        );
        r.register_with_unit(
            "store",
            "Size of each robot's store files on disk",
            Unit::Bytes,
            m.store_bytes.clone(),
        );
        r.register(
            "store_files_deleted",
            "Store files deleted by the retention policy",
            m.store_files_deleted.clone(),
        );
        r.register_with_unit(
            "disk_free",
            "Free space on the file system of the data directory (for unprivileged use)",
            Unit::Bytes,
            m.disk_free.clone(),
        );
        r.register_with_unit(
            "disk_total",
            "Size of the file system of the data directory",
            Unit::Bytes,
            m.disk_total.clone(),
        );
        r.register(
            "models_redelivered",
            "Models sent again because their agent had not answered (ack timeout, agent back)",
            m.models_redelivered.clone(),
        );
        r.register(
            "models_unanswered",
            "Robots whose agent has not answered the model last sent",
            m.models_unanswered.clone(),
        );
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
            .get_or_create(&QuarantinedLabel {
                what: what.as_str(),
            })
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
