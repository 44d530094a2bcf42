//! Frame validation, sliding windows and stride-sized chunks.
//!
//! Every frame is checked once (value count, finite values, time moving forward). A frame holds
//! the values of the agent's input channels (`inputs` in its config): the torques, then the
//! context channels (joint positions and velocities by default). A bad frame
//! is counted and dropped; the window cutter restarts after it, so no scored window contains
//! one, and the chunker closes its chunk, so the gap in frame indices tells the trainer where
//! windows must not span.

use sentinel_protocol::{ChannelLayout, RobotId, TorqueChunk};

/// Why a frame was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// The frame does not have the configured number of values.
    #[error("frame has {found} values, expected {expected}")]
    Channels {
        /// Values in the frame.
        found: usize,
        /// The agent's inputs' width.
        expected: usize,
    },
    /// A value is NaN or infinite.
    #[error("frame has a non-finite value in channel {0}")]
    NonFinite(usize),
    /// The timestamp is not after the previous frame's.
    #[error("frame time went backwards ({now} ns after {previous} ns)")]
    TimeBackwards {
        /// The previous frame's timestamp.
        previous: u64,
        /// This frame's.
        now: u64,
    },
}

impl FrameError {
    /// A fixed word for metric labels.
    pub fn label(&self) -> &'static str {
        match self {
            FrameError::Channels { .. } => "channels",
            FrameError::NonFinite(_) => "non_finite",
            FrameError::TimeBackwards { .. } => "time_backwards",
        }
    }
}

/// Checks frames against the rules above; remembers the last good timestamp.
#[derive(Debug)]
pub struct FrameValidator {
    width: usize,
    last_timestamp: Option<u64>,
}

impl FrameValidator {
    /// A validator for frames of `width` values.
    pub fn new(width: usize) -> FrameValidator {
        FrameValidator {
            width,
            last_timestamp: None,
        }
    }

    /// Checks one frame.
    pub fn check(&mut self, values: &[f32], timestamp_ns: u64) -> Result<(), FrameError> {
        if values.len() != self.width {
            return Err(FrameError::Channels {
                found: values.len(),
                expected: self.width,
            });
        }
        if let Some(c) = values.iter().position(|v| !v.is_finite()) {
            return Err(FrameError::NonFinite(c));
        }
        if let Some(previous) = self.last_timestamp {
            if timestamp_ns <= previous {
                return Err(FrameError::TimeBackwards {
                    previous,
                    now: timestamp_ns,
                });
            }
        }
        self.last_timestamp = Some(timestamp_ns);
        Ok(())
    }
}

/// Cuts overlapping windows of `length` frames every `stride` frames out of the valid frames,
/// without allocating after construction.
#[derive(Debug)]
pub struct WindowCutter {
    length: usize,
    stride: usize,
    width: usize,
    ring: Vec<f32>,
    times: Vec<u64>,
    /// Valid frames since the last restart.
    filled: usize,
    window: Vec<f32>,
}

impl WindowCutter {
    /// A cutter for windows of `length` frames of `width` values every `stride` frames.
    pub fn new(length: usize, stride: usize, width: usize) -> WindowCutter {
        WindowCutter {
            length,
            stride: stride.max(1),
            width,
            ring: vec![0.0; length * width],
            times: vec![0; length],
            filled: 0,
            window: vec![0.0; length * width],
        }
    }

    /// Forgets the frames so far (after an invalid frame): the next window starts after it.
    pub fn restart(&mut self) {
        self.filled = 0;
    }

    /// Adds a valid frame; returns the completed window (frame-major, `length x width`) and its
    /// first and last timestamps when one ends at this frame.
    pub fn push(&mut self, frame: &[f32], timestamp_ns: u64) -> Option<(&[f32], u64, u64)> {
        let slot = self.filled % self.length;
        let w = self.width;
        self.ring[slot * w..(slot + 1) * w].copy_from_slice(frame);
        self.times[slot] = timestamp_ns;
        self.filled += 1;
        if self.filled < self.length || !(self.filled - self.length).is_multiple_of(self.stride) {
            return None;
        }
        // The oldest frame sits right after the newest one in the ring.
        let oldest = self.filled % self.length;
        let split = oldest * w;
        let tail = self.ring.len() - split;
        self.window[..tail].copy_from_slice(&self.ring[split..]);
        self.window[tail..].copy_from_slice(&self.ring[..split]);
        Some((&self.window, self.times[oldest], timestamp_ns))
    }
}

/// Groups valid frames into [`TorqueChunk`]s of `chunk_frames` frames, each frame once.
#[derive(Debug)]
pub struct Chunker {
    robot: RobotId,
    stream: u64,
    rate_hz: f32,
    layout: ChannelLayout,
    chunk_frames: usize,
    next_seq: u64,
    first_frame: u64,
    first_timestamp: u64,
    values: Vec<f32>,
    count: usize,
}

impl Chunker {
    /// A chunker for `robot`'s stream `stream` (random per process start) of frames laid out
    /// as `layout`.
    pub fn new(
        robot: RobotId,
        stream: u64,
        rate_hz: f32,
        layout: ChannelLayout,
        chunk_frames: usize,
    ) -> Chunker {
        let values = Vec::with_capacity(chunk_frames * layout.len());
        Chunker {
            robot,
            stream,
            rate_hz,
            layout,
            chunk_frames: chunk_frames.max(1),
            next_seq: 0,
            first_frame: 0,
            first_timestamp: 0,
            values,
            count: 0,
        }
    }

    /// Adds valid frame number `index` of the robot's stream; returns a full chunk, or the
    /// previous partial one when `index` does not follow it (a gap after rejected frames; the
    /// new frame then starts the next chunk, returned later).
    pub fn push(&mut self, index: u64, timestamp_ns: u64, frame: &[f32]) -> Option<TorqueChunk> {
        let mut out = None;
        if self.count > 0 && index != self.first_frame + self.count as u64 {
            out = self.flush();
        }
        if self.count == 0 {
            self.first_frame = index;
            self.first_timestamp = timestamp_ns;
        }
        self.values.extend_from_slice(frame);
        self.count += 1;
        if self.count == self.chunk_frames {
            debug_assert!(
                out.is_none(),
                "a gap flush leaves one frame, never a full chunk"
            );
            out = self.flush();
        }
        out
    }

    /// Frames from now on are laid out as `layout` (a ROS 2 source has learnt its joints'
    /// names): returns the partial chunk of the old layout, if any.
    pub fn relayout(&mut self, layout: ChannelLayout) -> Option<TorqueChunk> {
        if layout == self.layout {
            return None;
        }
        let out = self.flush();
        self.layout = layout;
        out
    }

    /// The frames not yet in a chunk, as a last partial chunk.
    pub fn flush(&mut self) -> Option<TorqueChunk> {
        if self.count == 0 {
            return None;
        }
        let chunk = TorqueChunk {
            robot: self.robot.clone(),
            stream: self.stream,
            seq: self.next_seq,
            // Until the uplink knows better (it holds older chunks), nothing older is held.
            oldest_unacked_seq: self.next_seq,
            first_frame: self.first_frame,
            timestamp_ns: self.first_timestamp,
            sample_rate_hz: self.rate_hz,
            channels: self.layout.clone(),
            frame_count: self.count as u32,
            frames: std::mem::take(&mut self.values),
        };
        self.values.reserve(self.chunk_frames * self.layout.len());
        self.next_seq += 1;
        self.count = 0;
        Some(chunk)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sentinel_protocol::N_CHANNELS;

    fn frame(v: f32) -> [f32; N_CHANNELS] {
        [v; N_CHANNELS]
    }

    #[test]
    fn the_validator_names_each_fault() {
        let mut v = FrameValidator::new(N_CHANNELS);
        assert_eq!(
            v.check(&[0.0; 11], 1),
            Err(FrameError::Channels {
                found: 11,
                expected: 12
            })
        );
        let mut nan = frame(1.0);
        nan[3] = f32::NAN;
        assert_eq!(v.check(&nan, 1), Err(FrameError::NonFinite(3)));
        assert_eq!(v.check(&frame(1.0), 10), Ok(()));
        assert!(matches!(
            v.check(&frame(1.0), 10),
            Err(FrameError::TimeBackwards {
                previous: 10,
                now: 10
            })
        ));
        assert_eq!(v.check(&frame(1.0), 11), Ok(()));
    }

    #[test]
    fn windows_come_every_stride_in_frame_order_and_restart_after_a_gap() {
        let mut cutter = WindowCutter::new(4, 2, N_CHANNELS);
        let mut got = Vec::new();
        for i in 0..8u64 {
            if let Some((w, start, end)) = cutter.push(&frame(i as f32), i) {
                let firsts: Vec<f32> = w.chunks(N_CHANNELS).map(|f| f[0]).collect();
                got.push((firsts, start, end));
            }
        }
        assert_eq!(
            got,
            vec![
                (vec![0.0, 1.0, 2.0, 3.0], 0, 3),
                (vec![2.0, 3.0, 4.0, 5.0], 2, 5),
                (vec![4.0, 5.0, 6.0, 7.0], 4, 7),
            ]
        );
        cutter.restart();
        for i in 10..13u64 {
            assert!(
                cutter.push(&frame(i as f32), i).is_none(),
                "not 4 frames yet"
            );
        }
        let (w, start, _) = cutter.push(&frame(13.0), 13).unwrap();
        assert_eq!((w[0], start), (10.0, 10));
    }

    #[test]
    fn chunks_hold_each_frame_once_and_close_at_gaps() {
        let robot = RobotId::new("arm-01").unwrap();
        let mut chunker = Chunker::new(robot, 7, 100.0, ChannelLayout::STANDARD, 3);
        let mut chunks = Vec::new();
        for i in [0u64, 1, 2, 3, 4, 6, 7, 8] {
            chunks.extend(chunker.push(i, i * 10, &frame(i as f32)));
        }
        chunks.extend(chunker.flush());
        let summary: Vec<(u64, u64, u32)> = chunks
            .iter()
            .map(|c| (c.seq, c.first_frame, c.frame_count))
            .collect();
        assert_eq!(summary, vec![(0, 0, 3), (1, 3, 2), (2, 6, 3)]);
        assert_eq!(chunks[1].frames[N_CHANNELS], 4.0);
        assert_eq!(chunks[2].timestamp_ns, 60);
    }
}
