"""``acrkn-mpc bench``: MPC step time of a shipped (or given) model on this machine, in closed loop
on the simulated robot, per horizon and solver (p50 / p99 of linearise + solve, in ms).

The cross-solver benchmark against mpc.pytorch and IPOPT is ``python -m scripts.bench_mpc``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from acrkn_mpc.cli.common import ROBOTS, SOLVERS, nonnegative_int, positive_int, writable_file

HELP = "MPC step time of a shipped model on this machine (per horizon and solver)"


class _Recorder:
    """A controller that passes everything to ``inner`` and keeps each step's solver time split."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.timings: list[dict[str, float]] = []
        self.lookahead = inner.lookahead

    @property
    def diagnostics(self) -> Any:
        return self.inner.diagnostics

    def reset(self) -> None:
        self.inner.reset()
        self.timings = []

    def act(self, obs: Any, reference: Any, valid: bool = True) -> Any:
        action = self.inner.act(obs, reference, valid)
        self.timings.append(self.inner.diagnostics.get("timing", {}))
        return action


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of ``acrkn-mpc bench``."""
    p.add_argument("--robot", default="panda", choices=ROBOTS, help="simulated robot")
    p.add_argument(
        "--model", type=Path, default=None, help="a checkpoint instead of the shipped model (default: shipped model)"
    )
    p.add_argument("--horizons", type=positive_int, nargs="+", default=[10, 20, 50], help="MPC horizons to time")
    p.add_argument("--solvers", nargs="+", default=list(SOLVERS), choices=SOLVERS, help="MPC solvers to time")
    p.add_argument("--steps", type=positive_int, default=100, help="timed control steps per horizon and solver")
    p.add_argument("--warmup", type=nonnegative_int, default=5, help="untimed first steps")
    p.add_argument("--seed", type=nonnegative_int, default=1, help="reference seed")
    p.add_argument("--json", type=writable_file, default=None, help="also write the rows as JSON (default: no JSON)")


def run(args: argparse.Namespace) -> int:
    """Time every (solver, horizon) and print a Markdown table."""
    import numpy as np
    import torch

    from acrkn_mpc.mpc import MPC
    from learned_models.pretrained import load_model, load_pretrained
    from sim import make_reference, make_robot, run_closed_loop

    torch.set_num_threads(1)
    if args.steps < 1 or min(args.horizons) < 1:
        raise SystemExit("acrkn-mpc bench: error: --steps and --horizons must be >= 1")
    robot = make_robot(args.robot)
    model = load_model(args.model) if args.model else load_pretrained(args.robot)
    ref = make_reference(robot, n_waypoints=3, seed=args.seed)
    n = min(args.warmup + args.steps, len(ref) - 1)
    print(f"{args.robot}, model {model.metadata.get('model_name', model.model_type)}, {n - args.warmup} timed steps")
    print("| solver | horizon | p50 ms | p99 ms | linearise p50 ms | control period ms |")
    print("|---|---|---|---|---|---|")
    rows = []
    for solver in args.solvers:
        for H in args.horizons:
            mpc = _Recorder(MPC(model, horizon=H, solver=solver))
            res = run_closed_loop(robot, mpc, ref, n_steps=n, record_states=False, progress=f"{solver} H={H}")
            lin = [t.get("linearize_s", np.nan) for t in mpc.timings]
            t = 1e3 * res.solve_time_s[args.warmup :]
            row = {
                "robot": args.robot,
                "solver": solver,
                "horizon": H,
                "p50_ms": float(np.percentile(t, 50)),
                "p99_ms": float(np.percentile(t, 99)),
                "linearize_p50_ms": float(1e3 * np.nanmedian(lin[args.warmup :])) if lin else float("nan"),
            }
            rows.append(row)
            print(
                f"| {solver} | {H} | {row['p50_ms']:.2f} | {row['p99_ms']:.2f} | {row['linearize_p50_ms']:.2f} | "
                f"{robot.dt * 1e3:.0f} |",
                flush=True,
            )
    if args.json:
        args.json.write_text(json.dumps({"rows": rows}, indent=1) + "\n")
    return 0
