"""The pick-and-place cycle: joint-space waypoints joined by minimum-jerk segments, each labelled
with its task phase (the `action` codes of `sentinel_dataset::Action`, 0-8), varied between
cycles (pick and place spots, tempo) and between builds (the program itself)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MOVE_TO_PICK, DESCEND, GRASP, LIFT, CARRY, PLACE, RELEASE, RETREAT, RETURN = range(9)

#: Phases during which the can is in the gripper (a normal cycle).
HOLDING = (LIFT, CARRY, PLACE)


@dataclass(frozen=True)
class Program:
    """A cell's program: where it picks and places (joint space, rad) and how fast (s)."""

    home: np.ndarray
    pick_above: np.ndarray
    pick_down: np.ndarray
    place_above: np.ndarray
    place_down: np.ndarray
    #: Durations of the nine phases, s.
    durations: tuple[float, ...]

    @staticmethod
    def variant(rng: np.random.Generator, spread: float) -> "Program":
        """A program of this family: pick and place spots `spread` rad around the nominal
        ones, phase durations within ±20 % × spread of nominal."""
        home = np.array([0.0, -1.75, 1.55, -1.4, -1.5708, 0.0])

        def spot(pan: float, lift: float, elbow: float) -> tuple[np.ndarray, np.ndarray]:
            jitter = rng.normal(0.0, spread, 6) * np.array([1.0, 0.4, 0.4, 0.4, 0.2, 1.0])
            above = np.array([pan, -1.35 + lift, 1.65 + elbow, -1.85, -1.5708, pan]) + jitter
            down = above + np.array([0.0, 0.22, -0.18, -0.04, 0.0, 0.0])
            return above, down

        pick_above, pick_down = spot(0.9, 0.0, 0.0)
        place_above, place_down = spot(-0.8, -0.05, 0.08)
        nominal = np.array([1.6, 0.9, 0.5, 0.9, 2.4, 0.9, 0.5, 0.9, 1.6])
        durations = nominal * (1.0 + rng.uniform(-0.2, 0.2, 9) * spread / 0.1)
        return Program(home, pick_above, pick_down, place_above, place_down, tuple(durations))


@dataclass
class Cycle:
    """One cycle's planned motion at the physics step: targets and their phase."""

    q: np.ndarray  # (steps, 6)
    qd: np.ndarray
    qdd: np.ndarray
    action: np.ndarray  # (steps,) phase codes
    dt: float

    @property
    def steps(self) -> int:
        return len(self.action)

    def phase_window(self, phases: tuple[int, ...]) -> tuple[int, int]:
        """First and last step (exclusive) of the given phases."""
        idx = np.flatnonzero(np.isin(self.action, phases))
        return int(idx[0]), int(idx[-1]) + 1


def _min_jerk(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """s, ds/dτ, d²s/dτ² of the minimum-jerk profile at n points of τ in [0, 1)."""
    t = np.arange(n) / n
    s = 10 * t**3 - 15 * t**4 + 6 * t**5
    ds = 30 * t**2 - 60 * t**3 + 30 * t**4
    dds = 60 * t - 180 * t**2 + 120 * t**3
    return s, ds, dds


def plan(program: Program, rng: np.random.Generator, dt: float, *, spot_jitter: float,
         tempo_jitter: float) -> Cycle:
    """This cycle's motion: the program's spots moved by up to `spot_jitter` rad (where the
    can stands differs), each phase's duration by `tempo_jitter` (the cell's timing)."""

    def moved(q: np.ndarray) -> np.ndarray:
        return q + rng.normal(0.0, spot_jitter, 6) * np.array([1.0, 0.5, 0.5, 0.5, 0.2, 1.0])

    pick_shift = moved(np.zeros(6))
    place_shift = moved(np.zeros(6))
    poses = [
        program.home,
        program.pick_above + pick_shift,
        program.pick_down + pick_shift,
        program.pick_down + pick_shift,
        program.pick_above + pick_shift,
        program.place_above + place_shift,
        program.place_down + place_shift,
        program.place_down + place_shift,
        program.place_above + place_shift,
        program.home,
    ]
    qs, qds, qdds, actions = [], [], [], []
    for phase in range(9):
        duration = program.durations[phase] * (1.0 + rng.uniform(-tempo_jitter, tempo_jitter))
        n = max(2, int(round(duration / dt)))
        a, b = poses[phase], poses[phase + 1]
        s, ds, dds = _min_jerk(n)
        qs.append(a + np.outer(s, b - a))
        qds.append(np.outer(ds, b - a) / (n * dt))
        qdds.append(np.outer(dds, b - a) / (n * dt) ** 2)
        actions.append(np.full(n, phase, dtype=np.uint8))
    return Cycle(np.vstack(qs), np.vstack(qds), np.vstack(qdds), np.concatenate(actions), dt)
