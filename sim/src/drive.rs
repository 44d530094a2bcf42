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
    /// Colour of the noise: the AR(1) coefficient from one frame to the next (0 = white);
    /// the noise keeps its standard deviation `noise` whatever the colour.
    pub colour: f64,
    /// Resolution of the reading, N m (0 = continuous): what an ADC and fixed-point bus keep.
    pub quantum: f64,
}

/// Sensors A (joint side) and B (motor side, through the gearbox) of one joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorPair {
    /// Joint-side sensor.
    pub a: SensorSpec,
    /// Motor-side sensor.
    pub b: SensorSpec,
}

/// What a sensor carries from one frame to the next: its lagged reading and its noise.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SensorState {
    lagged: Option<f64>,
    noise: f64,
}

impl SensorSpec {
    /// Reads a true torque `tau` (after `dt` s since the last reading), adding `ripple_phase`
    /// ripple and noise from `rng` when `noisy`.
    pub fn read<R: Rng>(
        &self,
        tau: f64,
        dt: f64,
        state: &mut SensorState,
        ripple_phase: f64,
        rng: &mut R,
        noisy: bool,
    ) -> f64 {
        let lagged = match (state.lagged, self.lag_s > 0.0) {
            (Some(prev), true) => prev + (tau - prev) * (dt / (self.lag_s + dt)),
            _ => tau,
        };
        state.lagged = Some(lagged);
        let noise = if noisy {
            let white = rng.sample::<f64, _>(StandardNormal);
            let unit = if self.colour > 0.0 {
                state.noise =
                    self.colour * state.noise + (1.0 - self.colour * self.colour).sqrt() * white;
                state.noise
            } else {
                white
            };
            unit * self.noise
        } else {
            0.0
        };
        let reading = self.gain * lagged + self.bias + self.ripple * ripple_phase.sin() + noise;
        if self.quantum > 0.0 {
            (reading / self.quantum).round() * self.quantum
        } else {
            reading
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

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

    fn noise_of(spec: SensorSpec, n: usize) -> Vec<f64> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let mut state = SensorState::default();
        (0..n)
            .map(|_| spec.read(0.0, 0.01, &mut state, 0.0, &mut rng, true))
            .collect()
    }

    fn still(colour: f64, quantum: f64) -> SensorSpec {
        SensorSpec {
            gain: 1.0,
            bias: 0.0,
            noise: 0.1,
            lag_s: 0.0,
            ripple: 0.0,
            colour,
            quantum,
        }
    }

    #[test]
    fn coloured_noise_keeps_its_spread_and_remembers_the_last_frame() {
        let lag1 = |x: &[f64]| {
            let m = x.iter().sum::<f64>() / x.len() as f64;
            let var: f64 = x.iter().map(|v| (v - m).powi(2)).sum();
            let cov: f64 = x.windows(2).map(|w| (w[0] - m) * (w[1] - m)).sum();
            (cov / var, (var / x.len() as f64).sqrt())
        };
        let (white_r, white_sd) = lag1(&noise_of(still(0.0, 0.0), 20_000));
        let (red_r, red_sd) = lag1(&noise_of(still(0.8, 0.0), 20_000));
        assert!(white_r.abs() < 0.03, "white: lag-1 {white_r}");
        assert!((red_r - 0.8).abs() < 0.03, "coloured: lag-1 {red_r}");
        for sd in [white_sd, red_sd] {
            assert!((sd - 0.1).abs() < 0.01, "spread {sd}");
        }
    }

    #[test]
    fn a_quantized_sensor_reads_whole_steps() {
        for v in noise_of(still(0.0, 0.05), 200) {
            let steps = v / 0.05;
            assert!((steps - steps.round()).abs() < 1e-9, "{v}");
        }
    }
}
