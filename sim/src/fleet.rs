//! How a simulated fleet is numbered and seeded, stated once: `sentinel sim` (data sets) and
//! `sentinel demo` (live robots) build the same robot for the same fleet seed and index.

use sentinel_protocol::RobotId;

/// One robot of a simulated fleet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FleetRobot {
    /// `arm-01`, `arm-02`, …
    pub id: RobotId,
    /// Seed of its profile (build), plans and noise: [`crate::RobotProfile::sample`] from
    /// `StdRng::seed_from_u64(seed)`, then [`crate::RobotSim::new`] with the same seed.
    pub seed: u64,
}

/// The robot at `index` (0-based) of the fleet simulated with `fleet_seed`.
pub fn fleet_robot(fleet_seed: u64, index: usize) -> FleetRobot {
    FleetRobot {
        id: robot_name(index),
        seed: fleet_seed
            .wrapping_mul(1_000_003)
            .wrapping_add(index as u64),
    }
}

/// The id of the robot at `index` (0-based): `arm-01` for 0.
pub fn robot_name(index: usize) -> RobotId {
    RobotId::new(format!("arm-{:02}", index + 1)).expect("arm-NN is a valid robot id")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robots_are_numbered_from_one_and_seeded_apart() {
        let a = fleet_robot(7, 0);
        let b = fleet_robot(7, 1);
        assert_eq!((a.id.as_str(), b.id.as_str()), ("arm-01", "arm-02"));
        assert_ne!(a.seed, b.seed);
        assert_eq!(a, fleet_robot(7, 0));
        assert_eq!(robot_name(99).as_str(), "arm-100");
    }
}
