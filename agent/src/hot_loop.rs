//! The scoring thread: paces frames from the source into [`ScoringCore`], applies candidate
//! changes between two frames, hands models over at the core's swap point, and forwards what
//! comes out (chunks, alarms, shadow notes) to the network tasks over channels. It never waits
//! on the network; every rule it follows is the core's, every figure it sets the observer's.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc as std_mpsc, Arc, OnceLock};
use std::time::{Duration, Instant};

use sentinel_protocol::{AlarmEvent, TorqueChunk};
use tokio::sync::mpsc;

use crate::config::AgentConfig;
use crate::metrics::AgentMetrics;
use crate::scoring::{CandidateChange, Observer, ScoringCore};
use crate::shadow::ShadowNote;
use crate::source::{FrameSource, Next};
use crate::update::LoadedModel;

/// Everything the scoring thread owns.
pub(crate) struct HotLoop {
    /// Where the robot's joint names go once the source knows them (the update task reads them).
    pub joints: Arc<OnceLock<Vec<String>>>,
    pub config: AgentConfig,
    pub observer: Observer,
    pub metrics: AgentMetrics,
    pub stop: Arc<AtomicBool>,
    pub chunks: mpsc::UnboundedSender<TorqueChunk>,
    pub alarms: mpsc::UnboundedSender<AlarmEvent>,
    pub swaps: std_mpsc::Receiver<LoadedModel>,
    pub candidates: std_mpsc::Receiver<CandidateChange>,
    pub shadow_notes: mpsc::Sender<ShadowNote>,
}

impl HotLoop {
    /// Runs until `stop`, the frame limit or the end of the source; flushes the last chunk.
    pub fn run(self, mut source: Box<dyn FrameSource>) {
        self.place();
        let stream: u64 = rand::random();
        let config = &self.config;
        let mut core = ScoringCore::new(
            config.robot.clone(),
            stream,
            config.rate_hz.hz_f32(),
            config.layout(),
            config.window(),
            config.alarm,
        );
        let mut values = Vec::with_capacity(config.layout().len());
        let period = Duration::from_secs_f64(1.0 / (config.rate_hz.hz() as f64 * config.speed));
        let started = Instant::now();
        let live = source.is_live();
        let mut joints_named = false;
        tracing::info!(robot = %config.robot, stream, live, "streaming");
        while !self.stop.load(Ordering::Relaxed) {
            let index = core.frames();
            if config.max_frames.is_some_and(|max| index >= max) {
                tracing::info!(frames = index, "frame limit reached");
                break;
            }
            let (timestamp, missing_before) = match source.next_frame(&mut values) {
                Next::Frame {
                    timestamp_ns,
                    missing_before,
                } => (timestamp_ns, missing_before),
                Next::Idle => continue,
                Next::Ended => {
                    tracing::info!("source ended");
                    break;
                }
            };
            if !joints_named {
                if let Some(joints) = source.joints() {
                    joints_named = true;
                    self.joints.set(joints.to_vec()).ok();
                    if let Some(chunk) = core.name_joints(joints) {
                        self.chunks.send(chunk).ok();
                    }
                }
            }
            core.skip(missing_before);
            if !live {
                // Pace to the frame's due time: replays produce as fast as they can.
                let due = started + period.mul_f64(core.frames() as f64);
                if let Some(wait) = due.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
            }
            while let Ok(change) = self.candidates.try_recv() {
                core.change_candidate(change);
            }
            let outcome = core.push(&values, timestamp, || self.swaps.try_recv().ok());
            self.observer.observe(&outcome);
            if let Some(shadow) = outcome.shadow {
                if self.shadow_notes.try_send(shadow.note).is_err() {
                    self.metrics.shadow_report("dropped").inc();
                }
            }
            if let Some(chunk) = outcome.chunk {
                self.chunks.send(chunk).ok();
            }
            if let Some(alarm) = outcome.alarm {
                self.alarms.send(alarm).ok();
            }
        }
        if let Some(chunk) = core.flush() {
            self.chunks.send(chunk).ok();
        }
    }

    /// Applies `[scoring]` to this thread; each refused part is logged and counted, and the
    /// thread scores without it.
    fn place(&self) {
        let placement = self.config.scoring;
        if !placement.is_set() {
            return;
        }
        let applied = placement.apply_to_current_thread();
        if let Some(cpu) = applied.cpu {
            self.metrics.scoring_cpu.set(cpu as i64);
        }
        for refused in &applied.refused {
            self.metrics.placement_refused(refused.part()).inc();
            tracing::error!(error = %refused, "scoring thread placement refused; scoring without it");
        }
        if applied.refused.is_empty() {
            tracing::info!(?placement, "scoring thread placed");
        }
    }
}
