//! What the agent is doing right now, for in-process viewers (the demo's terminal view): set by
//! the hot loop and the link tasks, read by whoever runs the agent.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::Mutex;

/// Latencies kept for the live p99.
const LATENCY_RING: usize = 1024;

/// What the agent is doing right now, for in-process viewers (the demo's terminal view).
#[derive(Debug, Default)]
pub struct LiveView {
    /// Version of the model in use (0: learning).
    pub model_version: AtomicU64,
    /// Version of the candidate in shadow (0: none).
    pub candidate_version: AtomicU64,
    /// Last score, f32 bits (NaN before the first).
    pub last_score: AtomicU32,
    /// Threshold, f32 bits.
    pub threshold: AtomicU32,
    /// Whether an alarm is active.
    pub alarm_active: AtomicBool,
    /// Alarms raised.
    pub alarms_raised: AtomicU64,
    /// Windows scored.
    pub windows_scored: AtomicU64,
    /// Frames waiting in the offline buffer.
    pub frames_buffered: AtomicU64,
    /// Valid frames handed to the uplink (each is sent once; what a trainer should store).
    pub frames_valid: AtomicU64,
    /// Whether a trainer listens.
    pub connected: AtomicBool,
    /// Times a trainer that listened stopped listening (`trainer_link_losses_total`).
    pub trainer_link_losses: AtomicU64,
    /// Whether the source's data cannot be scored (a ROS 2 JointState without effort).
    pub unmonitorable: AtomicBool,
    /// The metrics URL, once bound.
    pub metrics_url: Mutex<Option<String>>,
    latencies: Mutex<VecDeque<f32>>,
}

impl LiveView {
    /// The 99th percentile of the last scoring latencies, seconds.
    pub fn latency_p99(&self) -> Option<f32> {
        let ring = self.latencies.lock().unwrap_or_else(|p| p.into_inner());
        if ring.is_empty() {
            return None;
        }
        let mut v: Vec<f32> = ring.iter().copied().collect();
        v.sort_by(f32::total_cmp);
        Some(v[((v.len() as f64 * 0.99).ceil() as usize).clamp(1, v.len()) - 1])
    }

    pub(crate) fn record_latency(&self, seconds: f32) {
        let mut ring = self.latencies.lock().unwrap_or_else(|p| p.into_inner());
        if ring.len() == LATENCY_RING {
            ring.pop_front();
        }
        ring.push_back(seconds);
    }

    /// The last score, if a window was scored.
    pub fn score(&self) -> Option<f32> {
        let s = f32::from_bits(self.last_score.load(Ordering::Relaxed));
        (self.windows_scored.load(Ordering::Relaxed) > 0).then_some(s)
    }
}
