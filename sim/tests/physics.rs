//! The dynamics obey physics: for a frictionless arm, the power the joints deliver equals the
//! rate of change of kinetic plus potential energy, computed independently from kinematics.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use glam::{DMat3, DVec3};
use sentinel_sim::arm::{ArmModel, PointMass, DOF, G};

struct Motion {
    q0: [f64; DOF],
    amp: [f64; DOF],
    w: [f64; DOF],
}

impl Motion {
    fn at(&self, t: f64) -> ([f64; DOF], [f64; DOF], [f64; DOF]) {
        let q = std::array::from_fn(|i| self.q0[i] + self.amp[i] * (self.w[i] * t).sin());
        let qd = std::array::from_fn(|i| self.amp[i] * self.w[i] * (self.w[i] * t).cos());
        let qdd =
            std::array::from_fn(|i| -self.amp[i] * self.w[i] * self.w[i] * (self.w[i] * t).sin());
        (q, qd, qdd)
    }
}

/// Kinetic plus potential energy from link poses and velocities (no dynamics code involved).
fn energy(
    arm: &ArmModel,
    links: &[sentinel_sim::arm::LinkInertia; DOF],
    q: &[f64; DOF],
    qd: &[f64; DOF],
) -> f64 {
    let poses = arm.forward_kinematics(q);
    let mut e = 0.0;
    let mut omega = DVec3::ZERO;
    for j in 0..DOF {
        omega += poses[j].0 * DVec3::Z * qd[j];
        let (r, o) = poses[j + 1];
        let c = o + r * links[j].com;
        let jac = arm.point_jacobian(q, j, c);
        let v: DVec3 = (0..DOF).map(|i| jac[i] * qd[i]).sum();
        let inertia_world: DMat3 = r * links[j].inertia * r.transpose();
        e += 0.5 * links[j].mass * v.length_squared() + 0.5 * omega.dot(inertia_world * omega);
        e += links[j].mass * G * c.z;
    }
    e
}

#[test]
fn joint_power_equals_the_rate_of_change_of_energy() {
    let arm = ArmModel::cobot();
    let links = arm.loaded_links(&[PointMass {
        link: 5,
        mass: 0.4,
        at: DVec3::new(0.0, 0.01, 0.16),
    }]);
    let motion = Motion {
        q0: [0.1, -1.4, 1.5, -1.9, -1.5, 0.2],
        amp: [0.8, 0.5, 0.7, 0.9, 0.6, 1.0],
        w: [1.1, 1.7, 2.3, 2.9, 3.1, 3.7],
    };
    let h = 1e-5;
    for k in 0..40 {
        let t = 0.123 * k as f64;
        let (q, qd, qdd) = motion.at(t);
        let tau = arm.inverse_dynamics(&links, &q, &qd, &qdd, G, DVec3::ZERO);
        let power: f64 = (0..DOF).map(|i| tau[i] * qd[i]).sum();
        let (qa, qda, _) = motion.at(t - h);
        let (qb, qdb, _) = motion.at(t + h);
        let de_dt = (energy(&arm, &links, &qb, &qdb) - energy(&arm, &links, &qa, &qda)) / (2.0 * h);
        assert!(
            (power - de_dt).abs() < 1e-4 * (1.0 + power.abs()),
            "t {t}: joint power {power} W vs dE/dt {de_dt} W"
        );
    }
}

#[test]
fn a_held_payload_is_carried_by_the_shoulder_and_elbow() {
    let arm = ArmModel::cobot();
    let q = sentinel_sim::trajectory::HOME;
    let empty = arm.inverse_dynamics(
        &arm.loaded_links(&[]),
        &q,
        &[0.0; DOF],
        &[0.0; DOF],
        G,
        DVec3::ZERO,
    );
    let loaded = arm.inverse_dynamics(
        &arm.loaded_links(&[PointMass {
            link: 5,
            mass: 1.0,
            at: DVec3::new(0.0, 0.0, 0.16),
        }]),
        &q,
        &[0.0; DOF],
        &[0.0; DOF],
        G,
        DVec3::ZERO,
    );
    // 1 kg at ~0.5 m reach adds roughly 5 N m on the big axes; the base axis (vertical) none.
    assert!((loaded[0] - empty[0]).abs() < 1e-9);
    assert!((loaded[1] - empty[1]).abs() > 2.0);
    assert!((loaded[2] - empty[2]).abs() > 2.0);
}
