"""Your own robot as a plant: a MuJoCo model (MJCF) with unmodelled effects added by name.

The MJCF as given is the nominal rigid-body model (what PD's gravity hold and computed torque
use); the true plant is the same MJCF with the effects of :class:`Effects` added, so that the
learned model has something to learn that the rigid-body model gets wrong.

What the MJCF must have: hinge or slide joints only (a fixed base, no passive joints), and one
joint-transmission actuator per joint, in the joints' order (``<motor>``, or a ``<general>``
with gain 1 and no bias or dynamics), each with a ``ctrlrange``. The command is ``ctrl``
(torque = ``gear x ctrl``), the observation ``[q, qd]`` of the joints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from sim.errors import OverrideError
from sim.robots.base import MujocoRobot, RobotSpec

#: a 2-link arm in the vertical plane, shipped for the example and the tests (an MJCF file)
PLANAR_ARM_MJCF = Path(__file__).resolve().parents[1] / "assets" / "planar2_arm.xml"

_ACTUATED = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


@dataclass(frozen=True)
class Effects:
    """Unmodelled effects of the true plant, each zero (off) by default; per joint (in actuator
    order) a tuple, or one number for all.

    Attributes:
        actuator_lag_s: first-order lag from the command to the applied torque (s); 0 = none.
            One value for every actuator (MuJoCo's ``filterexact`` dynamics).
        coulomb: Coulomb friction torque added to each joint (``frictionloss``, Nm).
        viscous: viscous friction added to each joint (``damping``, Nm s/rad).
        deadzone: share of each command's half range around its midpoint with no effect; outside
            it the command is rescaled, so that the limits still mean full torque.
        payload_kg: a point mass at ``payload_site`` (kg).
        payload_site: the site the payload hangs at (default: the MJCF's last site).
    """

    actuator_lag_s: float = 0.0
    coulomb: float | tuple[float, ...] = 0.0
    viscous: float | tuple[float, ...] = 0.0
    deadzone: float = 0.0
    payload_kg: float = 0.0
    payload_site: str | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "payload_site":
                continue
            entries = value if isinstance(value, tuple) else (value,)
            if not all(isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(v) for v in entries):
                raise OverrideError(f"Effects.{f.name} must be finite numbers, got {value!r}")
            if any(v < 0 for v in entries):
                raise OverrideError(f"Effects.{f.name} must be >= 0, got {value!r}")
        if not self.deadzone < 1:
            raise OverrideError(f"Effects.deadzone must be in [0, 1), got {self.deadzone!r}")


class UserRobot(MujocoRobot):
    """A robot built by :func:`robot_from_mjcf`: command = ``ctrl``, torque = ``gear x ctrl``
    (the static map), a deadzone on the command if the effects ask for one."""

    def __init__(
        self,
        spec: RobotSpec,
        model: mujoco.MjModel,
        nominal: mujoco.MjModel,
        gear: np.ndarray,
        deadzone: float,
        ee_site: str | None,
    ) -> None:
        self._gear = gear
        self._dz = deadzone
        self._mid = (spec.action_high + spec.action_low) / 2
        self._half = (spec.action_high - spec.action_low) / 2
        self.ee_site = ee_site
        super().__init__(spec, model, nominal)

    def action_to_torque(self, action: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """``tau = gear x action`` (Nm, or N for a slide joint)."""
        return self._gear * np.asarray(action, dtype=np.float64)

    def torque_to_action(self, tau: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """``action = tau / gear``, clipped to the command limits."""
        return np.clip(np.asarray(tau, dtype=np.float64) / self._gear, self.action_low, self.action_high)

    def _command_to_ctrl(self, u: np.ndarray) -> np.ndarray:
        if self._dz == 0:
            return u
        x = (u - self._mid) / self._half  # [-1, 1]
        mag = np.maximum(np.abs(x) - self._dz, 0.0) / (1.0 - self._dz)
        return self._mid + self._half * np.sign(x) * mag

    def _command_derivative(self, u: np.ndarray) -> np.ndarray:
        if self._dz == 0:
            return np.ones_like(u)
        x = (u - self._mid) / self._half
        return np.where(np.abs(x) > self._dz, 1.0 / (1.0 - self._dz), 0.0)

    def _planning_command_derivative(self, u: np.ndarray) -> np.ndarray:
        return np.full_like(u, 1.0 if self._dz == 0 else 1.0 / (1.0 - self._dz))


def _per_joint(value: float | tuple[float, ...], n: int, name: str) -> np.ndarray:
    out = np.broadcast_to(np.asarray(value, dtype=np.float64), (n,)) if np.ndim(value) == 0 else np.asarray(value)
    if out.shape != (n,):
        raise OverrideError(f"Effects.{name} has {np.size(value)} entries for {n} actuated joints")
    return out.astype(np.float64)


def _load_spec(mjcf: str | Path) -> mujoco.MjSpec:
    """An ``MjSpec`` from a path or an XML string; an ``OverrideError`` naming the problem."""
    text = str(mjcf)
    try:
        if text.lstrip().startswith("<"):
            return mujoco.MjSpec.from_string(text)
        path = Path(text)
        if not path.is_file():
            raise OverrideError(f"robot_from_mjcf: no such MJCF file {text!r} (a path, or the XML itself)")
        return mujoco.MjSpec.from_file(str(path))
    except ValueError as exc:
        raise OverrideError(
            f"robot_from_mjcf: MuJoCo cannot read the MJCF: {' '.join(str(exc).split())[:200]}"
        ) from exc


def _actuated_joints(model: mujoco.MjModel) -> tuple[list[int], np.ndarray]:
    """The joint of each actuator (in actuator order) and each actuator's gear; an
    ``OverrideError`` for an MJCF this plant contract does not cover."""
    if model.nu == 0:
        raise OverrideError("robot_from_mjcf: the MJCF has no actuators")
    if not (model.njnt == model.nq == model.nv == model.nu):
        raise OverrideError(
            f"robot_from_mjcf: needs one hinge or slide joint per actuator and no other joints, got {model.njnt} "
            f"joints ({model.nq} positions) and {model.nu} actuators"
        )
    joints = []
    for i in range(model.nu):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i) or f"#{i}"
        if int(model.actuator_trntype[i]) != int(mujoco.mjtTrn.mjTRN_JOINT):
            raise OverrideError(f"robot_from_mjcf: actuator {name!r} does not act on a joint")
        j = int(model.actuator_trnid[i, 0])
        if int(model.jnt_type[j]) not in _ACTUATED:
            raise OverrideError(f"robot_from_mjcf: actuator {name!r} acts on a joint that is not a hinge or slide")
        if int(model.actuator_gaintype[i]) != int(mujoco.mjtGain.mjGAIN_FIXED) or model.actuator_gainprm[i, 0] != 1.0:
            raise OverrideError(f"robot_from_mjcf: actuator {name!r} is not a motor (fixed gain 1)")
        if int(model.actuator_biastype[i]) != int(mujoco.mjtBias.mjBIAS_NONE) or int(model.actuator_dyntype[i]) != int(
            mujoco.mjtDyn.mjDYN_NONE
        ):
            raise OverrideError(
                f"robot_from_mjcf: actuator {name!r} has a bias or its own dynamics; give a plain motor "
                "and add the lag as Effects(actuator_lag_s=...)"
            )
        if not model.actuator_ctrllimited[i]:
            raise OverrideError(f"robot_from_mjcf: actuator {name!r} needs a ctrlrange (the command limits)")
        joints.append(j)
    if joints != list(range(model.nu)):
        raise OverrideError(
            f"robot_from_mjcf: actuator i must act on joint i (in the joints' order), got joints {joints}"
        )
    return joints, model.actuator_gear[:, 0].astype(np.float64).copy()


def _torque_model(spec: mujoco.MjSpec) -> mujoco.MjModel:
    """The nominal model as :class:`~sim.nominal.NominalModel` drives it: the MJCF with gear 1
    and no command limits on every actuator, so that ``ctrl`` is the joint torque."""
    for actuator in spec.actuators:
        gear = np.array(actuator.gear, dtype=np.float64)
        gear[0] = 1.0
        actuator.gear = gear
        actuator.ctrllimited = 0
    return spec.compile()


def _with_effects(spec: mujoco.MjSpec, joints: list[int], nominal: mujoco.MjModel, effects: Effects) -> mujoco.MjModel:
    """The true plant: ``spec`` (modified in place) with the effects added, compiled."""
    n = len(joints)
    coulomb, viscous = _per_joint(effects.coulomb, n, "coulomb"), _per_joint(effects.viscous, n, "viscous")
    names = [mujoco.mj_id2name(nominal, mujoco.mjtObj.mjOBJ_JOINT, j) for j in joints]
    by_name = {j.name: j for j in spec.joints}
    for k, name in enumerate(names):
        joint = by_name.get(name) if name else None
        if joint is None:
            raise OverrideError("robot_from_mjcf: the actuated joints need names (to add friction to them)")
        joint.frictionloss = float(joint.frictionloss) + coulomb[k]
        damping = np.array(joint.damping, dtype=np.float64)
        damping[0] += viscous[k]
        joint.damping = damping
    if effects.actuator_lag_s > 0:
        for actuator in spec.actuators:
            actuator.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
            actuator.dynprm[0] = effects.actuator_lag_s
    if effects.payload_kg > 0:
        sites = list(spec.sites)
        if not sites:
            raise OverrideError("robot_from_mjcf: a payload needs a site to hang at; the MJCF has none")
        site = (
            sites[-1]
            if effects.payload_site is None
            else next((s for s in sites if s.name == effects.payload_site), None)
        )
        if site is None:
            raise OverrideError(f"robot_from_mjcf: no site {effects.payload_site!r} for the payload")
        body = site.parent.add_body(name="acrkn_payload", pos=site.pos)
        body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.02, 0, 0], mass=effects.payload_kg, contype=0, conaffinity=0
        )
    return spec.compile()


def _default_gains(nominal: mujoco.MjModel, joints: list[int], home: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """PD gains from the nominal inertia at home: ``kp = M_jj w^2``, ``kd = 2 M_jj w`` with
    ``w`` = 2 pi x 3 Hz (critically damped joints of a few Hz bandwidth; a start, not a tuning)."""
    data = mujoco.MjData(nominal)
    for k, j in enumerate(joints):
        data.qpos[nominal.jnt_qposadr[j]] = home[k]
    dofs = [int(nominal.jnt_dofadr[j]) for j in joints]
    inertia = np.empty(len(dofs))  # diag(M) by inverse dynamics (the mass-matrix API moved in MuJoCo 4)
    for k, dof in enumerate(dofs):
        data.qvel[:] = 0.0
        data.qacc[:] = 0.0
        mujoco.mj_inverse(nominal, data)
        rest = data.qfrc_inverse[dof]
        data.qacc[dof] = 1.0
        mujoco.mj_inverse(nominal, data)
        inertia[k] = max(float(data.qfrc_inverse[dof] - rest), 1e-6)
    w = 2 * np.pi * 3.0
    return inertia * w**2, 2 * inertia * w


def robot_from_mjcf(
    mjcf: str | Path,
    *,
    name: str = "user",
    dt: float = 0.01,
    effects: Effects = Effects(),
    home: Any = None,
    velocity_limit: Any = 2.0,
    acceleration_limit: Any = 10.0,
    jerk_limit: Any = 100.0,
    pd_kp: Any = None,
    pd_kd: Any = None,
    action_rate_limit: Any = None,
    ee_site: str | None = None,
) -> UserRobot:
    """A plant from your MJCF (see the module docstring for what it must contain).

    Args:
        mjcf: a path to an MJCF file, or the XML itself.
        name: the robot's name (in results and episode files).
        dt: control period (s); a multiple of the MJCF's physics ``timestep``.
        effects: the unmodelled effects of the true plant (:class:`Effects`).
        home: reset pose (rad or m per actuated joint); default the middle of each joint's range
            (0 for an unlimited joint).
        velocity_limit, acceleration_limit, jerk_limit: the references' limits per joint (rad/s,
            rad/s^2, rad/s^3; one number for all joints or one per joint).
        pd_kp, pd_kd: PD gains in torque units; default from the nominal inertia at home
            (:func:`_default_gains`).
        action_rate_limit: the largest command change per step the actuators accept, or None.
        ee_site: a site whose position is reported as the end effector (nominal kinematics).

    Raises:
        OverrideError: an MJCF that is not readable or not of this contract, a ``dt`` that is
            not a multiple of the physics step, or effects that do not fit it (one line).
    """
    spec = _load_spec(mjcf)
    try:
        nominal = spec.copy().compile()
    except ValueError as exc:
        raise OverrideError(
            f"robot_from_mjcf: MuJoCo cannot compile the MJCF: {' '.join(str(exc).split())[:200]}"
        ) from exc
    joints, gear = _actuated_joints(nominal)
    if np.any(gear == 0):
        raise OverrideError("robot_from_mjcf: an actuator has gear 0")
    n = len(joints)
    steps = dt / nominal.opt.timestep
    if not (dt > 0 and abs(steps - round(steps)) < 1e-9 and 1 <= round(steps) <= 100):
        raise OverrideError(f"robot_from_mjcf: dt {dt} must be 1 to 100 physics steps of {nominal.opt.timestep} s")
    limited = nominal.jnt_limited[joints].astype(bool)
    ranges = nominal.jnt_range[joints]
    low = np.where(limited, ranges[:, 0], -np.pi)
    high = np.where(limited, ranges[:, 1], np.pi)
    home_q = (low + high) / 2 if home is None else np.asarray(home, dtype=np.float64)
    if home_q.shape != (n,) or not ((low <= home_q) & (home_q <= high)).all():
        raise OverrideError(f"robot_from_mjcf: home must be {n} values inside the joint ranges, got {home}")
    if ee_site is not None and mujoco.mj_name2id(nominal, mujoco.mjtObj.mjOBJ_SITE, ee_site) < 0:
        raise OverrideError(f"robot_from_mjcf: no site {ee_site!r}")
    plant = _with_effects(spec.copy(), joints, nominal, effects)
    torque_model = _torque_model(spec.copy())
    kp, kd = _default_gains(nominal, joints, home_q)
    kp = kp if pd_kp is None else _per_joint(pd_kp, n, "pd_kp")
    kd = kd if pd_kd is None else _per_joint(pd_kd, n, "pd_kd")
    ctrl = nominal.actuator_ctrlrange
    robot_spec = RobotSpec(
        name=name,
        dt=float(dt),
        home=home_q,
        joint_low=low,
        joint_high=high,
        velocity_limit=_per_joint(velocity_limit, n, "velocity_limit"),
        acceleration_limit=_per_joint(acceleration_limit, n, "acceleration_limit"),
        jerk_limit=_per_joint(jerk_limit, n, "jerk_limit"),
        pd_kp=kp,
        pd_kd=kd,
        action_low=ctrl[:, 0].copy(),
        action_high=ctrl[:, 1].copy(),
        action_names=tuple(
            mujoco.mj_id2name(nominal, mujoco.mjtObj.mjOBJ_ACTUATOR, i) or f"u{i + 1}" for i in range(n)
        ),
        link_qpos=tuple((int(nominal.jnt_qposadr[j]),) for j in joints),
        motor_dofs=tuple(int(nominal.jnt_dofadr[j]) for j in joints),
        parameters={"effects": {f.name: getattr(effects, f.name) for f in fields(effects)}, "source": "mjcf"},
        action_rate_limit=None if action_rate_limit is None else _per_joint(action_rate_limit, n, "action_rate_limit"),
    )
    return UserRobot(robot_spec, plant, torque_model, gear, effects.deadzone, ee_site)
