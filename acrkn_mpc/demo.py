"""The main job: classical controllers against the ac-RKN MPC on one seeded Ruckig reference,
with a shipped pretrained model (no training). ``acrkn-mpc demo`` is a thin shell around
:func:`run_demo`."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from acrkn_mpc.feedforward import InverseFeedForward
from acrkn_mpc.mpc import MPC
from controllers import PD, ComputedTorque, Supervisor, SupervisorConfig
from learned_models.base import SequenceModel
from learned_models.errors import CheckpointError
from learned_models.pretrained import load_model, load_pretrained
from sim import make_reference, make_robot, run_closed_loop
from sim.plots import plot_comparison
from sim.protocol import Robot

DEMO_CONTROLLERS = ("pd", "pd_rbd_ff", "pd_acrkn_ff", "mpc")
# On request (--controllers): the MPC under a Supervisor that hands control to computed torque
# while the joint error is above SUPERVISOR.enter_error (docs/notebook/2026-12-supervisor.md; the
# Panda's reference 60 is one the plain iLQR MPC loses).
EXTRA_CONTROLLERS = ("mpc_ct_fallback",)
LABELS = {
    "pd": "PD",
    "pd_rbd_ff": "PD + rigid-body feed-forward",
    "pd_acrkn_ff": "PD + ac-RKN inverse feed-forward",
    "mpc": "ac-RKN MPC",
    "mpc_ct_fallback": "ac-RKN MPC, computed-torque fallback",
}
# Joint units (rad); chosen on tuning references, judged on references 51-80 (docs/notebook/).
SUPERVISOR = SupervisorConfig(enter_error=0.03, leave_error=0.02, leave_steps=40)
# The MPC horizon of the demo and of the tracking table (scripts/tracking.py): 15 steps on every
# robot tracked as well as 20 on the tuning references, with smoother commands and less time a
# step (docs/notebook/2026-12-19-docstring-figures.md has the measurements).
DEFAULT_HORIZON = {"panda": 15, "pam": 15, "hydraulic": 15}


@dataclass(frozen=True)
class DemoConfig:
    """What the demo runs; the CLI's flags map one to one."""

    # The simulated Panda: its shipped ac-RKN MPC tracks better than PD and computed torque on this
    # reference (max error still larger; docs/notebook/2026-12-panda-model.md); on the
    # hydraulic arm (--robot hydraulic) the rigid-body model itself is wrong.
    robot: str = "panda"
    controllers: tuple[str, ...] = DEMO_CONTROLLERS
    seed: int = 1
    waypoints: int = 3
    horizon: int | None = None  # None: DEFAULT_HORIZON[robot]
    solver: str = "ilqr"
    out: Path = Path("runs/demo")
    video: bool = True
    model: Path | None = None  # a checkpoint instead of the shipped model
    n_steps: int | None = None  # stop early (tests)


def make_demo_controller(name: str, robot: Robot, model: SequenceModel, horizon: int, solver: str) -> Any:
    """A controller by its table key (:data:`DEMO_CONTROLLERS`)."""
    if name == "pd":
        return PD.for_robot(robot)
    if name == "pd_rbd_ff":
        return ComputedTorque.for_robot(robot)
    if name == "pd_acrkn_ff":
        return InverseFeedForward.for_robot(robot, model)
    if name == "mpc":
        return MPC(model, horizon=horizon, solver=solver)
    if name == "mpc_ct_fallback":
        mpc = MPC(model, horizon=horizon, solver=solver)
        return Supervisor(mpc, ComputedTorque.for_robot(robot), SUPERVISOR, position_slice=robot.position_slice)
    raise ValueError(f"unknown controller {name!r}; choose from {DEMO_CONTROLLERS + EXTRA_CONTROLLERS}")


def run_demo(config: DemoConfig, log=print) -> dict[str, Any]:
    """Run every controller of ``config`` on the same reference; write ``summary.json``,
    ``tracking.png`` (error over time, reference against actual joints, commands) and, when a GL backend
    exists, ``mpc.gif`` into ``config.out``. Returns the summary (rows keyed by controller)."""
    unknown = set(config.controllers) - set(DEMO_CONTROLLERS + EXTRA_CONTROLLERS)
    if unknown:
        raise ValueError(f"unknown controller(s) {sorted(unknown)}; choose from {DEMO_CONTROLLERS + EXTRA_CONTROLLERS}")
    robot = make_robot(config.robot)
    model = load_model(config.model) if config.model else load_pretrained(config.robot)
    if model.metadata.get("robot") not in (None, config.robot):
        raise CheckpointError(
            f"{config.model}: the model was trained on {model.metadata['robot']!r}, not on {config.robot!r}"
        )
    horizon = config.horizon or DEFAULT_HORIZON[config.robot]
    ref = make_reference(robot, n_waypoints=config.waypoints, seed=config.seed)
    n = len(ref) - 1 if config.n_steps is None else min(config.n_steps, len(ref) - 1)
    log(
        f"{config.robot}: Ruckig reference seed {config.seed}, {config.waypoints} waypoints, {n} control steps "
        f"of {robot.dt * 1e3:.0f} ms ({n * robot.dt:.1f} s); model {model.metadata.get('model_name', model.model_type)}"
    )
    results, rows = {}, {}
    for name in config.controllers:
        if name == "pd_acrkn_ff" and not getattr(model.config, "inverse", False):
            log(f"  {LABELS[name]}: skipped (the model has no inverse head; train --model acrkn_inverse for one)")
            continue
        controller = make_demo_controller(name, robot, model, horizon, config.solver)
        label = LABELS[name] + (f" ({config.solver}, horizon {horizon})" if name.startswith("mpc") else "")
        t0 = time.perf_counter()
        res = run_closed_loop(robot, controller, ref, seed=config.seed, n_steps=config.n_steps, progress=label)
        rows[name] = _row(label, res, time.perf_counter() - t0)
        results[name] = res
        log(f"  {label}: RMSE {res.metrics['rmse']:.4f} rad ({rows[name]['wall_s']:.0f} s)")
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    title = f"{config.robot}, Ruckig reference seed {config.seed}, {n} control steps of {robot.dt * 1e3:.0f} ms"
    labels = {k: row["label"] for k, row in rows.items()}
    plot = plot_comparison(results, out / "tracking.png", title, labels, robot.action_names)
    video = None
    if config.video and "mpc" in results:
        video = out / "mpc.gif"
        if not results["mpc"].save_video(video, fps=15):  # 15 fps: software EGL renders ~5 frames/s
            video = None
    summary = {
        "robot": config.robot,
        "seed": config.seed,
        "horizon": horizon,
        "solver": config.solver,
        "steps": n,
        "dt": robot.dt,
        "rows": rows,
        "plot": str(plot),
        "video": None if video is None else str(video),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def _row(label: str, res: Any, wall_s: float) -> dict[str, Any]:
    """One controller's row of the summary (metrics of :func:`sim.run_closed_loop`)."""
    m = res.metrics
    return {
        "label": label,
        "rmse": m["rmse"],
        "max_error": m["max_error"],
        "solve_ms_p50": m["solve_ms_p50"],
        "solve_ms_p99": m["solve_ms_p99"],
        "missed_period_share": m["missed_period_share"],
        "violations": int(m["joint_limit_violations"]),
        "diverged": res.error,
        "wall_s": wall_s,
    }


def format_table(summary: dict[str, Any]) -> str:
    """The summary's rows as a Markdown table."""
    lines = [
        "| controller | joint RMSE (rad) | max error (rad) | solve p50 (ms) | solve p99 (ms) | missed periods |",
        "|---|---|---|---|---|---|",
    ]
    for row in summary["rows"].values():
        flag = " (diverged)" if row["diverged"] else ""
        missed = row["missed_period_share"]
        lines.append(
            f"| {row['label']}{flag} | {row['rmse']:.4f} | {row['max_error']:.4f} | {row['solve_ms_p50']:.2f} | "
            f"{row['solve_ms_p99']:.2f} | {'n/a' if missed != missed else f'{missed:.0%}'} |"
        )
    return "\n".join(lines)
