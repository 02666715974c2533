"""Data aggregation: collect episodes with a model's own MPC in the loop (DAgger-style).

A model trained on PD data is asked, under MPC, about states and torque sequences that PD never
produced; where it is wrong there, the plan exploits the error and the loop can oscillate
(docs/notebook/2026-12-panda-model.md). Collecting with the MPC in the loop puts exactly
those states into the data, and a fine-tuning stage on them (``experiments.pipeline.FineTune``) corrects
the model where the controller needs it.

Each reference ``i`` draws its waypoints, speed and command noise from
``SeedSequence([seed, i])``; the MPC (solver alternating iLQR / QP by reference; warm-started
from the inverse head where the model has one, else from the shifted plan) tracks it for
``steps`` control steps with band-limited noise added to its command (the filter is told the
applied command), and the run is cut into episodes of ``episode_steps``. The data do not
depend on the number of workers.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from acrkn_mpc.mpc import MPC, MPCConfig, model_mpc_config
from learned_models.pretrained import load_model
from sim.collect import band_limited_noise, run_indexed_jobs
from sim.episodes import write_episodes
from sim.reference import random_waypoints, reference_from_waypoints
from sim.registry import make_robot

SOLVERS = ("ilqr", "qp")


@dataclass(frozen=True)
class MPCCollectConfig:
    """Settings of an MPC-in-the-loop collection.

    Attributes:
        references: number of seeded references (runs).
        steps: control steps per run (cut into episodes of the spec's ``steps``).
        speed: reference speed range, share of the velocity / acceleration / jerk limits.
        noise_frac: std of the command noise, share of the half action range.
        noise_cutoff_hz: low-pass cutoff of the noise.
        mpc: ``MPCConfig`` fields on top of the settings the model carries (e.g. the weights
            the model will ship with).
    """

    references: int = 16
    steps: int = 1600
    speed: tuple[float, float] = (0.2, 0.45)
    noise_frac: float = 0.05
    noise_cutoff_hz: float = 10.0
    mpc: dict[str, Any] = field(default_factory=dict)

    def __hash__(self) -> int:  # ``mpc`` is a dict; frozen dataclasses hash their fields
        mpc = tuple(sorted(self.mpc.items()))  # hash(1) == hash(1.0), as equality needs
        return hash((self.references, self.steps, self.speed, self.noise_frac, self.noise_cutoff_hz, mpc))


def _num(value: Any) -> str:
    return f"{value:g}" if isinstance(value, (int, float)) and not isinstance(value, bool) else str(value)


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file (identifies the model a collection was made with)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def mpc_collection_name(robot: str, model: str, seed: int, episode_steps: int, config: MPCCollectConfig) -> str:
    """The data file's name; it spells out the model kind and the settings (the model file
    itself is in the metadata, with its SHA-256)."""
    c = config
    name = (
        f"{robot}_mpc-{model}_seed{seed}_{c.references}x{c.steps}_ep{episode_steps}"
        f"_noise{c.noise_frac:g}_{c.noise_cutoff_hz:g}hz_speed{c.speed[0]:g}-{c.speed[1]:g}"
    )
    if c.mpc:
        name += "_" + "_".join(f"{k}{_num(v)}" for k, v in sorted(c.mpc.items()))
    return name + ".npz"


def mpc_collect_command(robot: str, checkpoint: str, seed: int, episode_steps: int, config: MPCCollectConfig) -> str:
    """The ``acrkn-mpc collect`` command that writes the same data with ``checkpoint``."""
    c = config
    cmd = (
        f"acrkn-mpc collect --robot {robot} --mpc-model {checkpoint} --references {c.references} "
        f"--run-steps {c.steps} --steps {episode_steps} --seed {seed} --noise-frac {c.noise_frac:g} "
        f"--noise-cutoff-hz {c.noise_cutoff_hz:g} --speed {c.speed[0]:g} {c.speed[1]:g}"
    )
    return cmd + "".join(f" --mpc {k}={_num(v)}" for k, v in sorted(c.mpc.items()))


def _run(args: tuple) -> tuple[int, dict[str, np.ndarray]]:
    checkpoint, robot_name, seed, index, cfg = args
    torch.set_num_threads(1)
    ss = np.random.SeedSequence([int(seed), int(index)])
    rng = np.random.default_rng(ss)
    robot = make_robot(robot_name)
    waypoints = random_waypoints(robot, 4, rng)
    ref = reference_from_waypoints(robot, waypoints, speed=float(rng.uniform(*cfg.speed)))
    model = load_model(checkpoint)  # with its tuned settings, where a settings file is beside it
    config = MPCConfig(**{**asdict(model_mpc_config(model)), **cfg.mpc, "solver": SOLVERS[index % 2]})
    if config.warm_start == "inverse" and not getattr(model.config, "inverse", False):
        config = replace(config, warm_start="shift")  # a model without an inverse head (FFNN)
    mpc = MPC(model, config=config)
    n = robot.n_joints
    steps = min(cfg.steps, len(ref) - 1)
    half = 0.5 * (robot.action_high - robot.action_low)
    noise = band_limited_noise(rng, steps, cfg.noise_frac * half, robot.dt, cfg.noise_cutoff_hz)
    out = {
        k: np.empty((steps, d))
        for k, d in (("obs", robot.obs_dim), ("action", robot.act_dim), ("qacc", n), ("torque", n))
    }
    obs = robot.reset(int(ss.generate_state(1)[0]), q0=ref.q[0])
    mpc.reset()
    for k in range(steps):
        action = np.clip(mpc.act(obs, ref.window(k, mpc.lookahead)) + noise[k], robot.action_low, robot.action_high)
        mpc.tracker.applied(action)  # the filter predicts with the command that was applied
        out["obs"][k], out["action"][k] = obs, action
        qd = obs[n:]
        obs = robot.step(action)
        out["qacc"][k] = (obs[n:] - qd) / robot.dt
        out["torque"][k] = robot.last_torque
    return index, out


def collect_mpc_episodes(
    checkpoint: str | Path,
    robot_name: str,
    seed: int,
    episode_steps: int,
    out_path: str | Path,
    config: MPCCollectConfig = MPCCollectConfig(),
    workers: int | None = None,
    progress: bool = True,
) -> Path:
    """Run the checkpoint's MPC on ``config.references`` seeded references and write the runs,
    cut into episodes of ``episode_steps``, as one episode file.

    Args:
        checkpoint: a saved ac-RKN or FFNN with its robot's metadata.
        robot_name: the ``sim`` robot it was trained on.
        seed: master seed; reference i uses ``SeedSequence([seed, i])``.
        episode_steps: control steps per written episode (a run's remainder is dropped).
        out_path: the ``.npz`` file to write.
        config: the collection's settings.
        workers: processes (default: up to 2, one per reference; the same data for any number).
        progress: show a progress bar over the references.

    Returns:
        The written path; its metadata ``collection`` names the model file and its SHA-256.
    """
    if episode_steps < 1 or episode_steps > config.steps:
        raise ValueError(f"episode_steps must be in [1, {config.steps}], got {episode_steps}")
    unknown = set(config.mpc) - set(MPCConfig.__dataclass_fields__)
    if unknown:
        raise ValueError(f"unknown MPCConfig fields in MPCCollectConfig.mpc: {sorted(unknown)}")
    checkpoint = Path(checkpoint)
    if workers is None:
        workers = min(2, os.cpu_count() or 1, config.references)
    jobs = [(str(checkpoint), robot_name, seed, i, config) for i in range(config.references)]
    bar = tqdm(total=config.references, desc=f"collect {robot_name} with MPC", unit="ref", disable=not progress)
    runs = run_indexed_jobs(_run, jobs, workers, bar)
    episodes: dict[str, list[np.ndarray]] = {k: [] for k in runs[0]}
    for run in runs:
        for start in range(0, len(run["obs"]) - episode_steps + 1, episode_steps):
            for k, v in run.items():
                episodes[k].append(v[start : start + episode_steps])
    robot = make_robot(robot_name)
    meta = robot.metadata() | {
        "seed": int(seed),
        "n_episodes": len(episodes["obs"]),
        "steps_per_episode": episode_steps,
        "overrides": {},
        "collection": asdict(config)
        | {"controller": "mpc", "model": checkpoint.name, "model_sha256": file_sha256(checkpoint)},
    }
    extras = {k: episodes[k] for k in ("qacc", "torque")}
    return write_episodes(out_path, episodes["obs"], episodes["action"], meta, extras=extras)
