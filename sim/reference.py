"""Jerk-limited joint-space references from Ruckig through waypoints.

Each segment between two waypoints is one Ruckig time-optimal trajectory that starts and ends
at rest (zero velocity and acceleration), followed by a short hold, so the whole reference is
continuous in position, velocity and acceleration and respects the velocity, acceleration and
jerk limits of every segment. Limits are the robot's ``velocity_limit``,
``acceleration_limit`` and ``jerk_limit`` scaled by ``speed``.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np
import ruckig

from sim.errors import SimError
from sim.protocol import Robot


@dataclass(frozen=True)
class ReferenceWindow:
    """Rows k .. k + lookahead of a reference, each (lookahead + 1, n_joints)."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray


@dataclass(frozen=True)
class Reference:
    """A joint-space reference sampled at the control period.

    Attributes:
        t: sample times (s), (N,).
        q, qd, qdd: positions (rad), velocities (rad/s), accelerations (rad/s^2), (N, n_joints).
        dt: sample period (s).
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    dt: float

    def __post_init__(self) -> None:
        """Raises ``SimError`` unless ``t`` is finite ``(N,)`` with N >= 1, ``q``, ``qd``, ``qdd``
        are finite ``(N, n_joints)`` each and ``dt`` is finite and > 0 (the message names the first
        field and row that is not). The fields are stored as float64 arrays (``t``, ``q``, ``qd``,
        ``qdd``; lists or int arrays are converted, so windows are always float arrays) and
        ``dt`` as a float."""
        t = _float_array("t", self.t)
        if t.ndim != 1 or len(t) < 1:
            raise SimError(f"reference t: expected shape (N,) with N >= 1, got {t.shape}")
        _check_rows("t", t[:, None])
        object.__setattr__(self, "t", t)
        cols = None  # (q's column count, once q is checked)
        for name in ("q", "qd", "qdd"):
            arr = _float_array(name, getattr(self, name))
            cols = arr.shape[-1] if cols is None and arr.ndim == 2 else cols
            if arr.ndim != 2 or arr.shape != (len(t), cols):
                raise SimError(f"reference {name}: expected shape ({len(t)}, n_joints) like t and q, got {arr.shape}")
            _check_rows(name, arr)
            object.__setattr__(self, name, arr)
        if not _is_real(self.dt) or not (math.isfinite(self.dt) and self.dt > 0):
            raise SimError(f"reference dt must be a finite number of seconds > 0, got {self.dt!r}")
        object.__setattr__(self, "dt", float(self.dt))

    def __len__(self) -> int:
        return len(self.t)

    def window(self, k: int, lookahead: int = 1) -> ReferenceWindow:
        """Rows ``k .. k + lookahead``, padded by repeating the last sample (rows checked finite
        once, at construction; a controller checks the rows it reads, ``controllers.checked_reference``).

        Raises:
            SimError: ``k`` or ``lookahead`` is not an integer >= 0.
        """
        for name, value in (("k", k), ("lookahead", lookahead)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise SimError(f"window: {name} must be an integer >= 0, got {value!r}")
        idx = np.minimum(np.arange(k, k + lookahead + 1), len(self.t) - 1)
        return ReferenceWindow(q=self.q[idx], qd=self.qd[idx], qdd=self.qdd[idx])


def _is_real(value: Any) -> bool:
    """A real number (Python's or numpy's), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _float_array(name: str, value: Any) -> np.ndarray:
    """``value`` as a float64 array (the same object when it is one), or a ``SimError``."""
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:  # (strings, ragged rows, objects)
        raise SimError(f"reference {name}: expected an array of numbers, got {value!r:.60}") from exc


def _check_rows(name: str, rows: np.ndarray) -> None:
    """``SimError`` naming the first of ``rows`` with NaN or inf."""
    bad = ~np.isfinite(rows).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise SimError(f"reference {name} row {i} must be finite, got {rows[i]}")


# Positions this far (rad) past a joint limit still count as on it: rounding of Ruckig's samples and
# of a reset pose, far below any tracking error.
JOINT_LIMIT_TOL = 1e-9


def check_joint_limits(robot: Robot, q: np.ndarray, what: str = "reference") -> None:
    """``SimError`` (one line) when a position of ``q`` ``(N, n_joints)`` (rad) leaves the robot's
    joint limits (``joint_low`` / ``joint_high``, with :data:`JOINT_LIMIT_TOL`): a reference the
    robot cannot follow, which a controller would otherwise chase into its limits. A robot without
    joint limits (only the reference limits) is not checked."""
    low, high = getattr(robot, "joint_low", None), getattr(robot, "joint_high", None)
    if low is None or high is None:
        return
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    outside = (q < low - JOINT_LIMIT_TOL) | (q > high + JOINT_LIMIT_TOL)
    if outside.any():
        row, joint = (int(i) for i in np.argwhere(outside)[0])
        name = getattr(robot, "name", "the robot")
        raise SimError(
            f"{what} row {row} joint {joint + 1}: {q[row, joint]:.6g} rad is outside {name}'s joint limits "
            f"[{low[joint]:.6g}, {high[joint]:.6g}] ({int(outside.any(axis=1).sum())} rows outside)"
        )


# The most samples a reference may have (about 83 min at the Panda's 5 ms, 2.8 h at 10 ms; a
# 7-joint reference of this length holds 170 MB): a hold or a speed that asks for more (hold_s =
# 1e300, speed = 1e-9) is a mistake, refused before any sample is allocated.
MAX_REFERENCE_SAMPLES = 1_000_000


# The smallest share of the limits a reference may move at (excluded): below it Ruckig's
# calculation fails (it does from about 1e-6 on) and a move of a radian would last weeks; a
# speed of 1e-300 is a mistake even for a reference that only holds one waypoint.
MIN_SPEED = 1e-6


def _limits(robot: Robot, speed: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if not _is_real(speed) or not MIN_SPEED < speed <= 1.0:
        raise SimError(f"speed must be a fraction in (0, 1], above {MIN_SPEED:g}, got {speed!r}")
    return (
        speed * np.asarray(robot.velocity_limit),
        speed * np.asarray(robot.acceleration_limit),
        speed * np.asarray(robot.jerk_limit),
    )


def _segment(start: np.ndarray, goal: np.ndarray, limits: tuple) -> ruckig.Trajectory:
    n = len(start)
    otg, inp, traj = ruckig.Ruckig(n), ruckig.InputParameter(n), ruckig.Trajectory(n)
    inp.current_position, inp.target_position = list(start), list(goal)
    inp.current_velocity = inp.current_acceleration = [0.0] * n
    inp.target_velocity = inp.target_acceleration = [0.0] * n
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = (list(v) for v in limits)
    try:  # (limits near zero, e.g. speed 1e-300: ruckig raises, or returns a code not in its enum)
        result = otg.calculate(inp, traj)
        ok = result in (ruckig.Result.Working, ruckig.Result.Finished)
    except (ruckig.RuckigError, ValueError, RuntimeError) as exc:
        raise SimError(f"Ruckig found no trajectory from {start} to {goal} (limits too small?)") from exc
    if not ok or not math.isfinite(traj.duration):
        raise SimError(f"Ruckig failed from {start} to {goal}: {result}")
    return traj


def _check_hold(hold_s: Any) -> float:
    """``hold_s`` as a float: finite and >= 0 (s), else ``SimError`` (its length is checked
    against :data:`MAX_REFERENCE_SAMPLES` with the whole reference's)."""
    if not _is_real(hold_s) or not (math.isfinite(hold_s) and hold_s >= 0):
        raise SimError(f"hold_s must be a finite number of seconds >= 0, got {hold_s!r}")
    return float(hold_s)


def _check_length(duration: float, dt: float) -> None:
    """``SimError`` when a reference of ``duration`` seconds at ``dt`` would have more than
    :data:`MAX_REFERENCE_SAMPLES` samples."""
    if not duration / dt < MAX_REFERENCE_SAMPLES:  # (NaN / inf included)
        raise SimError(
            f"the reference would last {duration:.4g} s, over {MAX_REFERENCE_SAMPLES} samples at dt = {dt} s: "
            "hold_s too long or speed too small"
        )


def reference_from_waypoints(robot: Robot, waypoints: np.ndarray, speed: float = 0.3, hold_s: float = 0.2) -> Reference:
    """A reference through ``waypoints`` (rad), (W, n_joints); the first row is the start.

    Args:
        robot: anything with ``dt``, ``velocity_limit``, ``acceleration_limit``, ``jerk_limit``;
            its ``joint_low`` / ``joint_high`` when it has them.
        waypoints: joint positions to visit in order, (W, n_joints), W >= 1, inside the joint limits.
        speed: fraction of the robot's velocity / acceleration / jerk limits, in (0, 1] and above
            :data:`MIN_SPEED`.
        hold_s: rest at each waypoint (s), finite and >= 0.

    Raises:
        SimError: waypoints not finite ``(W, n_joints)`` with W >= 1, or one outside the joint
            limits (:func:`check_joint_limits`; each segment is rest to rest, so it stays between
            its waypoints); ``speed`` not in (MIN_SPEED, 1]; ``hold_s`` not finite >= 0; no Ruckig
            trajectory (limits too small); a reference longer than
            :data:`MAX_REFERENCE_SAMPLES` samples (a huge hold or a tiny speed).
    """
    n_joints = len(robot.velocity_limit)
    try:
        wp = np.asarray(waypoints, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SimError(f"waypoints must be finite (W, {n_joints}) numbers, got {waypoints!r:.60}") from exc
    if wp.ndim != 2 or len(wp) < 1 or wp.shape[1] != n_joints or not np.all(np.isfinite(wp)):
        raise SimError(f"waypoints must be finite (W, {n_joints}) with W >= 1, got {wp.shape}")
    check_joint_limits(robot, wp, "waypoint")
    limits = _limits(robot, speed)
    hold_s = _check_hold(hold_s)
    dt = float(robot.dt)
    _check_length(len(wp) * hold_s, dt)
    segments, starts, t0 = [], [], hold_s
    for a, b in zip(wp[:-1], wp[1:], strict=True):
        traj = _segment(a, b, limits)
        segments.append(traj)
        starts.append(t0)
        t0 += traj.duration + hold_s
        _check_length(t0, dt)
    n = max(int(np.floor(t0 / dt + 1e-9)) + 1, 2)
    t = np.arange(n) * robot.dt
    q, qd, qdd = np.tile(wp[0], (n, 1)), np.zeros((n, wp.shape[1])), np.zeros((n, wp.shape[1]))
    for traj, ts, goal in zip(segments, starts, wp[1:], strict=True):
        inside = t >= ts
        q[inside] = goal
        for k in np.flatnonzero(inside & (t <= ts + traj.duration)):
            pos, vel, acc = traj.at_time(t[k] - ts)
            q[k], qd[k], qdd[k] = pos, vel, acc
    return Reference(t=t, q=q, qd=qd, qdd=qdd, dt=float(robot.dt))


def random_waypoints(
    robot: Robot, n_waypoints: int, rng: np.random.Generator, margin: float = 0.15, start: np.ndarray | None = None
) -> np.ndarray:
    """``n_waypoints`` uniform points inside the joint limits shrunk by ``margin`` of the range,
    preceded by ``start`` (default: the robot's home pose); (n_waypoints + 1, n_joints).

    Raises:
        SimError: ``margin`` not a number in [0, 0.5) (a share of each joint's range taken off
            each side: 0.5 or more leaves no range, a negative one puts points past the limits).
    """
    if not _is_real(margin) or not 0.0 <= margin < 0.5:
        raise SimError(f"margin must be a fraction of the joint range in [0, 0.5), got {margin!r}")
    low, high = np.asarray(robot.joint_low), np.asarray(robot.joint_high)
    pad = margin * (high - low)
    pts = rng.uniform(low + pad, high - pad, size=(n_waypoints, len(low)))
    first = np.asarray(robot.home if start is None else start, dtype=np.float64)
    return np.vstack([first, pts])


def make_reference(
    robot: Robot,
    n_waypoints: int = 4,
    seed: int | None = 0,
    speed: float = 0.3,
    margin: float = 0.15,
    hold_s: float = 0.2,
) -> Reference:
    """A Ruckig reference from the robot's home pose through random waypoints.

    Args:
        robot: a plant from ``make_robot`` (uses its limits, ``home`` and ``dt``).
        n_waypoints: number of random waypoints after the start.
        seed: seed of the waypoints, an integer >= 0 (numpy's ``default_rng``); None: fresh
            entropy (a different reference on every call).
        speed: fraction of the velocity / acceleration / jerk limits, in (0, 1] above ``MIN_SPEED`` (default 0.3).
        margin: waypoints stay this fraction of each joint's range inside the limits, in [0, 0.5).
        hold_s: rest at each waypoint (s), finite and >= 0.

    Raises:
        SimError: ``n_waypoints`` not an integer >= 1, ``seed`` not an integer >= 0 or None,
            ``margin`` not in [0, 0.5), or what :func:`reference_from_waypoints` refuses (``speed``,
            ``hold_s``).
    """
    if isinstance(n_waypoints, bool) or not isinstance(n_waypoints, (int, np.integer)) or n_waypoints < 1:
        raise SimError(f"n_waypoints must be an integer >= 1 (points after the start), got {n_waypoints!r}")
    if seed is not None and (isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0):
        raise SimError(f"seed must be an integer >= 0 or None, got {seed!r}")
    _limits(robot, speed)  # (speed and hold checked before any waypoint is drawn)
    _check_hold(hold_s)
    rng = np.random.default_rng(seed)
    return reference_from_waypoints(
        robot, random_waypoints(robot, n_waypoints, rng, margin), speed=speed, hold_s=hold_s
    )
