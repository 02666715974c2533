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


ObservationRange = tuple[np.ndarray, np.ndarray]


def observation_range(
    low: Any, high: Any, obs_dim: int | None = None, who: str = "observation range"
) -> ObservationRange | None:
    """A declared plausible observation range ``(low, high)``, checked (None when both are None).

    The range is in observation units (rad, rad/s) and wide: what no real sample leaves (a
    robot's ``observation_low`` / ``observation_high``), so that an entry outside it is a sensor
    fault, not a state. ``-inf`` / ``inf`` leave an entry unbounded.

    Args:
        low, high: ``(d,)`` each, ``low < high``; None and None: no range (finiteness only).
        obs_dim: the size both must have; None: any, the same for both.
        who: named in the message.

    Returns:
        float64 ``(low, high)``, or None.

    Raises:
        ProblemError: only one of them given, another shape, NaN, or ``low >= high``.
    """
    if low is None and high is None:
        return None
    if low is None or high is None:
        raise ProblemError(f"{who}: give both low and high (or neither), got low={low!r:.40}, high={high!r:.40}")
    try:
        lo, hi = (np.asarray(v, dtype=np.float64).reshape(-1) for v in (low, high))
    except (TypeError, ValueError) as exc:
        raise ProblemError(f"{who}: expected arrays of numbers, got {low!r:.40}, {high!r:.40}") from exc
    size = lo.size if obs_dim is None else int(obs_dim)
    if lo.shape != (size,) or hi.shape != (size,):
        raise ProblemError(f"{who}: low and high must have shape ({size},), got {lo.shape} and {hi.shape}")
    if np.isnan(lo).any() or np.isnan(hi).any() or not (lo < hi).all():
        raise ProblemError(f"{who}: expected low < high in every entry (no NaN), got {lo}, {hi}")
    return lo, hi


def plausible_observation(obs: np.ndarray, bounds: ObservationRange | None) -> bool:
    """Whether an observation may be acted on: every entry finite and inside ``bounds`` (the
    :func:`observation_range`; None: finiteness only). An observation that is not is a missing
    sample for every controller (as with ``valid=False``), never a state to act on.

    Args:
        obs: the observation, raveled to ``(d,)`` (``d`` as the range's).
        bounds: ``(low, high)`` or None.
    """
    obs = np.asarray(obs, dtype=np.float64).reshape(-1)
    if not np.isfinite(obs).all():
        return False
    if bounds is None:
        return True
    low, high = bounds
    return obs.shape == low.shape and bool(((obs >= low) & (obs <= high)).all())


def check_plausible_reference(
    rows: dict[str, np.ndarray], bounds: ObservationRange | None, who: str = "the controller"
) -> None:
    """``ProblemError`` when a checked reference row asks for an observation outside ``bounds``
    (the controller's plausible observation range, :func:`observation_range`).

    A learned-model controller feeds reference rows to its model as observations (the inverse
    head's desired sample, the reference-driven belief): a finite but absurd row (1e300 rad) no
    sensor could report overflows the network and leaves a NaN state behind, so it is refused,
    like a NaN row, before the controller changes any state.

    Args:
        rows: ``{"q", "qd", ...}`` from :func:`checked_reference`, ``(rows, n_joints)`` each.
        bounds: ``(low, high)`` over ``[q, qd]`` (``2 n_joints`` entries) or over ``q`` alone
            (``n_joints``); None, or another size: nothing to check here.
        who: the reader, named in the message.
    """
    if bounds is None:
        return
    low, high = bounds
    q, qd = rows["q"], rows["qd"]
    n = q.shape[-1]
    if low.size == 2 * n:
        wanted = np.concatenate([q, qd], axis=-1)
    elif low.size == n:
        wanted = q
    else:
        return
    outside = (wanted < low) | (wanted > high)
    if outside.any():
        row, j = (int(i) for i in np.argwhere(outside)[0])
        field, joint = ("q", j) if j < n else ("qd", j - n)
        raise ProblemError(
            f"reference {field} row {row} joint {joint + 1}: {wanted[row, j]:.6g} is outside the plausible "
            f"observation range [{low[j]:.6g}, {high[j]:.6g}] of {who}"
        )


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

    Read-only properties, so a plant's plain attributes (or richer types) satisfy them. Optional
    and read where a robot has them: ``obs_dim`` and ``observation_low`` / ``observation_high``
    (``(obs_dim,)``, the plausible sensor range, :func:`observation_range`).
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
