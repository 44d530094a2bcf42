"""The twelve voraus-AD anomaly categories as changes to the engine's model (codes as
`sentinel_dataset::Category`). Each fault is drawn with a severity from its range and applied to
the model before the cycle runs; the time-bound ones (a can that slips, a cable that snags, the
collisions) act where the cycle's own motion takes the arm."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from .arm import PARKED, Cell
from .program import CARRY, HOLDING, LIFT, Cycle

CATEGORIES = {
    0: "additional_friction",
    1: "additional_axis_weight",
    2: "collision_foam",
    3: "collision_cables",
    4: "collision_cardboard",
    5: "miss_can",
    6: "losing_can",
    7: "can_weight",
    8: "entangled",
    9: "invalid_grip_position",
    10: "miscommutation",
    11: "wobbling_station",
}
NORMAL = 12


@dataclass
class Fault:
    """A drawn fault: its category and what it changes."""

    category: int
    #: The joint it acts on (friction, miscommutation), if any.
    joint: int | None = None
    #: Its size in the category's own unit (N m share, kg, m, rad, N m/rad).
    severity: float = 0.0
    #: Physics step from which it acts (losing can), if bound in time.
    onset_step: int | None = None

    @property
    def name(self) -> str:
        return CATEGORIES.get(self.category, "normal")


def draw(category: int, rng: np.random.Generator, cycle: Cycle) -> Fault:
    """A fault of `category` with a severity from its range. The ranges reach down to what
    the sensors barely resolve, so a detector's score on this source depends on how close to
    the noise it can see (not every drawn fault is meant to be obvious)."""
    if category == NORMAL:
        return Fault(NORMAL)
    lift0, carry1 = cycle.phase_window((LIFT, CARRY))
    carry0, _ = cycle.phase_window((CARRY,))
    in_carry = int(rng.uniform(carry0 + 0.25 * (carry1 - carry0), carry0 + 0.7 * (carry1 - carry0)))
    match category:
        case 0:
            return Fault(0, joint=int(rng.integers(0, 6)), severity=rng.uniform(0.3, 2.5))
        case 1:
            return Fault(1, severity=rng.uniform(0.3, 2.0))
        case 2 | 3 | 4:
            return Fault(category, severity=rng.uniform(0.005, 0.04), onset_step=in_carry)
        case 5:
            return Fault(5)
        case 6:
            return Fault(6, onset_step=int(rng.uniform(lift0, carry0 + 0.6 * (carry1 - carry0))))
        case 7:
            heavier = rng.uniform(1.2, 2.6)
            lighter = rng.uniform(0.25, 0.8)
            return Fault(7, severity=heavier if rng.random() < 0.7 else lighter)
        case 8:
            return Fault(8, severity=rng.uniform(0.0, 0.05), onset_step=in_carry)
        case 9:
            return Fault(9, severity=rng.uniform(0.02, 0.07))
        case 10:
            return Fault(10, joint=int(rng.integers(0, 6)), severity=rng.uniform(0.1, 0.6))
        case 11:
            return Fault(11, severity=rng.uniform(2.5e3, 2e4))
    raise ValueError(f"unknown category {category}")


def _point_on_path(cell: Cell, cycle: Cycle, step: int, body: str
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where `body` is at `step` of the planned motion, the horizontal direction across its
    travel (outward, away from the base) and the direction along it."""
    data = mujoco.MjData(cell.model)
    points = []
    for s in (step, min(step + 20, cycle.steps - 1)):
        data.qpos[cell.arm_dofs] = cycle.q[s]
        mujoco.mj_kinematics(cell.model, data)
        points.append(data.body(body).xpos.copy())
    across = np.cross(points[1] - points[0], [0.0, 0.0, 1.0])
    norm = np.linalg.norm(across)
    across = across / norm if norm > 1e-9 else np.array([1.0, 0.0, 0.0])
    # Outward: the arc of a turning arm bends away from an obstacle on that side.
    if np.dot(across[:2], points[0][:2]) < 0:
        across = -across
    along = np.cross([0.0, 0.0, 1.0], across)
    if np.dot(along, points[1] - points[0]) < 0:
        along = -along
    return points[0], across, along


def _align_x(direction: np.ndarray) -> np.ndarray:
    """A quaternion turning the body's x axis onto `direction` (about z only: boxes stay
    upright)."""
    yaw = np.arctan2(direction[1], direction[0])
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def apply(fault: Fault, cell: Cell, model: mujoco.MjModel, cycle: Cycle) -> None:
    """Changes `model` (this cycle's copy) as `fault` requires. Obstacles stand beside the
    path so the can meets them `severity` metres deep near the onset step and passes."""
    b, g = cell.body, cell.geom
    reach = model.geom_size[g["can_hull"]][0]
    for name in ("foam", "cardboard", "cables"):
        model.body_pos[b[name]] = PARKED
    model.tendon_lengthspring[cell.snag] = [0.0, 100.0]
    match fault.category:
        case 1:
            model.body_mass[b["strap_weight"]] = fault.severity
            model.body_inertia[b["strap_weight"]] = [2e-3 * fault.severity] * 3
        case 2:
            # A foam block, round: the can's side sinks `severity` into it and slides past.
            where, across, along = _point_on_path(cell, cycle, fault.onset_step, "can")
            r = model.geom_size[g["foam"]][0]
            model.body_pos[b["foam"]] = (
                where + along * (r + reach) + across * (r + reach - fault.severity)
            )
        case 3:
            # Cables hung from half a metre above, beside the path: their ends reach just
            # below the can, so the can brushes them far from where they hang.
            where, across, along = _point_on_path(cell, cycle, fault.onset_step, "can")
            gap = reach + model.geom_size[g["cables"]][0] - fault.severity
            model.body_pos[b["cables"]] = where + along * 0.05 + across * gap + [0, 0, 0.55]
        case 4:
            # A cardboard box whose side stands at a shallow angle to the path: the can meets
            # its edge and presses in up to `severity` unless the box gives (frictionloss).
            where, across, along = _point_on_path(cell, cycle, fault.onset_step, "can")
            half = model.geom_size[g["cardboard"]][0]
            tilt = np.arcsin(min(fault.severity / (2 * half), 0.5))
            face = along * np.cos(tilt) - across * np.sin(tilt)
            normal = across * np.cos(tilt) + along * np.sin(tilt)
            model.body_pos[b["cardboard"]] = where + across * reach + (face + normal) * half
            model.body_quat[b["cardboard"]] = _align_x(normal)
        case 8:
            # The cable goes taut `severity` after the onset and stretches from then on.
            data = mujoco.MjData(model)
            data.qpos[cell.arm_dofs] = cycle.q[fault.onset_step]
            mujoco.mj_forward(model, data)
            model.tendon_lengthspring[cell.snag] = [0.0, data.ten_length[cell.snag] + fault.severity]
        case 9:
            # Gripped off-centre: the can's centre of mass sits `severity` off the axis.
            model.body_ipos[b["can"]] = [fault.severity, 0.5 * fault.severity, 0.0]
            model.body_sameframe[b["can"]] = 0
        case 11:
            for dof in cell.station_dofs:
                model.dof_damping[dof] = 0.004 * fault.severity
                model.jnt_stiffness[model.dof_jntid[dof]] = fault.severity
        case _:
            pass


def can_mass(fault: Fault, cycle: Cycle, step: int, can_kg: float) -> float:
    """The can's mass at `step`: carried during the holding phases, as the fault allows."""
    if cycle.action[step] not in HOLDING:
        return 0.0
    match fault.category:
        case 5:
            return 0.0
        case 6 if step >= fault.onset_step:
            return 0.0
        case 7:
            return can_kg * fault.severity
    return can_kg
