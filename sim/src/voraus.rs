//! The simulator's frames as voraus-AD signals, and simulated datasets written as voraus-AD
//! parquet files (the format itself is `sentinel_dataset::voraus`).
//!
//! Signals the simulator does not model are derived physically or held constant, documented in
//! [`axis_value`]: motor side = joint side × gear ratio, currents from torque via the motor
//! constant, electrical power = mechanical power + copper losses, a 48 V bus, brakes released.

use std::path::Path;

use sentinel_dataset::voraus::{self, SampleToWrite, SignalSource, VorausError};

use crate::arm::DOF;
use crate::dataset::LabeledSample;
use crate::robot::Frame;

/// Gear ratio used for the motor-side columns.
const RATIO: f64 = 101.0;
/// Motor torque constant, N m/A (motor side).
const KT: f64 = 0.11;
/// Winding resistance, Ω.
const WINDING_OHM: f64 = 0.35;
/// DC bus voltage, V.
const BUS_V: f64 = 48.0;
/// Brake supply voltage while released, V.
const BRAKE_V: f64 = 24.0;
/// Current drawn by the tool flange's I/O, A.
const IO_CURRENT: f64 = 0.12;
/// The controller's own current draw at rest, A.
const IDLE_CURRENT: f64 = 0.9;

/// The value of per-axis signal `signal` for joint `j` of `f` (see the module docs).
pub fn axis_value(f: &Frame, signal: &str, j: usize) -> f64 {
    let iq = f.motor_torque[j] / (RATIO * KT);
    let mech = f.motor_torque[j] * f.qd[j];
    match signal {
        "target_position" | "joint_position" => f.q[j],
        "target_velocity" | "joint_velocity" => f.qd[j],
        "target_acceleration" => f.qdd[j],
        "target_torque" | "computed_torque" => f.target_torque[j],
        // The controller's diagonal inertia estimate is not modelled: reflected rotor inertia.
        "computed_inertia" => 6.0e-5 * RATIO * RATIO,
        "motor_position" => f.q[j] * RATIO,
        "motor_velocity" => f.qd[j] * RATIO,
        "motor_torque" => f.motor_torque[j],
        "torque_sensor_a" => f.sensor_a[j],
        "torque_sensor_b" => f.sensor_b[j],
        "motor_iq" => iq,
        "motor_id" => 0.0,
        "power_motor_el" => mech + 1.5 * WINDING_OHM * iq * iq,
        "power_motor_mech" => mech,
        "power_load_mech" => f.sensor_a[j] * f.qd[j],
        "motor_voltage" => (WINDING_OHM * iq + KT * f.qd[j] * RATIO).clamp(-BUS_V, BUS_V),
        "supply_voltage" => BUS_V,
        "brake_voltage" => BRAKE_V,
        _ => f64::NAN,
    }
}

/// The robot's current from the bus: the controller's idle draw plus the motors' electrical
/// power (only what they draw; regeneration is burnt in the brake resistor).
fn robot_current(f: &Frame) -> f64 {
    let power: f64 = (0..DOF)
        .map(|j| axis_value(f, "power_motor_el", j).max(0.0))
        .sum();
    IDLE_CURRENT + power / BUS_V
}

impl SignalSource for Frame {
    fn time_s(&self) -> f64 {
        self.t_s
    }

    fn action(&self) -> u8 {
        self.action as u8
    }

    fn robot_signal(&self, signal: &str) -> f64 {
        match signal {
            "robot_voltage" => BUS_V,
            "robot_current" => robot_current(self),
            "io_current" => IO_CURRENT,
            "system_current" => robot_current(self) + IO_CURRENT,
            _ => f64::NAN,
        }
    }

    fn axis_signal(&self, signal: &str, joint: usize) -> f64 {
        axis_value(self, signal, joint)
    }
}

/// Writes a simulated dataset as one voraus-AD parquet file.
pub fn write(path: &Path, samples: &[LabeledSample]) -> Result<(), VorausError> {
    voraus::write(
        path,
        samples.iter().map(|s| SampleToWrite {
            id: s.id,
            category: s.sample.category,
            setting: s.setting,
            frames: &s.sample.frames,
        }),
    )
}
