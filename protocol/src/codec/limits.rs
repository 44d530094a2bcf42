//! The bounds every decoder enforces: payload sizes before parsing, and the ranges of counters
//! and values after.

/// Size limits applied before a payload is parsed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DecodeLimits {
    /// Largest accepted payload, header included, in bytes.
    pub max_payload_bytes: usize,
}

impl DecodeLimits {
    /// Default for streaming messages: 1 MiB, about 430 s of 100 Hz frames in one chunk, far
    /// above any sane chunk and far below what would hurt a small agent.
    pub const MESSAGE: DecodeLimits = DecodeLimits {
        max_payload_bytes: 1 << 20,
    };
    /// Default for model bundles: 64 MiB. A window of 150 steps needs ~0.8 MB of weights; the
    /// MAF grows with T², so this leaves room for T ≈ 1300.
    pub const BUNDLE: DecodeLimits = DecodeLimits {
        max_payload_bytes: 64 << 20,
    };
}

/// The largest sequence number, frame index or robot-clock timestamp (ns) a message may carry:
/// 2^62. No real stream comes near it (2^62 ns after 1970 is the year 2116; 2^62 frames at
/// 1 kHz take 146 million years), and it leaves receivers room to add a chunk's length or a
/// window's duration without overflowing a `u64`.
pub const MAX_COUNTER: u64 = 1 << 62;

/// The largest magnitude of a frame value: 10^6. Joint torques of industrial arms stay under
/// 10^4 N m, positions under 10^2 rad, velocities under 10^3 rad/s; a value beyond 10^6 is a
/// broken sensor or a crafted message, and refusing it keeps the squares and sums that
/// normalization and scoring compute (over at most 6000 frames) far below `f32::MAX`.
pub const MAX_ABS_VALUE: f32 = 1.0e6;
