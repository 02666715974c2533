"""The generic MuJoCo plant shared by every robot: stepping, state, limits and oracle Jacobians.

A robot module builds two MJCF models (the true plant and the nominal rigid-body model) and a
:class:`RobotSpec`; :class:`MujocoRobot` turns them into the plant of the contract in
``docs/architecture.md``. The physics state is ``x = [qpos (nq), qvel (nv), act (na)]`` (every joint
is a hinge, so ``nq == nv`` and the tangent space of ``mjd_transitionFD`` is ``x`` itself). Link
joint positions are sums of hinge angles (motor angle + deflection), so the observation is
linear in ``x``: ``obs = C x``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from sim.errors import ActionError, SimulationError
from sim.nominal import NominalModel

if TYPE_CHECKING:
    from sim.protocol import OracleRobot

_UNSTABLE = (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQPOS)

# The declared plausible observation range (``observation_low`` / ``observation_high``): joint
# positions within the joint limits widened by OBSERVATION_POSITION_MARGIN (rad, half a turn),
# velocities within OBSERVATION_VELOCITY_FACTOR x velocity_limit. Why so wide: no real sample may be
# refused, and saturated bang-bang commands drive the flexible Panda about 1 rad past a limit at
# 40 x its velocity limit, while a sensor fault (1e6 rad) lies far outside either.
OBSERVATION_POSITION_MARGIN = float(np.pi)
OBSERVATION_VELOCITY_FACTOR = 100.0


@dataclass(frozen=True)
class FieldRange:
    """The values one field of a robot config may take, per entry of a per-joint tuple, in the
    field's own units (``make_robot`` refuses an override outside it with an ``OverrideError``).

    Attributes:
        low, high: the bounds (``-inf`` / ``inf``: none).
        low_open, high_open: the bound itself is excluded (``> 0`` rather than ``>= 0``).
    """

    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False

    def __contains__(self, value: float) -> bool:
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    def __str__(self) -> str:
        if math.isinf(self.high):
            return f"{'>' if self.low_open else '>='} {self.low:g}"
        return f"in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}{')' if self.high_open else ']'}"


#: a mass, a length, a time constant, a force: zero or less is no physical part
POSITIVE = FieldRange(0.0, low_open=True)
#: a friction, a damping, an inertia, a scale, a gain: zero switches the effect off
NON_NEGATIVE = FieldRange(0.0)
#: the ranges of the fields every robot config has (its ``RANGES`` adds its own)
COMMON_RANGES: dict[str, FieldRange] = {
    "timestep": POSITIVE,
    "payload_kg": NON_NEGATIVE,
    "friction_scale": NON_NEGATIVE,
    "stiffness_scale": NON_NEGATIVE,
    "pd_kp": NON_NEGATIVE,
    "pd_kd": NON_NEGATIVE,
}


@dataclass(frozen=True)
class RobotSpec:
    """Static description of a robot, everything except the MuJoCo models.

    Attributes:
        name: registry name.
        dt: control period (s).
        home: reset pose (rad), (n_joints,).
        joint_low, joint_high: joint limits (rad), (n_joints,).
        velocity_limit: joint speed limits (rad/s).
        acceleration_limit: stated acceleration limits for references (rad/s^2).
        jerk_limit: stated jerk limits for references (rad/s^3).
        pd_kp, pd_kd: stated PD gains (Nm/rad, Nm s/rad).
        action_low, action_high: actuator command limits, (d_a,).
        action_names: one name per command.
        link_qpos: per joint, the qpos indices whose sum is the link angle.
        motor_dofs: per joint, the dof index where the actuator torque acts.
        parameters: every physical parameter (JSON-serialisable), for metadata.
        init_noise: std of the random perturbation of the reset pose (rad).
        action_rate_limit: the largest command change per control step the actuators accept
            (action units per step), (d_a,); None = none stated.
    """

    name: str
    dt: float
    home: np.ndarray
    joint_low: np.ndarray
    joint_high: np.ndarray
    velocity_limit: np.ndarray
    acceleration_limit: np.ndarray
    jerk_limit: np.ndarray
    pd_kp: np.ndarray
    pd_kd: np.ndarray
    action_low: np.ndarray
    action_high: np.ndarray
    action_names: tuple[str, ...]
    link_qpos: tuple[tuple[int, ...], ...]
    motor_dofs: tuple[int, ...]
    parameters: dict[str, Any] = field(default_factory=dict)
    init_noise: float = 0.01
    action_rate_limit: np.ndarray | None = None


def _float_copy(value: np.ndarray) -> np.ndarray:
    """A float64 copy the robot owns (the spec stays untouched)."""
    return np.asarray(value, dtype=np.float64).copy()


class MujocoRobot:
    """A simulated robot (the plant). See ``docs/architecture.md``, "The plant contract".

    Subclasses provide the static actuator map (:meth:`action_to_torque`,
    :meth:`torque_to_action`) and optionally a command pre-map (:meth:`_command_to_ctrl`, e.g. a
    deadzone) that sits between the action and MuJoCo's ``ctrl``.
    """

    ee_site: str | None = None
    # set from the spec in __init__ (float64 copies; units as in RobotSpec)
    action_low: np.ndarray
    action_high: np.ndarray
    joint_low: np.ndarray
    joint_high: np.ndarray
    home: np.ndarray
    velocity_limit: np.ndarray
    acceleration_limit: np.ndarray
    jerk_limit: np.ndarray
    pd_kp: np.ndarray
    pd_kd: np.ndarray
    observation_low: np.ndarray
    observation_high: np.ndarray

    def __init__(
        self,
        spec: RobotSpec,
        model: mujoco.MjModel,
        nominal_model: mujoco.MjModel | tuple[mujoco.MjModel, mujoco.MjModel],
    ) -> None:
        self.spec = spec
        self.name = spec.name
        self.model = model
        self.data = mujoco.MjData(model)
        self._scratch = mujoco.MjData(model)
        self.dt = float(spec.dt)
        self.n_substeps = int(round(self.dt / model.opt.timestep))
        self.n_joints = len(spec.link_qpos)
        self.obs_dim = 2 * self.n_joints
        self.act_dim = int(model.nu)
        self.position_slice = slice(0, self.n_joints)
        self.velocity_slice = slice(self.n_joints, 2 * self.n_joints)
        self.obs_names = tuple(f"q{i + 1}" for i in range(self.n_joints)) + tuple(
            f"qd{i + 1}" for i in range(self.n_joints)
        )
        self.action_names = spec.action_names
        self.action_low = _float_copy(spec.action_low)
        self.action_high = _float_copy(spec.action_high)
        # (d_a,) largest accepted command change per step, or None (see RobotSpec)
        self.action_rate_limit = None if spec.action_rate_limit is None else _float_copy(spec.action_rate_limit)
        self.joint_low = _float_copy(spec.joint_low)
        self.joint_high = _float_copy(spec.joint_high)
        self.velocity_limit = _float_copy(spec.velocity_limit)
        self.acceleration_limit = _float_copy(spec.acceleration_limit)
        self.jerk_limit = _float_copy(spec.jerk_limit)
        self.pd_kp = _float_copy(spec.pd_kp)
        self.pd_kd = _float_copy(spec.pd_kd)
        self.home = _float_copy(spec.home)
        # (obs_dim,) the plausible sensor range, see OBSERVATION_POSITION_MARGIN (rad, rad/s)
        self.observation_low = np.concatenate(
            [self.joint_low - OBSERVATION_POSITION_MARGIN, -OBSERVATION_VELOCITY_FACTOR * self.velocity_limit]
        )
        self.observation_high = np.concatenate(
            [self.joint_high + OBSERVATION_POSITION_MARGIN, OBSERVATION_VELOCITY_FACTOR * self.velocity_limit]
        )
        self._S = np.zeros((self.n_joints, model.nq))
        for j, idx in enumerate(spec.link_qpos):
            self._S[j, list(idx)] = 1.0
        self._C = np.zeros((self.obs_dim, self.state_dim))
        self._C[self.position_slice, : model.nq] = self._S
        self._C[self.velocity_slice, model.nq : model.nq + model.nv] = self._S
        self._motor = np.asarray(spec.motor_dofs, dtype=np.int64)
        self._state_spec = mujoco.mjtState.mjSTATE_INTEGRATION
        torque_model, static_model = nominal_model if isinstance(nominal_model, tuple) else (nominal_model, None)
        self.nominal = NominalModel(
            torque_model, self.dt, self.action_to_torque, self.torque_to_action, self.n_joints, static_model
        )
        self.limit_hits = 0
        self.last_torque = np.zeros(self.n_joints)
        self.reset(0)

    # ---------------------------------------------------------------- static actuator map
    def action_to_torque(self, action: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Idealised static map from a command to joint torques (Nm), no actuator dynamics."""
        return np.asarray(action, dtype=np.float64).copy()

    def torque_to_action(self, tau: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`action_to_torque`, clipped to the action limits."""
        return np.clip(np.asarray(tau, dtype=np.float64), self.action_low, self.action_high)

    def _command_to_ctrl(self, u: np.ndarray) -> np.ndarray:
        """Map a (clipped) action to MuJoCo ctrl; identity unless the robot has a deadzone."""
        return u

    def _command_derivative(self, u: np.ndarray) -> np.ndarray:
        """Diagonal of d ctrl / d action at ``u``."""
        return np.ones_like(u)

    def _planning_command_derivative(self, u: np.ndarray) -> np.ndarray:
        """A derivative of the command map for planners (``linearize(smooth=True)``): the exact
        one unless the map has flat parts (a deadzone) where a planner would stall."""
        return self._command_derivative(u)

    # ---------------------------------------------------------------- plant API
    @property
    def state_dim(self) -> int:
        """Dimension of the oracle state ``x = [qpos, qvel, act]``."""
        return int(self.model.nq + self.model.nv + self.model.na)

    def reset(self, seed: int | None = None, q0: np.ndarray | None = None) -> np.ndarray:
        """Reset to static equilibrium at ``q0`` (default: home plus seeded noise).

        The links rest at ``q0`` with zero velocity; joint springs are preloaded (deflection
        ``-g(q0) / K``), a backlash rests on the stop that gravity loads, and the actuator
        states hold the nominal gravity command, so a controller that holds gravity starts
        without a transient.

        Args:
            seed: seed of the reset-pose perturbation (``init_noise``; unused when ``q0`` given).
            q0: link joint positions (rad), (n_joints,).

        Returns:
            The observation ``[q, qd]``, (obs_dim,).
        """
        mujoco.mj_resetData(self.model, self.data)
        if q0 is None:
            rng = np.random.default_rng(seed)
            q0 = self.home + self.spec.init_noise * rng.standard_normal(self.n_joints)
            q0 = np.clip(q0, self.joint_low, self.joint_high)
        q0 = np.asarray(q0, dtype=np.float64)
        if q0.shape != (self.n_joints,) or not np.all(np.isfinite(q0)):
            raise ActionError(f"q0 must be finite with shape ({self.n_joints},), got {q0!r}")
        self._last_seed = seed
        gravity = self.nominal.gravity(q0)
        for j, idx in enumerate(self.spec.link_qpos):
            deflection = self._rest_deflection(idx, gravity[j])
            self.data.qpos[idx[0]] = q0[j] - deflection
            if len(idx) > 1:
                self.data.qpos[idx[1]] = deflection
        if self.model.na == self.act_dim:
            obs0 = np.concatenate([q0, np.zeros(self.n_joints)])
            self.data.act[:] = np.clip(self.torque_to_action(gravity, obs0), self.action_low, self.action_high)
        mujoco.mj_forward(self.model, self.data)
        self.limit_hits = 0
        self.last_torque = np.zeros(self.n_joints)
        return self.observation()

    def _rest_deflection(self, idx: tuple[int, ...], gravity: float) -> float:
        """Static deflection (rad) of a series hinge under the gravity torque ``gravity``."""
        if len(idx) < 2:
            return 0.0
        joint = idx[1]  # every joint is a hinge: qpos index == joint id
        stiffness = float(self.model.jnt_stiffness[joint])
        if stiffness > 0:
            return -gravity / stiffness
        if self.model.jnt_limited[joint]:
            low, high = self.model.jnt_range[joint]
            return float(low if gravity > 0 else high)
        return 0.0

    def observation(self) -> np.ndarray:
        """Link-side ``[q (n_joints), qd (n_joints)]`` (rad, rad/s)."""
        return np.concatenate([self._S @ self.data.qpos, self._S @ self.data.qvel])

    def link_acceleration(self) -> np.ndarray:
        """Link-side joint accelerations (rad/s^2) from the last physics step."""
        return self._S @ self.data.qacc

    def check_action(self, action: np.ndarray) -> np.ndarray:
        """Validate shape and finiteness; return a float64 copy (unclipped)."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.act_dim,):
            raise ActionError(f"{self.name}: action must have shape ({self.act_dim},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ActionError(f"{self.name}: action must be finite, got {a}")
        return a.copy()

    def step(self, action: np.ndarray) -> np.ndarray:
        """Apply ``action`` for one control period (zero-order hold) and return the observation.

        Out-of-range components are clipped to ``[action_low, action_high]`` and counted in
        ``limit_hits``. ``last_torque`` holds the mean applied joint torque over the period.

        Raises:
            ActionError: wrong shape or non-finite action.
            SimulationError: the state became non-finite or MuJoCo flagged instability.
        """
        a = self.check_action(action)
        clipped = np.clip(a, self.action_low, self.action_high)
        self.limit_hits += int(np.count_nonzero(clipped != a))
        self.data.ctrl[:] = self._command_to_ctrl(clipped)
        torque = np.zeros(self.n_joints)
        for _ in range(self.n_substeps):
            mujoco.mj_step(self.model, self.data)
            torque += self.data.qfrc_actuator[self._motor]
        self.last_torque = torque / self.n_substeps
        self._check_stable()
        return self.observation()

    def _check_stable(self) -> None:
        d = self.data
        bad = any(d.warning[w].number > 0 for w in _UNSTABLE)
        if bad or not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            state = np.concatenate([d.qpos, d.qvel, d.act])
            raise SimulationError(
                f"{self.name}: simulation diverged at t={d.time:.4f} s (expected a finite, stable state), state={state}"
            )

    def get_state(self) -> np.ndarray:
        """Full physics state (time, qpos, qvel, act, warm start, ...), exact round trip."""
        size = mujoco.mj_stateSize(self.model, self._state_spec)
        out = np.empty(size)
        mujoco.mj_getState(self.model, self.data, out, self._state_spec)
        return np.concatenate([out, [float(self.limit_hits)]])

    def set_state(self, state: np.ndarray) -> None:
        """Restore a state from :meth:`get_state`."""
        state = np.asarray(state, dtype=np.float64)
        size = mujoco.mj_stateSize(self.model, self._state_spec)
        if state.shape != (size + 1,):
            raise ActionError(f"{self.name}: state must have shape ({size + 1},), got {state.shape}")
        mujoco.mj_setState(self.model, self.data, state[:size], self._state_spec)
        self.limit_hits = int(state[size])
        mujoco.mj_forward(self.model, self.data)

    def metadata(self) -> dict[str, Any]:
        """The JSON metadata of the episode format (without ``seed``)."""
        return {
            "format": "acrkn-episodes",
            "version": 1,
            "robot": self.name,
            "dt": self.dt,
            "obs_names": list(self.obs_names),
            "action_names": list(self.action_names),
            "action_low": self.action_low.tolist(),
            "action_high": self.action_high.tolist(),
            "action_rate_limit": None if self.action_rate_limit is None else self.action_rate_limit.tolist(),
            "joint_low": self.joint_low.tolist(),
            "joint_high": self.joint_high.tolist(),
            "velocity_limit": self.velocity_limit.tolist(),
            "observation_low": self.observation_low.tolist(),
            "observation_high": self.observation_high.tolist(),
            "parameters": dict(self.spec.parameters),
            "seed": self._last_seed,
        }

    def ee_position(self, q: np.ndarray) -> np.ndarray | None:
        """End-effector position (m) at link angles ``q`` (nominal kinematics), or None."""
        if self.ee_site is None:
            return None
        return self.nominal.site_position(self.ee_site, q)

    # ---------------------------------------------------------------- oracle hooks
    def sim_state(self) -> np.ndarray:
        """Oracle state ``x = [qpos, qvel, act]`` of the true plant, (state_dim,)."""
        d = self.data
        return np.concatenate([d.qpos, d.qvel, d.act])

    def _load_scratch(self, x: np.ndarray, u: np.ndarray) -> mujoco.MjData:
        m, d = self.model, self._scratch
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.state_dim,):
            raise ActionError(f"{self.name}: x must have shape ({self.state_dim},), got {x.shape}")
        mujoco.mj_resetData(m, d)
        d.qpos[:] = x[: m.nq]
        d.qvel[:] = x[m.nq : m.nq + m.nv]
        d.act[:] = x[m.nq + m.nv :]
        d.ctrl[:] = self._command_to_ctrl(self.check_action(u))
        return d

    def step_sim_state(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One control period of the true plant from oracle state ``x`` with action ``u``.

        Stateless (uses a scratch ``MjData``); ``u`` is not clipped (the caller's bounds rule).
        """
        d = self._load_scratch(x, u)
        mujoco.mj_step(self.model, d, nstep=self.n_substeps)
        return np.concatenate([d.qpos, d.qvel, d.act])

    def linearize(
        self, x: np.ndarray, u: np.ndarray, eps: float = 1e-6, smooth: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians of :meth:`step_sim_state` over one control period.

        Chains MuJoCo's per-physics-step ``mjd_transitionFD`` (centred) across the substeps:
        ``A = A_n ... A_1``, ``B = sum_i A_n ... A_{i+1} B_i`` (the action is held).
        ``smooth=True`` replaces the command map's derivative by the planners' one (the hydraulic
        deadzone's is 0 inside it, which would pin a plan at rest); the default is exact.

        Returns:
            ``A`` (state_dim, state_dim) and ``B`` (state_dim, act_dim).
        """
        m = self.model
        d = self._load_scratch(x, u)
        n, nu = self.state_dim, m.nu
        a_step, b_step = np.zeros((n, n)), np.zeros((n, nu))
        a_tot, b_tot = np.eye(n), np.zeros((n, nu))
        for _ in range(self.n_substeps):
            mujoco.mjd_transitionFD(m, d, eps, True, a_step, b_step, None, None)
            a_tot = a_step @ a_tot
            b_tot = a_step @ b_tot + b_step
            mujoco.mj_step(m, d)
        u = np.asarray(u, dtype=np.float64)
        return a_tot, b_tot * (self._planning_command_derivative(u) if smooth else self._command_derivative(u))

    def state_to_obs(self, x: np.ndarray) -> np.ndarray:
        """Observation of oracle state ``x``: ``C x``."""
        return self._C @ np.asarray(x, dtype=np.float64)

    def obs_jacobian(self) -> np.ndarray:
        """``C`` with ``obs = C x``, (obs_dim, state_dim)."""
        return self._C.copy()


if TYPE_CHECKING:  # static check that the generic plant implements the whole contract

    def _implements_contract(robot: MujocoRobot) -> OracleRobot:
        return robot
