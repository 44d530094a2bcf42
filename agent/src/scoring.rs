//! The scoring thread's work for one frame, without the thread: validate, chunk for the
//! uplink, cut windows, take a new model between two windows, score, apply hysteresis.
//!
//! [`ScoringCore::push`] is a plain function of its state and the frame, so tests feed it frames
//! and models directly (`agent/tests/hot_swap.rs`). The thread around it ([`crate::runtime`])
//! only paces frames and forwards what comes out to the uplink and alarm tasks.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Instant;

use sentinel_protocol::{AlarmEvent, AlarmState, ChannelLayout, RobotId, TorqueChunk};

use crate::frames::{Chunker, FrameError, FrameValidator, WindowCutter};
use crate::live::LiveView;
use crate::metrics::{AgentMetrics, SkipReason};
use crate::shadow::{Shadow, ShadowWindow};
use crate::update::LoadedModel;
use sentinel_protocol::alarm::{AlarmPolicy, Hysteresis, Transition};

/// One scored window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoredWindow {
    /// Windows cut from this stream before it (0 for the first), counting skipped ones: two
    /// windows with the same index were never both scored.
    pub index: u64,
    /// Version of the model that scored it.
    pub version: u64,
    /// Robot clock of its first and last frame, ns.
    pub start_ns: u64,
    /// See `start_ns`.
    pub end_ns: u64,
    /// Anomaly score.
    pub score: f32,
}

/// What became of one frame.
#[derive(Debug, Default)]
pub struct FrameOutcome {
    /// The frame was refused by the validator (counted in the metrics).
    pub rejected: Option<FrameError>,
    /// A full chunk for the uplink.
    pub chunk: Option<TorqueChunk>,
    /// The frame completed a window and a model scored it.
    pub scored: Option<ScoredWindow>,
    /// The frame completed a window but no model was loaded yet.
    pub learning: bool,
    /// An alarm was raised or cleared by this window.
    pub alarm: Option<AlarmEvent>,
    /// What the candidate in shadow made of the window (after production scored it and its
    /// alarm was decided; the candidate never raises one).
    pub shadow: Option<ShadowWindow>,
}

/// The scoring thread's state.
pub struct ScoringCore {
    robot: RobotId,
    metrics: AgentMetrics,
    view: Arc<LiveView>,
    validator: FrameValidator,
    cutter: WindowCutter,
    chunker: Chunker,
    hysteresis: Hysteresis,
    model: Option<LoadedModel>,
    shadow: Option<Shadow>,
    alarm_policy: AlarmPolicy,
    frames: u64,
    windows: u64,
    invalid: u64,
}

impl ScoringCore {
    /// A core for one stream of `robot` cutting `window` = (length, stride) frames of `layout`
    /// at `rate_hz`; chunks carry `stride` frames and the id `stream`.
    #[allow(clippy::too_many_arguments)] // each is one independent setting of the stream
    pub fn new(
        robot: RobotId,
        stream: u64,
        rate_hz: f32,
        layout: ChannelLayout,
        window: (usize, usize),
        alarm: AlarmPolicy,
        metrics: AgentMetrics,
        view: Arc<LiveView>,
    ) -> ScoringCore {
        let (length, stride) = window;
        let width = layout.len();
        ScoringCore {
            chunker: Chunker::new(robot.clone(), stream, rate_hz, layout, stride),
            robot,
            metrics,
            view,
            validator: FrameValidator::new(width),
            cutter: WindowCutter::new(length, stride, width),
            hysteresis: Hysteresis::new(alarm),
            model: None,
            shadow: None,
            alarm_policy: alarm,
            frames: 0,
            windows: 0,
            invalid: 0,
        }
    }

    /// `count` frames of the stream are missing before the next one (a gap in a ROS 2
    /// robot's messages): their indices are skipped, so the chunks show the gap to the trainer
    /// and no window spans it.
    pub fn skip(&mut self, count: u64) {
        if count == 0 {
            return;
        }
        self.frames += count;
        self.cutter.restart();
        self.reset_streams();
    }

    /// The stream broke: every model's smoothing starts over.
    fn reset_streams(&mut self) {
        if let Some(m) = self.model.as_mut() {
            m.scorer.reset_stream();
        }
        if let Some(shadow) = self.shadow.as_mut() {
            shadow.reset_stream();
        }
    }

    /// The robot's joints, in axis order, are `joints` (a ROS 2 source knows them after its
    /// first message): chunks say so from now on. Returns the partial chunk laid out before.
    pub fn name_joints(&mut self, joints: &[String]) -> Option<TorqueChunk> {
        self.chunker
            .relayout(ChannelLayout::Joints(joints.to_vec()))
    }

    /// Puts `candidate` in shadow from the next window on, replacing any other (`None`: drops
    /// the one in shadow). Production scoring is untouched either way: no window is skipped.
    pub fn set_candidate(&mut self, candidate: Option<LoadedModel>) {
        match &candidate {
            Some(m) => {
                tracing::info!(robot = %self.robot, version = m.version, "candidate in shadow")
            }
            None if self.shadow.is_some() => {
                tracing::info!(robot = %self.robot, "candidate dropped")
            }
            None => {}
        }
        self.metrics
            .candidate_version
            .set(candidate.as_ref().map_or(0, |m| m.version as i64));
        self.view.candidate_version.store(
            candidate.as_ref().map_or(0, |m| m.version),
            Ordering::Relaxed,
        );
        self.shadow = candidate.map(|m| Shadow::new(m, self.alarm_policy));
    }

    /// The candidate in shadow, if any.
    pub fn candidate(&self) -> Option<&Shadow> {
        self.shadow.as_ref()
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Version of the model in use (0: none yet).
    pub fn version(&self) -> u64 {
        self.model.as_ref().map_or(0, |m| m.version)
    }

    /// Handles one raw frame. `incoming` is asked for new models only when the frame completes
    /// a window, right before it is scored: the one point where a swap can neither split a
    /// window nor score one twice.
    pub fn push(
        &mut self,
        values: &[f32],
        timestamp_ns: u64,
        mut incoming: impl FnMut() -> Option<LoadedModel>,
    ) -> FrameOutcome {
        let index = self.frames;
        self.frames += 1;
        self.metrics.frames_read.inc();
        let mut out = FrameOutcome::default();
        if let Err(e) = self.validator.check(values, timestamp_ns) {
            self.metrics.frame_invalid(e.label()).inc();
            self.invalid += 1;
            if crate::metrics::worth_logging(self.invalid) {
                tracing::warn!(robot = %self.robot, frame = index, error = %e, rejected = self.invalid, "frame rejected");
            }
            self.cutter.restart();
            self.reset_streams();
            out.rejected = Some(e);
            return out;
        }
        self.view.frames_valid.fetch_add(1, Ordering::Relaxed);
        out.chunk = self.chunker.push(index, timestamp_ns, values);
        let Some((window, start_ns, end_ns)) = self.cutter.push(values, timestamp_ns) else {
            return out;
        };
        let window_index = self.windows;
        self.windows += 1;
        while let Some(next) = incoming() {
            tracing::info!(robot = %self.robot, version = next.version, "model swapped in");
            self.metrics
                .model_in_use(next.version, next.created_at_ns, next.threshold);
            self.view
                .model_version
                .store(next.version, Ordering::Relaxed);
            self.view
                .threshold
                .store(next.threshold.to_bits(), Ordering::Relaxed);
            // A production model at or past the candidate's version is its promotion (or
            // supersedes it): the candidate has nothing left to show.
            if self
                .shadow
                .as_ref()
                .is_some_and(|c| c.version() <= next.version)
            {
                tracing::info!(robot = %self.robot, version = next.version, "candidate promoted or superseded: out of shadow");
                self.shadow = None;
                self.metrics.candidate_version.set(0);
                self.view.candidate_version.store(0, Ordering::Relaxed);
            }
            self.model = Some(next);
        }
        let Some(m) = self.model.as_mut() else {
            self.metrics.window_skipped(SkipReason::Learning).inc();
            out.learning = true;
            return out;
        };
        let t0 = Instant::now();
        let scored = m.score(window);
        let elapsed = t0.elapsed().as_secs_f64();
        let s = match scored {
            Ok(s) => s,
            Err(e) => {
                // Cannot happen for a window cut to the model's verified shape.
                tracing::error!(error = %e, "scoring failed");
                return out;
            }
        };
        self.metrics.scoring_latency.observe(elapsed);
        self.metrics.windows_scored.inc();
        self.metrics.last_score.set(s.score as f64);
        self.view.record_latency(elapsed as f32);
        self.view
            .last_score
            .store(s.score.to_bits(), Ordering::Relaxed);
        self.view.windows_scored.fetch_add(1, Ordering::Relaxed);
        let contributions = m.scorer.contributions();
        let joints = m.joints.shares(contributions);
        for (gauge, share) in self.metrics.joint_contribution_gauges.iter().zip(joints) {
            gauge.set(share as f64);
        }
        out.scored = Some(ScoredWindow {
            index: window_index,
            version: m.version,
            start_ns,
            end_ns,
            score: s.score,
        });
        if let Some(t) = self.hysteresis.update(s.is_anomalous) {
            let state = match t {
                Transition::Raised => {
                    self.metrics.alarms_raised.inc();
                    self.view.alarms_raised.fetch_add(1, Ordering::Relaxed);
                    AlarmState::Raised
                }
                Transition::Cleared => AlarmState::Cleared,
            };
            let active = self.hysteresis.active();
            self.metrics.alarm_active.set(active as i64);
            self.view.alarm_active.store(active, Ordering::Relaxed);
            tracing::info!(robot = %self.robot, ?state, score = s.score, threshold = m.threshold, "alarm");
            out.alarm = Some(AlarmEvent {
                robot: self.robot.clone(),
                state,
                window_start_ns: start_ns,
                window_end_ns: end_ns,
                score: s.score,
                threshold: m.threshold,
                channel_contributions: contributions.to_vec(),
                model_version: m.version,
            });
        }
        if let Some(shadow) = self.shadow.as_mut() {
            let t0 = Instant::now();
            let production = (m.version, s.score, m.threshold);
            out.shadow = shadow.score(window_index, window, production, s.is_anomalous);
            let elapsed = t0.elapsed().as_secs_f64();
            if let Some(w) = &out.shadow {
                self.metrics.candidate_window(w, elapsed, &shadow.tally());
            }
        }
        out
    }

    /// The last, partial chunk when the stream ends.
    pub fn flush(&mut self) -> Option<TorqueChunk> {
        self.chunker.flush()
    }
}
