"""The plant contract (docs/sim.md) as ``typing.Protocol``: what the runner, the controllers'
``for_robot`` constructors and the oracle MPC may rely on. ``sim.robots.base.MujocoRobot``
implements it; a user's own simulator or hardware driver implements :class:`Robot` (and
:class:`OracleRobot` only if the oracle MPC should plan on it)."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class NominalDynamics(Protocol):
    """The nominal rigid-body model of a plant (what computed torque uses)."""

    def inverse_dynamics(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """The action ``(d_a,)`` for joint positions, velocities, accelerations ``(n_joints,)``."""
        ...

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Joint torques ``(n_joints,)`` that hold the arm at rest at ``q`` (the collectors' hold)."""
        ...


@runtime_checkable
class Robot(Protocol):
    """A plant the closed-loop runner can drive.

    Units: joint positions rad, velocities rad/s, time s, actions in the robot's own units
    (Nm for torque-driven robots). Arrays are ``(d_a,)`` for actions and ``(n_joints,)`` for
    joint quantities; the observation is ``[q (n_joints), qd (n_joints)]``.
    """

    name: str
    dt: float
    n_joints: int
    obs_dim: int
    act_dim: int
    obs_names: tuple[str, ...]
    action_names: tuple[str, ...]
    action_low: np.ndarray
    action_high: np.ndarray
    joint_low: np.ndarray
    joint_high: np.ndarray
    home: np.ndarray
    velocity_limit: np.ndarray
    acceleration_limit: np.ndarray
    jerk_limit: np.ndarray
    position_slice: slice
    velocity_slice: slice
    pd_kp: np.ndarray
    pd_kd: np.ndarray
    # (obs_dim,) the plausible sensor range (observation units): a sample with an entry outside it
    # is a sensor fault, which the controllers treat as a missing sample
    observation_low: np.ndarray
    observation_high: np.ndarray
    limit_hits: int
    last_torque: np.ndarray  # mean applied joint torque over the last step, (n_joints,)
    # Optional (read with getattr, not part of the isinstance check): ``action_rate_limit``, the
    # largest command change per control step the actuators accept, (d_a,) in action units; the
    # runner then counts the steps that exceed it (sim.metrics.action_rate_metrics).

    @property
    def nominal(self) -> NominalDynamics:
        """The nominal model (read-only, so a plant may return a richer one)."""
        ...

    def reset(self, seed: int | None = None, q0: np.ndarray | None = None) -> np.ndarray: ...

    def step(self, action: np.ndarray) -> np.ndarray: ...

    def observation(self) -> np.ndarray: ...

    def get_state(self) -> np.ndarray: ...

    def set_state(self, state: np.ndarray) -> None: ...

    def torque_to_action(self, tau: np.ndarray, obs: np.ndarray) -> np.ndarray: ...

    def action_to_torque(self, action: np.ndarray, obs: np.ndarray) -> np.ndarray: ...

    def metadata(self) -> dict[str, Any]: ...


@runtime_checkable
class OracleRobot(Robot, Protocol):
    """A :class:`Robot` that exposes its full simulator state (the oracle MPC plans on it)."""

    @property
    def state_dim(self) -> int: ...

    def sim_state(self) -> np.ndarray: ...

    def step_sim_state(self, x: np.ndarray, u: np.ndarray) -> np.ndarray: ...

    def linearize(self, x: np.ndarray, u: np.ndarray, *, smooth: bool = False) -> tuple[np.ndarray, np.ndarray]: ...

    def state_to_obs(self, x: np.ndarray) -> np.ndarray: ...

    def obs_jacobian(self) -> np.ndarray: ...
