"""How far the real-time MPC plans are from the optimum of their own problem (results script, not a
test): the problems the shipped model's MPC solves in the demo's closed loop, re-solved by iLQR run
longer and by IPOPT.

``python -m scripts.bench_mpc`` times the solvers on an untrained model driven 1.2x past its torque
bounds. No solver converges on that problem (iLQR is still improving after 300 iterations, IPOPT
stops at its iteration limit), so "within 1 % of IPOPT" cannot be judged there. This script asks the
question where the MPC is used: the closed loop of ``acrkn-mpc demo`` (shipped model, its MPC
settings, the demo's reference and horizon, iLQR with one iteration a step). At sampled control
steps it records the problem the solver got (x0, cost, bounds, the warm start) and the plan it
returned, then solves the same problem again from the same warm start with:

- the QP-MPC (one SQP iteration, as ``solver="qp"`` runs it),
- iLQR with more iterations (``--iterations``),
- IPOPT on the CasADi export of the same model (``bench_mpc.IpoptMX``: multiple shooting, exact
  Hessian, at most ``--ipopt-max-iter`` iterations),
- IPOPT by continuation (``ipopt_smooth``): on the model with each ReLU replaced by a softplus of
  sharpness ``s`` (``acrkn_smoothed_step_function``), for ``s`` in ``--smooth-sharpness`` one
  after the other, each stage started from the last one's plan, until a stage does not converge.
  On the model itself IPOPT's Newton steps cycle, most likely at the ReLU kinks; on the smooth
  problems it converged on 11 of the 12 stages of the shipped table. Each stage's plan is scored
  on the real model like every other plan, and the lowest is ``ipopt_smooth``.

Every plan is scored by one shared evaluation (``bench_mpc.shared_cost``: the nonlinear rollout of
the plan, projected into the bounds). Every plan's cost is an upper bound on the optimum (a local
one: the problem is not convex); the lowest found is the reference.

    OPENBLAS_NUM_THREADS=1 python -m scripts.mpc_optimality     # docs/results/mpc_optimality.{json,md}
"""

from __future__ import annotations

import scripts.single_thread_blas  # noqa: F401  (first: one BLAS thread, before numpy loads)

# isort: split
import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from acrkn_mpc import MPC, load_pretrained, make_reference, make_robot, run_closed_loop
from acrkn_mpc.demo import DEFAULT_HORIZON
from acrkn_mpc.mpc import MPCConfig
from controllers import ILQR, OSQPMPC, QPConfig
from scripts.bench_mpc import (
    IpoptMX,
    add_continuation_arguments,
    machine,
    shared_cost,
    solve_by_continuation,
    stages_text,
    versions,
)

ROOT = Path(__file__).resolve().parents[1]


def record_problems(robot_name: str, seed: int, steps: list[int]) -> tuple[MPC, list[dict]]:
    """Run the demo's closed loop (iLQR MPC on the shipped model) up to the last of ``steps``;
    return the MPC and, for each of ``steps``, the problem its solver got and the plan it gave."""
    robot, model = make_robot(robot_name), load_pretrained(robot_name)
    mpc = MPC(model, horizon=DEFAULT_HORIZON[robot_name], solver="ilqr")
    wanted, problems, count = set(steps), [], [0]
    solve = mpc.solver.solve

    def recording_solve(x0, cost, warm_start=None):
        sol = solve(x0, cost, warm_start=warm_start)
        if count[0] in wanted:
            guess = None if warm_start is None else np.array(warm_start, dtype=np.float64)
            problems.append(dict(step=count[0], x0=np.array(x0), cost=cost, guess=guess, plan=sol.actions.copy()))
        count[0] += 1
        return sol

    mpc.solver.solve = recording_solve
    ref = make_reference(robot, n_waypoints=3, seed=seed)
    run_closed_loop(robot, mpc, ref, seed=seed, n_steps=max(steps) + 1)
    mpc.solver.solve = solve
    missing = wanted - {p["step"] for p in problems}
    if missing:
        raise ValueError(f"the closed loop ended before control steps {sorted(missing)}")
    return mpc, problems


def solve_all(
    mpc: MPC,
    problem: dict,
    iterations: list[int],
    ipopt: IpoptMX | None,
    smooth: IpoptMX | None = None,
    sharpness: list[float] = (),
) -> dict:
    """Shared costs (and solve times) of every solver's plan for one recorded problem."""
    dyn, bounds, H = mpc.solver.dynamics, mpc.solver.bounds, mpc.solver.horizon
    x0, cost, guess = problem["x0"], problem["cost"], problem["guess"]
    out = {"step": problem["step"], "cost": {}, "solve_s": {}}

    def score(name, us, dt=None):
        out["cost"][name] = shared_cost(dyn, x0, cost, bounds, us)
        if dt is not None:  # (the recorded plan was not timed here)
            out["solve_s"][name] = dt

    score("ilqr_rti", problem["plan"])
    base = mpc.solver.config
    # the recorded plan again from the same problem: the re-solves below start where the MPC did
    again = ILQR(dyn, H, bounds, replace(base, max_iterations=1)).solve(x0, cost, guess)
    out["rti_reproduced"] = float(np.abs(again.actions - problem["plan"]).max())
    t0 = time.perf_counter()
    qp = OSQPMPC(dyn, H, bounds, QPConfig(sqp_iterations=1, max_iter=MPCConfig().qp_max_iterations)).solve(
        x0, cost, warm_start=guess
    )
    score("qp_rti", qp.actions, time.perf_counter() - t0)
    for it in iterations:
        t0 = time.perf_counter()
        sol = ILQR(dyn, H, bounds, replace(base, max_iterations=it)).solve(x0, cost, guess)
        score(f"ilqr_{it}", sol.actions, time.perf_counter() - t0)
    if ipopt is not None:
        start = guess if guess is not None else np.zeros((H, dyn.action_dim))
        t0 = time.perf_counter()
        us, info = ipopt.solve(x0, cost, start)
        score("ipopt", us, time.perf_counter() - t0)
        out["ipopt_info"] = info
    if smooth is not None:
        start = guess if guess is not None else np.zeros((H, dyn.action_dim))
        t0 = time.perf_counter()
        us, stages = solve_by_continuation(
            smooth, x0, cost, start, list(sharpness), lambda us: shared_cost(dyn, x0, cost, bounds, us)
        )
        score("ipopt_smooth", us, time.perf_counter() - t0)
        out["ipopt_smooth_stages"] = stages
    return out


REFERENCES = ("ipopt", "ipopt_smooth")  # the summary's ratios over each of these that ran
DEFAULT_NAME = "mpc_optimality"
PLOTTED = ("ilqr_rti", "qp_rti", "ilqr_2", "ilqr_3", "ilqr_10")  # (those that ran)


def plot_path(out: Path) -> Path:
    """Where the plot of an output goes: ``docs/<name>.png`` beside RESULTS.md for the shipped
    fragments (their markdown links it by name), else beside the output."""
    default_dir = ROOT / "docs" / "results"
    return (ROOT / "docs" if out.parent.resolve() == default_dir.resolve() else out.parent) / (
        out.with_suffix("").name + ".png"
    )


def plot_gap(results: list[dict], path: Path) -> Path:
    """Each plan's cost over the lowest found, per recorded control step (top), and that lowest
    cost (bottom: where the closed loop tracks badly the problems are large)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [r["step"] for r in results]
    lowest = [min(r["cost"].values()) for r in results]
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True, height_ratios=(2, 1))
    for i, name in enumerate(n for n in PLOTTED if n in results[0]["cost"]):
        ratio = [100 * (r["cost"][name] / low - 1) for r, low in zip(results, lowest, strict=True)]
        ax.plot(steps, ratio, "o-", ms=3, color=f"C{i}", label=name)
    ax.axhline(1.0, color="k", lw=0.8, ls=":", label="1 %")
    ax.set_ylabel("cost over the lowest found (%)")
    ax.legend(fontsize=7, ncol=3)
    ax2.semilogy(steps, lowest, "k.-")
    ax2.set_ylabel("lowest cost")
    ax2.set_xlabel("control step of the recorded problem")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def summarise(results: list[dict]) -> dict:
    """Per solver: median and max over the problems of its cost over IPOPT's (each IPOPT that ran)
    and over the lowest cost any solver reached."""
    names = list(results[0]["cost"])
    summary = {}
    for name in names:
        best = [r["cost"][name] / min(r["cost"].values()) for r in results]
        row = {"over_best_median": float(np.median(best)), "over_best_max": float(np.max(best))}
        for ref in REFERENCES:
            if ref in results[0]["cost"]:
                ratio = [r["cost"][name] / r["cost"][ref] for r in results]
                row[f"over_{ref}_median"] = float(np.median(ratio))
                row[f"over_{ref}_max"] = float(np.max(ratio))
        summary[name] = row
    return summary


def write_markdown(path: Path, results: list[dict], summary: dict, args, command: str) -> None:
    names = list(results[0]["cost"])
    refs = [r for r in REFERENCES if r in names]
    smooth = "ipopt_smooth" in names
    stem = path.with_suffix("").name
    heading = "## How close the real-time MPC gets to the optimum"
    plot = plot_path(path)
    lines = [
        heading if stem == DEFAULT_NAME else f"{heading}, {len(results)} problems (`{stem}`)",
        "",
        f"![each plan's cost over the lowest found, per recorded control step]({plot.name})",
        "",
        f"The problems the shipped `{args.robot}` model's iLQR MPC solves in the closed loop of "
        f"`acrkn-mpc demo` (reference seed {args.seed}, horizon {DEFAULT_HORIZON[args.robot]}, one iLQR "
        "iteration a step), recorded at control steps "
        + ", ".join(str(r["step"]) for r in results)
        + ", each solved again from the warm start the MPC had: `qp_rti` = QP-MPC (one SQP iteration), "
        "`ilqr_N` = iLQR with N iterations, `ipopt` = IPOPT on the CasADi export of the same model "
        f"(exact Hessian, tol {args.ipopt_tol:g}, at most {args.ipopt_max_iter} iterations)"
        + (
            ", `ipopt_smooth` = IPOPT by continuation on the model with its ReLUs replaced by softplus "
            "of sharpness s = " + ", ".join(f"{v:g}" for v in args.smooth_sharpness) + " in turn (each stage "
            f"from the last one's plan, the same tol, at most {args.ipopt_max_iter} iterations each, until a "
            "stage does not converge), the stage plan with the lowest cost on the real model"
            if smooth
            else ""
        )
        + ". `ilqr_rti` is the plan the MPC applied. Cost = one shared evaluation of each plan "
        "(nonlinear rollout of the real model, `controllers.evaluate_cost`).",
        "",
        "| step | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for r in results:
        lines.append(f"| {r['step']} | " + " | ".join(f"{r['cost'][n]:.6g}" for n in names) + " |")
    head = "".join(f" over {ref} |" for ref in refs)
    lines += ["", "Cost over each IPOPT's and over the lowest any solver reached (median / max over the problems):", ""]
    lines += ["| solver |" + head + " over lowest |", "|---|" + "---|" * (len(refs) + 1)]
    for n in names:
        row = summary[n]
        cells = "".join(f" {row[f'over_{ref}_median']:.4f} / {row[f'over_{ref}_max']:.4f} |" for ref in refs)
        lines.append(f"| {n} |{cells} {row['over_best_median']:.4f} / {row['over_best_max']:.4f} |")
    if "ipopt" in names:
        lines += [
            "",
            "IPOPT runs: "
            + "; ".join(
                f"step {r['step']} {r['ipopt_info']['status']} in {r['ipopt_info']['iterations']} it. "
                f"({r['solve_s']['ipopt']:.0f} s)"
                for r in results
            )
            + ".",
        ]
    if smooth:
        lines += [
            "",
            "IPOPT by continuation: "
            + "; ".join(
                f"step {r['step']}: {stages_text(r['ipopt_smooth_stages'])} ({r['solve_s']['ipopt_smooth']:.0f} s)"
                for r in results
            )
            + ".",
        ]
    iters = [n for n in names if n.startswith("ilqr_") and n != "ilqr_rti"]
    lines += [
        "",
        "iLQR solve times of the re-solves (ms, median over the problems; one run each, not a "
        "benchmark): "
        + ", ".join(f"{n} {1e3 * np.median([r['solve_s'][n] for r in results]):.0f}" for n in iters)
        + f". The recorded plan is reproduced from its problem to "
        f"{max(r['rti_reproduced'] for r in results):.1e}.",
        "",
        f"Command: `{command}`",
        "",
        f"Machine: {machine()}. Versions: {versions()}.",
        "",
    ]
    path.write_text("\n".join(lines))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="panda", choices=sorted(DEFAULT_HORIZON))
    p.add_argument("--seed", type=int, default=1, help="the reference (the demo's: 1)")
    p.add_argument("--sample-steps", type=int, nargs="+", default=[100, 250, 400, 550])
    p.add_argument("--iterations", type=int, nargs="+", default=[2, 3, 10, 100])
    p.add_argument("--ipopt-max-iter", type=int, default=150, help="the shipped table's")
    p.add_argument("--ipopt-tol", type=float, default=1e-8)
    p.add_argument("--ipopt-print-level", type=int, default=0, help="5: IPOPT's iteration log (how it stalls)")
    p.add_argument("--no-ipopt", action="store_true", help="no IPOPT on the model itself")
    add_continuation_arguments(p)
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / DEFAULT_NAME)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    steps = sorted(set(args.sample_steps))
    print(f"{args.robot}: closed loop to step {steps[-1]}, recording the problems at {steps}", flush=True)
    mpc, problems = record_problems(args.robot, args.seed, steps)
    b = mpc.solver.bounds
    if b.rate_max is not None or b.soft_index.size:
        raise ValueError("IpoptMX models actuator bounds only; this MPC also has rate or output bounds")
    built = {}
    for name, smoothed, off in (("ipopt", False, args.no_ipopt), ("ipopt_smooth", True, args.no_ipopt_smooth)):
        if off:
            continue
        t0 = time.perf_counter()
        built[name] = IpoptMX(
            load_pretrained(args.robot),
            mpc.solver.horizon,
            b,
            args.ipopt_tol,
            args.ipopt_max_iter,
            args.ipopt_print_level,
            smoothed=smoothed,
        )
        print(f"{name} built in {time.perf_counter() - t0:.1f} s", flush=True)
    results = []
    for i, problem in enumerate(problems):
        r = solve_all(
            mpc, problem, args.iterations, built.get("ipopt"), built.get("ipopt_smooth"), args.smooth_sharpness
        )
        results.append(r)
        print(
            f"  [{i + 1}/{len(problems)}] step {r['step']}: "
            + ", ".join(f"{k} {v:.6g}" for k, v in r["cost"].items())
            + (f" (ipopt {r['ipopt_info']['status']}, {r['solve_s']['ipopt']:.0f} s)" if "ipopt_info" in r else "")
            + (f" (ipopt_smooth {stages_text(r['ipopt_smooth_stages'])})" if "ipopt_smooth_stages" in r else ""),
            flush=True,
        )
    summary = summarise(results)
    command = "OPENBLAS_NUM_THREADS=1 python -m scripts.mpc_optimality " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "machine": machine(),
        "robot": args.robot,
        "reference_seed": args.seed,
        "horizon": DEFAULT_HORIZON[args.robot],
        "problems": results,
        "summary": summary,
    }
    args.out.with_suffix(".json").write_text(json.dumps(payload, indent=2, allow_nan=False) + "\n")
    write_markdown(args.out.with_suffix(".md"), results, summary, args, command.strip())
    print(f"wrote {plot_gap(results, plot_path(args.out))}")
    for name, row in summary.items():
        print(f"{name:10s} " + ", ".join(f"{k} {v:.4f}" for k, v in row.items()))
    print(f"wrote {args.out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
