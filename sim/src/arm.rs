//! Rigid-body model of a 6-axis serial arm: standard Denavit-Hartenberg kinematics and
//! recursive Newton-Euler inverse dynamics (Siciliano et al., *Robotics*, §7.5), with an optional
//! point-mass payload at the flange, extra point masses on links, and base acceleration.

use glam::{DMat3, DVec3};

/// Number of joints.
pub const DOF: usize = 6;

/// Standard gravity, m/s².
pub const G: f64 = 9.80665;

/// Standard DH parameters of one joint: `T = Rz(θ) Tz(d) Tx(a) Rx(α)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhJoint {
    /// Link offset along the previous z axis, m.
    pub d: f64,
    /// Link length along the new x axis, m.
    pub a: f64,
    /// Link twist about the new x axis, rad.
    pub alpha: f64,
}

/// Inertial parameters of one link, in its own DH frame (at the link's distal joint).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkInertia {
    /// Mass, kg.
    pub mass: f64,
    /// Centre of mass in the link frame, m.
    pub com: DVec3,
    /// Inertia tensor about the centre of mass, in link-frame axes, kg m².
    pub inertia: DMat3,
}

impl LinkInertia {
    /// Adds a point mass at `at` (link frame), keeping a correct combined COM and inertia
    /// (parallel-axis theorem).
    pub fn with_point_mass(self, mass: f64, at: DVec3) -> LinkInertia {
        if mass <= 0.0 {
            return self;
        }
        let total = self.mass + mass;
        let com = (self.com * self.mass + at * mass) / total;
        let shift =
            |m: f64, r: DVec3| m * (DMat3::from_diagonal(DVec3::splat(r.dot(r))) - outer(r, r));
        let inertia = self.inertia + shift(self.mass, self.com - com) + shift(mass, at - com);
        LinkInertia {
            mass: total,
            com,
            inertia,
        }
    }
}

fn outer(a: DVec3, b: DVec3) -> DMat3 {
    DMat3::from_cols(a * b.x, a * b.y, a * b.z)
}

/// A point mass fixed to a link, in that link's frame (payloads, attached weights).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointMass {
    /// Which link (0-based joint index whose distal link carries it).
    pub link: usize,
    /// Mass, kg.
    pub mass: f64,
    /// Position in the link frame, m.
    pub at: DVec3,
}

/// Kinematic and inertial description of an arm.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmModel {
    /// DH parameters per joint.
    pub dh: [DhJoint; DOF],
    /// Link inertias per joint.
    pub links: [LinkInertia; DOF],
    /// Offset added to the joint angle before the DH rotation (so "zero" can match a vendor).
    pub theta_offset: [f64; DOF],
}

fn rod_inertia(mass: f64, length: f64, radius: f64, axis: usize) -> DMat3 {
    // A solid cylinder: a good-enough inertia for links whose mass and COM are the main effect.
    let along = 0.5 * mass * radius * radius;
    let across = mass * (3.0 * radius * radius + length * length) / 12.0;
    let mut d = DVec3::splat(across);
    d[axis] = along;
    DMat3::from_diagonal(d)
}

impl ArmModel {
    /// A cobot of the UR5e / Yu-Cobot class: UR5e geometry (published DH), link masses raised
    /// towards a 5 kg-payload cobot with harmonic drives and a parallel gripper (about 1.2 kg) on
    /// the flange, so that the rest pose's gravity torques match the voraus-AD excerpt.
    pub fn cobot() -> ArmModel {
        use std::f64::consts::FRAC_PI_2;
        let dh = [
            DhJoint {
                d: 0.1625,
                a: 0.0,
                alpha: FRAC_PI_2,
            },
            DhJoint {
                d: 0.0,
                a: -0.425,
                alpha: 0.0,
            },
            DhJoint {
                d: 0.0,
                a: -0.3922,
                alpha: 0.0,
            },
            DhJoint {
                d: 0.1333,
                a: 0.0,
                alpha: FRAC_PI_2,
            },
            DhJoint {
                d: 0.0997,
                a: 0.0,
                alpha: -FRAC_PI_2,
            },
            DhJoint {
                d: 0.0996,
                a: 0.0,
                alpha: 0.0,
            },
        ];
        let link = |mass: f64, com: [f64; 3], len: f64, r: f64, axis: usize| LinkInertia {
            mass,
            com: DVec3::from_array(com),
            inertia: rod_inertia(mass, len, r, axis),
        };
        let links = [
            link(4.0, [0.0, -0.0256, 0.0019], 0.15, 0.06, 1),
            link(8.4, [0.2125, 0.0, 0.1134], 0.425, 0.055, 0),
            link(4.2, [0.2, 0.0, 0.0265], 0.392, 0.045, 0),
            link(1.45, [0.0, -0.0018, 0.0163], 0.12, 0.04, 1),
            link(1.35, [0.0, 0.0018, 0.0163], 0.12, 0.04, 1),
            // Flange plus gripper: the gripper's mass sits ~6 cm out along the tool axis.
            link(2.1, [0.0, 0.0, 0.05], 0.12, 0.04, 2),
        ];
        ArmModel {
            dh,
            links,
            theta_offset: [0.0; DOF],
        }
    }

    /// Rotation of frame i relative to frame i-1, and the origin of frame i expressed in frame i
    /// (the `r_{i-1,i}` of the recursion).
    fn joint_transform(&self, i: usize, q: f64) -> (DMat3, DVec3) {
        let DhJoint { d, a, alpha } = self.dh[i];
        let (st, ct) = (q + self.theta_offset[i]).sin_cos();
        let (sa, ca) = alpha.sin_cos();
        // Columns of R = Rz(θ) Rx(α).
        let r = DMat3::from_cols(
            DVec3::new(ct, st, 0.0),
            DVec3::new(-st * ca, ct * ca, sa),
            DVec3::new(st * sa, -ct * sa, ca),
        );
        (r, DVec3::new(a, d * sa, d * ca))
    }

    /// World poses of every frame: `(R_0i, o_i)` for i = 0..=6 (index 0 is the base).
    pub fn forward_kinematics(&self, q: &[f64; DOF]) -> [(DMat3, DVec3); DOF + 1] {
        let mut poses = [(DMat3::IDENTITY, DVec3::ZERO); DOF + 1];
        for i in 0..DOF {
            let (r, p_local) = self.joint_transform(i, q[i]);
            let (r_prev, o_prev) = poses[i];
            let r_world = r_prev * r;
            poses[i + 1] = (r_world, o_prev + r_world * p_local);
        }
        poses
    }

    /// Link inertias with the extra point masses folded in.
    pub fn loaded_links(&self, extra: &[PointMass]) -> [LinkInertia; DOF] {
        let mut links = self.links;
        for m in extra {
            links[m.link] = links[m.link].with_point_mass(m.mass, m.at);
        }
        links
    }

    /// Joint torques (N m) that produce `qdd` at `q`, `qd` under gravity, for links `links`
    /// (see [`ArmModel::loaded_links`]) and a base accelerating at `base_accel` (world frame).
    pub fn inverse_dynamics(
        &self,
        links: &[LinkInertia; DOF],
        q: &[f64; DOF],
        qd: &[f64; DOF],
        qdd: &[f64; DOF],
        gravity: f64,
        base_accel: DVec3,
    ) -> [f64; DOF] {
        let z0 = DVec3::Z;
        let mut rot = [DMat3::IDENTITY; DOF];
        let mut r_prev_i = [DVec3::ZERO; DOF];
        let mut w = [DVec3::ZERO; DOF];
        let mut wd = [DVec3::ZERO; DOF];
        let mut acc_com = [DVec3::ZERO; DOF];
        // Gravity enters as an upward acceleration of the base (d'Alembert).
        let (mut w_prev, mut wd_prev) = (DVec3::ZERO, DVec3::ZERO);
        let mut a_prev = DVec3::new(0.0, 0.0, gravity) + base_accel;
        for i in 0..DOF {
            let (r, p) = self.joint_transform(i, q[i]);
            let rt = r.transpose();
            let wi = rt * (w_prev + qd[i] * z0);
            let wdi = rt * (wd_prev + qdd[i] * z0 + qd[i] * w_prev.cross(z0));
            let ai = rt * a_prev + wdi.cross(p) + wi.cross(wi.cross(p));
            let c = links[i].com;
            acc_com[i] = ai + wdi.cross(c) + wi.cross(wi.cross(c));
            rot[i] = r;
            r_prev_i[i] = p;
            w[i] = wi;
            wd[i] = wdi;
            (w_prev, wd_prev, a_prev) = (wi, wdi, ai);
        }
        let mut tau = [0.0; DOF];
        let (mut f_next, mut n_next) = (DVec3::ZERO, DVec3::ZERO);
        for i in (0..DOF).rev() {
            let LinkInertia { mass, com, inertia } = links[i];
            let (f_child, n_child) = if i + 1 < DOF {
                (rot[i + 1] * f_next, rot[i + 1] * n_next)
            } else {
                (DVec3::ZERO, DVec3::ZERO)
            };
            let f = f_child + mass * acc_com[i];
            let n = -f.cross(r_prev_i[i] + com)
                + n_child
                + f_child.cross(com)
                + inertia * wd[i]
                + w[i].cross(inertia * w[i]);
            // z_{i-1} expressed in frame i.
            tau[i] = n.dot(rot[i].transpose() * z0);
            (f_next, n_next) = (f, n);
        }
        tau
    }

    /// Geometric Jacobian of a world point `p` rigidly attached to link `link` (columns beyond
    /// `link` are zero): linear rows only, `v = J qd`.
    pub fn point_jacobian(&self, q: &[f64; DOF], link: usize, p: DVec3) -> [DVec3; DOF] {
        let poses = self.forward_kinematics(q);
        let mut cols = [DVec3::ZERO; DOF];
        for (i, col) in cols.iter_mut().enumerate().take(link + 1) {
            let (r, o) = poses[i];
            *col = (r * DVec3::Z).cross(p - o);
        }
        cols
    }

    /// Joint torques that balance an external force `force` (world frame, N) acting on the
    /// point `p` of link `link`: `tau = -J^T F` (the motors must hold against it).
    pub fn external_force_torques(
        &self,
        q: &[f64; DOF],
        link: usize,
        p: DVec3,
        force: DVec3,
    ) -> [f64; DOF] {
        let j = self.point_jacobian(q, link, p);
        std::array::from_fn(|i| -j[i].dot(force))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gravity_closed_form(
        arm: &ArmModel,
        links: &[LinkInertia; DOF],
        q: &[f64; DOF],
    ) -> [f64; DOF] {
        // tau = sum_j J_{v,c_j}^T (m_j g): the torque that holds each COM up, from positions only.
        let poses = arm.forward_kinematics(q);
        let mut tau = [0.0; DOF];
        for j in 0..DOF {
            let (r, o) = poses[j + 1];
            let c = o + r * links[j].com;
            let weight = DVec3::new(0.0, 0.0, links[j].mass * G);
            let jac = arm.point_jacobian(q, j, c);
            for i in 0..=j {
                tau[i] += jac[i].dot(weight);
            }
        }
        tau
    }

    #[test]
    fn static_torques_equal_the_closed_form_gravity_torques() {
        let arm = ArmModel::cobot();
        let payload = [PointMass {
            link: 5,
            mass: 0.8,
            at: DVec3::new(0.01, 0.0, 0.12),
        }];
        let links = arm.loaded_links(&payload);
        for q in [
            [0.0; DOF],
            [0.3, -1.2, 1.9, -2.2, -1.57, 0.4],
            [-1.0, -0.4, 0.7, 1.0, 0.5, -2.0],
            [2.5, -2.9, -1.2, 0.3, 2.2, 1.1],
        ] {
            let rnea = arm.inverse_dynamics(&links, &q, &[0.0; DOF], &[0.0; DOF], G, DVec3::ZERO);
            let closed = gravity_closed_form(&arm, &links, &q);
            for i in 0..DOF {
                assert!(
                    (rnea[i] - closed[i]).abs() < 1e-9,
                    "q {q:?} joint {i}: {} vs {}",
                    rnea[i],
                    closed[i]
                );
            }
        }
    }

    #[test]
    fn a_point_mass_keeps_total_mass_and_com() {
        let l = ArmModel::cobot().links[5];
        let at = DVec3::new(0.0, 0.02, 0.1);
        let loaded = l.with_point_mass(0.5, at);
        assert!((loaded.mass - (l.mass + 0.5)).abs() < 1e-12);
        let expected = (l.com * l.mass + at * 0.5) / loaded.mass;
        assert!((loaded.com - expected).length() < 1e-12);
        // Inertia grows and stays symmetric.
        assert!((loaded.inertia - loaded.inertia.transpose()).abs_diff_eq(DMat3::ZERO, 1e-12));
        assert!(loaded.inertia.x_axis.x > l.inertia.x_axis.x);
    }
}
