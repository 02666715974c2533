"""A Brokk-like 3-joint hydraulic arm (boom, stick, tool) in the vertical plane.

Command = normalised valve current in [-1, 1] per joint. True plant, per joint:
- a deadzone on the command (``deadzone`` of the range; outside it the command is rescaled so
  that +-1 still means a fully open valve),
- valve spool dynamics, a first-order lag (``valve_s``) from the current to the spool,
- a hydraulic actuator whose torque falls with speed, ``tau = K (spool - qd_motor / w_max)``
  (``stall_torque`` K, ``no_load_speed`` w_max), on a motor hinge with the cylinder's reflected
  inertia (armature), Coulomb and viscous friction,
- backlash: the link hangs on the motor hinge through a slack hinge limited to
  ``+-backlash_rad``; the end stops are MuJoCo limit constraints whose stiffness scales with
  ``stiffness_scale`` (time constant ``stop_timeconst_s / sqrt(stiffness_scale)``).
Physics at 1 kHz (implicitfast), control at 100 Hz.

The nominal model's static map: ``tau = K (u - qd / w_max)`` (no deadzone, lag or backlash).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np

from sim.robots.base import COMMON_RANGES, NON_NEGATIVE, POSITIVE, FieldRange, MujocoRobot, RobotSpec
from sim.robots.mjcf import fmt, header, inertial, point_mass


@dataclass(frozen=True)
class HydraulicConfig:
    """Parameters of the simulated hydraulic arm (SI units, per joint where a tuple).

    Attributes:
        dt: control period (s), default 10 ms (100 Hz).
        payload_kg: point mass at the tool tip (kg).
        friction_scale: multiplies Coulomb and viscous friction.
        stiffness_scale: multiplies the end-stop stiffness of the backlash.
        deadzone: half-width of the command deadzone (fraction of full current).
        valve_s: valve spool time constant (s).
        backlash_rad: half-width of the backlash slack (rad).
        stall_torque: actuator torque at full valve and zero speed (Nm).
        no_load_speed: speed at full valve and zero load (rad/s).
        stop_timeconst_s: time constant of the backlash end stops (s).
        link_length, link_mass, armature: geometry (m), masses (kg), reflected inertia (kg m^2).
        coulomb (Nm), viscous (Nm s/rad), slack_damping (Nm s/rad): friction and damping.
        joint_low, joint_high: joint limits (rad), ``joint_low < joint_high``; home: the reset
            pose (rad), inside them.

    ``RANGES`` says what each numeric field may be (per entry); ``make_robot`` checks it and the
    joint limits.
    """

    RANGES: ClassVar[dict[str, FieldRange]] = COMMON_RANGES | {
        # the backlash's end stops carry the link: without their stiffness it is not connected
        "stiffness_scale": POSITIVE,
        "deadzone": FieldRange(0.0, 1.0, high_open=True),  # (a share of the range; 1 closes the valve)
        "valve_s": POSITIVE,
        "backlash_rad": NON_NEGATIVE,
        "stop_timeconst_s": POSITIVE,
        "stall_torque": POSITIVE,
        "no_load_speed": POSITIVE,
        "link_length": POSITIVE,
        "link_mass": POSITIVE,
        "armature": NON_NEGATIVE,
        "coulomb": NON_NEGATIVE,
        "viscous": NON_NEGATIVE,
        "slack_damping": NON_NEGATIVE,
    }

    dt: float = 0.01
    timestep: float = 0.001
    payload_kg: float = 0.0
    friction_scale: float = 1.0
    stiffness_scale: float = 1.0
    deadzone: float = 0.08
    valve_s: float = 0.05
    backlash_rad: float = 0.01
    stop_timeconst_s: float = 0.005
    stall_torque: tuple[float, ...] = (3000.0, 1500.0, 500.0)
    no_load_speed: tuple[float, ...] = (0.8, 1.0, 1.2)
    link_length: tuple[float, ...] = (1.0, 0.8, 0.5)
    link_mass: tuple[float, ...] = (40.0, 25.0, 15.0)
    armature: tuple[float, ...] = (5.0, 2.0, 0.5)
    coulomb: tuple[float, ...] = (40.0, 20.0, 8.0)
    viscous: tuple[float, ...] = (50.0, 20.0, 5.0)
    slack_damping: tuple[float, ...] = (5.0, 2.0, 0.5)
    joint_low: tuple[float, ...] = (-0.3, -2.4, -1.5)
    joint_high: tuple[float, ...] = (1.2, -0.3, 1.0)
    home: tuple[float, ...] = (0.4, -1.2, -0.4)
    pd_kp: tuple[float, ...] = (15000.0, 5000.0, 800.0)
    pd_kd: tuple[float, ...] = (3000.0, 800.0, 60.0)


def _body(j: int, cfg: HydraulicConfig, true_plant: bool, limited: bool) -> str:
    length, mass = cfg.link_length[j], cfg.link_mass[j]
    pos = "0 0 0.5" if j == 0 else f"{fmt(cfg.link_length[j - 1])} 0 0"
    rng = fmt([cfg.joint_low[j], cfg.joint_high[j]])
    i_rod, i_ax = mass * length**2 / 12.0, 0.5 * mass * 0.05**2
    if true_plant:
        f = cfg.friction_scale
        tc = cfg.stop_timeconst_s / np.sqrt(cfg.stiffness_scale)
        joints = (
            f'<joint name="j{j + 1}_motor" axis="0 -1 0" range="{rng}" '
            f'armature="{fmt(cfg.armature[j])}" damping="{fmt(f * cfg.viscous[j])}" '
            f'frictionloss="{fmt(f * cfg.coulomb[j])}"/>'
            f'<joint name="j{j + 1}" axis="0 -1 0" '
            f'range="{fmt([-cfg.backlash_rad, cfg.backlash_rad])}" '
            f'damping="{fmt(cfg.slack_damping[j])}" solreflimit="{fmt(tc)} 1"/>'
        )
    else:
        lim = f' range="{rng}"' if limited else ""
        joints = f'<joint name="j{j + 1}" axis="0 -1 0"{lim}/>'
    return (
        f'<body name="link{j + 1}" pos="{pos}">{joints}'
        + inertial(mass, [length / 2, 0, 0], i_ax, i_rod, i_rod)
        + f'<geom type="capsule" size="0.06" fromto="0 0 0 {fmt(length)} 0 0" mass="0"/>'
    )


def _valve(j: int, cfg: HydraulicConfig, dynamic: bool) -> str:
    k, w = cfg.stall_torque[j], cfg.no_load_speed[j]
    joint = f"j{j + 1}_motor" if dynamic else f"j{j + 1}"
    dyn = f'dyntype="filterexact" dynprm="{fmt(cfg.valve_s)}" ' if dynamic else ""
    return (
        f'<general name="valve{j + 1}" joint="{joint}" {dyn}gainprm="{fmt(k)}" '
        f'biastype="affine" biasprm="0 0 {fmt(-k / w)}" ctrlrange="-1 1"/>'
    )


def build_mjcf(cfg: HydraulicConfig, kind: str) -> str:
    """MJCF text: ``"plant"`` (valve lag, backlash, friction; the deadzone is applied in
    Python), ``"static"`` (nominal: rigid arm, static valve map) or ``"torque"`` (nominal: one
    torque motor per joint)."""
    plant = kind == "plant"
    xml = header(f"hydraulic_{kind}", cfg.timestep, "Euler" if kind == "torque" else "implicitfast", view=3.0)
    xml += '<geom type="box" size="0.3 0.3 0.25" pos="0 0 0.25" mass="0"/>'
    xml += "".join(_body(j, cfg, plant, kind != "torque") for j in range(3))
    xml += f'<site name="ee" pos="{fmt(cfg.link_length[2])} 0 0" size="0.02"/>'
    if plant:
        xml += point_mass("payload", cfg.payload_kg, [cfg.link_length[2], 0, 0], 0.1)
    xml += "</body>" * 3 + "</worldbody><actuator>"
    for j in range(3):
        if kind == "torque":
            xml += f'<motor name="tau{j + 1}" joint="j{j + 1}" gear="1"/>'
        else:
            xml += _valve(j, cfg, dynamic=plant)
    return xml + "</actuator></mujoco>"


class Hydraulic(MujocoRobot):
    """The hydraulic arm; action = normalised valve currents in [-1, 1]."""

    ee_site = "ee"

    def __init__(
        self,
        spec: RobotSpec,
        model: mujoco.MjModel,
        nominal: tuple[mujoco.MjModel, mujoco.MjModel],
        cfg: HydraulicConfig,
    ):
        self._k = np.array(cfg.stall_torque)
        self._w = np.array(cfg.no_load_speed)
        self._dz = float(cfg.deadzone)
        super().__init__(spec, model, nominal)

    def _command_to_ctrl(self, u: np.ndarray) -> np.ndarray:
        mag = np.maximum(np.abs(u) - self._dz, 0.0) / (1.0 - self._dz)
        return np.sign(u) * mag

    def _command_derivative(self, u: np.ndarray) -> np.ndarray:
        return np.where(np.abs(u) > self._dz, 1.0 / (1.0 - self._dz), 0.0)

    def _planning_command_derivative(self, u: np.ndarray) -> np.ndarray:
        # the slope outside the deadzone everywhere: a plan resting inside it still sees that
        # a larger command moves the arm
        return np.full_like(u, 1.0 / (1.0 - self._dz))

    def action_to_torque(self, action: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Static valve map ``tau = K (u - qd / w_max)`` (Nm)."""
        qd = np.asarray(obs, dtype=np.float64)[3:]
        return self._k * (np.asarray(action, dtype=np.float64) - qd / self._w)

    def torque_to_action(self, tau: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Inverse static map ``u = tau / K + qd / w_max``, clipped to [-1, 1]."""
        qd = np.asarray(obs, dtype=np.float64)[3:]
        return np.clip(np.asarray(tau, dtype=np.float64) / self._k + qd / self._w, -1.0, 1.0)


def make_hydraulic(cfg: HydraulicConfig) -> Hydraulic:
    """Build the hydraulic arm plant and its nominal model."""
    model = mujoco.MjModel.from_xml_string(build_mjcf(cfg, "plant"))
    nominal_cfg = HydraulicConfig(dt=cfg.dt, timestep=cfg.timestep)
    torque = mujoco.MjModel.from_xml_string(build_mjcf(nominal_cfg, "torque"))
    static = mujoco.MjModel.from_xml_string(build_mjcf(nominal_cfg, "static"))
    spec = RobotSpec(
        name="hydraulic",
        dt=cfg.dt,
        home=np.array(cfg.home),
        joint_low=np.array(cfg.joint_low),
        joint_high=np.array(cfg.joint_high),
        velocity_limit=0.8 * np.array(cfg.no_load_speed),
        acceleration_limit=np.array([1.5, 2.0, 3.0]),
        jerk_limit=np.array([10.0, 15.0, 20.0]),
        pd_kp=np.array(cfg.pd_kp),
        pd_kd=np.array(cfg.pd_kd),
        action_low=-np.ones(3),
        action_high=np.ones(3),
        action_names=tuple(f"valve{j}" for j in range(1, 4)),
        # a full swing (-1 to 1) in one spool time constant: a faster current the spool cannot follow
        action_rate_limit=np.full(3, min(2.0, 2.0 * cfg.dt / cfg.valve_s)),
        link_qpos=tuple((2 * j, 2 * j + 1) for j in range(3)),
        motor_dofs=tuple(2 * j for j in range(3)),
        parameters={k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()}
        | {"integrator": "implicitfast"},
    )
    return Hydraulic(spec, model, (torque, static), cfg)
