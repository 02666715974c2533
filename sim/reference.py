"""Jerk-limited joint-space references from Ruckig through waypoints.

Each segment between two waypoints is one Ruckig time-optimal trajectory that starts and ends
at rest (zero velocity and acceleration), followed by a short hold, so the whole reference is
continuous in position, velocity and acceleration and respects the velocity, acceleration and
jerk limits of every segment. Limits are the robot's ``velocity_limit``,
``acceleration_limit`` and ``jerk_limit`` scaled by ``speed``.
"""

from __future__ import annotations

from dataclasses import dataclass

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
        field and row that is not)."""
        t = np.asarray(self.t, dtype=np.float64)
        if t.ndim != 1 or len(t) < 1:
            raise SimError(f"reference t: expected shape (N,) with N >= 1, got {t.shape}")
        _check_rows("t", t[:, None])
        shape = np.shape(self.q)
        for name in ("q", "qd", "qdd"):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.ndim != 2 or len(arr) != len(t) or arr.shape != (len(t), shape[-1]):
                raise SimError(f"reference {name}: expected shape ({len(t)}, n_joints) like t and q, got {arr.shape}")
            _check_rows(name, arr)
        if isinstance(self.dt, bool) or not (np.isfinite(self.dt) and self.dt > 0):
            raise SimError(f"reference dt must be a finite number of seconds > 0, got {self.dt!r}")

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


def _limits(robot: Robot, speed: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if not 0.0 < speed <= 1.0:
        raise SimError(f"speed must be a fraction in (0, 1], got {speed}")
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
    result = otg.calculate(inp, traj)
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise SimError(f"Ruckig failed from {start} to {goal}: {result}")
    return traj


def reference_from_waypoints(robot: Robot, waypoints: np.ndarray, speed: float = 0.3, hold_s: float = 0.2) -> Reference:
    """A reference through ``waypoints`` (rad), (W, n_joints); the first row is the start.

    Args:
        robot: anything with ``dt``, ``velocity_limit``, ``acceleration_limit``, ``jerk_limit``;
            its ``joint_low`` / ``joint_high`` when it has them.
        waypoints: joint positions to visit in order, (W, n_joints), W >= 1, inside the joint limits.
        speed: fraction of the robot's velocity / acceleration / jerk limits.
        hold_s: rest at each waypoint (s).

    Raises:
        SimError: waypoints not finite ``(W, n_joints)``, or one outside the joint limits
            (:func:`check_joint_limits`; each segment is rest to rest, so it stays between its
            waypoints).
    """
    wp = np.asarray(waypoints, dtype=np.float64)
    if wp.ndim != 2 or wp.shape[1] != len(robot.velocity_limit) or not np.all(np.isfinite(wp)):
        raise SimError(f"waypoints must be finite (W, {len(robot.velocity_limit)}), got {wp.shape}")
    check_joint_limits(robot, wp, "waypoint")
    limits = _limits(robot, speed)
    segments, starts, t0 = [], [], hold_s
    for a, b in zip(wp[:-1], wp[1:], strict=True):
        traj = _segment(a, b, limits)
        segments.append(traj)
        starts.append(t0)
        t0 += traj.duration + hold_s
    n = max(int(np.floor(t0 / robot.dt + 1e-9)) + 1, 2)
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
    preceded by ``start`` (default: the robot's home pose); (n_waypoints + 1, n_joints)."""
    low, high = np.asarray(robot.joint_low), np.asarray(robot.joint_high)
    pad = margin * (high - low)
    pts = rng.uniform(low + pad, high - pad, size=(n_waypoints, len(low)))
    first = np.asarray(robot.home if start is None else start, dtype=np.float64)
    return np.vstack([first, pts])


def make_reference(
    robot: Robot, n_waypoints: int = 4, seed: int = 0, speed: float = 0.3, margin: float = 0.15, hold_s: float = 0.2
) -> Reference:
    """A Ruckig reference from the robot's home pose through random waypoints.

    Args:
        robot: a plant from ``make_robot`` (uses its limits, ``home`` and ``dt``).
        n_waypoints: number of random waypoints after the start.
        seed: seed of the waypoints.
        speed: fraction of the velocity / acceleration / jerk limits (default 0.3).
        margin: waypoints stay this fraction of each joint's range inside the limits.
        hold_s: rest at each waypoint (s).

    Raises:
        SimError: ``n_waypoints`` not an integer >= 1, or a ``margin`` that puts waypoints outside
            the joint limits (below 0).
    """
    if isinstance(n_waypoints, bool) or not isinstance(n_waypoints, (int, np.integer)) or n_waypoints < 1:
        raise SimError(f"n_waypoints must be an integer >= 1 (points after the start), got {n_waypoints!r}")
    rng = np.random.default_rng(seed)
    return reference_from_waypoints(
        robot, random_waypoints(robot, n_waypoints, rng, margin), speed=speed, hold_s=hold_s
    )
