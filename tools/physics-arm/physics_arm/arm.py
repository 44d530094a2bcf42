"""The arm in MuJoCo: a published 6-axis arm description (example-robot-data's URDFs) turned into
an MJCF model with what a work cell adds: a gripper and the can it carries, a station the robot
stands on, a strap-on weight, obstacles for the three collisions and a cable that can snag.

Everything a fault changes is a body, joint, geom or tendon of this model whose parameters are
set at run time (masses, stiffness, positions, tendon ranges): the fault happens in the
dynamics, never on the signals afterwards.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

#: The arms this generator knows, by the URDF file of example-robot-data's `ur_description`.
ARMS = {
    "ur5": "ur5_robot.urdf",
    "ur10": "ur10_robot.urdf",
}

#: Capsule radii of the links, m (the UR family's tube diameters, roughly).
LINK_RADIUS = {
    "shoulder_link": 0.060,
    "upper_arm_link": 0.055,
    "forearm_link": 0.045,
    "wrist_1_link": 0.040,
    "wrist_2_link": 0.040,
    "wrist_3_link": 0.035,
}

#: Where obstacles wait while no collision is injected: far below the floor.
PARKED = (0.0, 0.0, -10.0)


def description_dir() -> Path:
    """example-robot-data's `ur_description` folder, from the installed PyPI package (cmeel
    layout; the package has no Python module to import). Never downloaded at run time."""
    from importlib import metadata

    try:
        files = metadata.files("example-robot-data") or []
    except metadata.PackageNotFoundError as e:
        raise FileNotFoundError(
            "example-robot-data is not installed (python3 -m pip install example-robot-data)"
        ) from e
    for f in files:
        if f.name == "ur5_robot.urdf":
            return Path(f.locate()).resolve().parent.parent
    raise FileNotFoundError("example-robot-data is installed but has no ur_description")


def _floats(text: str | None, default: str = "0 0 0") -> list[float]:
    return [float(v) for v in (text or default).split()]


def _rpy_to_quat(r: float, p: float, y: float) -> list[float]:
    """URDF's fixed-axis roll-pitch-yaw as a MuJoCo quaternion (w, x, y, z)."""
    cr, sr = math.cos(r / 2), math.sin(r / 2)
    cp, sp = math.cos(p / 2), math.sin(p / 2)
    cy, sy = math.cos(y / 2), math.sin(y / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


@dataclass
class Link:
    """One moving link of the chain, as the URDF states it."""

    name: str
    joint: str
    pos: list[float]
    quat: list[float]
    axis: list[float]
    mass: float
    com: list[float]
    inertia: list[float]  # ixx iyy izz ixy ixz iyz
    effort: float


def read_chain(urdf: Path) -> list[Link]:
    """The revolute chain from the base to the flange, in order."""
    root = ET.parse(urdf).getroot()
    links = {l.get("name"): l for l in root.findall("link")}
    joints = [j for j in root.findall("joint") if j.get("type") == "revolute"]
    chain = []
    for j in joints:
        child = j.find("child").get("link")
        origin = j.find("origin")
        inertial = links[child].find("inertial")
        i = inertial.find("inertia").attrib
        chain.append(
            Link(
                name=child,
                joint=j.get("name"),
                pos=_floats(origin.get("xyz")),
                quat=_rpy_to_quat(*_floats(origin.get("rpy"))),
                axis=_floats(j.find("axis").get("xyz"), "0 0 1"),
                mass=float(inertial.find("mass").get("value")),
                com=_floats(inertial.find("origin").get("xyz")),
                inertia=[float(i[k]) for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")],
                effort=float(j.find("limit").get("effort")),
            )
        )
    if len(chain) != 6:
        raise ValueError(f"{urdf}: {len(chain)} revolute joints, expected 6")
    return chain


def _v(values) -> str:
    return " ".join(f"{v:.9g}" for v in values)


def mjcf(arm: str, *, link_mass_scale: list[float], gripper_kg: float, armature: list[float],
         timestep: float) -> str:
    """The work cell's MJCF: station, arm (masses scaled per link), gripper, can, strap weight,
    obstacles and the snag cable."""
    chain = read_chain(description_dir() / "urdf" / ARMS[arm])
    body_xml = []
    closes = 0
    for k, link in enumerate(chain):
        nxt = chain[k + 1].pos if k + 1 < len(chain) else [0.0, 0.0823, 0.0]
        r = LINK_RADIUS.get(link.name, 0.04)
        mass = link.mass * link_mass_scale[k]
        inertia = [v * link_mass_scale[k] for v in link.inertia]
        body_xml.append(
            f'<body name="{link.name}" pos="{_v(link.pos)}" quat="{_v(link.quat)}">'
            f'<joint name="{link.joint}" axis="{_v(link.axis)}" armature="{armature[k]:.6g}"/>'
            f'<inertial pos="{_v(link.com)}" mass="{mass:.6g}" fullinertia="{_v(inertia)}"/>'
            f'<geom name="{link.name}_hull" type="capsule" size="{r}" fromto="0 0 0 {_v(nxt)}" '
            f'contype="1" conaffinity="0" mass="0"/>'
        )
        closes += 1
        if link.name == "forearm_link":
            body_xml.append(
                '<site name="snag_point" pos="0 0 0.2" size="0.01"/>'
                '<body name="strap_weight" pos="0 0.05 0.2">'
                '<inertial pos="0 0 0" mass="1e-6" diaginertia="1e-9 1e-9 1e-9"/></body>'
            )
    # The gripper at the flange (wrist_3's +y), the can in its fingers further out.
    body_xml.append(
        f'<body name="gripper" pos="0 0.0823 0" quat="{_v(_rpy_to_quat(-math.pi / 2, 0, 0))}">'
        f'<inertial pos="0 0 0.05" mass="{gripper_kg:.6g}" diaginertia="0.002 0.002 0.001"/>'
        '<geom name="gripper_hull" type="capsule" size="0.04" fromto="0 0 0 0 0 0.12" '
        'contype="1" conaffinity="0" mass="0"/>'
        '<body name="can" pos="0 0 0.16">'
        '<inertial pos="0 0 0" mass="1e-6" diaginertia="1e-9 1e-9 1e-9"/>'
        '<geom name="can_hull" type="cylinder" size="0.033 0.06" contype="1" conaffinity="0" '
        'mass="0"/></body></body>'
    )
    arm_xml = "".join(body_xml) + "</body>" * closes
    parked = _v(PARKED)
    return f"""<mujoco model="{arm}-cell">
  <option timestep="{timestep}" integrator="implicitfast" gravity="0 0 -9.81"/>
  <size memory="4M"/>
  <worldbody>
    <site name="snag_anchor" pos="-0.4 -0.6 0.1" size="0.01"/>
    <body name="station" pos="0 0 0">
      <joint name="station_roll" type="hinge" axis="1 0 0" stiffness="3e5" damping="3e3"/>
      <joint name="station_pitch" type="hinge" axis="0 1 0" stiffness="3e5" damping="3e3"/>
      <inertial pos="0 0 -0.05" mass="40" diaginertia="1.5 1.5 2"/>
      <body name="base" pos="0 0 0.0">
        <inertial pos="0 0 0" mass="4" diaginertia="0.0044 0.0044 0.0072"/>
        {arm_xml}
      </body>
    </body>
    <!-- Obstacles: light bodies on springs, so what pushes back on the arm is the obstacle's
         own compliance in physical units (N/m), not the contact solver's. -->
    <body name="foam" pos="{parked}">
      <joint name="foam_give_x" type="slide" axis="1 0 0" stiffness="400" damping="40"/>
      <joint name="foam_give_y" type="slide" axis="0 1 0" stiffness="400" damping="40"/>
      <inertial pos="0 0 0" mass="0.1" diaginertia="4e-4 4e-4 4e-4"/>
      <geom name="foam" type="cylinder" size="0.08 0.08" contype="0" conaffinity="1"
            friction="0.4" mass="0"/>
    </body>
    <body name="cardboard" pos="{parked}">
      <joint name="cardboard_give_x" type="slide" axis="1 0 0" stiffness="2500" damping="30"
             frictionloss="25"/>
      <joint name="cardboard_give_y" type="slide" axis="0 1 0" stiffness="2500" damping="30"
             frictionloss="25"/>
      <inertial pos="0 0 0" mass="0.3" diaginertia="2e-3 2e-3 2e-3"/>
      <geom name="cardboard" type="box" size="0.1 0.1 0.1" contype="0" conaffinity="1"
            friction="0.3" mass="0"/>
    </body>
    <body name="cables" pos="{parked}">
      <joint name="cables_swing" type="ball" damping="0.05" stiffness="1.5" armature="0.002"/>
      <inertial pos="0 0 -0.3" mass="0.2" diaginertia="0.006 0.006 0.00005"/>
      <geom name="cables" type="capsule" size="0.012" fromto="0 0 0 0 0 -0.6" contype="0"
            conaffinity="1" friction="0.3" mass="0"/>
    </body>
  </worldbody>
  <tendon>
    <spatial name="snag" stiffness="400" damping="20" springlength="0 100">
      <site site="snag_anchor"/>
      <site site="snag_point"/>
    </spatial>
  </tendon>
  <actuator>
    {"".join(f'<motor name="{l.joint}" joint="{l.joint}" ctrllimited="true" ctrlrange="-{2 * l.effort} {2 * l.effort}"/>' for l in chain)}
  </actuator>
</mujoco>"""


@dataclass
class Cell:
    """A compiled work cell and the ids faults address."""

    model: mujoco.MjModel
    arm_dofs: np.ndarray
    joint_names: list[str]
    body: dict[str, int]
    geom: dict[str, int]
    snag: int
    station_dofs: np.ndarray

    @classmethod
    def build(cls, arm: str, **kwargs) -> "Cell":
        model = mujoco.MjModel.from_xml_string(mjcf(arm, **kwargs))
        chain = read_chain(description_dir() / "urdf" / ARMS[arm])
        names = [l.joint for l in chain]
        dofs = np.array([model.jnt_dofadr[model.joint(n).id] for n in names])
        station = np.array(
            [model.jnt_dofadr[model.joint(n).id] for n in ("station_roll", "station_pitch")]
        )
        bodies = ["can", "strap_weight", "gripper", "foam", "cardboard", "cables", "station"]
        geoms = ["foam", "cardboard", "cables", "can_hull"]
        return cls(
            model=model,
            arm_dofs=dofs,
            joint_names=names,
            body={b: model.body(b).id for b in bodies},
            geom={g: model.geom(g).id for g in geoms},
            snag=model.tendon("snag").id,
            station_dofs=station,
        )
