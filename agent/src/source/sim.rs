//! The embedded simulator as a frame source (cargo feature `sim`, on by default), and the
//! handle through which an in-process owner (the demo) steers a simulated robot.
//!
//! The handle ([`SimControl`]) exists without the feature, so the agent's API does not change
//! with it; only [`SimSource`] needs the simulator.

use std::sync::{Arc, Mutex};

use sentinel_dataset::Category;
#[cfg(feature = "sim")]
pub use simulated::SimSource;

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

#[cfg(feature = "sim")]
mod simulated {
    use rand::rngs::StdRng;
    use rand::SeedableRng;
    use sentinel_dataset::{Action, Category, FrameSelector};
    use sentinel_protocol::{ChannelError, InputChannels, Rate, RobotId};
    use sentinel_sim::trajectory::CyclePlan;
    use sentinel_sim::{Anomaly, FrameStream, Pacing, RobotProfile, RobotSim, SimOptions};

    use super::SimControl;
    use crate::source::{FrameSource, Next};

    /// The embedded simulator: endless cycles of one arm.
    pub struct SimSource {
        stream: FrameStream,
        control: SimControl,
        selector: FrameSelector,
        divider: u64,
        /// Category of the cycle the last frame came from (for the demo's truth column).
        last_category: Category,
        last_action: Action,
    }

    impl SimSource {
        /// A simulated robot `robot` (profile drawn from `seed`) at `rate` delivering frames of
        /// `inputs`, its clock starting at `start_ns`.
        #[allow(clippy::too_many_arguments)]
        pub fn new(
            robot: &RobotId,
            seed: u64,
            wear_hours: f64,
            anomaly_every_cycles: Option<u64>,
            rate: Rate,
            inputs: &InputChannels,
            start_ns: u64,
            control: SimControl,
        ) -> Result<SimSource, ChannelError> {
            let selector = FrameSelector::new(inputs)?;
            let divider = rate.divider();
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
                let carry = CyclePlan::window_of(plan, Action::Carry)?;
                Anomaly::draw(category, severity, carry, &mut anomaly_rng)
            });
            let source_hz = f64::from(Rate::SOURCE.hz());
            let stream =
                FrameStream::new(sim, source_hz, start_ns, Pacing::AsFastAsPossible, schedule);
            Ok(SimSource {
                stream,
                control,
                selector,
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
        fn next_frame(&mut self, out: &mut Vec<f32>) -> Next {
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
                let Some(frame) = self.stream.next() else {
                    return Next::Ended;
                };
                if !frame.index.is_multiple_of(self.divider) {
                    continue;
                }
                self.last_category = frame.category;
                self.last_action = frame.action;
                // The simulator's frames always carry kinematics: nothing can be missing.
                if self.selector.fill(&frame, gain, out).is_err() {
                    return Next::Ended;
                }
                return Next::frame(frame.timestamp_ns);
            }
        }
    }
}
