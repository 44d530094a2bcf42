//! What sits between the rigid body and the numbers a robot logs: joint friction, the gearbox
//! and motor, and the two torque sensors per joint.

use rand::Rng;
use rand_distr::StandardNormal;

use crate::arm::DOF;

/// Coulomb + viscous friction with a Stribeck peak near zero speed, smoothed through zero so
/// the torque is continuous (real joints stick; a discontinuity would only add artefacts).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Friction {
    /// Coulomb level, N m.
    pub coulomb: f64,
    /// Static (breakaway) level, N m, >= coulomb.
    pub stribeck: f64,
    /// Speed where the Stribeck peak has decayed, rad/s.
    pub stribeck_speed: f64,
    /// Viscous coefficient, N m s/rad.
    pub viscous: f64,
}

/// Speed below which friction is smoothed towards zero, rad/s.
const SMOOTHING_SPEED: f64 = 0.002;

impl Friction {
    /// Friction torque opposing motion at joint speed `v`.
    pub fn torque(&self, v: f64) -> f64 {
        let peak = (self.stribeck - self.coulomb) * (-(v / self.stribeck_speed).powi(2)).exp();
        (self.coulomb + peak) * (v / SMOOTHING_SPEED).tanh() + self.viscous * v
    }

    /// The same friction, scaled (wear, anomalies, robot-to-robot spread).
    pub fn scaled(&self, factor: f64) -> Friction {
        Friction {
            coulomb: self.coulomb * factor,
            stribeck: self.stribeck * factor,
            stribeck_speed: self.stribeck_speed,
            viscous: self.viscous * factor,
        }
    }
}

/// Gear, motor and friction of one joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointDrive {
    /// Gear ratio (motor turns per joint turn).
    pub ratio: f64,
    /// Rotor inertia, kg m² (motor side).
    pub rotor_inertia: f64,
    /// Motor pole pairs (sets the electrical frequency of commutation ripple).
    pub pole_pairs: f64,
    /// Friction in the output bearing, felt by both torque sensors.
    pub bearing: Friction,
    /// Friction in the gearbox, felt by the motor only.
    pub gear: Friction,
}

impl JointDrive {
    /// Drives of a harmonic-drive cobot: larger, lossier gears on the three big axes.
    pub fn cobot() -> [JointDrive; DOF] {
        let drive = |ratio, rotor_inertia, gear_coulomb: f64, viscous: f64| JointDrive {
            ratio,
            rotor_inertia,
            pole_pairs: 5.0,
            bearing: Friction {
                coulomb: 0.15,
                stribeck: 0.25,
                stribeck_speed: 0.02,
                viscous: 0.2,
            },
            gear: Friction {
                coulomb: gear_coulomb,
                stribeck: gear_coulomb * 1.3,
                stribeck_speed: 0.03,
                viscous,
            },
        };
        [
            drive(101.0, 6.0e-5, 3.5, 6.0),
            drive(101.0, 6.0e-5, 4.0, 6.0),
            drive(101.0, 6.0e-5, 3.0, 4.0),
            drive(101.0, 1.5e-5, 1.2, 1.5),
            drive(101.0, 1.5e-5, 1.0, 1.2),
            drive(101.0, 1.5e-5, 0.8, 1.0),
        ]
    }

    /// Reflected rotor inertia at the joint, kg m².
    pub fn reflected_inertia(&self) -> f64 {
        self.rotor_inertia * self.ratio * self.ratio
    }
}

/// One torque sensor's imperfections.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorSpec {
    /// Multiplicative calibration error (1 = perfect).
    pub gain: f64,
    /// Offset, N m.
    pub bias: f64,
    /// White noise standard deviation, N m.
    pub noise: f64,
    /// First-order lag time constant, s (0 = none).
    pub lag_s: f64,
    /// Amplitude of ripple at the motor's mechanical frequency, N m (gear tooth and cogging).
    pub ripple: f64,
}

/// Sensors A (joint side) and B (motor side, through the gearbox) of one joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorPair {
    /// Joint-side sensor.
    pub a: SensorSpec,
    /// Motor-side sensor.
    pub b: SensorSpec,
}

/// State of a lagging sensor between frames.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LagState(Option<f64>);

impl SensorSpec {
    /// Reads a true torque `tau` (after `dt` s since the last reading), adding `ripple_phase`
    /// ripple and noise from `rng` when `noisy`.
    pub fn read<R: Rng>(
        &self,
        tau: f64,
        dt: f64,
        lag: &mut LagState,
        ripple_phase: f64,
        rng: &mut R,
        noisy: bool,
    ) -> f64 {
        let lagged = match (lag.0, self.lag_s > 0.0) {
            (Some(prev), true) => prev + (tau - prev) * (dt / (self.lag_s + dt)),
            _ => tau,
        };
        lag.0 = Some(lagged);
        let noise = if noisy {
            rng.sample::<f64, _>(StandardNormal) * self.noise
        } else {
            0.0
        };
        self.gain * lagged + self.bias + self.ripple * ripple_phase.sin() + noise
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn friction_opposes_motion_and_is_continuous() {
        let f = JointDrive::cobot()[1].gear;
        assert!(f.torque(0.5) > 0.0 && f.torque(-0.5) < 0.0);
        assert!(f.torque(0.0).abs() < 1e-12);
        assert!((f.torque(1e-6) - f.torque(-1e-6)).abs() < 0.01);
        // Stribeck: breakaway above the sliding level.
        assert!(f.torque(0.01) > f.coulomb);
        assert!(f.scaled(2.0).torque(0.5) > 1.99 * f.torque(0.5));
    }
}
