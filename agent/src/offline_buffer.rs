//! The uplink's memory: encoded torque chunks waiting for a trainer, and the chunks sent
//! shortly before a link was lost, kept to be sent again when it returns.
//!
//! Pure state, no clock and no network: the uplink task tells it when the link changes
//! ([`OfflineBuffer::set_link`]), hands it new chunks ([`OfflineBuffer::push`]) and sends what it
//! offers ([`OfflineBuffer::next_to_send`], then [`OfflineBuffer::sent`]). Time comes in as
//! arguments, so tests drive it without sleeping.
//!
//! Rules:
//! - at most `max_frames` frames wait; when a push or a resend would exceed that, the oldest
//!   chunks go first and their frames are reported as dropped;
//! - chunks sent less than `resend_grace` before the link was seen lost may have died with it:
//!   they are queued again, ahead of everything newer, when the link returns (the trainer
//!   stores each frame once, so a duplicate costs bandwidth, never data);
//! - nothing is offered while the link is down.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// One encoded chunk.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Chunk {
    bytes: Vec<u8>,
    frames: u64,
    sent_at: Option<Instant>,
    /// Sent before the link was lost; this is its second sending.
    resend: bool,
}

/// What a link change did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkChange {
    /// Whether the link state changed at all.
    pub changed: bool,
    /// Chunks queued again because they were sent just before the link was lost.
    pub requeued_chunks: usize,
    /// Frames dropped to stay within the bound after requeueing.
    pub dropped_frames: u64,
}

/// What sending the front chunk did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sent {
    /// Frames in the chunk.
    pub frames: u64,
    /// Whether it had been sent before (a resend after a lost link).
    pub resend: bool,
}

/// Chunks waiting for a trainer, bounded in frames.
#[derive(Debug)]
pub struct OfflineBuffer {
    pending: VecDeque<Chunk>,
    pending_frames: u64,
    recent: VecDeque<Chunk>,
    max_frames: u64,
    resend_grace: Duration,
    connected: bool,
}

impl OfflineBuffer {
    /// An empty buffer holding at most `max_frames` frames, resending what was sent within
    /// `resend_grace` of a lost link. It starts disconnected.
    pub fn new(max_frames: u64, resend_grace: Duration) -> OfflineBuffer {
        OfflineBuffer {
            pending: VecDeque::new(),
            pending_frames: 0,
            recent: VecDeque::new(),
            max_frames,
            resend_grace,
            connected: false,
        }
    }

    /// Queues an encoded chunk of `frames` frames; returns the frames dropped to make room.
    pub fn push(&mut self, bytes: Vec<u8>, frames: u64) -> u64 {
        self.pending_frames += frames;
        self.pending.push_back(Chunk {
            bytes,
            frames,
            sent_at: None,
            resend: false,
        });
        self.enforce_bound()
    }

    /// Records whether a trainer is reachable now. When the link comes back, recently sent
    /// chunks are queued again first.
    pub fn set_link(&mut self, connected: bool) -> LinkChange {
        if connected == self.connected {
            return LinkChange::default();
        }
        self.connected = connected;
        let mut change = LinkChange {
            changed: true,
            ..LinkChange::default()
        };
        if connected {
            change.requeued_chunks = self.recent.len();
            for mut chunk in self.recent.drain(..).rev() {
                chunk.sent_at = None;
                chunk.resend = true;
                self.pending_frames += chunk.frames;
                self.pending.push_front(chunk);
            }
            change.dropped_frames = self.enforce_bound();
        }
        change
    }

    /// Whether the last [`OfflineBuffer::set_link`] said a trainer is reachable.
    pub fn is_connected(&self) -> bool {
        self.connected
    }

    /// The bytes of the chunk to send next, while connected.
    pub fn next_to_send(&self) -> Option<&[u8]> {
        self.connected
            .then(|| self.pending.front())
            .flatten()
            .map(|c| c.bytes.as_slice())
    }

    /// Marks the chunk [`OfflineBuffer::next_to_send`] offered as sent at `now`; it is kept for
    /// `resend_grace` in case the link dies with it. `None` when nothing was offered.
    pub fn sent(&mut self, now: Instant) -> Option<Sent> {
        if !self.connected {
            return None;
        }
        let mut chunk = self.pending.pop_front()?;
        self.pending_frames -= chunk.frames;
        let sent = Sent {
            frames: chunk.frames,
            resend: chunk.resend,
        };
        chunk.sent_at = Some(now);
        self.recent.push_back(chunk);
        while self
            .recent
            .front()
            .and_then(|c| c.sent_at)
            .is_some_and(|t| now.duration_since(t) > self.resend_grace)
        {
            self.recent.pop_front();
        }
        Some(sent)
    }

    /// Frames waiting to be sent.
    pub fn pending_frames(&self) -> u64 {
        self.pending_frames
    }

    /// Whether nothing waits to be sent.
    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }

    /// Drops the oldest chunks while more than `max_frames` frames wait.
    fn enforce_bound(&mut self) -> u64 {
        let mut dropped = 0;
        while self.pending_frames > self.max_frames {
            let Some(chunk) = self.pending.pop_front() else {
                break;
            };
            self.pending_frames -= chunk.frames;
            dropped += chunk.frames;
        }
        dropped
    }
}
