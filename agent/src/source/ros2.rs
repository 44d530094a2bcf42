//! A live ROS 2 robot as a frame source: `sensor_msgs/msg/JointState` over Zenoh.
//!
//! ```text
//! robot's router ─► ros2 session (its own, scouting off) ─► subscriber callback
//!        ─► bounded queue ─► Ros2Source on the scoring thread: attachment (losses),
//!           CDR decode, joint mapping, resampling onto the model's grid ─► frames
//! ```
//! The session is the robot graph's, never the fleet's: the robot's router (rmw_zenoh) or
//! its zenoh-bridge-ros2dds, on the robot itself. It is opened in the background and retried
//! for as long as it takes; the callback only copies bytes into a bounded queue (a full queue
//! drops the new message and counts it). Everything else, [`Ros2Source::take`], is plain code
//! on the scoring thread that tests drive without a network, every refused message counted by
//! its error's label in `sentinel_agent_ros2_messages_total{result}`.

use sentinel_protocol::clock::unix_now_ns;
use std::collections::VecDeque;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::Arc;
use std::time::Duration;

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::registry::Registry;
use sentinel_protocol::RobotId;
use sentinel_ros2::attachment::{decode_attachment, LossCounter, Sequence};
use sentinel_ros2::sampling::{JointStateSampler, Sampled};
use sentinel_ros2::{decode_joint_state, JointStateError};

use super::{FrameSource, Next, Opened, SourceContext, SourceError};
use crate::config::Ros2Source as Ros2Config;
use crate::live::LiveView;

/// How long the scoring thread waits for a message before it looks at its stop flag again.
const IDLE_WAIT: Duration = Duration::from_millis(100);

/// Buckets of the stamp-to-score delay, seconds.
const DELAY_BUCKETS: [f64; 10] = [
    0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.1, 0.5, 2.0,
];

/// Every `result` a message can end with: `ok`, the decoder's and the sampler's error labels,
/// `bad_attachment` (counted besides the message's own result) and `queue_full`.
pub const RESULTS: [&str; 16] = [
    "ok",
    "malformed",
    "unsupported_encapsulation",
    "trailing_bytes",
    "bad_stamp",
    "no_joints",
    "length_mismatch",
    "non_finite",
    "no_effort",
    "missing_joint",
    "no_kinematics",
    "stamp_backwards",
    "joint_count",
    "bad_joint_names",
    "bad_attachment",
    "queue_full",
];

/// A `result` label.
#[derive(Debug, Clone, Copy, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct MessageResult {
    /// `ok` or why the message was refused.
    pub result: &'static str,
}

sentinel_telemetry::metric_set! {
    /// The ROS 2 source's metrics (`sentinel_agent_ros2_*`, with the robot label).
    pub struct Ros2Metrics {
        /// JointState messages received, by result (ok, or why one was refused).
        pub messages: Family<MessageResult, Counter>,
        /// Messages the robot's publishers sent that never arrived (rmw_zenoh sequence numbers).
        pub messages_lost: Counter,
        /// Frames of the model's grid never made because the stamps had a gap.
        pub gap_frames: Counter,
        /// Messages listing the joints otherwise than the one before (still holding every joint).
        pub joint_list_changes: Counter,
        /// 1 while the robot can be monitored, 0 while its JointState carries no effort.
        pub monitorable: Gauge,
        /// From a window's last JointState stamp to its score.
        #[unit(Seconds)]
        pub stamp_to_score: Histogram = Histogram::new(DELAY_BUCKETS),
        /// From a message's publication (rmw_zenoh's source timestamp) to the scoring thread.
        #[unit(Seconds)]
        pub transport_delay: Histogram = Histogram::new(DELAY_BUCKETS),
        /// Failed attempts to open the robot graph's Zenoh session; the agent keeps retrying.
        pub session_open_failures: Counter,
        /// 1 once the robot graph's Zenoh session is open.
        pub session_open: Gauge,
    }
}

impl Ros2Metrics {
    /// Registers the metrics under `sentinel_agent_ros2_`, labelled with `robot`.
    pub fn register(registry: &mut Registry, robot: &RobotId) -> Ros2Metrics {
        let m = Ros2Metrics::new();
        m.monitorable.set(1);
        for result in RESULTS {
            drop(m.message(result));
        }
        let labels = [("robot".into(), robot.as_str().to_owned().into())];
        m.register_in(
            registry
                .sub_registry_with_prefix("sentinel_agent_ros2")
                .sub_registry_with_labels(labels.into_iter()),
        );
        m
    }

    /// The counter of messages that ended with `result`.
    pub fn message(&self, result: &'static str) -> Counter {
        (*self.messages.get_or_create(&MessageResult { result })).clone()
    }
}

/// One received sample, as the subscriber's callback copied it.
#[derive(Debug, Clone)]
pub struct Sample {
    /// The CDR payload.
    pub payload: Vec<u8>,
    /// The rmw_zenoh attachment, if any (a bridge sends none).
    pub attachment: Option<Vec<u8>>,
}

/// The scoring thread's end of a ROS 2 robot: decodes, maps and resamples what arrives.
pub struct Ros2Source {
    samples: Receiver<Sample>,
    sampler: JointStateSampler,
    losses: LossCounter,
    pending: VecDeque<Sampled>,
    last_index: Option<u64>,
    metrics: Ros2Metrics,
    view: Arc<LiveView>,
    refused: u64,
    unmonitorable: bool,
    scratch: Vec<Sampled>,
}

impl Ros2Source {
    /// A source reading `samples` onto a grid of `rate_hz`.
    pub fn new(
        config: &Ros2Config,
        rate_hz: u32,
        samples: Receiver<Sample>,
        metrics: Ros2Metrics,
        view: Arc<LiveView>,
    ) -> Ros2Source {
        let max_gap_ns = (config.max_gap_ms * 1e6) as u64;
        Ros2Source {
            samples,
            sampler: JointStateSampler::new(config.joints.clone(), rate_hz, max_gap_ns)
                .expecting_joints(sentinel_protocol::N_JOINTS),
            losses: LossCounter::default(),
            pending: VecDeque::new(),
            last_index: None,
            metrics,
            view,
            refused: 0,
            unmonitorable: false,
            scratch: Vec::new(),
        }
    }

    fn refuse(&mut self, label: &'static str, error: &dyn std::fmt::Display) {
        self.metrics.message(label).inc();
        self.refused += 1;
        if crate::metrics::worth_logging(self.refused) {
            tracing::warn!(result = label, %error, refused = self.refused, "JointState refused");
        }
    }

    fn set_monitorable(&mut self, monitorable: bool) {
        if self.unmonitorable != monitorable {
            return;
        }
        self.unmonitorable = !monitorable;
        self.metrics.monitorable.set(i64::from(monitorable));
        self.view
            .unmonitorable
            .store(!monitorable, Ordering::Relaxed);
        if monitorable {
            tracing::info!("JointState carries effort again: the robot is monitored");
        } else {
            tracing::error!("JointState has no effort: this robot publishes no joint torques and cannot be monitored until it does");
        }
    }

    /// Takes one received sample: counts losses from its attachment, decodes, maps and
    /// resamples it, queueing the frames it completes.
    pub fn take(&mut self, sample: &Sample) {
        if let Some(bytes) = &sample.attachment {
            match decode_attachment(bytes) {
                Ok(a) => {
                    if let Sequence::AfterLoss(n) = self.losses.observe(&a) {
                        self.metrics.messages_lost.inc_by(n);
                    }
                    // 0: a publisher that does not stamp its attachments.
                    if a.source_timestamp_ns > 0 {
                        let late = unix_now_ns() as i64 - a.source_timestamp_ns;
                        self.metrics
                            .transport_delay
                            .observe(late.max(0) as f64 / 1e9);
                    }
                }
                Err(e) => self.refuse(e.label(), &e),
            }
        }
        let state = match decode_joint_state(&sample.payload) {
            Ok(state) => state,
            Err(e) => {
                if e == JointStateError::NoEffort {
                    self.set_monitorable(false);
                }
                return self.refuse(e.label(), &e);
            }
        };
        self.set_monitorable(true);
        let mut frames = std::mem::take(&mut self.scratch);
        match self.sampler.push(&state, &mut frames) {
            Ok(accepted) => {
                self.metrics.message("ok").inc();
                if accepted.adopted_joints {
                    tracing::info!(joints = ?self.sampler.joints(), "joint list taken from the first message (axis 1 first); name it in [source] joints to pin it");
                }
                if accepted.joints_reordered {
                    self.metrics.joint_list_changes.inc();
                    tracing::info!(names = ?state.names, "the robot lists its joints otherwise; read by name");
                }
                self.metrics.gap_frames.inc_by(accepted.gap_frames);
            }
            Err(e) => self.refuse(e.label(), &e),
        }
        self.pending.extend(frames.drain(..));
        self.scratch = frames;
    }

    /// The next queued frame, if any.
    fn pop(&mut self, out: &mut Vec<f32>) -> Option<Next> {
        let frame = self.pending.pop_front()?;
        out.clear();
        out.extend_from_slice(&frame.values);
        let missing_before = match self.last_index {
            Some(last) => frame.index - last - 1,
            None => 0,
        };
        self.last_index = Some(frame.index);
        Some(Next::Frame {
            timestamp_ns: frame.timestamp_ns,
            missing_before,
        })
    }

    /// The metrics this source counts into (the runtime adds the stamp-to-score delay).
    pub fn metrics(&self) -> &Ros2Metrics {
        &self.metrics
    }
}

impl FrameSource for Ros2Source {
    fn next_frame(&mut self, out: &mut Vec<f32>) -> Next {
        loop {
            if let Some(next) = self.pop(out) {
                return next;
            }
            match self.samples.recv_timeout(IDLE_WAIT) {
                Ok(sample) => self.take(&sample),
                Err(RecvTimeoutError::Timeout) => return Next::Idle,
                Err(RecvTimeoutError::Disconnected) => return Next::Ended,
            }
        }
    }

    fn is_live(&self) -> bool {
        true
    }

    fn joints(&self) -> Option<&[String]> {
        self.sampler.joints()
    }
}

/// The queue between the subscriber's callback and the scoring thread.
pub fn queue(capacity: usize) -> (SyncSender<Sample>, Receiver<Sample>) {
    mpsc::sync_channel(capacity)
}

/// Opens the robot graph's session (retrying for as long as it takes) and subscribes to the
/// JointState topic, copying every sample into `queue`; then holds the subscription until
/// aborted.
pub async fn subscribe(
    zenoh_config: zenoh::Config,
    key_expr: String,
    queue: SyncSender<Sample>,
    metrics: Ros2Metrics,
) {
    let session =
        crate::link::session::open_with_retry(zenoh_config, "ros2", &metrics.session_open_failures)
            .await;
    metrics.session_open.set(1);
    let queue_full = metrics.message("queue_full");
    let subscriber = session
        .declare_subscriber(key_expr.clone())
        .callback(move |sample| {
            let copied = Sample {
                payload: sample.payload().to_bytes().into_owned(),
                attachment: sample.attachment().map(|a| a.to_bytes().into_owned()),
            };
            if let Err(TrySendError::Full(_)) = queue.try_send(copied) {
                queue_full.inc();
            }
        })
        .await;
    match subscriber {
        Ok(_subscriber) => {
            tracing::info!(key = %key_expr, "subscribed to the robot's JointState");
            std::future::pending::<()>().await;
        }
        Err(e) => {
            tracing::error!(key = %key_expr, error = %e, "subscribing to the robot's JointState failed: nothing will be scored");
        }
    }
}

/// Opens a live ROS 2 source: its bounded queue, the subscription task feeding it, and the
/// frame source reading it.
pub(super) fn open(config: &Ros2Config, ctx: &SourceContext<'_>) -> Result<Opened, SourceError> {
    let Some((metrics, view)) = &ctx.ros2 else {
        return Err(SourceError::Ros2(
            "a live ROS 2 source needs its metrics registered".into(),
        ));
    };
    let key = config
        .address()
        .key_expr()
        .map_err(|e| SourceError::Ros2(format!("the ROS 2 topic's key: {e}")))?;
    let session = config
        .zenoh
        .to_config()
        .map_err(|e| SourceError::Ros2(format!("the [source.zenoh] of the ROS 2 source: {e}")))?;
    let (queue, samples) = self::queue(config.queue);
    let feed = tokio::spawn(subscribe(session, key, queue, metrics.clone()));
    let frames = Box::new(Ros2Source::new(
        config,
        ctx.rate.hz(),
        samples,
        metrics.clone(),
        view.clone(),
    ));
    Ok(Opened {
        frames,
        feed: Some(feed),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use sentinel_ros2::attachment::{encode_attachment, Attachment};
    use sentinel_ros2::{encode_joint_state, JointState};

    const JOINTS: [&str; 6] = ["j1", "j2", "j3", "j4", "j5", "j6"];

    fn message(stamp_ms: i64, names: &[&str], effort: bool) -> Vec<u8> {
        let n = names.len();
        encode_joint_state(&JointState {
            stamp_ns: 1_000_000_000 + stamp_ms * 1_000_000,
            frame_id: String::new(),
            names: names.iter().map(|s| (*s).to_owned()).collect(),
            position: vec![0.5; n],
            velocity: vec![0.1; n],
            effort: if effort { vec![2.0; n] } else { vec![] },
        })
    }

    fn sample(payload: Vec<u8>, seq: Option<i64>) -> Sample {
        Sample {
            payload,
            attachment: seq.map(|s| {
                encode_attachment(&Attachment {
                    sequence_number: s,
                    source_timestamp_ns: 0,
                    publisher_gid: [7; 16],
                })
            }),
        }
    }

    fn source() -> (Ros2Source, SyncSender<Sample>, Ros2Metrics, Arc<LiveView>) {
        let metrics =
            Ros2Metrics::register(&mut Registry::default(), &RobotId::new("arm-01").unwrap());
        let view = Arc::new(LiveView::default());
        let (tx, rx) = queue(16);
        let source = Ros2Source::new(
            &Ros2Config::default(),
            100,
            rx,
            metrics.clone(),
            view.clone(),
        );
        (source, tx, metrics, view)
    }

    #[test]
    fn every_refused_message_is_counted_by_reason_and_the_stream_goes_on() {
        let (mut source, _tx, metrics, view) = source();
        source.take(&sample(message(0, &JOINTS, true), Some(1)));
        source.take(&sample(vec![0, 1, 0, 0, 9], Some(2)));
        source.take(&sample(message(10, &JOINTS, false), Some(3)));
        assert!(view.unmonitorable.load(Ordering::Relaxed));
        assert_eq!(metrics.monitorable.get(), 0);
        // A renamed joint, a good message, then a stamp going backwards.
        source.take(&sample(
            message(20, &["j1", "j2", "j3", "j4", "j5", "x"], true),
            Some(4),
        ));
        source.take(&sample(message(30, &JOINTS, true), Some(5)));
        source.take(&sample(message(25, &JOINTS, true), Some(6)));
        // Messages 7 and 8 never arrive.
        source.take(&sample(message(40, &JOINTS, true), Some(9)));
        assert_eq!(metrics.monitorable.get(), 1);
        assert!(!view.unmonitorable.load(Ordering::Relaxed));
        for (result, count) in [
            ("ok", 3),
            ("malformed", 1),
            ("no_effort", 1),
            ("missing_joint", 1),
            ("stamp_backwards", 1),
        ] {
            assert_eq!(metrics.message(result).get(), count, "{result}");
        }
        assert_eq!(metrics.messages_lost.get(), 2);
        // Frames at 0 ms, 10..30 ms interpolated (0 -> 30 ms is within max_gap), 40 ms.
        let mut out = Vec::new();
        let mut stamps = Vec::new();
        while let Some(Next::Frame {
            timestamp_ns,
            missing_before,
        }) = source.pop(&mut out)
        {
            assert_eq!(missing_before, 0);
            stamps.push((timestamp_ns - 1_000_000_000) / 1_000_000);
        }
        assert_eq!(stamps, [0, 10, 20, 30, 40]);
        assert_eq!(out.len(), 18);
        assert_eq!(source.joints().unwrap()[5], "j6");
    }

    #[test]
    fn a_gap_in_stamps_reaches_the_caller_as_missing_frames() {
        let (mut source, tx, metrics, _view) = source();
        for ms in [0, 10, 200, 210] {
            tx.send(sample(message(ms, &JOINTS, true), None)).unwrap();
        }
        drop(tx);
        let mut out = Vec::new();
        let mut got = Vec::new();
        loop {
            match source.next_frame(&mut out) {
                Next::Frame { missing_before, .. } => got.push(missing_before),
                Next::Idle => continue,
                Next::Ended => break,
            }
        }
        // 20..190 ms: 18 frames never made.
        assert_eq!(got, [0, 0, 18, 0]);
        assert_eq!(metrics.gap_frames.get(), 18);
    }
}
