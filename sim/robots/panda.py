"""Franka Emika Panda, 7-DoF, torque-controlled, with flexible joints, friction and actuator lag.

Kinematics and link inertials come from the franka_description URDF numbers in
``sim/assets/panda_parameters.json`` (a copy of ``../shared/data/panda/panda_parameters.json``;
set ``ACRKN_PANDA_PARAMETERS`` to load another file). Link 1 uses the URDF inertia: its
implausible ixx/iyy (about 0.7 kg m^2) never enter the dynamics, because link 1 only rotates
about joint 1's z axis, where the URDF's izz applies.

True plant, per joint: a motor hinge (armature = reflected rotor inertia, viscous damping,
Coulomb friction via ``frictionloss``, the joint limits) drives the link through a second hinge
on the same axis with a spring (the harmonic drive's elasticity) and a little damping; the link
angle is motor angle + deflection (Spong's reduced flexible-joint model). The torque command
reaches the motor through a first-order lag (``dyntype="filterexact"``). Physics at 1 kHz with
MuJoCo's ``implicitfast`` integrator.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from sim.errors import OverrideError
from sim.robots.base import COMMON_RANGES, NON_NEGATIVE, POSITIVE, FieldRange, MujocoRobot, RobotSpec
from sim.robots.mjcf import fmt, header, inertial, point_mass, quat_from_rpy

ASSET = Path(__file__).resolve().parents[1] / "assets" / "panda_parameters.json"
SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "panda" / ("panda_parameters.json")
ENV_VAR = "ACRKN_PANDA_PARAMETERS"

TORQUE_LIMIT = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
# Nm/s, every joint: the torque rate a real Panda accepts (libfranka's kMaxTorqueRate, checked
# by its rate limiter; faster changes stop the robot), 5 Nm per 5 ms control step.
TORQUE_RATE_LIMIT = 1000.0
# Franka datasheet joint-space limits (rad/s^2, rad/s^3), used for references.
ACC_LIMIT = (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)
JERK_LIMIT = (7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0)
HOME = (0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4)


def find_parameters() -> Path:
    """The Panda parameter file: ``$ACRKN_PANDA_PARAMETERS``, else the shipped copy, else
    ``../shared/data/panda/panda_parameters.json`` relative to the project."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env)
    return ASSET if ASSET.exists() else SHARED


@dataclass(frozen=True)
class PandaConfig:
    """Physical parameters of the simulated Panda (SI units, per joint where a tuple).

    Attributes:
        dt: control period (s), 0.001 to 0.010; default 5 ms.
        timestep: physics step (s), 1 kHz.
        payload_kg: point mass at the tool centre point (kg).
        friction_scale: multiplies Coulomb and viscous friction.
        stiffness_scale: multiplies the joint stiffness.
        lag_s: time constant of the first-order torque lag (s).
        armature: motor-side reflected rotor inertia (kg m^2).
        stiffness: joint spring stiffness (Nm/rad).
        spring_damping: damping of the spring (Nm s/rad).
        coulomb: Coulomb friction torque (Nm).
        viscous: viscous friction (Nm s/rad).
        parameters_file: the JSON of kinematics, inertials and joint limits (an existing file).

    ``RANGES`` says what each numeric field may be (per entry); ``make_robot`` checks it.
    """

    RANGES: ClassVar[dict[str, FieldRange]] = COMMON_RANGES | {
        "lag_s": POSITIVE,
        "armature": NON_NEGATIVE,
        "stiffness": NON_NEGATIVE,
        "spring_damping": NON_NEGATIVE,
        "coulomb": NON_NEGATIVE,
        "viscous": NON_NEGATIVE,
    }

    dt: float = 0.005
    timestep: float = 0.001
    payload_kg: float = 0.0
    friction_scale: float = 1.0
    stiffness_scale: float = 1.0
    lag_s: float = 0.005
    armature: tuple[float, ...] = (0.1, 0.1, 0.1, 0.1, 0.02, 0.02, 0.02)
    stiffness: tuple[float, ...] = (3000.0, 3000.0, 3000.0, 3000.0, 800.0, 800.0, 800.0)
    spring_damping: tuple[float, ...] = (5.0, 5.0, 5.0, 5.0, 1.0, 1.0, 1.0)
    coulomb: tuple[float, ...] = (0.8, 0.8, 0.8, 0.8, 0.4, 0.4, 0.4)
    viscous: tuple[float, ...] = (0.6, 0.6, 0.6, 0.6, 0.2, 0.2, 0.2)
    pd_kp: tuple[float, ...] = (300.0, 300.0, 300.0, 300.0, 60.0, 60.0, 30.0)
    pd_kd: tuple[float, ...] = (25.0, 25.0, 25.0, 25.0, 5.0, 5.0, 2.5)
    parameters_file: str = field(default_factory=lambda: str(find_parameters()))


def _joint_xml(i: int, cfg: PandaConfig, lim: dict, kind: str) -> str:
    rng = fmt([lim["lower"], lim["upper"]])
    if kind == "torque":
        return f'<joint name="j{i}" axis="0 0 1"/>'
    if kind == "static":
        return f'<joint name="j{i}" axis="0 0 1" range="{rng}"/>'
    k = cfg.stiffness[i - 1] * cfg.stiffness_scale
    return (
        f'<joint name="j{i}_motor" axis="0 0 1" range="{rng}" solreflimit="0.004 1" '
        f'solimplimit="0.95 0.99 0.001" '
        f'armature="{fmt(cfg.armature[i - 1])}" '
        f'damping="{fmt(cfg.viscous[i - 1] * cfg.friction_scale)}" '
        f'frictionloss="{fmt(cfg.coulomb[i - 1] * cfg.friction_scale)}"/>'
        f'<joint name="j{i}" axis="0 0 1" stiffness="{fmt(k)}" '
        f'damping="{fmt(cfg.spring_damping[i - 1])}"/>'
    )


def _link_xml(name: str, link: dict) -> str:
    return inertial(link["mass"], link["com_xyz"], **link["inertia"])


def build_mjcf(cfg: PandaConfig, params: dict, kind: str) -> str:
    """MJCF text: ``"plant"`` (flexible joints, friction, lag), ``"static"`` (nominal rigid
    model with the joint limits, used for prediction) or ``"torque"`` (nominal rigid model
    without limits, for inverse dynamics)."""
    flexible = kind == "plant"
    links, joints = params["links"], {j["name"]: j for j in params["joints"]}
    xml = header(f"panda_{kind}", cfg.timestep, "implicitfast" if flexible else "Euler")
    xml += '<body name="panda_link0">' + _link_xml("panda_link0", links["panda_link0"])
    xml += '<geom type="capsule" size="0.06" fromto="0 0 0 0 0 0.333" mass="0"/>'
    for i in range(1, 8):
        j = joints[f"panda_joint{i}"]
        quat = quat_from_rpy(j["origin_rpy"])
        xml += f'<body name="panda_link{i}" pos="{fmt(j["origin_xyz"])}" quat="{fmt(quat)}">'
        xml += _link_xml(f"panda_link{i}", links[f"panda_link{i}"])
        xml += _joint_xml(i, cfg, j["limit"], kind)
        nxt = joints.get(f"panda_joint{i + 1}", joints["panda_joint8"])["origin_xyz"]
        if np.linalg.norm(nxt) > 1e-6:
            xml += f'<geom type="capsule" size="0.05" fromto="0 0 0 {fmt(nxt)}" mass="0"/>'
        else:
            xml += '<geom type="sphere" size="0.06" mass="0"/>'
    hand, tcp = joints["panda_hand_joint"], joints["panda_hand_tcp_joint"]
    xml += f'<body name="panda_link8" pos="{fmt(joints["panda_joint8"]["origin_xyz"])}">'
    xml += (
        f'<body name="panda_hand" quat="{fmt(quat_from_rpy(hand["origin_rpy"]))}">'
        + _link_xml("panda_hand", links["panda_hand"])
        + '<geom type="box" size="0.02 0.1 0.03" pos="0 0 0.03" mass="0"/>'
    )
    for side, finger in (("left", "panda_finger_joint1"), ("right", "panda_finger_joint2")):
        xml += (
            f'<body name="panda_{side}finger" pos="{fmt(joints[finger]["origin_xyz"])}">'
            + _link_xml("", links[f"panda_{side}finger"])
            + "</body>"
        )
    xml += f'<site name="ee" pos="{fmt(tcp["origin_xyz"])}" size="0.01"/>'
    if flexible:
        xml += point_mass("payload", cfg.payload_kg, tcp["origin_xyz"])
    xml += "</body></body>" + "</body>" * 7 + "</body></worldbody><actuator>"
    for i in range(1, 8):
        lim = fmt([-TORQUE_LIMIT[i - 1], TORQUE_LIMIT[i - 1]])
        if flexible:
            xml += (
                f'<general name="tau{i}" joint="j{i}_motor" dyntype="filterexact" '
                f'dynprm="{fmt(cfg.lag_s)}" gainprm="1" ctrlrange="{lim}"/>'
            )
        else:
            xml += f'<motor name="tau{i}" joint="j{i}" gear="1"/>'
    return xml + "</actuator></mujoco>"


class Panda(MujocoRobot):
    """The simulated Panda; action = joint torque command (Nm), identity static map."""

    ee_site = "ee"


def load_parameters(path: str | Path) -> dict[str, Any]:
    """The Panda parameter file at ``path`` (see :func:`find_parameters`), checked.

    Raises:
        OverrideError: no such file, unreadable, not JSON, or without the links and the seven
            joints (with limits ``lower < upper`` around the home pose) the model is built from;
            one line naming ``parameters_file``.
    """
    try:
        params = json.loads(Path(path).read_text())
        joints = {j["name"]: j for j in params["joints"]}
        params["links"]["panda_link0"]  # noqa: B018  (present, or the KeyError below)
        lims = [joints[f"panda_joint{i}"]["limit"] for i in range(1, 8)]
        low, high = (np.array([float(lim[k]) for lim in lims]) for k in ("lower", "upper"))
        velocity = np.array([float(lim["velocity"]) for lim in lims])
    except OSError as exc:
        raise OverrideError(f"panda: parameters_file {str(path)!r} cannot be read ({exc.strerror or exc})") from exc
    except (ValueError, TypeError, KeyError, IndexError) as exc:
        raise OverrideError(
            f"panda: parameters_file {str(path)!r} is not a Panda parameter file ({type(exc).__name__}: {exc})"
        ) from exc
    if not (np.isfinite(low).all() and np.isfinite(high).all() and (low < high).all()):
        raise OverrideError(f"panda: parameters_file {str(path)!r}: joint limits must be finite with lower < upper")
    if not ((low <= np.array(HOME)) & (np.array(HOME) <= high)).all():
        raise OverrideError(f"panda: parameters_file {str(path)!r}: the home pose {HOME} is outside its joint limits")
    if not (np.isfinite(velocity).all() and (velocity > 0).all()):
        raise OverrideError(f"panda: parameters_file {str(path)!r}: joint velocity limits must be finite and > 0")
    return params


def make_panda(cfg: PandaConfig) -> Panda:
    """Build the Panda plant and its nominal model from a config (``OverrideError`` for a
    parameter file that is not one, :func:`load_parameters`)."""
    import mujoco

    params = load_parameters(cfg.parameters_file)
    nominal_cfg = PandaConfig(dt=cfg.dt, timestep=cfg.timestep, parameters_file=cfg.parameters_file)
    model = mujoco.MjModel.from_xml_string(build_mjcf(cfg, params, "plant"))
    nominal = tuple(
        mujoco.MjModel.from_xml_string(build_mjcf(nominal_cfg, params, kind)) for kind in ("torque", "static")
    )
    lims = [j["limit"] for j in params["joints"][:7]]
    spec = RobotSpec(
        name="panda",
        dt=cfg.dt,
        home=np.array(HOME),
        joint_low=np.array([lim["lower"] for lim in lims]),
        joint_high=np.array([lim["upper"] for lim in lims]),
        velocity_limit=np.array([lim["velocity"] for lim in lims]),
        acceleration_limit=np.array(ACC_LIMIT),
        jerk_limit=np.array(JERK_LIMIT),
        pd_kp=np.array(cfg.pd_kp),
        pd_kd=np.array(cfg.pd_kd),
        action_low=-np.array(TORQUE_LIMIT),
        action_high=np.array(TORQUE_LIMIT),
        action_names=tuple(f"tau{i}" for i in range(1, 8)),
        action_rate_limit=np.full(7, TORQUE_RATE_LIMIT * cfg.dt),
        link_qpos=tuple((2 * i, 2 * i + 1) for i in range(7)),
        motor_dofs=tuple(2 * i for i in range(7)),
        parameters=_parameters(cfg),
    )
    return Panda(spec, model, nominal)


def _parameters(cfg: PandaConfig) -> dict:
    out = {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()}
    out["parameters_file"] = Path(cfg.parameters_file).name
    out["link1_inertia"] = "URDF (franka_description); ixx/iyy do not enter the dynamics"
    out["integrator"] = "implicitfast"
    return out
