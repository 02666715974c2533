"""Data collection that excites the dynamics the way the paper's data did.

Each episode alternates segments (``segment_s`` long, drawn at random):
- closed loop: sim's own joint PD (the robot's ``pd_kp``/``pd_kd``) plus the nominal model's
  gravity torque, tracking a random Ruckig reference (speed drawn from ``speed``), with
  band-limited Gaussian noise on the command (first-order low-pass, ``noise_cutoff_hz``, std
  ``noise_frac`` of the half action range);
- open loop (share ``open_loop_share``): the nominal static hold command at the segment's
  start plus twice that noise, no feedback.
Episode ``i`` draws everything from ``SeedSequence([seed, i])``, so the data do not depend on
the number of workers.

An episode starts at rest either near the home pose (``start="home"``, the robot's seeded reset)
or at a pose drawn like a reference waypoint, uniformly inside the joint limits shrunk by 15 % of
each range (``start="random"``, :func:`sim.reference.random_waypoints`). Short episodes from home reach only
about a radian around it, while the tracking references cross the whole range.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from sim.episodes import write_episodes
from sim.protocol import Robot
from sim.reference import Reference, random_waypoints, reference_from_waypoints
from sim.registry import make_robot

STARTS = ("home", "random")


@dataclass(frozen=True)
class CollectConfig:
    """Excitation settings (s, Hz, fractions).

    Attributes:
        speed: the references' speed range, share of the robot's limits, ``0 < low <= high <= 1``.
        noise_frac: command noise std, share of the half action range, >= 0.
        noise_cutoff_hz: the noise's low-pass cutoff (Hz), > 0.
        open_loop_share: share of the time in open-loop segments, in [0, 1].
        segment_s: the segments' length range (s), ``0 < low <= high``.
        start: where episodes start, one of ``STARTS``.

    Raises:
        ValueError: a field outside its range (the command line checks the same, earlier).
    """

    speed: tuple[float, float] = (0.2, 0.5)
    noise_frac: float = 0.05
    noise_cutoff_hz: float = 3.0
    open_loop_share: float = 0.2
    segment_s: tuple[float, float] = (0.5, 2.0)
    start: str = "home"

    def __post_init__(self) -> None:
        if self.start not in STARTS:
            raise ValueError(f"start must be one of {STARTS}, got {self.start!r}")
        _check_range("speed", self.speed, 1.0)
        _check_range("segment_s", self.segment_s, math.inf)
        if not (math.isfinite(self.noise_frac) and self.noise_frac >= 0):
            raise ValueError(f"noise_frac must be finite and >= 0, got {self.noise_frac!r}")
        if not (math.isfinite(self.noise_cutoff_hz) and self.noise_cutoff_hz > 0):
            raise ValueError(f"noise_cutoff_hz must be finite and > 0, got {self.noise_cutoff_hz!r}")
        if not 0 <= self.open_loop_share <= 1:
            raise ValueError(f"open_loop_share must be in [0, 1], got {self.open_loop_share!r}")


def _check_range(name: str, value: tuple[float, float], top: float) -> None:
    """``ValueError`` unless ``value`` is ``(low, high)`` with ``0 < low <= high <= top``, finite."""
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a (low, high) pair of numbers, got {value!r}") from None
    if not (math.isfinite(low) and math.isfinite(high) and 0 < low <= high <= top):
        bound = f" <= {top:g}" if math.isfinite(top) else ""
        raise ValueError(f"{name} must satisfy 0 < low <= high{bound}, got {value!r}")


def _episode_seed(seed: int, index: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([int(seed), int(index)])


def _long_reference(robot: Robot, q0: np.ndarray, steps: int, speed: float, rng: np.random.Generator) -> Reference:
    """A random reference from ``q0`` with at least ``steps`` samples."""
    waypoints = random_waypoints(robot, 3, rng, start=q0)
    ref = reference_from_waypoints(robot, waypoints, speed=speed)
    while len(ref) < steps:
        waypoints = np.vstack([waypoints, random_waypoints(robot, 3, rng)[1:]])
        ref = reference_from_waypoints(robot, waypoints, speed=speed)
    return ref


def band_limited_noise(
    rng: np.random.Generator, steps: int, std: np.ndarray, dt: float, cutoff_hz: float
) -> np.ndarray:
    """``(steps, len(std))`` Gaussian noise with stationary std ``std``, low-passed (first order,
    ``cutoff_hz``) at sample time ``dt``."""
    alpha = float(np.exp(-2.0 * np.pi * cutoff_hz * dt))
    white = rng.standard_normal((steps, len(std))) * std * np.sqrt(1.0 - alpha**2)
    out = np.empty_like(white)
    state = rng.standard_normal(len(std)) * std
    for k in range(steps):
        state = alpha * state + white[k]
        out[k] = state
    return out


def _open_loop_mask(rng: np.random.Generator, steps: int, dt: float, cfg: CollectConfig) -> np.ndarray:
    mask, k = np.zeros(steps, dtype=bool), int(rng.uniform(*cfg.segment_s) / dt)
    while k < steps:
        n = max(int(rng.uniform(*cfg.segment_s) / dt), 1)
        mask[k : k + n] = rng.random() < cfg.open_loop_share
        k += n
    return mask


def collect_episode(
    robot: Robot, steps: int, ss: np.random.SeedSequence, cfg: CollectConfig = CollectConfig()
) -> dict[str, np.ndarray]:
    """One episode of ``steps`` control steps: ``obs``, ``action``, ``qacc``, ``torque``."""
    rng = np.random.default_rng(ss)
    if cfg.start == "random":
        obs = robot.reset(q0=random_waypoints(robot, 1, rng)[1])
    else:
        obs = robot.reset(int(ss.generate_state(1)[0]))
    n, dt = robot.n_joints, robot.dt
    ref = _long_reference(robot, obs[:n], steps, float(rng.uniform(*cfg.speed)), rng)
    half = 0.5 * (robot.action_high - robot.action_low)
    noise = band_limited_noise(rng, steps, cfg.noise_frac * half, dt, cfg.noise_cutoff_hz)
    open_loop = _open_loop_mask(rng, steps, dt, cfg)
    out = {
        k: np.empty((steps, d))
        for k, d in (("obs", robot.obs_dim), ("action", robot.act_dim), ("qacc", n), ("torque", n))
    }
    hold = None
    for k in range(steps):
        q, qd = obs[:n], obs[n:]
        if open_loop[k]:
            if hold is None:
                hold = robot.torque_to_action(robot.nominal.gravity(q), obs)
            action = hold + 2.0 * noise[k]
        else:
            hold = None
            tau = robot.pd_kp * (ref.q[k] - q) + robot.pd_kd * (ref.qd[k] - qd) + robot.nominal.gravity(q)
            action = robot.torque_to_action(tau, obs) + noise[k]
        action = np.clip(action, robot.action_low, robot.action_high)
        out["obs"][k], out["action"][k] = obs, action
        obs = robot.step(action)
        out["qacc"][k] = (obs[n:] - qd) / dt
        out["torque"][k] = robot.last_torque
    return out


_ROBOTS: dict[tuple, Robot] = {}


def _job(args: tuple) -> tuple[int, dict[str, np.ndarray]]:
    name, overrides, steps, seed, index, cfg = args
    key = (name, repr(sorted(overrides.items())))
    if key not in _ROBOTS:
        _ROBOTS[key] = make_robot(name, **overrides)
    return index, collect_episode(_ROBOTS[key], steps, _episode_seed(seed, index), cfg)


def run_indexed_jobs(fn: Callable[[tuple], tuple[int, Any]], jobs: list[tuple], workers: int, bar: tqdm) -> list:
    """``fn(job) -> (index, result)`` for every job, in ``workers`` processes (> 1) or here;
    the results in index order, whatever order they finish in. Ticks and closes ``bar``."""
    results: list[Any] = [None] * len(jobs)
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for i, result in pool.map(fn, jobs):
                results[i] = result
                bar.update()
    else:
        for job in jobs:
            i, result = fn(job)
            results[i] = result
            bar.update()
    bar.close()
    return results


def collect_episodes(
    robot_name: str,
    n_episodes: int,
    steps_per_episode: int,
    seed: int,
    out_path: str | Path,
    overrides: dict[str, Any] | None = None,
    workers: int = 1,
    progress: bool = True,
    config: CollectConfig = CollectConfig(),
) -> Path:
    """Collect ``n_episodes`` episodes and write them as one episode file.

    Args:
        robot_name: a name in ``sim.ROBOTS``.
        n_episodes: number of episodes.
        steps_per_episode: control steps per episode.
        seed: master seed; episode i uses ``SeedSequence([seed, i])``.
        out_path: a ``.npz`` file, or a directory (then ``<robot>_seed<seed>.npz`` inside).
        overrides: physical overrides for ``make_robot``.
        workers: processes; > 1 collects episodes in parallel (same data as 1 worker).
        progress: show a tqdm bar.

    Returns:
        The path of the written file.
    """
    overrides = dict(overrides or {})
    robot = make_robot(robot_name, **overrides)
    path = Path(out_path)
    if path.suffix != ".npz":
        path = path / f"{robot_name}_seed{seed}.npz"
    jobs = [(robot_name, overrides, steps_per_episode, seed, i, config) for i in range(n_episodes)]
    if workers <= 1:
        _ROBOTS[(robot_name, repr(sorted(overrides.items())))] = robot
    bar = tqdm(total=n_episodes, desc=f"collect {robot_name}", unit="ep", disable=not progress)
    episodes = run_indexed_jobs(_job, jobs, workers, bar)
    meta = robot.metadata() | {
        "seed": int(seed),
        "n_episodes": n_episodes,
        "steps_per_episode": steps_per_episode,
        "overrides": overrides,
        "collection": asdict(config),
    }
    return write_episodes(
        path,
        [e["obs"] for e in episodes],
        [e["action"] for e in episodes],
        meta,
        {k: [e[k] for e in episodes] for k in ("qacc", "torque")},
    )
