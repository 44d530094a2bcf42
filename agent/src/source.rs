//! Frame sources: the embedded simulator, parquet replay (voraus-AD format) and MCAP replay.
//!
//! A source hands out raw frames as they are, bad ones included: checking them is the
//! validator's job ([`crate::frames`]), so that every source is held to the same rules.

use std::path::Path;
use std::sync::{Arc, Mutex};

use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_protocol::{RobotId, N_CHANNELS};
use sentinel_sim::trajectory::Action;
use sentinel_sim::{Anomaly, Category, FrameStream, Pacing, RobotProfile, RobotSim, SimOptions};

use crate::config::SourceConfig;

/// Why a source could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The parquet file could not be read.
    #[error("parquet source: {0}")]
    Parquet(#[from] sentinel_sim::voraus::VorausError),
    /// The MCAP file could not be read.
    #[error("mcap source: {0}")]
    Mcap(#[from] sentinel_sim::recording::RecordingError),
    /// The file holds no frames for this robot.
    #[error("{path}: no frames{detail}")]
    Empty {
        /// The file.
        path: String,
        /// Which robot was looked for, if that mattered.
        detail: String,
    },
    /// The simulator runs at 100 Hz and can only be thinned to 50, 25 or 10 Hz.
    #[error("the simulator cannot produce {0} Hz (100, 50, 25 or 10)")]
    SimRate(u32),
}

/// A stream of raw frames.
pub trait FrameSource: Send {
    /// Writes the next frame's values into `out` (cleared first) and returns its robot-clock
    /// timestamp in ns, or `None` when the source has ended.
    fn next_frame(&mut self, out: &mut Vec<f32>) -> Option<u64>;
}

/// Commands for a running simulated robot (the demo injects faults and drift through them).
#[derive(Debug, Default)]
pub struct SimCommands {
    /// Category of the anomaly to run on the next cycle (taken once).
    pub next_anomaly: Option<Category>,
    /// Severity of that anomaly, 0 < s <= 1.
    pub severity: f64,
    /// Hours of wear to add to the arm before the next cycle (taken once): more friction.
    pub add_wear_hours: f64,
    /// Torque sensor gain error, as a fraction (0.05 = every reading 5 % high): sensor drift.
    pub sensor_gain_error: f64,
}

/// A shared handle to a simulated robot's [`SimCommands`].
#[derive(Debug, Clone, Default)]
pub struct SimControl(Arc<Mutex<SimCommands>>);

impl SimControl {
    /// Runs an anomaly of `category` at `severity` on the robot's next cycle.
    pub fn inject(&self, category: Category, severity: f64) {
        let mut c = self.lock();
        c.next_anomaly = Some(category);
        c.severity = severity;
    }

    /// Ages the arm by `hours` before its next cycle.
    pub fn add_wear(&self, hours: f64) {
        self.lock().add_wear_hours += hours;
    }

    /// Lets the torque sensors' gain drift by `fraction` more (0.03 = 3 % more).
    pub fn drift_sensor_gain(&self, fraction: f64) {
        self.lock().sensor_gain_error += fraction;
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, SimCommands> {
        // A panic while holding this lock cannot leave the commands inconsistent.
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// The embedded simulator: endless cycles of one arm.
pub struct SimSource {
    stream: FrameStream,
    control: SimControl,
    divider: u64,
    /// Category of the cycle the last frame came from (for the demo's truth column).
    last_category: Category,
    last_action: Action,
}

impl SimSource {
    /// A simulated robot `robot` (profile drawn from `seed`) at `rate_hz`, its clock starting
    /// at `start_ns`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        robot: &RobotId,
        seed: u64,
        wear_hours: f64,
        anomaly_every_cycles: Option<u64>,
        rate_hz: u32,
        start_ns: u64,
        control: SimControl,
    ) -> Result<SimSource, SourceError> {
        let divider = match rate_hz {
            100 => 1,
            50 => 2,
            25 => 4,
            10 => 10,
            other => return Err(SourceError::SimRate(other)),
        };
        let mut rng = StdRng::seed_from_u64(seed);
        let profile = RobotProfile::sample(robot.clone(), &mut rng);
        let mut sim = RobotSim::new(profile, seed, SimOptions::default());
        sim.set_operating_hours(wear_hours);
        let commands = control.clone();
        let mut anomaly_rng = StdRng::seed_from_u64(seed ^ 0x5eed);
        let schedule = Box::new(move |cycle: u64, _sim: &RobotSim, plan: &_| {
            let mut c = commands.lock();
            let scheduled = anomaly_every_cycles
                .filter(|every| *every > 0 && cycle > 0 && cycle.is_multiple_of(*every))
                .map(|every| (Category::ANOMALIES[((cycle / every) as usize) % 4 + 1], 1.0));
            let (category, severity) = match c.next_anomaly.take() {
                Some(category) => (category, c.severity),
                None => scheduled?,
            };
            let carry = sentinel_sim::trajectory::CyclePlan::window_of(plan, Action::Carry)?;
            Anomaly::draw(category, severity, carry, &mut anomaly_rng)
        });
        let stream = FrameStream::new(sim, 100.0, start_ns, Pacing::AsFastAsPossible, schedule);
        Ok(SimSource {
            stream,
            control,
            divider,
            last_category: Category::Normal,
            last_action: Action::MoveToPick,
        })
    }

    /// Category of the cycle the last frame belongs to (ground truth, for displays).
    pub fn last_category(&self) -> Category {
        self.last_category
    }

    /// Task phase of the last frame.
    pub fn last_action(&self) -> Action {
        self.last_action
    }
}

impl FrameSource for SimSource {
    fn next_frame(&mut self, out: &mut Vec<f32>) -> Option<u64> {
        let (wear, gain) = {
            let mut c = self.control.lock();
            (
                std::mem::take(&mut c.add_wear_hours),
                1.0 + c.sensor_gain_error as f32,
            )
        };
        if wear > 0.0 {
            let sim = self.stream.sim_mut();
            let hours = sim.operating_hours() + wear;
            sim.set_operating_hours(hours);
        }
        loop {
            let frame = self.stream.next()?;
            if !frame.index.is_multiple_of(self.divider) {
                continue;
            }
            self.last_category = frame.category;
            self.last_action = frame.action;
            out.clear();
            out.extend(frame.torques.iter().map(|t| t * gain));
            return Some(frame.timestamp_ns);
        }
    }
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

    /// Every sample of a voraus-AD-format file back to back at `rate_hz`, the clock starting
    /// at `start_ns` (the file's per-sample times restart at 0, a live stream's do not).
    pub fn parquet(path: &Path, rate_hz: u32, start_ns: u64) -> Result<ReplaySource, SourceError> {
        let samples = sentinel_sim::voraus::read(path, rate_hz)?;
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
        let period = 1e9 / rate_hz as f64;
        let timestamps = (0..frames.len())
            .map(|i| start_ns + (i as f64 * period).round() as u64)
            .collect();
        Ok(ReplaySource::new(frames, timestamps))
    }

    /// The frames `robot` recorded in an MCAP file, with their recorded timestamps.
    pub fn mcap(path: &Path, robot: &RobotId) -> Result<ReplaySource, SourceError> {
        let (timestamps, frames): (Vec<u64>, Vec<[f32; N_CHANNELS]>) =
            sentinel_sim::recording::read(path)?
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
    rate_hz: u32,
    start_ns: u64,
    control: SimControl,
) -> Result<Box<dyn FrameSource>, SourceError> {
    Ok(match config {
        SourceConfig::Sim {
            seed,
            wear_hours,
            anomaly_every_cycles,
        } => Box::new(SimSource::new(
            robot,
            *seed,
            *wear_hours,
            *anomaly_every_cycles,
            rate_hz,
            start_ns,
            control,
        )?),
        SourceConfig::Parquet { path } => Box::new(ReplaySource::parquet(path, rate_hz, start_ns)?),
        SourceConfig::Mcap { path } => Box::new(ReplaySource::mcap(path, robot)?),
    })
}
