"""A robot build: the randomized physical parameters of one robot in one configuration (masses,
friction laws, controller gains, sensors, the station it stands on), drawn from a seed."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Gear ratio of every axis (harmonic drives of this class of arm).
RATIO = 101.0
#: Motor torque constant, N m/A, motor side.
KT = 0.11
#: Pole pairs of the motors (the electrical angle is pole pairs × gear ratio × joint angle).
POLE_PAIRS = 4


@dataclass(frozen=True)
class Friction:
    """One joint's friction law: Coulomb with a Stribeck hump and viscous damping, softer
    when the gearbox is warm."""

    coulomb: float  # N m
    stribeck: float  # extra static friction over Coulomb, N m
    stribeck_speed: float  # rad/s
    viscous: float  # N m s/rad
    cold_extra: float  # share added when cold, decays over a run's first cycles

    def torque(self, qd: np.ndarray | float, warmth: float) -> np.ndarray | float:
        """The friction torque opposing a joint speed `qd` (smooth through zero)."""
        scale = 1.0 + self.cold_extra * (1.0 - warmth)
        level = self.coulomb + self.stribeck * np.exp(-((qd / self.stribeck_speed) ** 2))
        return -scale * (level * np.tanh(qd / 0.005) + self.viscous * qd)


@dataclass(frozen=True)
class Sensor:
    """One torque sensor: gain, offset (a thermal part that settles over a run's first cycles
    and a slow walk from cycle to cycle), coloured noise and the converter's quantization
    step."""

    gain: float
    offset: float
    #: Offset a cold sensor adds, settling over a run's first cycles (thermal), N m.
    thermal: float
    drift_per_cycle: float
    noise: float
    noise_colour: float  # AR(1) coefficient of the noise
    step: float


@dataclass(frozen=True)
class Build:
    """Everything random about one robot."""

    arm: str
    link_mass_scale: list[float]
    gripper_kg: float
    can_kg: float
    armature: list[float]
    friction: list[Friction]
    #: The controller's knowledge of the friction: this share of the true law.
    friction_known: float
    kp: np.ndarray
    kd: np.ndarray
    sensors_a: list[Sensor]
    sensors_b: list[Sensor]
    station_stiffness: float
    station_damping: float
    #: Standard deviation of the sample instant, s (the drive's timing jitter).
    timing_jitter_s: float
    warmup_cycles: float
    extra: dict = field(default_factory=dict)


def draw(arm: str, rng: np.random.Generator, *, sensor_noise: float, stribeck: float,
         station_stiffness: float) -> Build:
    """A random build of `arm`: each parameter within the range a factory's spread allows."""
    big = np.array([1, 1, 1, 0, 0, 0], dtype=bool)
    scale = 2.2 if arm == "ur10" else 1.0

    def friction(k: int) -> Friction:
        coulomb = rng.uniform(2.0, 4.5) * scale if big[k] else rng.uniform(0.4, 1.2)
        return Friction(
            coulomb=coulomb,
            stribeck=coulomb * rng.uniform(0.0, stribeck),
            stribeck_speed=rng.uniform(0.02, 0.12),
            viscous=(rng.uniform(1.5, 4.0) * scale if big[k] else rng.uniform(0.2, 0.8)),
            cold_extra=rng.uniform(0.05, 0.25),
        )

    def sensor(k: int) -> Sensor:
        full_scale = 1.0 if big[k] else 0.3
        return Sensor(
            gain=rng.normal(1.0, 0.015),
            offset=rng.normal(0.0, 0.3) * full_scale,
            thermal=rng.normal(0.0, 0.15) * full_scale,
            drift_per_cycle=rng.uniform(0.001, 0.006) * full_scale,
            noise=rng.uniform(0.5, 1.5) * sensor_noise * full_scale,
            noise_colour=rng.uniform(0.3, 0.95),
            step=rng.choice([0.005, 0.01, 0.02]) * full_scale,
        )

    inertia = np.array([2.2, 2.6, 0.9, 0.18, 0.16, 0.1]) * (3.0 if arm == "ur10" else 1.0)
    armature = np.array([0.35, 0.35, 0.3, 0.08, 0.08, 0.06]) * rng.uniform(0.85, 1.15, 6)
    wn = rng.uniform(18.0, 35.0)
    zeta = rng.uniform(0.7, 1.0)
    total = inertia + armature
    return Build(
        arm=arm,
        link_mass_scale=list(rng.uniform(0.95, 1.05, 6)),
        gripper_kg=rng.uniform(0.7, 1.1),
        can_kg=rng.uniform(0.33, 0.5),
        armature=list(armature),
        friction=[friction(k) for k in range(6)],
        friction_known=rng.uniform(0.6, 0.95),
        kp=wn * wn * total,
        kd=2.0 * zeta * wn * total,
        sensors_a=[sensor(k) for k in range(6)],
        sensors_b=[sensor(k) for k in range(6)],
        station_stiffness=station_stiffness * rng.uniform(0.8, 1.25),
        station_damping=station_stiffness * rng.uniform(0.006, 0.012),
        timing_jitter_s=rng.uniform(0.0001, 0.0005),
        warmup_cycles=rng.uniform(5.0, 20.0),
    )
