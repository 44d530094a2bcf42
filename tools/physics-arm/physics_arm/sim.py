"""One cycle in the engine: the drive's controller (feed-forward from its own nominal model plus a
PD loop) commands the motors, friction and faults act in the dynamics, and the joint-side torque
each of two sensors measures is what the gearbox output transmits. Recorded at the output
rate with the drive's timing jitter, then passed through the sensor models."""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np

from . import faults
from .arm import Cell
from .build import KT, POLE_PAIRS, RATIO, Build, Sensor
from .program import HOLDING, Cycle

#: Physics step, s (1 kHz: the commutation ripple of a miscommutated motor stays resolved).
DT = 0.001
#: Inverse dynamics of the controller's model every this many steps (linear in between).
FF_EVERY = 5


@dataclass
class Recorded:
    """One cycle at the output rate: physical quantities before the sensor models."""

    time: np.ndarray
    action: np.ndarray
    target_q: np.ndarray
    target_qd: np.ndarray
    target_qdd: np.ndarray
    target_torque: np.ndarray  # feed-forward
    commanded: np.ndarray  # feed-forward + PD: the drive's motor torque
    delivered: np.ndarray  # what the motor produced
    joint_torque: np.ndarray  # transmitted by the gearbox output
    q: np.ndarray
    qd: np.ndarray
    inertia: np.ndarray  # the controller's diagonal inertia estimate
    motor_id: np.ndarray  # d-axis current of a miscommutated motor, A


class Robot:
    """One robot of a build: its cell in the engine and the controller's nominal model."""

    def __init__(self, build: Build):
        self.build = build
        self.cell = Cell.build(
            build.arm,
            link_mass_scale=build.link_mass_scale,
            gripper_kg=build.gripper_kg,
            armature=build.armature,
            timestep=DT,
        )
        for dof in self.cell.station_dofs:
            self.cell.model.dof_damping[dof] = build.station_damping
            self.cell.model.jnt_stiffness[self.cell.model.dof_jntid[dof]] = build.station_stiffness
        # The controller's model: catalogue masses, its configured gripper, rigid mount.
        self.nominal = Cell.build(
            build.arm,
            link_mass_scale=[1.0] * 6,
            gripper_kg=build.gripper_kg * 1.02,
            armature=build.armature,
            timestep=DT,
        )
        self.qadr = np.array(
            [self.cell.model.jnt_qposadr[self.cell.model.joint(n).id] for n in self.cell.joint_names]
        )

    def feed_forward(self, cycle: Cycle) -> tuple[np.ndarray, np.ndarray]:
        """The controller's torques for the planned motion (its nominal model, the can it
        expects, the share of friction it knows) and its diagonal inertia estimate."""
        m, cell = self.nominal.model, self.nominal
        data = mujoco.MjData(m)
        can = cell.body["can"]
        idx = np.arange(0, cycle.steps + FF_EVERY, FF_EVERY).clip(max=cycle.steps - 1)
        ff = np.empty((len(idx), 6))
        inertia = np.empty((len(idx), 6))
        full = np.zeros((m.nv, m.nv))
        for i, s in enumerate(idx):
            m.body_mass[can] = self.build.can_kg if cycle.action[s] in HOLDING else 1e-6
            data.qpos[self.qadr] = cycle.q[s]
            data.qvel[cell.arm_dofs] = cycle.qd[s]
            data.qacc[:] = 0.0
            data.qacc[cell.arm_dofs] = cycle.qdd[s]
            mujoco.mj_inverse(m, data)
            ff[i] = data.qfrc_inverse[cell.arm_dofs]
            mujoco.mj_fullM(m, data, full)
            inertia[i] = np.diag(full)[cell.arm_dofs]
        steps = np.arange(cycle.steps)
        ff_steps = np.column_stack([np.interp(steps, idx, ff[:, k]) for k in range(6)])
        known = self.build.friction_known
        for k, law in enumerate(self.build.friction):
            ff_steps[:, k] -= known * law.torque(cycle.qd[:, k], warmth=1.0)
        return ff_steps, np.column_stack([np.interp(steps, idx, inertia[:, k]) for k in range(6)])

    def run(self, cycle: Cycle, fault: faults.Fault, *, warmth: float, rate: float,
            rng: np.random.Generator) -> Recorded:
        """Runs `cycle` with `fault` (NORMAL for none) and records it at `rate` Hz."""
        b = self.build
        model = copy.copy(self.cell.model)
        cell = self.cell
        faults.apply(fault, cell, model, cycle)
        data = mujoco.MjData(model)
        data.qpos[self.qadr] = cycle.q[0]
        mujoco.mj_forward(model, data)
        ff, inertia = self.feed_forward(cycle)
        dofs, can = cell.arm_dofs, cell.body["can"]
        armature = np.array(b.armature)
        laws = b.friction
        # Additional friction rubs on the link side (a pad on the housing), where the joint's
        # torque sensors see it; the gear friction of `laws` stays on the motor side.
        rub = np.zeros(6)
        if fault.category == 0:
            law = laws[fault.joint]
            rub[fault.joint] = fault.severity * (law.coulomb + law.stribeck)
        coulomb = np.array([l.coulomb for l in laws])
        stribeck = np.array([l.stribeck for l in laws])
        stribeck_speed = np.array([l.stribeck_speed for l in laws])
        viscous = np.array([l.viscous for l in laws])
        cold = 1.0 + np.array([l.cold_extra for l in laws]) * (1.0 - warmth)

        n = cycle.steps
        commanded = np.empty((n, 6))
        delivered = np.empty((n, 6))
        transmitted = np.empty((n, 6))
        q_log = np.empty((n, 6))
        qd_log = np.empty((n, 6))
        id_log = np.zeros((n, 6))
        can_now = None
        for s in range(n):
            q = data.qpos[self.qadr]
            qd = data.qvel[dofs]
            cmd = ff[s] + b.kp * (cycle.q[s] - q) + b.kd * (cycle.qd[s] - qd)
            out = cmd.copy()
            if fault.category == 10:
                j = fault.joint
                angle = POLE_PAIRS * RATIO * q[j]
                # The commutation angle is off by `severity` rad: less torque per amp, and
                # a ripple at the electrical frequency.
                out[j] = cmd[j] * np.cos(fault.severity) + abs(cmd[j]) * np.sin(fault.severity) * np.sin(angle)
                id_log[s, j] = cmd[j] * np.sin(fault.severity) / (RATIO * KT)
            friction = -cold * (
                (coulomb + stribeck * np.exp(-((qd / stribeck_speed) ** 2))) * np.tanh(qd / 0.005)
                + viscous * qd
            )
            mass = faults.can_mass(fault, cycle, s, b.can_kg)
            if mass != can_now:
                model.body_mass[can] = max(mass, 1e-6)
                model.body_inertia[can] = [max(mass, 1e-6) * 1e-3] * 3
                can_now = mass
            data.ctrl[:] = out
            data.qfrc_applied[dofs] = friction - rub * np.tanh(qd / 0.005)
            mujoco.mj_step(model, data)
            commanded[s] = cmd
            delivered[s] = out
            # The gearbox output carries the motor's torque less the rotor's own inertia and
            # the gear friction; what the links and any contact push back is in qacc.
            transmitted[s] = out + friction - armature * data.qacc[dofs]
            q_log[s] = data.qpos[self.qadr]
            qd_log[s] = data.qvel[dofs]
        return self._record(cycle, rate, rng, ff, inertia, commanded, delivered, transmitted,
                            q_log, qd_log, id_log)

    def _record(self, cycle, rate, rng, ff, inertia, commanded, delivered, transmitted, q, qd,
                motor_id) -> Recorded:
        """Samples the cycle at `rate` Hz: the drive's sample instant jitters, torques are the
        mean over each sample period (the drive's anti-alias filter), positions instants."""
        per = int(round(1.0 / (rate * DT)))
        frames = cycle.steps // per
        nominal = (np.arange(frames) + 1) * per - 1
        jitter = np.rint(rng.normal(0.0, self.build.timing_jitter_s, frames) / DT).astype(int)
        at = np.clip(nominal + jitter, per - 1, cycle.steps - 1)

        def mean(x: np.ndarray) -> np.ndarray:
            return np.stack([x[i - per + 1 : i + 1].mean(axis=0) for i in at])

        return Recorded(
            time=np.arange(frames) / rate,
            action=cycle.action[at],
            target_q=cycle.q[at],
            target_qd=cycle.qd[at],
            target_qdd=cycle.qdd[at],
            target_torque=ff[at],
            commanded=mean(commanded),
            delivered=mean(delivered),
            joint_torque=mean(transmitted),
            q=q[at],
            qd=qd[at],
            inertia=inertia[at],
            motor_id=motor_id[at],
        )


def measure(true: np.ndarray, sensor: Sensor, offset: float, rng: np.random.Generator) -> np.ndarray:
    """What one torque sensor reports of `true`: gain, this cycle's offset, coloured noise and
    quantization."""
    white = rng.normal(0.0, sensor.noise * np.sqrt(1 - sensor.noise_colour**2), len(true))
    noise = np.empty_like(true)
    state = rng.normal(0.0, sensor.noise)
    for i, w in enumerate(white):
        state = sensor.noise_colour * state + w
        noise[i] = state
    value = sensor.gain * true + offset + noise
    return np.round(value / sensor.step) * sensor.step
