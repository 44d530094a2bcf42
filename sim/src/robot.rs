//! One simulated robot: its individual build (friction, sensors, payload habits, wear) and the
//! frame-by-frame simulation of pick-and-place cycles with or without an anomaly.

use glam::DVec3;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use sentinel_protocol::{RobotId, N_CHANNELS};

use crate::anomaly::{Anomaly, Category};
use crate::arm::{ArmModel, PointMass, DOF, G};
use crate::drive::{Friction, JointDrive, SensorPair, SensorSpec, SensorState};
use crate::fixture::{Fixture, FixtureState};
use crate::trajectory::{Action, CyclePlan, Program};

/// Yu-Cobot counts axis 2 opposite to UR's DH convention; frames are written in the vendor's
/// direction so torque signs match voraus-AD (axis 2 about +29 N m at rest).
pub const AXIS_DIRECTION: [f64; DOF] = [1.0, -1.0, 1.0, 1.0, 1.0, 1.0];

/// Where the can's centre of mass sits in the flange frame when gripped correctly, m.
pub const CAN_AT: DVec3 = DVec3::new(0.0, 0.0, 0.16);

/// Standard deviation of the cycle-to-cycle wander of each torque sensor's offset, N m.
pub const THERMAL_DRIFT_NM: f64 = 0.15;

/// How one robot differs from the nominal build.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotProfile {
    /// Its id.
    pub id: RobotId,
    /// Rigid-body model.
    pub arm: ArmModel,
    /// The controller's model of the arm (its datasheet): the feed-forward `target_torque`.
    pub controller_arm: ArmModel,
    /// The cell's pick-and-place program.
    pub program: Program,
    /// Standard deviation of each torque sensor's offset around its bias, N m.
    pub offset_drift_nm: f64,
    /// How much of the last cycle's offset the next keeps (0 = drawn afresh each cycle; near
    /// 1 = a slow wander over many cycles), with the spread `offset_drift_nm` either way.
    pub offset_memory: f64,
    /// A resonant mount, if the build has one.
    pub fixture: Option<Fixture>,
    /// Drives.
    pub drives: [JointDrive; DOF],
    /// Torque sensors.
    pub sensors: [SensorPair; DOF],
    /// Per-joint friction spread (1 = nominal).
    pub friction_scale: [f64; DOF],
    /// Mass of the cans this cell handles, kg.
    pub can_mass: f64,
    /// Tempo of its cycles (1 = nominal, larger is slower).
    pub tempo: f64,
    /// Pick/place position jitter between cycles, rad.
    pub jitter_rad: f64,
    /// Friction growth per operating hour (0.01 = +1 % per hour): wear.
    pub wear_per_hour: f64,
}

impl RobotProfile {
    /// The nominal robot (no spread), useful for tests.
    pub fn nominal(id: RobotId) -> RobotProfile {
        let sensor = |noise, lag_s, ripple| SensorSpec {
            gain: 1.0,
            bias: 0.0,
            noise,
            lag_s,
            ripple,
            colour: 0.0,
            quantum: 0.0,
        };
        RobotProfile {
            id,
            arm: ArmModel::cobot(),
            controller_arm: ArmModel::cobot(),
            program: Program::HOME,
            offset_drift_nm: THERMAL_DRIFT_NM,
            offset_memory: 0.0,
            fixture: None,
            drives: JointDrive::cobot(),
            sensors: [SensorPair {
                a: sensor(0.05, 0.0, 0.0),
                b: sensor(0.05, 0.008, 0.03),
            }; DOF],
            friction_scale: [1.0; DOF],
            can_mass: 0.35,
            tempo: 1.0,
            jitter_rad: 0.06,
            wear_per_hour: 0.01,
        }
    }

    /// A robot of the fleet: the nominal build with the home simulator's individual spread
    /// drawn from `rng` (other spreads: [`crate::Preset`]).
    pub fn sample<R: Rng>(id: RobotId, rng: &mut R) -> RobotProfile {
        let mut p = RobotProfile::nominal(id);
        for j in 0..DOF {
            p.friction_scale[j] = rng.gen_range(0.8..1.2);
            for s in [&mut p.sensors[j].a, &mut p.sensors[j].b] {
                s.gain = rng.gen_range(0.99..1.01);
                s.bias = rng.gen_range(-0.4..0.4);
                s.noise = rng.gen_range(0.03..0.08);
            }
        }
        p.can_mass = rng.gen_range(0.3..0.45);
        p.tempo = rng.gen_range(0.92..1.12);
        p.wear_per_hour = rng.gen_range(0.005..0.02);
        p
    }
}

/// Simulation options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimOptions {
    /// Native frame rate, Hz.
    pub rate_hz: f64,
    /// Sensor noise on (off makes anomaly effects exactly comparable).
    pub noise: bool,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            rate_hz: 100.0,
            noise: true,
        }
    }
}

/// One frame, in the vendor's axis directions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// Time since the cycle started, s.
    pub t_s: f64,
    /// Task phase.
    pub action: Action,
    /// Joint positions, rad.
    pub q: [f64; DOF],
    /// Joint velocities, rad/s.
    pub qd: [f64; DOF],
    /// Joint accelerations, rad/s².
    pub qdd: [f64; DOF],
    /// Feed-forward torque of the controller's nominal model (no anomaly), N m.
    pub target_torque: [f64; DOF],
    /// Torque the motor delivers, joint-referred (includes gear friction and rotor inertia), N m.
    pub motor_torque: [f64; DOF],
    /// Sensor A per joint, N m.
    pub sensor_a: [f64; DOF],
    /// Sensor B per joint, N m.
    pub sensor_b: [f64; DOF],
}

impl Frame {
    /// The 12 torque channels in protocol order (A1, B1, …, A6, B6).
    pub fn torques(&self) -> [f32; N_CHANNELS] {
        std::array::from_fn(|c| {
            let j = c / 2;
            (if c % 2 == 0 {
                self.sensor_a[j]
            } else {
                self.sensor_b[j]
            }) as f32
        })
    }
}

/// One cycle ("sample" in voraus-AD terms).
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Frames at the native rate.
    pub frames: Vec<Frame>,
    /// voraus-AD category (12 = normal).
    pub category: Category,
    /// The anomaly, if any.
    pub anomaly: Option<Anomaly>,
    /// Operating hours of the robot when the cycle started.
    pub operating_hours: f64,
}

/// A running robot.
pub struct RobotSim {
    profile: RobotProfile,
    options: SimOptions,
    plans: StdRng,
    noise: StdRng,
    hours: f64,
    /// Each sensor's offset around its bias in the last cycle, N m.
    offsets: [[f64; 2]; DOF],
}

/// When the gripper holds the can under a plan and an anomaly: `(picked_up_at, let_go_at)`.
fn can_held(plan: &CyclePlan, anomaly: Option<&Anomaly>) -> Option<(f64, f64)> {
    let (g0, g1) = plan.window_of(Action::Grasp)?;
    let (r0, r1) = plan.window_of(Action::Release)?;
    let (c0, c1) = plan.window_of(Action::Carry)?;
    let closed = g0 + 0.6 * (g1 - g0);
    let opened = r0 + 0.4 * (r1 - r0);
    match anomaly {
        Some(Anomaly::MissCan) => None,
        Some(Anomaly::LosingCan { at_fraction }) => Some((closed, c0 + at_fraction * (c1 - c0))),
        _ => Some((closed, opened)),
    }
}

/// When `anomaly` first acts on the arm in a cycle of `plan`, seconds from the cycle's start:
/// a contact's first touch, the can's drop or its (wrong) grasp; 0 for what acts all cycle
/// (friction, an added weight, a cable, a commutation fault, a wobbling mount).
pub fn anomaly_onset_s(plan: &CyclePlan, anomaly: &Anomaly) -> f64 {
    let grasped = can_held(plan, None).map_or(0.0, |(closed, _)| closed);
    match anomaly {
        Anomaly::Collision { contact, .. } => contact.start_s,
        Anomaly::LosingCan { .. } => {
            can_held(plan, Some(anomaly)).map_or(grasped, |(_, lost)| lost)
        }
        Anomaly::MissCan | Anomaly::CanWeight { .. } | Anomaly::InvalidGripPosition { .. } => {
            grasped
        }
        _ => 0.0,
    }
}

impl RobotSim {
    /// A robot whose cycles and noise are fully determined by `seed`.
    pub fn new(profile: RobotProfile, seed: u64, options: SimOptions) -> RobotSim {
        RobotSim {
            profile,
            options,
            // Separate streams: an anomaly never changes the next cycle's plan or noise.
            plans: StdRng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15),
            noise: StdRng::seed_from_u64(seed.rotate_left(17) ^ 0xd1b5_4a32_d192_ed03),
            hours: 0.0,
            offsets: [[0.0; 2]; DOF],
        }
    }

    /// The robot's build.
    pub fn profile(&self) -> &RobotProfile {
        &self.profile
    }

    /// Operating hours so far (drives wear).
    pub fn operating_hours(&self) -> f64 {
        self.hours
    }

    /// Sets the operating hours (e.g. to start a robot that has already worn).
    pub fn set_operating_hours(&mut self, hours: f64) {
        self.hours = hours.max(0.0);
    }

    /// Draws the next cycle's plan.
    pub fn next_plan(&mut self) -> CyclePlan {
        let p = &self.profile;
        CyclePlan::of_program(&p.program, &mut self.plans, p.jitter_rad, p.tempo)
    }

    /// Simulates the next cycle, with `anomaly` applied.
    pub fn run_cycle(&mut self, anomaly: Option<Anomaly>) -> Sample {
        let plan = self.next_plan();
        self.run_plan(&plan, anomaly)
    }

    /// What stays the same over one cycle of `plan`: the payload and where it is held, the
    /// frictions with wear and the anomaly, the sensors' offsets (drawn in this order).
    fn cycle_setup(&mut self, plan: &CyclePlan, anomaly: Option<&Anomaly>) -> CycleSetup {
        let p = &self.profile;
        let wear = 1.0 + p.wear_per_hour * self.hours;
        let can_mass = p.can_mass
            * plan.can_mass_factor
            * match anomaly {
                Some(Anomaly::CanWeight { factor }) => *factor,
                _ => 1.0,
            };
        let can_at = CAN_AT
            + match anomaly {
                Some(Anomaly::InvalidGripPosition { offset }) => *offset,
                _ => DVec3::ZERO,
            };
        let bearing: [Friction; DOF] = std::array::from_fn(|j| {
            let mut f = p.drives[j].bearing.scaled(p.friction_scale[j] * wear);
            if let Some(Anomaly::AxisFriction {
                axis,
                extra_coulomb,
                extra_viscous,
            }) = anomaly
            {
                if *axis == j {
                    f.coulomb += extra_coulomb;
                    f.stribeck += extra_coulomb;
                    f.viscous += extra_viscous;
                }
            }
            f
        });
        let gear: [Friction; DOF] =
            std::array::from_fn(|j| p.drives[j].gear.scaled(p.friction_scale[j] * wear));
        // Strain-gauge offsets wander with temperature from one cycle to the next.
        let (spread, memory) = (p.offset_drift_nm, p.offset_memory);
        let last = self.offsets;
        let drift: [[f64; 2]; DOF] = std::array::from_fn(|j| {
            std::array::from_fn(|s| {
                if !self.options.noise {
                    return 0.0;
                }
                let fresh = spread * self.noise.sample::<f64, _>(rand_distr::StandardNormal);
                if memory > 0.0 {
                    memory * last[j][s] + (1.0 - memory * memory).sqrt() * fresh
                } else {
                    fresh
                }
            })
        });
        self.offsets = drift;
        CycleSetup {
            held: can_held(plan, anomaly),
            nominal_held: can_held(plan, None),
            can_mass,
            can_at,
            bearing,
            gear,
            drift,
        }
    }

    /// Simulates `plan` frame by frame.
    pub fn run_plan(&mut self, plan: &CyclePlan, anomaly: Option<Anomaly>) -> Sample {
        let CycleSetup {
            held,
            nominal_held,
            can_mass,
            can_at,
            bearing,
            gear,
            drift,
        } = self.cycle_setup(plan, anomaly.as_ref());
        let p = &self.profile;
        let dt = 1.0 / self.options.rate_hz;
        let n = (plan.duration_s() * self.options.rate_hz).floor() as usize;
        let mut sensor_state = [[SensorState::default(); 2]; DOF];
        let mut collision = CollisionState::default();
        let mut mount = FixtureState::default();
        let mut mount_accel = DVec3::ZERO;
        let mut frames = Vec::with_capacity(n);

        for k in 0..n {
            let t = k as f64 * dt;
            let st = plan.state_at(t);
            let (q, qd, qdd) = (st.q, st.qd, st.qdd);
            let holding = |h: Option<(f64, f64)>| h.is_some_and(|(a, b)| t >= a && t < b);
            let mut extra = Vec::with_capacity(2);
            if holding(held) {
                extra.push(PointMass {
                    link: DOF - 1,
                    mass: can_mass,
                    at: can_at,
                });
            }
            if let Some(Anomaly::AxisWeight { link, mass, at }) = anomaly {
                extra.push(PointMass { link, mass, at });
            }
            let base_accel = station_acceleration(anomaly.as_ref(), t) + mount_accel;
            let links = p.arm.loaded_links(&extra);
            let mut tau = p.arm.inverse_dynamics(&links, &q, &qd, &qdd, G, base_accel);
            let external = external_torques(&p.arm, anomaly.as_ref(), &mut collision, t, &q, &qd);
            let model = controller_model(p, holding(nominal_held), &st);

            let mut frame = Frame {
                t_s: t,
                action: st.action,
                q,
                qd,
                qdd,
                target_torque: [0.0; DOF],
                motor_torque: [0.0; DOF],
                sensor_a: [0.0; DOF],
                sensor_b: [0.0; DOF],
            };
            for j in 0..DOF {
                tau[j] += external[j] + bearing[j].torque(qd[j]);
                let drive = &p.drives[j];
                let motor_angle = drive.ratio * q[j];
                let commutation = match anomaly {
                    Some(Anomaly::Miscommutation { axis, amplitude }) if axis == j => {
                        amplitude * (drive.pole_pairs * motor_angle).sin()
                    }
                    _ => 0.0,
                };
                let motor = tau[j]
                    + gear[j].torque(qd[j])
                    + drive.reflected_inertia() * qdd[j]
                    + commutation;
                let noisy = self.options.noise;
                let s = &p.sensors[j];
                let a = s.a.read(
                    tau[j],
                    dt,
                    &mut sensor_state[j][0],
                    motor_angle,
                    &mut self.noise,
                    noisy,
                );
                let b = s.b.read(
                    tau[j] + commutation,
                    dt,
                    &mut sensor_state[j][1],
                    motor_angle,
                    &mut self.noise,
                    noisy,
                );
                let dir = AXIS_DIRECTION[j];
                frame.q[j] *= dir;
                frame.qd[j] *= dir;
                frame.qdd[j] *= dir;
                frame.target_torque[j] = dir
                    * (model[j]
                        + p.drives[j].gear.torque(qd[j])
                        + drive.reflected_inertia() * qdd[j]);
                frame.motor_torque[j] = dir * motor;
                frame.sensor_a[j] = dir * (a + drift[j][0]);
                frame.sensor_b[j] = dir * (b + drift[j][1]);
            }
            if let Some(fixture) = &p.fixture {
                // The mount answers this frame's shoulder torque; the arm feels it next frame.
                // The floor's shaking is noise: off with the sensors' noise.
                let fixture = Fixture {
                    floor_vibration: if self.options.noise {
                        fixture.floor_vibration
                    } else {
                        0.0
                    },
                    ..*fixture
                };
                mount_accel = fixture.step(&mut mount, tau[1], q[0], dt, &mut self.noise);
            }
            frames.push(frame);
        }
        let sample = Sample {
            frames,
            category: anomaly.map_or(Category::Normal, |a| a.category()),
            anomaly,
            operating_hours: self.hours,
        };
        self.hours += plan.duration_s() / 3600.0;
        sample
    }
}

/// The controller's feed-forward: its datasheet arm with the nominal payload where the plan
/// holds the can, no anomaly (the caller adds the nominal gear friction and rotor inertia).
fn controller_model(
    p: &RobotProfile,
    holding: bool,
    st: &crate::trajectory::JointState,
) -> [f64; DOF] {
    let payload = holding.then_some(PointMass {
        link: DOF - 1,
        mass: p.can_mass,
        at: CAN_AT,
    });
    let links = p
        .controller_arm
        .loaded_links(&payload.into_iter().collect::<Vec<_>>());
    p.controller_arm
        .inverse_dynamics(&links, &st.q, &st.qd, &st.qdd, G, DVec3::ZERO)
}

/// What [`RobotSim::cycle_setup`] fixes for one cycle.
struct CycleSetup {
    /// When the gripper holds the can (start, end s), as the anomaly leaves it.
    held: Option<(f64, f64)>,
    /// When it holds it in the plan, as the controller's model assumes.
    nominal_held: Option<(f64, f64)>,
    can_mass: f64,
    can_at: DVec3,
    bearing: [Friction; DOF],
    gear: [Friction; DOF],
    drift: [[f64; 2]; DOF],
}

/// The joint torques an anomaly's contact puts on the arm at `t` s (a collision, an entangled
/// cable), else none.
fn external_torques(
    arm: &ArmModel,
    anomaly: Option<&Anomaly>,
    collision: &mut CollisionState,
    t: f64,
    q: &[f64; DOF],
    qd: &[f64; DOF],
) -> [f64; DOF] {
    match anomaly {
        Some(Anomaly::Collision { contact, .. }) => collision.torques(arm, contact, t, q, qd),
        Some(Anomaly::Entangled {
            slack_m,
            stiffness,
            drag,
        }) => cable_torques(arm, q, qd, *slack_m, *stiffness, *drag),
        _ => [0.0; DOF],
    }
}

/// The base's acceleration at `t` s: a wobbling station's, else none.
fn station_acceleration(anomaly: Option<&Anomaly>, t: f64) -> DVec3 {
    match anomaly {
        Some(Anomaly::WobblingStation {
            amplitude_m,
            frequency_hz,
            heading,
        }) => {
            let w = std::f64::consts::TAU * frequency_hz;
            -amplitude_m * w * w * (w * t).sin() * DVec3::new(heading.cos(), heading.sin(), 0.0)
        }
        _ => DVec3::ZERO,
    }
}

/// A collision's contact state over one cycle.
#[derive(Default)]
struct CollisionState {
    /// Contact point and push direction, fixed at first touch.
    touch: Option<(DVec3, DVec3)>,
    broken: bool,
}

impl CollisionState {
    fn torques(
        &mut self,
        arm: &ArmModel,
        c: &crate::anomaly::Contact,
        t: f64,
        q: &[f64; DOF],
        qd: &[f64; DOF],
    ) -> [f64; DOF] {
        if t < c.start_s || t >= c.start_s + c.duration_s || self.broken {
            return [0.0; DOF];
        }
        let point = arm.forward_kinematics(q)[c.link + 1].1;
        let jac = arm.point_jacobian(q, c.link, point);
        let v: DVec3 = (0..DOF).map(|i| jac[i] * qd[i]).sum();
        let (origin, normal) = *self
            .touch
            .get_or_insert_with(|| (point, v.try_normalize().unwrap_or(DVec3::X)));
        let depth = (point - origin).dot(normal).max(0.0);
        let rate = v.dot(normal);
        let magnitude = (c.stiffness * depth + c.damping * rate.max(0.0)).max(0.0);
        if c.breaks_at.is_some_and(|limit| magnitude > limit) {
            self.broken = true;
            return [0.0; DOF];
        }
        arm.external_force_torques(q, c.link, point, -magnitude * normal)
    }
}

/// Where a dragging cable is fixed on the base, m (world frame).
const CABLE_ANCHOR: DVec3 = DVec3::new(0.05, -0.2, 0.05);

fn cable_torques(
    arm: &ArmModel,
    q: &[f64; DOF],
    qd: &[f64; DOF],
    slack: f64,
    k: f64,
    drag: f64,
) -> [f64; DOF] {
    // The cable is clipped to the forearm just past the elbow (origin of frame 2).
    let link = 2;
    let poses = arm.forward_kinematics(q);
    let (r, o) = poses[link];
    let point = o + r * DVec3::new(0.05, 0.0, 0.0);
    let jac = arm.point_jacobian(q, link, point);
    let v: DVec3 = (0..DOF).map(|i| jac[i] * qd[i]).sum();
    let span = point - CABLE_ANCHOR;
    let stretch = span.length() - slack;
    let mut force = -drag * v;
    if stretch > 0.0 {
        force -= k * stretch * span.normalize();
    }
    arm.external_force_torques(q, link, point, force)
}
