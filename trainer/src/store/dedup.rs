//! Which `(stream, seq)` a store already holds, in bounded memory.
//!
//! Resends repeat the last seconds of a stream or an agent's offline buffer, never data from
//! long ago, so the memory is bounded twice: per stream (its newest [`DEDUP_WINDOW`] sequence
//! numbers) and in streams (the [`MAX_STREAMS`] most recently used; a stream is one agent
//! process, so older ones belong to agents that restarted long ago).
//!
//! Per stream it also keeps the stored-through watermark the trainer acknowledges
//! ([`sentinel_protocol::StoredAck`]): the lowest seq not yet settled, where settled means
//! stored, or below a chunk's `oldest_unacked_seq` (the agent dropped or freed it).

use std::collections::{BTreeSet, HashMap};

/// Chunks per stream remembered: 100,000 chunks is about 14 h at 100 Hz, ample for any resend.
pub const DEDUP_WINDOW: usize = 100_000;

/// Streams remembered: one per agent start, so 256 restarts of every robot of a trainer's fleet
/// would have to happen while one resend was in flight before a duplicate could slip through.
pub const MAX_STREAMS: usize = 256;

#[derive(Debug, Default)]
struct Stream {
    seqs: BTreeSet<u64>,
    last_used: u64,
    /// Every seq below this is settled.
    next: u64,
}

/// The remembered sequence numbers.
#[derive(Debug, Default)]
pub struct Seen {
    streams: HashMap<u64, Stream>,
    /// A logical clock: the order in which streams were last used.
    clock: u64,
}

impl Seen {
    /// Whether `(stream, seq)` was stored. A seq older than everything remembered of a full
    /// window counts as seen: it can only be a very late resend.
    pub fn contains(&self, stream: u64, seq: u64) -> bool {
        self.streams.get(&stream).is_some_and(|s| {
            s.seqs.contains(&seq)
                || (s.seqs.len() >= DEDUP_WINDOW
                    && s.seqs.first().is_some_and(|first| seq < *first))
        })
    }

    /// Remembers `(stream, seq)` of a chunk whose agent held nothing older than
    /// `oldest_unacked`, forgetting the oldest seq of a full stream and the least recently
    /// used stream when there are too many.
    pub fn insert(&mut self, stream: u64, seq: u64, oldest_unacked: u64) {
        self.clock += 1;
        if !self.streams.contains_key(&stream) && self.streams.len() >= MAX_STREAMS {
            if let Some(oldest) = self
                .streams
                .iter()
                .min_by_key(|(_, s)| s.last_used)
                .map(|(id, _)| *id)
            {
                self.streams.remove(&oldest);
            }
        }
        let entry = self.streams.entry(stream).or_default();
        entry.last_used = self.clock;
        entry.seqs.insert(seq);
        if entry.seqs.len() > DEDUP_WINDOW {
            entry.seqs.pop_first();
        }
        // Below the window everything counts as seen; below the floor the agent gave up.
        let window_start = entry.seqs.first().copied().unwrap_or(0);
        let floor = if entry.seqs.len() >= DEDUP_WINDOW {
            window_start
        } else {
            0
        };
        entry.next = entry.next.max(oldest_unacked).max(floor);
        while entry.seqs.contains(&entry.next) {
            entry.next += 1;
        }
    }

    /// The stored-through watermark of `stream`: every seq below it is settled (`None` for a
    /// stream not remembered).
    pub fn next_seq(&self, stream: u64) -> Option<u64> {
        self.streams.get(&stream).map(|s| s.next)
    }

    /// Streams remembered.
    pub fn streams(&self) -> usize {
        self.streams.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn memory_is_bounded_in_streams_and_keeps_the_recent_ones() {
        let mut seen = Seen::default();
        seen.insert(0, 7, 0);
        for stream in 1..=(MAX_STREAMS as u64 * 3) {
            seen.insert(stream, 0, 0);
            // Stream 0 stays in use: it is never the least recently used.
            seen.insert(0, stream + 7, 0);
        }
        assert_eq!(seen.streams(), MAX_STREAMS);
        assert!(seen.contains(0, 7), "a stream in use is kept");
        assert!(
            seen.contains(MAX_STREAMS as u64 * 3, 0),
            "the newest is kept"
        );
        assert!(
            !seen.contains(1, 0),
            "the oldest unused stream was forgotten"
        );
    }

    #[test]
    fn the_watermark_is_contiguous_and_passes_over_what_the_agent_dropped() {
        let mut seen = Seen::default();
        seen.insert(1, 0, 0);
        seen.insert(1, 2, 0);
        assert_eq!(seen.next_seq(1), Some(1), "seq 1 is missing");
        seen.insert(1, 1, 0);
        assert_eq!(seen.next_seq(1), Some(3), "filled: through 2");
        // The agent dropped 3..=5 (buffer full) and says so in chunk 6.
        seen.insert(1, 7, 6);
        assert_eq!(seen.next_seq(1), Some(6));
        seen.insert(1, 6, 6);
        assert_eq!(seen.next_seq(1), Some(8));
        assert_eq!(seen.next_seq(2), None);
    }

    #[test]
    fn a_full_stream_treats_anything_older_than_its_window_as_seen() {
        let mut seen = Seen::default();
        for seq in 0..(DEDUP_WINDOW as u64 + 10) {
            seen.insert(5, seq, 0);
        }
        assert!(
            seen.contains(5, 3),
            "older than the window: a very late resend"
        );
        assert!(seen.contains(5, DEDUP_WINDOW as u64 + 9));
        assert!(!seen.contains(5, DEDUP_WINDOW as u64 + 10));
    }
}
