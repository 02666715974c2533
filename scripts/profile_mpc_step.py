"""Where one control step of ``acrkn_mpc.MPC`` goes (benchmark, not a test): the belief filter and
the solver's own time split (``MPC.diagnostics["timing"]``), medians over the steps of the demo's
closed loop with the shipped model; prints the markdown table of docs/notebook/2026-12-mpc-step-time.md,
"Where the MPC step time goes".

    OPENBLAS_NUM_THREADS=1 python -m scripts.profile_mpc_step                 # panda, iLQR and QP
    OPENBLAS_NUM_THREADS=1 python -m scripts.profile_mpc_step --robot hydraulic --solvers ilqr
"""

from __future__ import annotations

import scripts.single_thread_blas  # noqa: F401  (first: one BLAS thread, before numpy loads)

# isort: split
import argparse
import time

import numpy as np
import torch

from acrkn_mpc import MPC, load_pretrained, make_reference, make_robot, run_closed_loop
from acrkn_mpc.demo import DEFAULT_HORIZON


def profile(
    robot_name: str, solver: str, seed: int, steps: int, skip: int, horizon: int | None = None
) -> dict[str, float]:
    """Medians (ms) over control steps ``skip..steps`` of: the whole ``act``, the filter
    (``BeliefTracker.update``) and each ``*_s`` entry of the solver's timing."""
    robot, model = make_robot(robot_name), load_pretrained(robot_name)
    mpc = MPC(model, horizon=horizon or DEFAULT_HORIZON[robot_name], solver=solver)
    rows: list[dict[str, float]] = []
    act, update = mpc.act, mpc.tracker.update
    filter_s: list[float] = []

    def timed_update(*a, **k):
        t0 = time.perf_counter()
        out = update(*a, **k)
        filter_s.append(time.perf_counter() - t0)
        return out

    def timed_act(*a, **k):
        t0 = time.perf_counter()
        out = act(*a, **k)
        rows.append({"act": time.perf_counter() - t0, "filter": filter_s[-1], **mpc.diagnostics["timing"]})
        return out

    mpc.tracker.update, mpc.act = timed_update, timed_act
    run_closed_loop(robot, mpc, make_reference(robot, n_waypoints=3, seed=seed), seed=seed, n_steps=steps)
    rows = rows[skip:]
    out = {key: 1e3 * float(np.median([r[key] for r in rows])) for key in rows[0]}
    out["act_p99"] = 1e3 * float(np.percentile([r["act"] for r in rows], 99))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="panda")
    p.add_argument("--solvers", nargs="+", default=["ilqr", "qp"], choices=("ilqr", "qp"))
    p.add_argument("--seed", type=int, default=1, help="the reference (the demo's: 1)")
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--skip", type=int, default=50, help="steps left out at the start")
    p.add_argument("--horizon", type=int, default=None, help="default: the demo's (acrkn_mpc.demo.DEFAULT_HORIZON)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    horizon = args.horizon or DEFAULT_HORIZON[args.robot]
    res = {s: profile(args.robot, s, args.seed, args.steps, args.skip, horizon) for s in args.solvers}
    print(f"{args.robot}, horizon {horizon}, reference {args.seed}, medians over steps {args.skip}-{args.steps} (ms)\n")
    print("| part | " + " | ".join(f"{s} ({r['act']:.1f}, p99 {r['act_p99']:.1f})" for s, r in res.items()) + " |")
    print("|---|" + "---|" * len(res))
    keys = ["filter"] + sorted({k for r in res.values() for k in r if k.endswith("_s")})
    for key in keys:
        print(f"| {key} | " + " | ".join(f"{r[key]:.2f}" if key in r else "" for r in res.values()) + " |")
    rest = {s: r["act"] - sum(r[k] for k in keys if k in r) for s, r in res.items()}
    print("| rest (first rollout, cost, bookkeeping) | " + " | ".join(f"{v:.2f}" for v in rest.values()) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
