"""Why does the learned MPC lose a reference? Per-step evidence along a closed loop.

For each reference (``make_reference(robot, n_waypoints, seed)``, the tracking table's) the
shipped model's plain MPC (``MPC(model, horizon, solver)``, no supervisor) runs as in
``scripts/tracking.py`` while a recorder reads, at every control step:

- ``rho``: the spectral radius of the learned transition ``A(z_t) = sum_k alpha_k(z_t) A_k`` at
  the posterior belief (> 1: the latent recursion expands there);
- ``coverage``: the largest ``|o - mean| / std`` of the observation under the model's own
  normalisation statistics (the training data's), a cheap proxy for "outside the data";
- ``cov``: the trace of the belief covariance (the model's own uncertainty);
- ``plan_cov``: the trace of the latent covariance after the plan's ``H`` predict steps (the
  belief propagated along the planned actions with no observation: what an uncertainty-aware
  cost would see);
- ``plan_error_k1`` / ``plan_error_kH``: the joint-position error of the plan's predicted
  outputs one and ``H`` steps ahead against what the plant then did (the model's k-step error
  along the plan actually flown);
- ``cost_gap``: the cost of the executed window (measured outputs, same weights) minus the plan's
  predicted cost, relative (a plan the model rates well and the plant does not);
- ``data_distance`` (with ``--data``): the nearest-neighbour distance of the observation to the
  observations of those episode files, in the 14 (or ``d_o``) dimensions normalised by their own
  spread (the model's normaliser is fitted on the first data set alone, so ``coverage`` can be
  large where the union of the data is near);
- ``nis_mean``: the filter's smoothed normalised innovation statistic (``acrkn_mpc.monitor``) and
  the first step its mismatch flag is up (``mismatch_at``), beside the first step the joint error
  passes the demo supervisor's ``enter_error`` (``error_enter_at``): which warns first.

The loss step is the first with joint error above ``--lost-above``; each figure is summarised
over the tracked part of the run and over the steps just before the loss.

    python -m scripts.lost_references --robot panda --seeds 60 61 75 --out docs/results/lost_references
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from acrkn_mpc import MPC, make_reference, make_robot, run_closed_loop
from acrkn_mpc.demo import DEFAULT_HORIZON, SUPERVISOR
from learned_models.acrkn_numpy import softmax
from learned_models.pretrained import load_model, load_pretrained

BEFORE = 30  # the steps just before the loss ("late")
SETTLE = 100  # steps skipped at the start (the first plan settles)


class DataIndex:
    """Nearest-neighbour distances to the observations of episode files (normalised by their
    own mean and std per entry)."""

    def __init__(self, paths: list[Path]) -> None:
        from scipy.spatial import cKDTree

        from learned_models.data import load_episodes

        obs = np.concatenate([np.concatenate(load_episodes(p).obs) for p in paths]).astype(np.float64)
        self.mean, self.std = obs.mean(0), np.maximum(obs.std(0), 1e-12)
        self.size = len(obs)
        self.tree = cKDTree((obs - self.mean) / self.std)

    def distance(self, obs: np.ndarray) -> np.ndarray:
        """``(K,)`` distances of ``obs (K, d_o)`` (NaN rows: NaN)."""
        obs = np.asarray(obs, dtype=np.float64)
        out = np.full(len(obs), np.nan)
        ok = np.isfinite(obs).all(axis=1)
        out[ok] = self.tree.query((obs[ok] - self.mean) / self.std)[0]
        return out


class Recorder:
    """A ``Controller`` that runs an :class:`~acrkn_mpc.MPC` and records the belief per step."""

    def __init__(self, mpc: MPC) -> None:
        self.mpc, self.lookahead = mpc, mpc.lookahead
        step = mpc.dynamics.numpy_step
        self._A_k, self._W, self._b = step.A_k, step.coef_W, step.coef_b
        self._mean = mpc.tracker.filter.obs_mean
        self._std = mpc.tracker.filter.obs_std
        self.rows: list[dict[str, Any]] = []

    @property
    def diagnostics(self) -> dict[str, Any]:
        return self.mpc.diagnostics

    def reset(self) -> None:
        self.mpc.reset()
        self.rows = []

    def act(self, obs: np.ndarray, reference: Any, valid: bool = True) -> np.ndarray:
        action = self.mpc.act(obs, reference, valid)
        tracker = self.mpc.tracker
        belief = tracker._belief
        z = belief.mean
        plan = self.mpc.receding.previous
        ahead = belief
        for u in [] if plan is None else plan.actions:  # the prior along the plan (no observations)
            ahead = tracker.filter.predict(ahead, u)
        A = np.tensordot(softmax(z @ self._W + self._b), self._A_k, axes=1)  # (2m, 2m)
        self.rows.append(
            {
                "rho": float(np.abs(np.linalg.eigvals(A)).max()),
                "coverage": float(np.max(np.abs((np.asarray(obs) - self._mean) / self._std))),
                "cov": float(belief.cov[:2].sum()),
                "plan_cov": float(ahead.cov[:2].sum()) if plan is not None else float("nan"),
                "nis_mean": self.mpc.diagnostics.get("nis_mean"),
                "mismatch": bool(self.mpc.diagnostics.get("model_mismatch")),
                "plan": self.mpc.diagnostics.get("predicted_outputs"),
                "plan_cost": self.mpc.diagnostics.get("cost"),
            }
        )
        return action


def _plan_errors(rows: list[dict[str, Any]], obs: np.ndarray, n_joints: int, horizon: int) -> np.ndarray:
    """``(K, 2)``: the plan's joint-position error 1 and H steps ahead (NaN where not defined)."""
    out = np.full((len(rows), 2), np.nan)
    for t, row in enumerate(rows):
        plan = row["plan"]
        if plan is None:
            continue
        for j, k in enumerate((1, horizon)):
            if t + k < len(obs) and k <= len(plan):
                out[t, j] = float(np.sqrt(np.mean((plan[k - 1, :n_joints] - obs[t + k, :n_joints]) ** 2)))
    return out


def _phases(steps: int, lost_at: int | None) -> dict[str, slice]:
    """``early``: the tracked part (from ``SETTLE`` to ``5 BEFORE`` steps before the loss, or the
    whole run); ``late``: the ``BEFORE`` steps before the loss (or the run's last ones)."""
    end = steps if lost_at is None else lost_at
    return {"early": slice(SETTLE, max(SETTLE, end - 5 * BEFORE)), "late": slice(max(0, end - BEFORE), end)}


def analyse(
    robot_name: str,
    seed: int,
    horizon: int,
    solver: str,
    waypoints: int,
    lost_above: float,
    steps: int | None = None,
    checkpoint: Path | None = None,
    data: DataIndex | None = None,
) -> dict:
    """One closed loop of the plain MPC on the shipped model (or ``checkpoint``), recorded;
    ``data``: the training observations to measure ``data_distance`` against."""
    robot = make_robot(robot_name)
    ref = make_reference(robot, n_waypoints=waypoints, seed=seed)
    model = load_model(checkpoint) if checkpoint else load_pretrained(robot_name)
    recorder = Recorder(MPC(model, horizon=horizon, solver=solver))
    result = run_closed_loop(robot, recorder, ref, seed=seed, record_states=False, n_steps=steps)
    n = robot.n_joints
    err = result.joint_error()  # (K + 1,)
    over = np.flatnonzero(err > lost_above)
    lost_at = int(over[0]) if over.size else None
    plan_err = _plan_errors(recorder.rows, result.obs, n, horizon)
    series = {
        "error": err[: len(recorder.rows)],
        "rho": np.array([r["rho"] for r in recorder.rows]),
        "coverage": np.array([r["coverage"] for r in recorder.rows]),
        "cov": np.array([r["cov"] for r in recorder.rows]),
        "plan_cov": np.array([r["plan_cov"] for r in recorder.rows]),
        "plan_error_k1": plan_err[:, 0],
        "plan_error_kH": plan_err[:, 1],
        "nis_mean": np.array([np.nan if r["nis_mean"] is None else r["nis_mean"] for r in recorder.rows]),
    }
    if data is not None:
        series["data_distance"] = data.distance(result.obs[: len(recorder.rows)])
    flagged = np.flatnonzero([r["mismatch"] for r in recorder.rows])
    entered = np.flatnonzero(err > SUPERVISOR.enter_error)
    summary = {}
    for phase, part in _phases(len(recorder.rows), lost_at).items():
        summary |= {f"{k}_{phase}": float(np.nanmedian(v[part])) if v[part].size else None for k, v in series.items()}
    if data is not None:  # (how far the tracked part itself strays: its 95th percentile)
        early = series["data_distance"][_phases(len(recorder.rows), lost_at)["early"]]
        summary["data_distance_p95_early"] = float(np.nanpercentile(early, 95)) if early.size else None
    return {
        "robot": robot_name,
        "seed": seed,
        "lost_at_step": lost_at,
        "mismatch_at": int(flagged[0]) if flagged.size else None,
        "error_enter_at": int(entered[0]) if entered.size else None,
        "nis_threshold": recorder.mpc.tracker.monitor.threshold,
        "steps": len(recorder.rows),
        "rmse": float(result.metrics["rmse"]),
        "max_error": float(result.metrics["max_error"]),
        "summary": summary,
        "series": {k: [None if not np.isfinite(x) else float(x) for x in v] for k, v in series.items()},
    }


def plot(runs: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = ("error", "rho", "plan_cov", "coverage", "plan_error_kH")
    labels = (
        "joint error (rad)",
        "spectral radius of A(z)",
        "covariance trace\nafter the plan",
        "max |o - mean| / std",
        "plan error H ahead (rad)",
    )
    fig, axes = plt.subplots(len(keys), 1, figsize=(10, 11), sharex=True)
    for run in runs:
        t = np.arange(len(run["series"]["error"]))
        tag = f"seed {run['seed']}" + ("" if run["lost_at_step"] is None else f" (lost at {run['lost_at_step']})")
        for ax, key in zip(axes, keys, strict=True):
            ax.plot(t, np.array(run["series"][key], dtype=float), lw=0.8, label=tag)
    for ax, label in zip(axes, labels, strict=True):
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
    for i in (0, 2, len(keys) - 1):  # these grow by orders of magnitude before a loss
        axes[i].set_yscale("log")
    axes[-1].set_xlabel("control step")
    fig.legend(*axes[0].get_legend_handles_labels(), loc="upper center", ncol=min(4, len(runs)), fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown(runs: list[dict], args: argparse.Namespace) -> str:
    cols = ("rho", "plan_error_k1", "plan_error_kH", "cov", "plan_cov", "coverage", "nis_mean")
    if runs and "data_distance_early" in runs[0]["summary"]:
        cols += ("data_distance",)
    lines = [
        "## Why references are lost (diagnosis)",
        "",
        f"`python -m scripts.lost_references --robot {args.robot} --seeds {' '.join(map(str, args.seeds))}"
        f" --horizon {args.horizon} --solver {args.solver}"
        + (
            f" --model {args.model}`: the plain MPC on the model `{args.model}`."
            if args.model
            else "`: the plain MPC on the shipped model."
        )
        + " Medians"
        f" over the tracked part (early: step {SETTLE} to {5 * BEFORE} steps before the loss) -> over the"
        f" {BEFORE} steps before the loss (the run's last {BEFORE} steps where nothing was lost). rho: spectral"
        " radius of the learned transition A(z) at the belief; plan error: the plan's joint-position error 1"
        f" and H = {args.horizon} steps ahead against what the plant did (rad); cov: trace of the belief"
        " covariance; plan_cov: its trace after the plan's H predict steps; coverage: largest"
        " |o - mean| / std under the model's normalisation; nis_mean: the smoothed innovation statistic;"
        " data_distance (with --data): nearest-neighbour distance to those files' observations, normalised"
        " by their spread."
        f" Warnings: the first step the error exceeds {SUPERVISOR.enter_error} rad (the supervisor's switch) and"
        " the first step the model-consistency flag is up (nis_mean above the model's threshold).",
        "",
        "| seed | lost at step | error > enter at | mismatch flag at | max error (rad) | " + " | ".join(cols) + " |",
        "|---|---|---|---|---|" + "---|" * len(cols),
    ]
    for r in runs:
        s = r["summary"]
        step = lambda v: "-" if v is None else str(v)  # noqa: E731
        cells = [f"{_g(s[f'{c}_early'])} -> {_g(s[f'{c}_late'])}" for c in cols]
        lines.append(
            f"| {r['seed']} | {step(r['lost_at_step'])} | {step(r.get('error_enter_at'))} | "
            f"{step(r.get('mismatch_at'))} | {r['max_error']:.3f} | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines) + "\n"


def _g(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3g}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="panda", help="robot (default: %(default)s)")
    p.add_argument("--seeds", type=int, nargs="+", required=True, help="reference seeds")
    p.add_argument("--horizon", type=int, default=None, help="MPC horizon (default: the demo's for the robot)")
    p.add_argument("--solver", default="ilqr", choices=("ilqr", "qp"), help="(default: %(default)s)")
    p.add_argument("--waypoints", type=int, default=3, help="reference waypoints (default: %(default)s)")
    p.add_argument("--lost-above", type=float, default=0.05, help="loss threshold, rad (default: %(default)s)")
    p.add_argument("--model", type=Path, default=None, help="ac-RKN checkpoint (default: the shipped one)")
    p.add_argument("--out", type=Path, required=True, help="output path without suffix (.json, .md, .png)")
    p.add_argument("--steps", type=int, default=None, help="stop after N control steps (tests; default: all)")
    p.add_argument("--data", type=Path, nargs="+", default=None, help="episode files for data_distance (default: none)")
    args = p.parse_args(argv)
    args.horizon = args.horizon or DEFAULT_HORIZON[args.robot]
    data = DataIndex(args.data) if args.data else None
    runs = []
    for seed in args.seeds:
        run = analyse(
            args.robot, seed, args.horizon, args.solver, args.waypoints, args.lost_above, args.steps, args.model, data
        )
        print(f"seed {seed}: max error {run['max_error']:.3f} rad, lost at {run['lost_at_step']}, {run['summary']}")
        runs.append(run)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(
        json.dumps(
            {
                "command": vars(args)
                | {
                    "out": str(args.out),
                    "model": str(args.model) if args.model else None,
                    "data": [str(d) for d in args.data] if args.data else None,
                },
                "runs": runs,
            }
        )
    )
    args.out.with_suffix(".md").write_text(markdown(runs, args))
    plot(runs, args.out.with_suffix(".png"))
    print(f"wrote {args.out}.{{json,md,png}}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
