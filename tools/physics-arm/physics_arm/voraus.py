"""Recorded cycles as voraus-AD parquet: the column names, order and dtypes that
`sentinel_dataset::voraus` documents (7 meta columns, 4 robot signals, 21 signals per axis).

The two torque sensors, the joint encoders and the currents come from the engine through the
sensor models; signals a drive reports from its own state (targets, its inertia estimate, motor
side positions) are the controller's values; electrical quantities follow from torque and speed
by the motor constants of `build`."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .build import KT, RATIO
from .sim import Recorded

AXIS_SIGNALS = [
    "target_position", "target_velocity", "target_acceleration", "target_torque",
    "computed_inertia", "computed_torque", "motor_position", "motor_velocity",
    "joint_position", "joint_velocity", "motor_torque", "torque_sensor_a", "torque_sensor_b",
    "motor_iq", "motor_id", "power_motor_el", "power_motor_mech", "power_load_mech",
    "motor_voltage", "supply_voltage", "brake_voltage",
]
ROBOT_SIGNALS = ["robot_voltage", "robot_current", "io_current", "system_current"]
META = [
    ("time", pa.float64()), ("sample", pa.int64()), ("anomaly", pa.bool_()),
    ("category", pa.int64()), ("setting", pa.int64()), ("action", pa.uint8()),
    ("active", pa.int64()),
]
#: Winding resistance, Ω; bus and brake voltages, V; tool and controller currents, A.
WINDING_OHM, BUS_V, BRAKE_V, IO_CURRENT, IDLE_CURRENT = 0.35, 48.0, 24.0, 0.12, 0.9
#: Encoder resolution (joint side, 20 bits a turn).
ENCODER_STEP = 2 * np.pi / 2**20

SCHEMA = pa.schema(
    META
    + [(n, pa.float64()) for n in ROBOT_SIGNALS]
    + [(f"{s}_{a}", pa.float64()) for a in range(1, 7) for s in AXIS_SIGNALS]
)


def columns(rec: Recorded, sensor_a: np.ndarray, sensor_b: np.ndarray, *, sample: int,
            category: int, setting: int) -> dict[str, np.ndarray]:
    """One sample's columns from its recording and its two measured torques per axis."""
    n = len(rec.time)
    q = np.round(rec.q / ENCODER_STEP) * ENCODER_STEP
    iq = rec.delivered / (RATIO * KT)
    mech = rec.delivered * rec.qd
    el = mech + 1.5 * WINDING_OHM * iq**2
    out = {
        "time": rec.time,
        "sample": np.full(n, sample, dtype=np.int64),
        "anomaly": np.full(n, category != 12),
        "category": np.full(n, category, dtype=np.int64),
        "setting": np.full(n, setting, dtype=np.int64),
        "action": rec.action.astype(np.uint8),
        "active": np.ones(n, dtype=np.int64),
    }
    current = IDLE_CURRENT + np.clip(el, 0.0, None).sum(axis=1) / BUS_V
    out |= {
        "robot_voltage": BUS_V - 0.05 * current,
        "robot_current": current,
        "io_current": np.full(n, IO_CURRENT),
        "system_current": current + IO_CURRENT,
    }
    for k in range(6):
        a = k + 1
        out |= {
            f"target_position_{a}": rec.target_q[:, k],
            f"target_velocity_{a}": rec.target_qd[:, k],
            f"target_acceleration_{a}": rec.target_qdd[:, k],
            f"target_torque_{a}": rec.target_torque[:, k],
            f"computed_inertia_{a}": rec.inertia[:, k],
            f"computed_torque_{a}": rec.commanded[:, k],
            f"motor_position_{a}": q[:, k] * RATIO,
            f"motor_velocity_{a}": rec.qd[:, k] * RATIO,
            f"joint_position_{a}": q[:, k],
            f"joint_velocity_{a}": rec.qd[:, k],
            f"motor_torque_{a}": rec.commanded[:, k],
            f"torque_sensor_a_{a}": sensor_a[:, k],
            f"torque_sensor_b_{a}": sensor_b[:, k],
            f"motor_iq_{a}": iq[:, k],
            f"motor_id_{a}": rec.motor_id[:, k],
            f"power_motor_el_{a}": el[:, k],
            f"power_motor_mech_{a}": mech[:, k],
            f"power_load_mech_{a}": sensor_a[:, k] * rec.qd[:, k],
            f"motor_voltage_{a}": np.clip(
                WINDING_OHM * iq[:, k] + KT * rec.qd[:, k] * RATIO, -BUS_V, BUS_V
            ),
            f"supply_voltage_{a}": np.full(n, BUS_V),
            f"brake_voltage_{a}": np.full(n, BRAKE_V),
        }
    return out


class Writer:
    """A voraus-AD parquet file written one sample (one row group) at a time."""

    def __init__(self, path):
        self._writer = pq.ParquetWriter(path, SCHEMA, compression="snappy")

    def write(self, cols: dict[str, np.ndarray]) -> None:
        self._writer.write_table(pa.table(cols, schema=SCHEMA))

    def close(self) -> None:
        self._writer.close()
