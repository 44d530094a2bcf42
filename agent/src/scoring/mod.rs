//! The scoring thread's work for one frame, without the thread: validate, chunk for the
//! uplink, cut windows, take a new model between two windows, score, apply hysteresis.
//!
//! [`ScoringCore::push`] is a plain function of its state and the frame that returns what
//! happened ([`FrameOutcome`]); [`Observer::observe`] alone turns that into metrics and the
//! live view. So tests feed the core frames, models and candidates directly
//! (`agent/tests/hot_swap.rs`, `agent/tests/shadow.rs`), and the thread around it
//! (`hot_loop`) only paces frames and forwards what comes out.

mod observe;
mod outcome;

use std::time::Instant;

use sentinel_protocol::alarm::{AlarmPolicy, Hysteresis, Transition};
use sentinel_protocol::{AlarmEvent, AlarmState, ChannelLayout, RobotId, TorqueChunk};

pub use observe::Observer;
pub use outcome::{FrameOutcome, ModelInUse, ScoredWindow, ShadowScored};

use crate::frames::{Chunker, FrameValidator, WindowCutter};
use crate::shadow::{Shadow, ShadowNote};
use crate::update::LoadedModel;

/// What the scoring thread is to do with the candidate, between two frames.
#[derive(Debug)]
pub enum CandidateChange {
    /// Shadow this verified model (replacing any other); boxed, as it is large and rare.
    Load(Box<LoadedModel>),
    /// Drop the candidate if it is this version or older.
    Drop {
        /// The withdrawn version.
        version: u64,
    },
}

/// The scoring thread's state.
pub struct ScoringCore {
    robot: RobotId,
    validator: FrameValidator,
    cutter: WindowCutter,
    chunker: Chunker,
    hysteresis: Hysteresis,
    model: Option<LoadedModel>,
    shadow: Option<Shadow>,
    alarm_policy: AlarmPolicy,
    /// The candidate's version after a change not reported yet (0: none).
    candidate_changed: Option<u64>,
    frames: u64,
    windows: u64,
    invalid: u64,
}

impl ScoringCore {
    /// A core for one stream of `robot` cutting `window` = (length, stride) frames of `layout`
    /// at `rate_hz`; chunks carry `stride` frames and the id `stream`.
    pub fn new(
        robot: RobotId,
        stream: u64,
        rate_hz: f32,
        layout: ChannelLayout,
        window: (usize, usize),
        alarm: AlarmPolicy,
    ) -> ScoringCore {
        let (length, stride) = window;
        let width = layout.len();
        ScoringCore {
            chunker: Chunker::new(robot.clone(), stream, rate_hz, layout, stride),
            robot,
            validator: FrameValidator::new(width),
            cutter: WindowCutter::new(length, stride, width),
            hysteresis: Hysteresis::new(alarm),
            model: None,
            shadow: None,
            alarm_policy: alarm,
            candidate_changed: None,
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

    /// Applies a change the candidate task asked for, between two frames. The same candidate
    /// sent again (after a reconnect) keeps its tally; a withdrawal drops the candidate only if
    /// it is that version or older (a newer one was sent since). Production scoring is
    /// untouched either way: no window is skipped.
    pub fn change_candidate(&mut self, change: CandidateChange) {
        let current = self.shadow.as_ref().map(Shadow::version);
        match change {
            CandidateChange::Load(model) if current == Some(model.version) => {}
            CandidateChange::Load(model) => self.set_candidate(Some(*model)),
            CandidateChange::Drop { version } => {
                if current.is_some_and(|c| c <= version) {
                    self.set_candidate(None);
                }
            }
        }
    }

    /// Puts `candidate` in shadow from the next window on, replacing any other (`None`: drops
    /// the one in shadow).
    fn set_candidate(&mut self, candidate: Option<LoadedModel>) {
        match &candidate {
            Some(m) => {
                tracing::info!(robot = %self.robot, version = m.version, "candidate in shadow")
            }
            None if self.shadow.is_some() => {
                tracing::info!(robot = %self.robot, "candidate dropped")
            }
            None => {}
        }
        self.candidate_changed = Some(candidate.as_ref().map_or(0, |m| m.version));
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

    /// Handles one raw frame and says what became of it. `incoming` is asked for new models
    /// only when the frame completes a window, right before it is scored: the one point where
    /// a swap can neither split a window nor score one twice.
    pub fn push(
        &mut self,
        values: &[f32],
        timestamp_ns: u64,
        incoming: impl FnMut() -> Option<LoadedModel>,
    ) -> FrameOutcome {
        let index = self.frames;
        self.frames += 1;
        let mut out = FrameOutcome {
            candidate: self.candidate_changed.take(),
            ..FrameOutcome::default()
        };
        if let Err(e) = self.validator.check(values, timestamp_ns) {
            self.invalid += 1;
            if crate::metrics::worth_logging(self.invalid) {
                tracing::warn!(robot = %self.robot, frame = index, error = %e, rejected = self.invalid, "frame rejected");
            }
            self.cutter.restart();
            self.reset_streams();
            out.rejected = Some(e);
            return out;
        }
        out.chunk = self.chunker.push(index, timestamp_ns, values);
        let Some((window, start_ns, end_ns)) = self.cutter.push(values, timestamp_ns) else {
            return out;
        };
        let window_index = self.windows;
        self.windows += 1;
        take_models(
            &self.robot,
            &mut self.model,
            &mut self.shadow,
            incoming,
            &mut out,
        );
        let Some(m) = self.model.as_mut() else {
            out.learning = true;
            return out;
        };
        let t0 = Instant::now();
        let scored = m.score(window);
        let latency_s = t0.elapsed().as_secs_f64();
        let s = match scored {
            Ok(s) => s,
            Err(e) => {
                // Cannot happen for a window cut to the model's verified shape.
                tracing::error!(error = %e, "scoring failed");
                return out;
            }
        };
        let contributions = m.scorer.contributions();
        out.scored = Some(ScoredWindow {
            index: window_index,
            version: m.version,
            start_ns,
            end_ns,
            score: s.score,
            threshold: m.threshold,
            latency_s,
            joint_shares: m.joints.shares(contributions),
        });
        if let Some(t) = self.hysteresis.update(s.is_anomalous) {
            let state = match t {
                Transition::Raised => AlarmState::Raised,
                Transition::Cleared => AlarmState::Cleared,
            };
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
            let window = shadow.score(window_index, window, production, s.is_anomalous);
            let latency_s = t0.elapsed().as_secs_f64();
            out.shadow = window.map(|window| ShadowScored {
                note: ShadowNote {
                    window,
                    counts: shadow.tally(),
                },
                latency_s,
            });
        }
        out
    }

    /// The last, partial chunk when the stream ends.
    pub fn flush(&mut self) -> Option<TorqueChunk> {
        self.chunker.flush()
    }
}

/// Takes every model waiting (the newest wins). A production model at or past the
/// candidate's version is its promotion (or supersedes it): the candidate has nothing left
/// to show and leaves shadow.
fn take_models(
    robot: &RobotId,
    model: &mut Option<LoadedModel>,
    shadow: &mut Option<Shadow>,
    mut incoming: impl FnMut() -> Option<LoadedModel>,
    out: &mut FrameOutcome,
) {
    while let Some(next) = incoming() {
        tracing::info!(robot = %robot, version = next.version, "model swapped in");
        out.swapped = Some(ModelInUse {
            version: next.version,
            created_at_ns: next.created_at_ns,
            threshold: next.threshold,
        });
        if shadow.as_ref().is_some_and(|c| c.version() <= next.version) {
            tracing::info!(robot = %robot, version = next.version, "candidate promoted or superseded: out of shadow");
            *shadow = None;
            out.candidate = Some(0);
        }
        *model = Some(next);
    }
}
