//! The pedestal an arm stands on, as a lightly damped spring: the arm's shoulder torque pushes
//! it, the floor shakes it a little, and its motion reaches the arm as a base acceleration the
//! inverse dynamics feels. A normal build's resonance, not an anomaly (the wobbling station is a
//! loose mount at a few hertz with centimetres of travel; a fixture rings at tens of hertz with
//! fractions of a millimetre).

use glam::DVec3;
use rand::Rng;
use rand_distr::StandardNormal;

/// A resonant mount.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fixture {
    /// Natural frequency, Hz.
    pub frequency_hz: f64,
    /// Damping ratio (1 = critically damped).
    pub damping_ratio: f64,
    /// Static deflection per N m of shoulder torque change, m/(N m).
    pub compliance: f64,
    /// Floor vibration driving it, m/s² (standard deviation of the forcing acceleration).
    pub floor_vibration: f64,
}

/// The mount's deflection and speed along the arm's heading.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FixtureState {
    deflection_m: f64,
    speed_m_s: f64,
    /// Shoulder torque at the first frame: the mount settles under the arm's weight before
    /// the cycle starts, so only changes push it.
    rest_torque: Option<f64>,
}

/// Integration steps per frame: semi-implicit Euler stays stable and accurate well below
/// one step per `1 / (2 pi f)`.
const SUBSTEPS: usize = 10;

impl Fixture {
    /// Advances the mount by `dt` s under `shoulder_torque` (N m, joint 2) with the arm heading
    /// `heading` (joint 1's angle, rad) and returns the base acceleration, m/s² (world frame).
    pub fn step<R: Rng>(
        &self,
        state: &mut FixtureState,
        shoulder_torque: f64,
        heading: f64,
        dt: f64,
        rng: &mut R,
    ) -> DVec3 {
        let w = std::f64::consts::TAU * self.frequency_hz;
        let rest = *state.rest_torque.get_or_insert(shoulder_torque);
        let target = self.compliance * (shoulder_torque - rest);
        let floor = if self.floor_vibration > 0.0 {
            self.floor_vibration * rng.sample::<f64, _>(StandardNormal)
        } else {
            0.0
        };
        let h = dt / SUBSTEPS as f64;
        let mut accel = 0.0;
        for _ in 0..SUBSTEPS {
            accel = w * w * (target - state.deflection_m)
                - 2.0 * self.damping_ratio * w * state.speed_m_s
                + floor;
            state.speed_m_s += accel * h;
            state.deflection_m += state.speed_m_s * h;
        }
        accel * DVec3::new(heading.cos(), heading.sin(), 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// The mount's acceleration after the shoulder torque steps by 20 N m, at 1 kHz.
    fn ringing(fixture: &Fixture, seconds: f64) -> Vec<f64> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let mut state = FixtureState::default();
        let dt = 1e-3;
        fixture.step(&mut state, 30.0, 0.0, dt, &mut rng);
        (0..(seconds / dt) as usize)
            .map(|_| fixture.step(&mut state, 50.0, 0.0, dt, &mut rng).x)
            .collect()
    }

    #[test]
    fn a_torque_step_rings_at_the_natural_frequency_and_dies_away() {
        let fixture = Fixture {
            frequency_hz: 12.0,
            damping_ratio: 0.05,
            compliance: 2e-6,
            floor_vibration: 0.0,
        };
        let a = ringing(&fixture, 2.0);
        let crossings = a.windows(2).filter(|w| w[0] < 0.0 && w[1] >= 0.0).count();
        assert!((23..=25).contains(&crossings), "{crossings} cycles in 2 s");
        let peak = |s: &[f64]| s.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let (first, last) = (peak(&a[..200]), peak(&a[1800..]));
        assert!(first > 0.15 && first < 0.5, "first peak {first} m/s²");
        assert!(last < 0.1 * first, "decays: {first} -> {last}");
    }

    #[test]
    fn a_steady_torque_leaves_a_still_mount() {
        let fixture = Fixture {
            frequency_hz: 20.0,
            damping_ratio: 0.1,
            compliance: 2e-6,
            floor_vibration: 0.0,
        };
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let mut state = FixtureState::default();
        for _ in 0..100 {
            let a = fixture.step(&mut state, 40.0, 1.0, 0.01, &mut rng);
            assert_eq!(a, DVec3::ZERO);
        }
    }
}
