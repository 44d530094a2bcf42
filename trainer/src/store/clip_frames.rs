//! The frames an alarm clip shows, out of the store's memory: one stream's consecutive chunks
//! around the alarm, cut to the clip's span.

use super::*;
use crate::clips::ClipFrames;

impl RobotStore {
    /// Robot clock of the newest frame held, ns (none yet: `None`).
    pub fn newest_frame_ns(&self) -> Option<u64> {
        let period_ns = 1e9 / self.rate.hz() as f64;
        self.chunks
            .iter()
            .map(|c| c.timestamp_ns + (c.frames.len().saturating_sub(1) as f64 * period_ns) as u64)
            .max()
    }

    /// The frames from `from_ns` to `to_ns` of the stream holding the frame at `at_ns`, as far
    /// as they are consecutive around it (a gap or another stream ends them); `None` when no
    /// chunk in memory holds `at_ns`.
    pub fn clip_frames(&self, at_ns: u64, from_ns: u64, to_ns: u64) -> Option<ClipFrames> {
        let period_ns = 1e9 / self.rate.hz() as f64;
        let end_of = |c: &StoredChunk| c.timestamp_ns + (c.frames.len() as f64 * period_ns) as u64;
        let holder = self
            .chunks
            .iter()
            .find(|c| c.timestamp_ns <= at_ns && at_ns < end_of(c))?;
        let mut run: Vec<&StoredChunk> = self
            .chunks
            .iter()
            .filter(|c| c.stream == holder.stream && end_of(c) > from_ns && c.timestamp_ns <= to_ns)
            .collect();
        run.sort_by_key(|c| c.first_frame);
        run.dedup_by_key(|c| c.first_frame);
        let at = run
            .iter()
            .position(|c| c.first_frame == holder.first_frame)?;
        let follows = |a: &StoredChunk, b: &StoredChunk| {
            a.first_frame + a.frames.len() as u64 == b.first_frame
        };
        let mut first = at;
        while first > 0 && follows(run[first - 1], run[first]) {
            first -= 1;
        }
        let mut last = at;
        while last + 1 < run.len() && follows(run[last], run[last + 1]) {
            last += 1;
        }
        let mut values = Vec::new();
        let mut first_ns = None;
        for c in &run[first..=last] {
            for (i, frame) in c.frames.iter().enumerate() {
                let t = c.timestamp_ns + (i as f64 * period_ns) as u64;
                if (from_ns..=to_ns).contains(&t) {
                    first_ns.get_or_insert(t);
                    values.extend_from_slice(frame);
                }
            }
        }
        Some(ClipFrames {
            values,
            first_ns: first_ns?,
            period_ns,
        })
    }
}
