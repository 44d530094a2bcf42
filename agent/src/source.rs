//! Frame sources: parquet replay (voraus-AD format), MCAP replay and, with the `sim` feature,
//! the embedded simulator ([`crate::sim_source`]).
//!
//! A source hands out raw frames as they are, bad ones included: checking them is the
//! validator's job ([`crate::frames`]), so that every source is held to the same rules.

use std::path::Path;

use sentinel_protocol::{Rate, RobotId, N_CHANNELS};

use crate::config::SourceConfig;
pub use crate::sim_source::SimControl;
#[cfg(feature = "sim")]
pub use crate::sim_source::{SimCommands, SimSource};

/// Why a source could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The parquet file could not be read.
    #[error("parquet source: {0}")]
    Parquet(#[from] sentinel_dataset::VorausError),
    /// The MCAP file could not be read.
    #[error("mcap source: {0}")]
    Mcap(#[from] sentinel_dataset::recording::RecordingError),
    /// The file holds no frames for this robot.
    #[error("{path}: no frames{detail}")]
    Empty {
        /// The file.
        path: String,
        /// Which robot was looked for, if that mattered.
        detail: String,
    },
    /// The config asks for the simulator, but this agent was built without it.
    #[error("source kind `sim` needs an agent built with the `sim` feature (the default)")]
    NoSimulator,
}

/// A stream of raw frames.
pub trait FrameSource: Send {
    /// Writes the next frame's values into `out` (cleared first) and returns its robot-clock
    /// timestamp in ns, or `None` when the source has ended.
    fn next_frame(&mut self, out: &mut Vec<f32>) -> Option<u64>;
}

/// A finite list of frames replayed in order (parquet and MCAP sources load their file once).
pub struct ReplaySource {
    frames: Vec<[f32; N_CHANNELS]>,
    timestamps: Vec<u64>,
    next: usize,
}

impl ReplaySource {
    /// Replays `frames` with the given timestamps.
    pub fn new(frames: Vec<[f32; N_CHANNELS]>, timestamps: Vec<u64>) -> ReplaySource {
        ReplaySource {
            frames,
            timestamps,
            next: 0,
        }
    }

    /// Every sample of a voraus-AD-format file back to back at `rate`, the clock starting
    /// at `start_ns` (the file's per-sample times restart at 0, a live stream's do not).
    pub fn parquet(path: &Path, rate: Rate, start_ns: u64) -> Result<ReplaySource, SourceError> {
        let samples = sentinel_dataset::voraus::read(path, rate)?;
        let frames: Vec<[f32; N_CHANNELS]> = samples
            .into_iter()
            .flat_map(|s| s.torques.into_iter())
            .collect();
        if frames.is_empty() {
            return Err(SourceError::Empty {
                path: path.display().to_string(),
                detail: String::new(),
            });
        }
        let period = 1e9 / rate.hz() as f64;
        let timestamps = (0..frames.len())
            .map(|i| start_ns + (i as f64 * period).round() as u64)
            .collect();
        Ok(ReplaySource::new(frames, timestamps))
    }

    /// The frames `robot` recorded in an MCAP file, with their recorded timestamps.
    pub fn mcap(path: &Path, robot: &RobotId) -> Result<ReplaySource, SourceError> {
        let (timestamps, frames): (Vec<u64>, Vec<[f32; N_CHANNELS]>) =
            sentinel_dataset::recording::read(path)?
                .into_iter()
                .filter(|(r, _)| r == robot)
                .map(|(_, f)| (f.timestamp_ns, f.torques))
                .unzip();
        if frames.is_empty() {
            return Err(SourceError::Empty {
                path: path.display().to_string(),
                detail: format!(" of robot {robot}"),
            });
        }
        Ok(ReplaySource::new(frames, timestamps))
    }
}

impl FrameSource for ReplaySource {
    fn next_frame(&mut self, out: &mut Vec<f32>) -> Option<u64> {
        let frame = self.frames.get(self.next)?;
        out.clear();
        out.extend_from_slice(frame);
        let t = self.timestamps[self.next];
        self.next += 1;
        Some(t)
    }
}

/// Opens the configured source. `control` steers the simulator (ignored by replays).
pub fn open(
    config: &SourceConfig,
    robot: &RobotId,
    rate: Rate,
    start_ns: u64,
    control: SimControl,
) -> Result<Box<dyn FrameSource>, SourceError> {
    Ok(match config {
        #[cfg(feature = "sim")]
        SourceConfig::Sim {
            seed,
            wear_hours,
            anomaly_every_cycles,
        } => Box::new(SimSource::new(
            robot,
            *seed,
            *wear_hours,
            *anomaly_every_cycles,
            rate,
            start_ns,
            control,
        )),
        #[cfg(not(feature = "sim"))]
        SourceConfig::Sim { .. } => {
            let _ = control;
            return Err(SourceError::NoSimulator);
        }
        SourceConfig::Parquet { path } => Box::new(ReplaySource::parquet(path, rate, start_ns)?),
        SourceConfig::Mcap { path } => Box::new(ReplaySource::mcap(path, robot)?),
    })
}
