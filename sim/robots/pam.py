"""A 4-DoF arm driven by antagonistic pairs of MuJoCo muscles: the simulated pneumatic-muscle arm.

Joint 1 turns about the vertical axis, joints 2 to 4 pitch. Each joint has two muscle actuators
on a joint transmission (moment arm ``moment_arm``): ``m{j}_pos`` (gear -r) pulls the joint
positive, ``m{j}_neg`` (gear +r) negative. Commands are muscle excitations in [0, 1]; MuJoCo's
activation dynamics (time constants ``activation_s``) stand in for the pressure dynamics of the
pneumatic muscles. Further unmodelled effects: joint Coulomb and viscous friction and a passive
joint spring (the rubber of the muscles). Physics at 1 kHz, control at 100 Hz.

The nominal model's static map is MuJoCo's own muscle force-length-velocity curves with the
activation equal to the command (no activation dynamics): ``tau_j = sum_i gear_i (gain_i u_i +
bias_i)``, evaluated at the current observation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np

from sim.robots.base import COMMON_RANGES, NON_NEGATIVE, POSITIVE, FieldRange, MujocoRobot, RobotSpec
from sim.robots.mjcf import fmt, header, inertial, point_mass

AXES = ("0 0 1", "0 1 0", "0 1 0", "0 1 0")


@dataclass(frozen=True)
class PamConfig:
    """Parameters of the simulated muscle arm (SI units, per joint where a tuple).

    Attributes:
        dt: control period (s), default 10 ms (100 Hz).
        timestep: physics step (s).
        payload_kg: point mass at the tip of link 4 (kg).
        friction_scale: multiplies joint Coulomb and viscous friction.
        stiffness_scale: multiplies the passive joint stiffness.
        activation_s: muscle activation / deactivation time constants (s).
        co_contraction: mean excitation of a pair used by ``torque_to_action``.
        link_length, link_mass: geometry and masses of links 1-4 (m, kg).
        moment_arm: muscle moment arms (m); peak_force: muscle peak forces (N).
        coulomb (Nm), viscous (Nm s/rad), stiffness (Nm/rad): unmodelled joint effects.
        joint_low, joint_high: joint limits (rad), ``joint_low < joint_high``; home: the reset
            pose (rad), inside them.

    ``RANGES`` says what each numeric field may be (per entry); ``make_robot`` checks it and the
    joint limits.
    """

    RANGES: ClassVar[dict[str, FieldRange]] = COMMON_RANGES | {
        "activation_s": POSITIVE,
        "co_contraction": FieldRange(0.0, 1.0),  # (a mean excitation, and excitations are in [0, 1])
        "link_length": POSITIVE,
        "link_mass": POSITIVE,
        "moment_arm": POSITIVE,
        "peak_force": POSITIVE,
        "coulomb": NON_NEGATIVE,
        "viscous": NON_NEGATIVE,
        "stiffness": NON_NEGATIVE,
    }

    dt: float = 0.01
    timestep: float = 0.001
    payload_kg: float = 0.0
    friction_scale: float = 1.0
    stiffness_scale: float = 1.0
    activation_s: tuple[float, float] = (0.05, 0.10)
    co_contraction: float = 0.3
    link_length: tuple[float, ...] = (0.15, 0.35, 0.30, 0.15)
    link_mass: tuple[float, ...] = (1.0, 0.6, 0.4, 0.2)
    moment_arm: tuple[float, ...] = (0.03, 0.03, 0.025, 0.015)
    peak_force: tuple[float, ...] = (600.0, 600.0, 500.0, 400.0)
    coulomb: tuple[float, ...] = (0.15, 0.15, 0.1, 0.05)
    viscous: tuple[float, ...] = (0.1, 0.1, 0.06, 0.03)
    stiffness: tuple[float, ...] = (0.8, 0.8, 0.5, 0.2)
    joint_low: tuple[float, ...] = (-1.5, -1.2, -1.5, -1.5)
    joint_high: tuple[float, ...] = (1.5, 1.2, 1.5, 1.5)
    home: tuple[float, ...] = (0.0, 0.3, 0.5, 0.3)
    pd_kp: tuple[float, ...] = (40.0, 40.0, 20.0, 6.0)
    pd_kd: tuple[float, ...] = (2.0, 2.0, 1.0, 0.25)


def _body(j: int, cfg: PamConfig, true_plant: bool, limited: bool) -> str:
    length, mass = cfg.link_length[j], cfg.link_mass[j]
    pos = "0 0 0.1" if j == 0 else f"0 0 {fmt(cfg.link_length[j - 1])}"
    i_rod = mass * length**2 / 12.0
    i_ax = 0.5 * mass * 0.02**2
    joint = f'<joint name="j{j + 1}" axis="{AXES[j]}"'
    if limited:
        joint += f' range="{fmt([cfg.joint_low[j], cfg.joint_high[j]])}"'
        s = cfg.stiffness_scale * cfg.stiffness[j]
        f = cfg.friction_scale
        joint += (
            f' stiffness="{fmt(s)}" springref="{fmt(cfg.home[j])}" '
            f'damping="{fmt(f * cfg.viscous[j])}" frictionloss="{fmt(f * cfg.coulomb[j])}"'
        )
    return (
        f'<body name="link{j + 1}" pos="{pos}">{joint}/>'
        + inertial(mass, [0, 0, length / 2], i_rod, i_rod, i_ax)
        + f'<geom type="capsule" size="0.025" fromto="0 0 0 0 0 {fmt(length)}" mass="0"/>'
    )


def _muscle(j: int, sign: float, tag: str, cfg: PamConfig, static: bool) -> str:
    lr = sorted(sign * cfg.moment_arm[j] * np.array([cfg.joint_low[j], cfg.joint_high[j]]))
    common = (
        f'name="m{j + 1}_{tag}" joint="j{j + 1}" lengthrange="{fmt(lr)}" '
        f'gear="{fmt(sign * cfg.moment_arm[j])}" ctrlrange="0 1"'
    )
    if not static:
        return f'<muscle {common} force="{fmt(cfg.peak_force[j])}" timeconst="{fmt(cfg.activation_s)}"/>'
    # MuJoCo's muscle defaults (range, scale, lmin, lmax, vmax, fpmax, fvmax), no dynamics.
    prm = fmt([0.75, 1.05, cfg.peak_force[j], 200.0, 0.5, 1.6, 1.5, 1.3, 1.2])
    return f'<general {common} dyntype="none" gaintype="muscle" biastype="muscle" gainprm="{prm}" biasprm="{prm}"/>'


def build_mjcf(cfg: PamConfig, kind: str) -> str:
    """MJCF text: ``"plant"`` (muscles with activation dynamics and the unmodelled joint
    effects), ``"static"`` (nominal: same muscles, activation = command) or ``"torque"``
    (nominal: one torque motor per joint)."""
    plant = kind == "plant"
    xml = header(f"pam_{kind}", cfg.timestep, "Euler" if kind == "torque" else "implicitfast", view=1.0)
    xml += '<geom type="cylinder" size="0.05 0.05" pos="0 0 0.05" mass="0"/>'
    xml += "".join(_body(j, cfg, plant, kind != "torque") for j in range(4))
    xml += f'<site name="ee" pos="0 0 {fmt(cfg.link_length[3])}" size="0.01"/>'
    if plant:
        xml += point_mass("payload", cfg.payload_kg, [0, 0, cfg.link_length[3]])
    xml += "</body>" * 4 + "</worldbody><actuator>"
    for j in range(4):
        if kind == "torque":
            xml += f'<motor name="tau{j + 1}" joint="j{j + 1}" gear="1"/>'
            continue
        for sign, tag in ((-1.0, "pos"), (1.0, "neg")):
            xml += _muscle(j, sign, tag, cfg, static=not plant)
    return xml + "</actuator></mujoco>"


class Pam(MujocoRobot):
    """The muscle arm; action = 8 excitations in [0, 1], ordered (j1+, j1-, j2+, j2-, ...)."""

    ee_site = "ee"

    def __init__(
        self,
        spec: RobotSpec,
        model: mujoco.MjModel,
        nominal: tuple[mujoco.MjModel, mujoco.MjModel],
        co_contraction: float,
    ):
        self._gear = model.actuator_gear[:, 0].copy()
        self._lrange = model.actuator_lengthrange.copy()
        self._acc0 = model.actuator_acc0.copy()
        self._gainprm = model.actuator_gainprm[:, :9].copy()
        self._biasprm = model.actuator_biasprm[:, :9].copy()
        self._joint_of = np.repeat(np.arange(4), 2)
        self.co_contraction = co_contraction
        super().__init__(spec, model, nominal)

    def _gain_bias(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Generalised torque per unit activation and passive torque of each muscle (Nm)."""
        q, qd = obs[self._joint_of], obs[4 + self._joint_of]
        gain, bias = np.empty(8), np.empty(8)
        for i in range(8):
            length, vel = self._gear[i] * q[i], self._gear[i] * qd[i]
            g = mujoco.mju_muscleGain(length, vel, self._lrange[i], self._acc0[i], self._gainprm[i])
            b = mujoco.mju_muscleBias(length, self._lrange[i], self._acc0[i], self._biasprm[i])
            gain[i], bias[i] = self._gear[i] * g, self._gear[i] * b
        return gain, bias

    def action_to_torque(self, action: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Joint torques (Nm) of excitations ``action`` with activation = excitation."""
        gain, bias = self._gain_bias(np.asarray(obs, dtype=np.float64))
        per_muscle = gain * np.asarray(action, dtype=np.float64) + bias
        return per_muscle.reshape(4, 2).sum(axis=1)

    def torque_to_action(self, tau: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Split joint torques into antagonist excitations around ``co_contraction``.

        Solves ``k_pos u_pos + k_neg u_neg = tau - passive`` with ``u_pos + u_neg = 2 c``; when
        one excitation leaves [0, 1] it is clamped and the other takes the rest (then clipped).
        """
        gain, bias = self._gain_bias(np.asarray(obs, dtype=np.float64))
        k = gain.reshape(4, 2)
        need = np.asarray(tau, dtype=np.float64) - bias.reshape(4, 2).sum(axis=1)
        c2 = 2.0 * self.co_contraction
        denom = np.where(np.abs(k[:, 0] - k[:, 1]) > 1e-12, k[:, 0] - k[:, 1], 1e-12)
        u_pos = np.clip((need - k[:, 1] * c2) / denom, 0.0, 1.0)
        safe_neg = np.where(np.abs(k[:, 1]) > 1e-12, k[:, 1], -1e-12)
        u_neg = np.clip((need - k[:, 0] * u_pos) / safe_neg, 0.0, 1.0)
        safe_pos = np.where(np.abs(k[:, 0]) > 1e-12, k[:, 0], 1e-12)
        u_pos = np.clip((need - k[:, 1] * u_neg) / safe_pos, 0.0, 1.0)
        return np.stack([u_pos, u_neg], axis=1).reshape(8)


def make_pam(cfg: PamConfig) -> Pam:
    """Build the muscle arm plant and its nominal model."""
    model = mujoco.MjModel.from_xml_string(build_mjcf(cfg, "plant"))
    nominal_cfg = PamConfig(dt=cfg.dt, timestep=cfg.timestep)
    torque = mujoco.MjModel.from_xml_string(build_mjcf(nominal_cfg, "torque"))
    static = mujoco.MjModel.from_xml_string(build_mjcf(nominal_cfg, "static"))
    spec = RobotSpec(
        name="pam",
        dt=cfg.dt,
        home=np.array(cfg.home),
        joint_low=np.array(cfg.joint_low),
        joint_high=np.array(cfg.joint_high),
        velocity_limit=np.full(4, 3.0),
        acceleration_limit=np.full(4, 15.0),
        jerk_limit=np.full(4, 150.0),
        pd_kp=np.array(cfg.pd_kp),
        pd_kd=np.array(cfg.pd_kd),
        action_low=np.zeros(8),
        action_high=np.ones(8),
        action_names=tuple(f"m{j}_{t}" for j in range(1, 5) for t in ("pos", "neg")),
        # the full range in one activation time constant: a faster command the muscle cannot follow
        action_rate_limit=np.full(8, min(1.0, cfg.dt / cfg.activation_s[0])),
        link_qpos=tuple((j,) for j in range(4)),
        motor_dofs=tuple(range(4)),
        parameters={k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()}
        | {"integrator": "implicitfast"},
    )
    return Pam(spec, model, (torque, static), cfg.co_contraction)
