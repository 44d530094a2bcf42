//! What the scoring core reports for one frame: everything the scoring thread forwards to the
//! network tasks and everything [`super::Observer`] counts. Plain data, so tests read it.

use sentinel_protocol::{AlarmEvent, TorqueChunk, N_JOINTS};

use crate::frames::FrameError;
use crate::shadow::ShadowNote;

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
    /// The model's alarm threshold.
    pub threshold: f32,
    /// How long scoring took, seconds.
    pub latency_s: f64,
    /// Each joint's share of the window's error.
    pub joint_shares: [f32; N_JOINTS],
}

/// A production model taken into use between two windows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelInUse {
    /// Its version.
    pub version: u64,
    /// When the trainer made it, ns since the Unix epoch.
    pub created_at_ns: u64,
    /// Its alarm threshold.
    pub threshold: f32,
}

/// What the candidate in shadow made of a window, with the time it took.
#[derive(Debug, Clone, Copy)]
pub struct ShadowScored {
    /// The window and the tally after it (what the shadow report carries).
    pub note: ShadowNote,
    /// How long the candidate took, seconds.
    pub latency_s: f64,
}

/// What became of one frame.
#[derive(Debug, Default)]
pub struct FrameOutcome {
    /// The frame was refused by the validator.
    pub rejected: Option<FrameError>,
    /// A full chunk for the uplink.
    pub chunk: Option<TorqueChunk>,
    /// The production model swapped in right before this frame's window (the newest, when
    /// several were waiting).
    pub swapped: Option<ModelInUse>,
    /// The candidate in shadow changed since the last frame: its version now (0: none).
    pub candidate: Option<u64>,
    /// The frame completed a window but no model was loaded yet.
    pub learning: bool,
    /// The frame completed a window and a model scored it.
    pub scored: Option<ScoredWindow>,
    /// An alarm was raised or cleared by this window.
    pub alarm: Option<AlarmEvent>,
    /// What the candidate in shadow made of the window (after production scored it and its
    /// alarm was decided; the candidate never raises one).
    pub shadow: Option<ShadowScored>,
}
