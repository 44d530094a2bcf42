//! The uplink's memory: every torque chunk from the moment the scoring thread hands it over
//! until a trainer says it stored it ([`StoredAck`]).
//!
//! Pure state, no clock, no disk and no network: the uplink task hands it chunks
//! ([`OfflineBuffer::push`]), tells it when the link changes ([`OfflineBuffer::set_link`]) and
//! what the trainer acknowledged ([`OfflineBuffer::ack`]), and sends what it offers
//! ([`OfflineBuffer::next_to_send`], then [`OfflineBuffer::sent`]). Wall-clock time comes in as
//! arguments (ns), so tests drive it without sleeping. Every chunk that leaves the buffer is
//! returned to the caller as a [`Held`] key, so the task can delete its copy on disk
//! ([`crate::spill`]).
//!
//! Rules:
//! - a chunk leaves only when a trainer acknowledges it, or when it is dropped (counted): the
//!   oldest first when more than `max_frames` frames are held, and any held longer than
//!   `max_age_ns`;
//! - nothing is offered while the link is down; when it comes back, every chunk sent but not
//!   acknowledged is offered again, oldest first (the trainer stores each frame once, so a
//!   duplicate costs bandwidth, never data);
//! - a chunk sent and not acknowledged within `ack_timeout_ns` is offered again even if the
//!   link never looked down (a silent partition, a lost acknowledgement);
//! - each chunk goes out saying the lowest seq of its stream still held
//!   (`oldest_unacked_seq`), so the trainer's watermark passes over chunks dropped here and
//!   never over one held, whatever order a stepped wall clock gave them.

use std::collections::VecDeque;

use sentinel_protocol::{StoredAck, TorqueChunk};

/// Which chunk: enough to name its copy on disk.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Held {
    /// When the buffer took it, wall clock ns (orders the chunks, across restarts too).
    pub arrived_ns: u64,
    /// Its stream.
    pub stream: u64,
    /// Its seq.
    pub seq: u64,
}

#[derive(Debug, Clone)]
struct Entry {
    key: Held,
    chunk: TorqueChunk,
    sent_at_ns: Option<u64>,
    sends: u32,
}

impl Entry {
    fn frames(&self) -> u64 {
        self.chunk.frame_count as u64
    }
}

/// Chunks that left the buffer without being acknowledged.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Dropped {
    /// Their frames.
    pub frames: u64,
    /// The chunks.
    pub chunks: Vec<Held>,
}

impl Dropped {
    fn add(&mut self, entry: &Entry) {
        self.frames += entry.frames();
        self.chunks.push(entry.key);
    }
}

/// What a link change did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkChange {
    /// Whether the link state changed at all.
    pub changed: bool,
    /// Chunks sent but not acknowledged, offered again.
    pub requeued_chunks: usize,
}

/// What sending a chunk did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sent {
    /// Frames in the chunk.
    pub frames: u64,
    /// Whether it had been sent before.
    pub resend: bool,
}

/// What an acknowledgement freed.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Freed {
    /// Frames now known to be stored.
    pub frames: u64,
    /// The chunks.
    pub chunks: Vec<Held>,
}

/// Chunks held until acknowledged, bounded in frames and age.
#[derive(Debug)]
pub struct OfflineBuffer {
    held: VecDeque<Entry>,
    held_frames: u64,
    max_frames: u64,
    max_age_ns: u64,
    ack_timeout_ns: u64,
    connected: bool,
}

impl OfflineBuffer {
    /// An empty buffer holding at most `max_frames` frames for at most `max_age_ns`, offering a
    /// chunk again `ack_timeout_ns` after a send that was not acknowledged. It starts
    /// disconnected.
    pub fn new(max_frames: u64, max_age_ns: u64, ack_timeout_ns: u64) -> OfflineBuffer {
        OfflineBuffer {
            held: VecDeque::new(),
            held_frames: 0,
            max_frames,
            max_age_ns,
            ack_timeout_ns,
            connected: false,
        }
    }

    /// Holds `chunk`, which arrived at `now_ns` (a chunk read back from disk keeps the time it
    /// first arrived); returns what was dropped to stay within the bounds.
    pub fn push(&mut self, chunk: TorqueChunk, now_ns: u64) -> Dropped {
        let key = Held {
            arrived_ns: now_ns,
            stream: chunk.stream,
            seq: chunk.seq,
        };
        let entry = Entry {
            key,
            chunk,
            sent_at_ns: None,
            sends: 0,
        };
        self.held_frames += entry.frames();
        // Keep arrival order (a restart reads older chunks back before new ones arrive).
        let at = self.held.partition_point(|e| e.key <= key);
        self.held.insert(at, entry);
        self.enforce_bounds(now_ns)
    }

    /// Records whether a trainer is reachable now. When the link comes back, every chunk sent
    /// and not acknowledged is offered again.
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
            for entry in self.held.iter_mut().filter(|e| e.sent_at_ns.is_some()) {
                entry.sent_at_ns = None;
                change.requeued_chunks += 1;
            }
        }
        change
    }

    /// Whether the last [`OfflineBuffer::set_link`] said a trainer is reachable.
    pub fn is_connected(&self) -> bool {
        self.connected
    }

    /// The chunk to send next at `now_ns`, while connected: the oldest never sent, or sent
    /// longer than the ack timeout ago. It says the oldest seq of its stream still held.
    pub fn next_to_send(&self, now_ns: u64) -> Option<TorqueChunk> {
        if !self.connected {
            return None;
        }
        let entry = self.held.iter().find(|e| {
            e.sent_at_ns
                .is_none_or(|t| now_ns.saturating_sub(t) >= self.ack_timeout_ns)
        })?;
        // The lowest seq held, not the first in arrival order: a wall clock stepped back
        // (NTP) orders a new chunk before older ones, and a watermark past those would free
        // them unstored.
        let oldest = self
            .held
            .iter()
            .filter(|e| e.key.stream == entry.key.stream)
            .map(|e| e.key.seq)
            .min()
            .unwrap_or(entry.key.seq);
        let mut chunk = entry.chunk.clone();
        chunk.oldest_unacked_seq = oldest;
        Some(chunk)
    }

    /// Marks chunk `(stream, seq)` as sent at `now_ns`; `None` when it is not held.
    pub fn sent(&mut self, stream: u64, seq: u64, now_ns: u64) -> Option<Sent> {
        let entry = self
            .held
            .iter_mut()
            .find(|e| e.key.stream == stream && e.key.seq == seq)?;
        entry.sent_at_ns = Some(now_ns);
        entry.sends += 1;
        Some(Sent {
            frames: entry.chunk.frame_count as u64,
            resend: entry.sends > 1,
        })
    }

    /// Forgets every chunk the acknowledgement covers (its stream, seq below `next_seq`).
    pub fn ack(&mut self, ack: &StoredAck) -> Freed {
        let mut freed = Freed::default();
        self.held.retain(|e| {
            let covered = e.key.stream == ack.stream && e.key.seq < ack.next_seq;
            if covered {
                freed.frames += e.frames();
                freed.chunks.push(e.key);
            }
            !covered
        });
        self.held_frames -= freed.frames;
        freed
    }

    /// Drops what has been held longer than the age bound at `now_ns`.
    pub fn expire(&mut self, now_ns: u64) -> Dropped {
        self.enforce_bounds(now_ns)
    }

    /// Frames held (not yet acknowledged).
    pub fn held_frames(&self) -> u64 {
        self.held_frames
    }

    /// Frames held and never sent, or due again.
    pub fn unsent_frames(&self) -> u64 {
        self.held
            .iter()
            .filter(|e| e.sent_at_ns.is_none())
            .map(Entry::frames)
            .sum()
    }

    /// Whether nothing is held.
    pub fn is_empty(&self) -> bool {
        self.held.is_empty()
    }

    /// Drops the oldest chunks while more than `max_frames` frames are held, and every chunk
    /// older than the age bound.
    fn enforce_bounds(&mut self, now_ns: u64) -> Dropped {
        let mut dropped = Dropped::default();
        while let Some(front) = self.held.front() {
            let too_many = self.held_frames > self.max_frames;
            let too_old = now_ns.saturating_sub(front.key.arrived_ns) > self.max_age_ns;
            if !(too_many || too_old) {
                break;
            }
            let entry = self.held.pop_front().expect("front exists");
            self.held_frames -= entry.frames();
            dropped.add(&entry);
        }
        dropped
    }
}
