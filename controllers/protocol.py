"""The Controller contract of docs/architecture.md, as a typing.Protocol."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from controllers.errors import ProblemError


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


REFERENCE_FIELDS = ("q", "qd", "qdd")


def checked_reference(
    reference: ReferenceWindow, rows: int, n_joints: int | None = None, who: str = "the controller"
) -> dict[str, np.ndarray]:
    """The first ``rows`` rows of a reference window's ``q``, ``qd``, ``qdd``, checked.

    A controller calls this before it changes any state of its own, so a bad window leaves it as
    it was.

    Args:
        reference: the window (anything with ``q``, ``qd``, ``qdd``).
        rows: how many rows the caller reads (row 0 is now), >= 1: ``lookahead + 1`` for a
            controller that reads its whole window, 1 for one that reads row 0 only.
        n_joints: the number of columns each must have; None: the same as ``q``'s.
        who: the reader, named in the message for a window with too few rows.

    Returns:
        ``{"q": ..., "qd": ..., "qdd": ...}``, float64 ``(rows, n_joints)`` each.

    Raises:
        ProblemError: a field is missing, not ``(>= rows, n_joints)``, or holds NaN / inf in the
            rows read (a broken reference, not a command of zero).
    """
    out: dict[str, np.ndarray] = {}
    for name in REFERENCE_FIELDS:
        if not hasattr(reference, name):
            raise ProblemError(f"the reference window has no {name!r} (expected q, qd, qdd, each (rows, n_joints))")
        try:
            arr = np.asarray(getattr(reference, name), dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ProblemError(f"reference {name}: expected numbers, got {getattr(reference, name)!r:.60}") from exc
        n = n_joints if n_joints is not None else (out["q"].shape[1] if out else None)
        if arr.ndim != 2 or (n is not None and arr.shape[1] != n):
            columns = n if n is not None else "n_joints"
            raise ProblemError(f"reference {name}: expected shape (rows, {columns}), got {arr.shape}")
        if len(arr) < rows:
            needs = f"needs lookahead + 1 = {rows}" if rows > 1 else "reads row 0"
            raise ProblemError(f"the reference window has {len(arr)} rows; {who} {needs}")
        arr = arr[:rows]
        bad = ~np.isfinite(arr).all(axis=1)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise ProblemError(f"reference {name} row {row} must be finite, got {arr[row]}")
        out[name] = arr
    return out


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
