//! The 12 anomaly categories of voraus-AD, each as a physical mechanism with a severity.

use glam::DVec3;
use rand::Rng;

use crate::arm::DOF;

pub use sentinel_dataset::Category;

/// Contact model of a collision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    /// When the tool first touches the object, s into the cycle.
    pub start_s: f64,
    /// How long it stays in contact before the object gives way or is pushed aside, s.
    pub duration_s: f64,
    /// Stiffness, N/m.
    pub stiffness: f64,
    /// Damping, N s/m.
    pub damping: f64,
    /// Force above which the object buckles and the force collapses (cardboard), N.
    pub breaks_at: Option<f64>,
    /// Which link touches (4 = the wrist, 2 = the forearm).
    pub link: usize,
}

/// A concrete anomaly for one cycle: category, severity in (0, 1] and its drawn parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Anomaly {
    /// Extra bearing friction, multiplying it on `axis`.
    AxisFriction {
        /// Joint index.
        axis: usize,
        /// Extra Coulomb friction, N m.
        extra_coulomb: f64,
        /// Extra viscous friction, N m s/rad.
        extra_viscous: f64,
    },
    /// A point mass on `link`.
    AxisWeight {
        /// Link index.
        link: usize,
        /// kg
        mass: f64,
        /// In the link frame, m.
        at: DVec3,
    },
    /// A collision (foam, cables or cardboard).
    Collision {
        /// Which of the three.
        category: Category,
        /// Its contact.
        contact: Contact,
    },
    /// No can is lifted.
    MissCan,
    /// The can drops at this fraction of the carry phase.
    LosingCan {
        /// 0..1 of the carry segment.
        at_fraction: f64,
    },
    /// The can's mass is multiplied.
    CanWeight {
        /// e.g. 1.6 or 0.5.
        factor: f64,
    },
    /// A cable pulling the elbow towards an anchor on the base.
    Entangled {
        /// Slack length before it pulls, m.
        slack_m: f64,
        /// Stiffness once taut, N/m.
        stiffness: f64,
        /// Drag coefficient along the arm, N s/m.
        drag: f64,
    },
    /// The can's centre of mass is offset from the gripper axis (flange frame), m.
    InvalidGripPosition {
        /// Offset in the flange frame, m.
        offset: DVec3,
    },
    /// Phase-error ripple on `axis`, motor side.
    Miscommutation {
        /// Joint index.
        axis: usize,
        /// Ripple amplitude, N m.
        amplitude: f64,
    },
    /// Horizontal base oscillation.
    WobblingStation {
        /// Displacement amplitude, m.
        amplitude_m: f64,
        /// Frequency, Hz.
        frequency_hz: f64,
        /// Direction in the floor plane, rad.
        heading: f64,
    },
}

impl Anomaly {
    /// The voraus-AD category.
    pub fn category(&self) -> Category {
        match self {
            Anomaly::AxisFriction { .. } => Category::AxisFriction,
            Anomaly::AxisWeight { .. } => Category::AxisWeight,
            Anomaly::Collision { category, .. } => *category,
            Anomaly::MissCan => Category::MissCan,
            Anomaly::LosingCan { .. } => Category::LosingCan,
            Anomaly::CanWeight { .. } => Category::CanWeight,
            Anomaly::Entangled { .. } => Category::Entangled,
            Anomaly::InvalidGripPosition { .. } => Category::InvalidGripPosition,
            Anomaly::Miscommutation { .. } => Category::Miscommutation,
            Anomaly::WobblingStation { .. } => Category::WobblingStation,
        }
    }

    /// Draws an anomaly of `category` at `severity` (0 < s <= 1; the dataset draws s
    /// uniformly, so some samples are subtle). `carry` is the carry segment's time window.
    pub fn draw<R: Rng>(
        category: Category,
        severity: f64,
        carry: (f64, f64),
        rng: &mut R,
    ) -> Option<Anomaly> {
        let s = severity.clamp(0.01, 1.0);
        let contact =
            |rng: &mut R, duration: f64, stiffness: f64, damping: f64, breaks: Option<f64>| {
                let start = rng.gen_range(carry.0 + 0.2..carry.1 - 0.6);
                Contact {
                    start_s: start,
                    duration_s: duration,
                    stiffness,
                    damping,
                    breaks_at: breaks,
                    link: if rng.gen_bool(0.7) { 4 } else { 2 },
                }
            };
        Some(match category {
            Category::Normal => return None,
            Category::AxisFriction => Anomaly::AxisFriction {
                axis: rng.gen_range(0..3),
                extra_coulomb: 0.8 * s,
                extra_viscous: 1.5 * s,
            },
            Category::AxisWeight => Anomaly::AxisWeight {
                link: rng.gen_range(2..DOF),
                mass: 0.05 + 0.45 * s,
                at: DVec3::new(0.0, 0.0, 0.03),
            },
            Category::CollisionFoam => Anomaly::Collision {
                category,
                contact: contact(rng, 0.5, 300.0 * s, 25.0 * s, None),
            },
            Category::CollisionCables => Anomaly::Collision {
                category,
                contact: contact(rng, 0.25, 500.0 * s, 5.0 * s, None),
            },
            Category::CollisionCardboard => Anomaly::Collision {
                category,
                contact: contact(rng, 0.4, 2000.0 * s, 10.0 * s, Some(4.0 + 10.0 * s)),
            },
            Category::MissCan => Anomaly::MissCan,
            Category::LosingCan => Anomaly::LosingCan {
                at_fraction: rng.gen_range(0.1..0.9),
            },
            Category::CanWeight => Anomaly::CanWeight {
                factor: if rng.gen_bool(0.5) {
                    1.0 + 0.8 * s
                } else {
                    1.0 - 0.5 * s
                },
            },
            Category::Entangled => Anomaly::Entangled {
                slack_m: 0.55 - 0.1 * s,
                stiffness: 150.0 * s,
                drag: 8.0 * s,
            },
            Category::InvalidGripPosition => Anomaly::InvalidGripPosition {
                offset: DVec3::new(0.01 + 0.04 * s, rng.gen_range(-0.02..0.02), 0.02 * s),
            },
            Category::Miscommutation => Anomaly::Miscommutation {
                axis: rng.gen_range(0..DOF),
                amplitude: 0.05 + 0.4 * s,
            },
            Category::WobblingStation => Anomaly::WobblingStation {
                amplitude_m: 0.0002 + 0.0012 * s,
                frequency_hz: rng.gen_range(1.5..4.0),
                heading: rng.gen_range(0.0..std::f64::consts::TAU),
            },
        })
    }
}
