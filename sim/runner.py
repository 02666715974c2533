"""The closed-loop runner: a controller (duck-typed, see ``docs/architecture.md``) on a plant."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sim.errors import SimulationError
from sim.metrics import action_rate_metrics, tracking_metrics
from sim.protocol import Robot
from sim.reference import Reference, check_joint_limits


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """Everything a closed-loop run recorded.

    Attributes:
        robot: robot name.
        dt: control period (s).
        t: times of the recorded observations (s), (K + 1,).
        obs: true observations (K + 1, d_o); row k is before action k.
        measured: what the controller saw (noise, NaN when dropped), (K, d_o).
        actions: commands as returned by the controller (before clipping), (K, d_a).
        valid: whether observation k reached the controller, (K,).
        solve_time_s: controller time per step (s), (K,).
        reference: the reference (all of it; rows 0..K were used).
        metrics: see :func:`sim.metrics.tracking_metrics` and :func:`sim.metrics.action_rate_metrics`.
        error: the message of a divergence or invalid action, else None.
        sim_states: oracle states ``robot.sim_state()`` per recorded row, for video.
    """

    robot: str
    dt: float
    t: np.ndarray
    obs: np.ndarray
    measured: np.ndarray
    actions: np.ndarray
    valid: np.ndarray
    solve_time_s: np.ndarray
    reference: Reference
    metrics: dict[str, Any]
    error: str | None = None
    sim_states: np.ndarray | None = None
    model: Any = field(default=None, repr=False)
    position_slice: slice = field(default_factory=lambda: slice(None))

    def joint_error(self) -> np.ndarray:
        """The largest joint position error ``max_j |q_j - q_ref_j|`` per recorded step (rad),
        ``(K + 1,)``: the tracking error over time; its maximum is ``metrics["max_error"]``."""
        q = self.obs[:, self.position_slice]
        return np.abs(q - self.reference.q[: len(q)]).max(axis=1)

    def plot(self, path: str | Path) -> Path:
        """Reference vs actual per joint, tracking error and commands (PNG, matplotlib Agg)."""
        from sim.plots import plot_result

        return plot_result(self, Path(path))

    def save_video(self, path: str | Path, fps: int = 30) -> bool:
        """Render the run to an animated GIF; False (with a message) when no GL is available."""
        from sim.plots import save_video

        return save_video(self, Path(path), fps=fps)


def _solve_time(controller: Any, wall: float) -> float:
    diag = getattr(controller, "diagnostics", None)
    if isinstance(diag, dict):
        value = diag.get("solve_time_s")
        if isinstance(value, (int, float)) and np.isfinite(value):
            return float(value)
    return wall


def run_closed_loop(
    robot: Robot,
    controller: Any,
    reference: Reference,
    seed: int = 0,
    drop_rate: float = 0.0,
    obs_noise_std: float = 0.0,
    n_steps: int | None = None,
    record_states: bool = True,
    progress: bool | str = False,
) -> ClosedLoopResult:
    """Run ``controller`` on ``robot`` along ``reference`` and measure the tracking.

    The robot is reset at rest on the reference's first sample; at step k the controller gets
    the (possibly noisy or dropped) observation and ``reference.window(k, lookahead)``; the
    action is applied for one control period. A divergence or a non-finite action stops the run
    and is recorded (``metrics["finite"] = False``, ``error``), never raised.

    Args:
        robot: a plant (``make_robot``) or anything with the same methods.
        controller: ``reset()``, ``act(obs, window, valid=...)``, optional ``lookahead`` and
            ``diagnostics["solve_time_s"]``.
        reference: the reference; its ``dt`` must equal ``robot.dt`` and its positions (all
            rows) stay inside the robot's joint limits.
        seed: seed of the reset, the drops and the noise.
        drop_rate: probability that an observation is dropped (``valid=False``, all NaN).
        obs_noise_std: std of Gaussian noise added to the observation (rad, rad/s).
        n_steps: run at most this many control steps (default: the whole reference).
        record_states: keep the oracle state per step (for ``save_video``).
        progress: show a tqdm bar over the control steps (a string is its label).

    Raises:
        ValueError: a ``dt`` that is not the robot's, or a bad ``n_steps``, ``drop_rate``,
            ``obs_noise_std``.
        SimError: a reference position outside the robot's joint limits
            (:func:`sim.reference.check_joint_limits`), before the robot is reset.
    """
    _check_run_args(robot, reference, drop_rate, obs_noise_std, n_steps)
    rng = np.random.default_rng(seed)
    obs = robot.reset(seed, q0=reference.q[0])
    controller.reset()
    n_act = len(reference) - 1 if n_steps is None else min(n_steps, len(reference) - 1)
    log = _Log(robot, n_act, getattr(robot, "sim_state", None) if record_states else None)
    log.obs[0] = obs
    steps: Iterable[int] = range(n_act)
    if progress:
        from tqdm import tqdm

        steps = tqdm(steps, desc=progress if isinstance(progress, str) else "closed loop", unit="step", leave=False)
    error, k_done = _loop(robot, controller, reference, rng, drop_rate, obs_noise_std, obs, steps, log)
    return _result(
        robot,
        reference,
        log.obs[: k_done + 1],
        log.measured[:k_done],
        log.actions[:k_done],
        log.valid[:k_done],
        log.solve[:k_done],
        error,
        log.states,
    )


def _check_run_args(
    robot: Robot, reference: Reference, drop_rate: float, obs_noise_std: float, n_steps: int | None
) -> None:
    """Raise ValueError (SimError for a reference outside the joint limits) for arguments
    :func:`run_closed_loop` cannot run with."""
    if abs(reference.dt - robot.dt) > 1e-12:
        raise ValueError(f"reference dt {reference.dt} s must equal robot dt {robot.dt} s")
    if n_steps is not None and (isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 1):
        raise ValueError(f"n_steps must be an integer >= 1 or None (the whole reference), got {n_steps!r}")
    if not 0.0 <= drop_rate <= 1.0:
        raise ValueError(f"drop_rate is a probability in [0, 1], got {drop_rate}")
    if not obs_noise_std >= 0.0:
        raise ValueError(f"obs_noise_std must be >= 0, got {obs_noise_std}")
    check_joint_limits(robot, reference.q)


class _Log:
    """The per-step records of one run (NaN / zero until written)."""

    def __init__(self, robot: Robot, n_act: int, sim_state: Callable[[], np.ndarray] | None) -> None:
        self.obs = np.full((n_act + 1, robot.obs_dim), np.nan)
        self.measured = np.full((n_act, robot.obs_dim), np.nan)
        self.actions = np.full((n_act, robot.act_dim), np.nan)
        self.valid = np.zeros(n_act, dtype=bool)
        self.solve = np.zeros(n_act)
        self.sim_state = sim_state  # the oracle state of an OracleRobot, when recorded
        self.states: list[np.ndarray] | None = None if sim_state is None else [sim_state()]


def _loop(
    robot: Robot,
    controller: Any,
    reference: Reference,
    rng: np.random.Generator,
    drop_rate: float,
    obs_noise_std: float,
    obs: np.ndarray,
    steps: Iterable[int],
    log: _Log,
) -> tuple[str | None, int]:
    """The control steps; returns the error message (None if the run finished) and the steps done."""
    lookahead = max(int(getattr(controller, "lookahead", 1)), 1)
    error, k_done = None, 0
    for k in steps:
        log.valid[k] = rng.random() >= drop_rate
        meas = obs + obs_noise_std * rng.standard_normal(obs.shape) if log.valid[k] else (np.full(obs.shape, np.nan))
        log.measured[k] = meas
        t0 = time.perf_counter()
        action = controller.act(meas, reference.window(k, lookahead), valid=bool(log.valid[k]))
        log.solve[k] = _solve_time(controller, time.perf_counter() - t0)
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        log.actions[k, : action.size] = action[: robot.act_dim]
        if action.shape != (robot.act_dim,) or not np.all(np.isfinite(action)):
            error = (
                f"controller returned an invalid action at step {k}: expected a finite "
                f"({robot.act_dim},) array, got {action!r}"
            )
            break
        try:
            obs = robot.step(action)
        except SimulationError as exc:
            error = str(exc)
            break
        k_done = k + 1
        log.obs[k_done] = obs
        if log.states is not None and log.sim_state is not None:
            log.states.append(log.sim_state())
    return error, k_done


def _result(
    robot: Robot,
    reference: Reference,
    obs: np.ndarray,
    measured: np.ndarray,
    actions: np.ndarray,
    valid: np.ndarray,
    solve: np.ndarray,
    error: str | None,
    states: list | None,
) -> ClosedLoopResult:
    n = len(obs)
    q = obs[:, robot.position_slice]
    q_ref = reference.q[:n]
    ee = ee_ref = None
    ee_fn = getattr(robot, "ee_position", None)
    if ee_fn is not None and ee_fn(q_ref[0]) is not None:
        ee = np.array([ee_fn(row) for row in q])
        ee_ref = np.array([ee_fn(row) for row in q_ref])
    metrics: dict[str, Any] = tracking_metrics(
        q, q_ref, robot.joint_low, robot.joint_high, solve, robot.dt, int(robot.limit_hits), error is None, ee, ee_ref
    )
    rate_limit = getattr(robot, "action_rate_limit", None)  # (optional in the Robot protocol)
    metrics.update(action_rate_metrics(actions, robot.action_low, robot.action_high, rate_limit))
    metrics["error"] = error
    return ClosedLoopResult(
        robot=str(getattr(robot, "name", "robot")),
        dt=float(robot.dt),
        t=reference.t[:n],
        obs=obs,
        measured=measured,
        actions=actions,
        valid=valid,
        solve_time_s=solve,
        reference=reference,
        metrics=metrics,
        error=error,
        sim_states=None if states is None else np.array(states[:n]),
        model=getattr(robot, "model", None),
        position_slice=robot.position_slice,
    )
