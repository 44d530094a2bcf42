//! The label taxonomy of voraus-AD files and Sentinel recordings: the anomaly [`Category`] of a
//! sample and the task phase ([`Action`]) of a frame.

/// voraus-AD's `category` codes (`docs/model-spec.md`), 12 = normal operation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Category {
    /// Extra friction on one axis (a brake pad rubbing).
    AxisFriction = 0,
    /// A weight strapped to a link.
    AxisWeight = 1,
    /// Collision with a foam block: soft, well damped, long.
    CollisionFoam = 2,
    /// Collision with hanging cables: medium stiffness, brief.
    CollisionCables = 3,
    /// Collision with a cardboard box: stiff until it buckles.
    CollisionCardboard = 4,
    /// The gripper closes on nothing: no can is carried.
    MissCan = 5,
    /// The can slips out mid-move.
    LosingCan = 6,
    /// The can is heavier or lighter than usual.
    CanWeight = 7,
    /// A cable routed along the arm drags and pulls on the elbow.
    Entangled = 8,
    /// The can is gripped off-centre: its weight acts with a lever on the wrist.
    InvalidGripPosition = 9,
    /// Motor commutation angle error: torque ripple at the electrical frequency, motor side.
    Miscommutation = 10,
    /// The platform under the robot wobbles.
    WobblingStation = 11,
    /// Normal operation.
    Normal = 12,
}

impl Category {
    /// The 12 anomaly categories in code order.
    pub const ANOMALIES: [Category; 12] = [
        Category::AxisFriction,
        Category::AxisWeight,
        Category::CollisionFoam,
        Category::CollisionCables,
        Category::CollisionCardboard,
        Category::MissCan,
        Category::LosingCan,
        Category::CanWeight,
        Category::Entangled,
        Category::InvalidGripPosition,
        Category::Miscommutation,
        Category::WobblingStation,
    ];

    /// voraus-AD's name of the category.
    pub fn name(self) -> &'static str {
        match self {
            Category::AxisFriction => "additional_friction",
            Category::AxisWeight => "additional_axis_weight",
            Category::CollisionFoam => "collision_foam",
            Category::CollisionCables => "collision_cables",
            Category::CollisionCardboard => "collision_cardboard",
            Category::MissCan => "miss_can",
            Category::LosingCan => "losing_can",
            Category::CanWeight => "can_weight",
            Category::Entangled => "entangled",
            Category::InvalidGripPosition => "invalid_grip_position",
            Category::Miscommutation => "miscommutation",
            Category::WobblingStation => "wobbling_station",
            Category::Normal => "normal",
        }
    }

    /// The category of a voraus-AD code.
    pub fn from_code(code: i64) -> Option<Category> {
        Category::ANOMALIES
            .into_iter()
            .chain([Category::Normal])
            .find(|c| *c as i64 == code)
    }
}

/// Phase of the task, written as the `action` column (our codes; voraus-AD uses its own
/// numbering, which tools treat as opaque labels).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Action {
    /// From home to above the can.
    MoveToPick = 0,
    /// Down to the can.
    Descend = 1,
    /// Gripper closes (arm still).
    Grasp = 2,
    /// Up with the can.
    Lift = 3,
    /// Over to the place position.
    Carry = 4,
    /// Down to the place position.
    Place = 5,
    /// Gripper opens (arm still).
    Release = 6,
    /// Up without the can.
    Retreat = 7,
    /// Back home.
    Return = 8,
}

impl Action {
    /// Every action in code order.
    pub const ALL: [Action; 9] = [
        Action::MoveToPick,
        Action::Descend,
        Action::Grasp,
        Action::Lift,
        Action::Carry,
        Action::Place,
        Action::Release,
        Action::Retreat,
        Action::Return,
    ];

    /// The action of a code written by [`Action`] `as u8`.
    pub fn from_code(code: u8) -> Option<Action> {
        Action::ALL.get(code as usize).copied()
    }
}
