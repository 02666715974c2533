"""The Controller contract of docs/architecture.md, as a typing.Protocol."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class ReferenceWindow(Protocol):
    """What a controller reads from the reference: arrays of shape (lookahead + 1, n_joints).

    Row 0 is the reference at the current step, row 1 the next control step, ...; the end is
    padded by repeating the final sample. Units: rad, rad/s, rad/s^2 (or the robot's joint units).
    Read-only, so a frozen dataclass (``sim.reference.ReferenceWindow``) implements it.
    """

    @property
    def q(self) -> np.ndarray: ...

    @property
    def qd(self) -> np.ndarray: ...

    @property
    def qdd(self) -> np.ndarray: ...


@runtime_checkable
class Controller(Protocol):
    """A feedback controller the closed-loop runner can drive.

    Attributes (read-only: plain attributes or properties):
        lookahead: How many future reference samples ``act`` wants (>= 1).
        diagnostics: Details of the last ``act``; ``"solve_time_s"`` is read by the runner.
    """

    @property
    def lookahead(self) -> int: ...

    @property
    def diagnostics(self) -> dict[str, Any]: ...

    def reset(self) -> None:
        """Forget all internal state (call before an episode)."""
        ...

    def act(self, obs: np.ndarray, reference: ReferenceWindow, valid: bool = True) -> np.ndarray:
        """Action (d_a,) for observation ``obs`` (d_o,); ``valid=False`` = the sensor dropped it."""
        ...


class InverseDynamicsModel(Protocol):
    """A nominal model with rigid-body inverse dynamics (what computed torque calls)."""

    def inverse_dynamics(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """The action ``(d_a,)`` for joint positions, velocities, accelerations ``(n_joints,)``."""
        ...


class PDRobot(Protocol):
    """What :meth:`controllers.PD.for_robot` reads from a robot: a structural subset of the
    plant contract (``sim.protocol.Robot``), declared here because controllers never import sim.

    Read-only properties, so a plant's plain attributes (or richer types) satisfy them.
    """

    @property
    def pd_kp(self) -> np.ndarray: ...  # (n_joints,) torque / rad

    @property
    def pd_kd(self) -> np.ndarray: ...  # (n_joints,) torque / (rad/s)

    @property
    def position_slice(self) -> slice: ...

    @property
    def velocity_slice(self) -> slice: ...

    @property
    def action_low(self) -> np.ndarray: ...  # (d_a,)

    @property
    def action_high(self) -> np.ndarray: ...  # (d_a,)

    def torque_to_action(self, tau: np.ndarray, obs: np.ndarray) -> np.ndarray: ...


class ComputedTorqueRobot(PDRobot, Protocol):
    """What :meth:`controllers.ComputedTorque.for_robot` reads: :class:`PDRobot` plus the nominal
    model's inverse dynamics (``action_to_torque`` is optional and looked up at run time)."""

    @property
    def nominal(self) -> InverseDynamicsModel: ...
