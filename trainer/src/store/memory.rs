//! What a store keeps in memory: the newest frames on one grid, the alarm windows, and the
//! cycles cut from them for training and drift checks.

use std::collections::HashMap;

use super::*;

impl RobotStore {
    pub(super) fn index_chunk(&mut self, chunk: &TorqueChunk, columns: &[usize]) -> bool {
        if self.is_seen(chunk.stream, chunk.seq) {
            return false;
        }
        self.seen
            .insert(chunk.stream, chunk.seq, chunk.oldest_unacked_seq);
        if let Some(joints) = chunk.channels.joints() {
            if self.joints.as_deref() != Some(joints) {
                self.joints = Some(joints.to_vec());
            }
        }
        let mut frames = Frames::new(self.inputs.n_reconstructed(), self.inputs.n_context());
        let mut row = vec![0f32; columns.len()];
        for f in chunk.iter_frames() {
            for (v, c) in row.iter_mut().zip(columns) {
                *v = f[*c];
            }
            frames.push(&row);
        }
        self.chunks_total += 1;
        self.frames_total += frames.len();
        self.frames_in_memory += frames.len();
        self.chunks.push_back(StoredChunk {
            file: self.current_file,
            stream: chunk.stream,
            first_frame: chunk.first_frame,
            timestamp_ns: chunk.timestamp_ns,
            frames,
        });
        while self.frames_in_memory > self.memory_frames {
            let Some(old) = self.chunks.pop_front() else {
                break;
            };
            self.frames_in_memory -= old.frames.len();
        }
        // Alarms that ended before the oldest frame in memory no longer cut anything.
        if let Some(oldest) = self.chunks.front().map(|c| c.timestamp_ns) {
            self.alarms.retain(|(_, end)| *end >= oldest);
        }
        true
    }

    pub(super) fn index_alarm(&mut self, event: &AlarmEvent) {
        match event.state {
            AlarmState::Raised => self.alarms.push((event.window_start_ns, u64::MAX)),
            AlarmState::Cleared => {
                if let Some(open) = self.alarms.iter_mut().rev().find(|a| a.1 == u64::MAX) {
                    open.1 = event.window_end_ns;
                }
            }
        }
    }

    pub(super) fn alarmed(&self, t: u64) -> bool {
        self.alarms.iter().any(|(a, b)| t >= *a && t <= *b)
    }

    /// The trainable data as cycles of `cycle_frames` frames, oldest first: runs of consecutive
    /// frames (same stream, no index gap), cut where an alarm covered a frame, then split into
    /// cycles; a run's tail shorter than `min_frames` is left out.
    pub fn cycles(&self, cycle_frames: usize, min_frames: usize) -> Vec<Frames> {
        self.cut(cycle_frames, min_frames, true)
    }

    /// Like [`RobotStore::cycles`] but keeping alarmed frames: what the robot really did lately,
    /// for drift checks (a persistent shift alarms too; it must still count as drift).
    pub fn recent_cycles(&self, cycle_frames: usize, min_frames: usize) -> Vec<Frames> {
        self.cut(cycle_frames, min_frames, false)
    }

    pub(super) fn cut(
        &self,
        cycle_frames: usize,
        min_frames: usize,
        skip_alarmed: bool,
    ) -> Vec<Frames> {
        // Each stream (one agent run) in the order its first chunk arrived, and within it by
        // frame index: a resent chunk arriving late falls into place, and a robot whose clock
        // was set back between two runs does not interleave their frames into fragments.
        let mut first_seen: HashMap<u64, usize> = HashMap::new();
        for c in &self.chunks {
            let next = first_seen.len();
            first_seen.entry(c.stream).or_insert(next);
        }
        let mut order: Vec<&StoredChunk> = self.chunks.iter().collect();
        order.sort_by_key(|c| (first_seen[&c.stream], c.first_frame));
        let period_ns = 1e9 / self.rate.hz() as f64;
        let mut out = Vec::new();
        let empty = || Frames::new(self.inputs.n_reconstructed(), self.inputs.n_context());
        let mut run = empty();
        let mut expect: Option<(u64, u64)> = None;
        let close = |run: &mut Frames, out: &mut Vec<Frames>| {
            if run.len() >= min_frames {
                out.push(std::mem::replace(run, empty()));
            } else {
                *run = empty();
            }
        };
        for c in order {
            if expect != Some((c.stream, c.first_frame)) {
                close(&mut run, &mut out);
            }
            for (i, frame) in c.frames.iter().enumerate() {
                // Wire counters are bounded (MAX_COUNTER), but a store must not trust its disk.
                let t = c.timestamp_ns.saturating_add((i as f64 * period_ns) as u64);
                if skip_alarmed && self.alarmed(t) {
                    close(&mut run, &mut out);
                    continue;
                }
                run.push(frame);
                if run.len() == cycle_frames {
                    close(&mut run, &mut out);
                }
            }
            expect = c
                .first_frame
                .checked_add(c.frames.len() as u64)
                .map(|next| (c.stream, next));
        }
        close(&mut run, &mut out);
        out
    }
}
