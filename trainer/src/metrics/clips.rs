//! The alarm clips' series (`sentinel_trainer_clip*`, `sentinel_trainer_alarm_clip`).

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::registry::Registry;

use crate::clips::ClipInfo;

/// A clip failure's `reason`.
#[derive(Debug, Clone, Copy, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct ClipFailure {
    /// no_frames | frames_missing | shape | model | bundle | write | backlog
    pub reason: &'static str,
}

/// Every reason a clip can fail, for series that exist from the start.
pub const CLIP_FAILURES: [&str; 7] = [
    "no_frames",
    "frames_missing",
    "shape",
    "model",
    "bundle",
    "write",
    "backlog",
];

/// One stored clip: what a Grafana annotation links to.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct ClipLabel {
    /// The robot.
    pub robot: String,
    /// The clip's name (`<window_end_ns>-v<version>.mcap`).
    pub clip: String,
}

impl ClipLabel {
    /// The label of a stored clip.
    pub fn of(info: &ClipInfo) -> ClipLabel {
        ClipLabel {
            robot: info.robot.to_string(),
            clip: info.name.clone(),
        }
    }
}

sentinel_telemetry::metric_set! {
    /// Alarm clips made, failed, kept and deleted.
    pub struct ClipMetrics {
        /// Clips made and stored.
        pub clips_made: Counter,
        /// Alarms whose clip could not be made, by reason.
        pub clip_failures: Family<ClipFailure, Counter>,
        /// Wall time from an alarm's arrival to its clip stored (the clip waits for the
        /// frames after the onset).
        #[unit(Seconds)]
        pub clip_delay: Histogram = Histogram::new([
                    1.0, 2.0, 5.0, 10.0, 20.0, 30.0, 60.0, 120.0, 300.0,
                ]),
        /// Clips deleted by the retention policy.
        pub clips_deleted: Counter,
        /// Bytes of the clips kept.
        #[unit(Bytes)]
        pub clip_store: Gauge,
        /// One series per clip kept, valued at its alarm window's last frame (Unix seconds):
        /// the robot dashboard's annotations, each linking to its clip. Bounded by the
        /// retention (`[clips] max_per_robot` per robot); a deleted clip's series goes.
        pub alarm_clip: Family<ClipLabel, Gauge>,
    }
}

impl ClipMetrics {
    /// Registers every series under `r` (already prefixed `sentinel_trainer`).
    pub fn register(r: &mut Registry) -> ClipMetrics {
        let m = ClipMetrics::new();
        m.register_in(r);
        for reason in CLIP_FAILURES {
            drop(m.clip_failures.get_or_create(&ClipFailure { reason }));
        }
        m
    }

    /// A clip stored: its annotation series appears.
    pub fn kept(&self, info: &ClipInfo) {
        self.alarm_clip
            .get_or_create(&ClipLabel::of(info))
            .set((info.window_end_ns / 1_000_000_000) as i64);
    }

    /// A clip deleted: its annotation series goes.
    pub fn deleted(&self, info: &ClipInfo) {
        self.clips_deleted.inc();
        self.alarm_clip.remove(&ClipLabel::of(info));
    }
}
