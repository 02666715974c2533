"""Closed-loop tracking on the simulated robots: PD, PD + rigid-body feed-forward, PD + ac-RKN
inverse feed-forward, ac-RKN MPC (iLQR, QP; with and without the inverse warm start), MPC on an
FFNN model, and the oracle MPC on the true simulator, over seeded Ruckig references.

Writes docs/results/tracking.{json,md} and docs/tracking_<robot>.png. Resumable: models and
runs are cached in --cache (outside git).

    python -m scripts.tracking --robots hydraulic pam panda --seeds 1 2 3 4 5
    python -m scripts.tracking --smoke          # tiny, checks the pipeline only
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from acrkn_mpc import MPC, make_reference, make_robot, run_closed_loop
from acrkn_mpc.demo import DEFAULT_HORIZON, SUPERVISOR, make_demo_controller
from acrkn_mpc.mpc import MPCConfig, model_mpc_config, without_inverse_effort
from experiments.pipeline import collect_and_train
from experiments.pretrained import PRETRAINED_SPECS, spec_for
from learned_models.pretrained import load_card, load_model, load_pretrained
from scripts.machine_info import cpu_text
from sim.metrics import LOST_ABOVE

ROOT = Path(__file__).resolve().parents[1]

CONTROLLERS = (
    "pd",
    "pd_rbd_ff",
    "pd_acrkn_ff",
    "mpc_ilqr",
    "mpc_qp",
    "mpc_ilqr_no_inverse_warm_start",
    "mpc_ffnn",
    "oracle",
)
# Not in the table (its JSON has the keys above): the MPC rows under a Supervisor that hands
# control to computed torque while the joint error is above SUPERVISOR.enter_error (the demo's
# mpc_ct_fallback; docs/notebook/2026-12-supervisor.md); ask for them with --controllers.
SUPERVISED = ("mpc_ilqr_ct_fallback", "mpc_qp_ct_fallback")
# Not in the table either: the iLQR MPC with its effort term pulled toward the inverse head's
# feed-forward along the reference (a trust region toward it; issue 29), at this weight.
INVERSE_EFFORT = ("mpc_ilqr_inverse_effort",)
INVERSE_EFFORT_WEIGHT = 30.0
# Not in the table either: the MPC without its trust region toward the inverse head, i.e. the
# model's settings less ``effort_reference``/``effort_weight`` (the effort term toward zero at
# the default weight; :func:`acrkn_mpc.mpc.without_inverse_effort`); issue 29's "with and without"
# rows. Cached under the plain row's name with those settings, so a run of the plain row with
# the same settings is the same run.
NO_TRUST_REGION = {"mpc_ilqr_no_trust_region": "mpc_ilqr", "mpc_qp_no_trust_region": "mpc_qp"}
HORIZON = DEFAULT_HORIZON
# Closed loops that amplify rounding: on pam (and the hydraulic arm) a relative 1e-15 change of
# the observations grows into a different trajectory (docs/notebook/2026-12-tracking.md), so one run per reference
# says little about the learned-model MPC rows' fourth digit. Those rows also get this many runs
# with the observations perturbed by a relative 1e-13 (PerturbedObservations); the table reports
# the spread. The Panda's loop at horizon 20 did not amplify it (three such runs of reference 1
# agreed to 1e-9 rad); at horizon 15 its QP lost the reference at a waypoint of reference 5 in
# an extreme pose, and three perturbed runs of that one ranged over 0.012-0.031 rad (at horizon
# 20: 0.0045 each), so the Panda gets them too.
PERTURBED_RUNS = {"pam": 3, "hydraulic": 3, "panda": 3}
PERTURBED_CONTROLLERS = ("mpc_ilqr", "mpc_qp", "mpc_ilqr_no_inverse_warm_start", "mpc_ffnn")
PERTURBATION = 1e-13


class PerturbedObservations:
    """A controller that sees ``obs * (1 + PERTURBATION * n)``, ``n`` standard normal from its own
    seeded generator: a rounding-sized change, to measure how much a closed loop amplifies it."""

    def __init__(self, inner, seed: int) -> None:
        self.inner, self.seed = inner, seed
        self.lookahead = getattr(inner, "lookahead", 1)
        self.reset()

    @property
    def diagnostics(self):
        return getattr(self.inner, "diagnostics", None)

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.inner.reset()

    def act(self, obs, reference, valid=True):
        obs = np.asarray(obs, dtype=np.float64)
        return self.inner.act(obs * (1.0 + PERTURBATION * self.rng.standard_normal(obs.shape)), reference, valid)


# The oracle plans with the simulator's Jacobians; inside the hydraulic valve's deadzone the exact
# d step / d u is 0 and a plan resting there never left it (0.57 rad RMSE). The oracle therefore
# linearises with the deadzone's outer slope (SimulatorDynamics, robot.linearize(smooth=True)).
ORACLE_WARM_START: dict[str, str] = {}
# The oracle has no inverse head: where the ac-RKN's settings pull the plan toward the head's
# feed-forward (effort_reference "inverse", pam), the oracle keeps the default effort term
# (toward zero, weight 0.01) and every other setting (acrkn_mpc.mpc.without_inverse_effort).


def settings_without_pull(acrkn) -> dict:
    """The MPC settings the ac-RKN carries, less its effort term when that pulls toward the
    inverse head: what the oracle plans with, and the ``*_no_trust_region`` rows."""
    return without_inverse_effort(acrkn.metadata.get("mpc") or {})


def robot_models(robot: str, args) -> tuple[dict, dict]:
    """The shipped pretrained ac-RKN and FFNN (``python -m scripts.make_pretrained``); with --smoke, tiny
    ones trained here on their specs' smoke variants."""
    if not args.smoke:
        models = {k: load_pretrained(robot, k) for k in ("acrkn", "ffnn")}
        if robot in args.model:  # another ac-RKN checkpoint (its settings file beside it)
            path = args.model[robot]
            models["acrkn"] = load_model(path)
            info = {"acrkn": {"checkpoint": str(path), "mpc": models["acrkn"].metadata.get("mpc")}}
            info["acrkn"]["test_rmse"] = models["acrkn"].metadata.get("test_rmse")
            info["ffnn"] = {"checkpoint": f"learned_models/pretrained/{robot}_ffnn.pt", **_card_figures(robot, "ffnn")}
            return models, info
        info = {
            k: {
                "checkpoint": f"learned_models/pretrained/{robot}_{k}.pt",
                "mpc": models[k].metadata.get("mpc"),
                **_card_figures(robot, k),
            }
            for k in models
        }
        return models, info
    out = args.cache / robot / "models"
    trained = {k: collect_and_train(spec_for(robot, k).smoke(), out, progress=False) for k in ("acrkn", "ffnn")}
    info = {
        k: {"checkpoint": t.checkpoint.name, "test_rmse": t.model.metadata.get("test_rmse")} for k, t in trained.items()
    }
    return {k: t.model for k, t in trained.items()}, info


def _card_figures(robot: str, kind: str) -> dict:
    card = load_card(robot, kind)
    return {"test_rmse": card["test_rmse"], "fresh_rmse": card["fresh"]["rmse"], "training": card["training"]}


def make_controller(name: str, robot, models: dict, horizon: int):
    """The demo's controllers by the same keys, plus the MPC variants of the table."""
    acrkn, ffnn = models["acrkn"], models["ffnn"]
    if name in ("pd", "pd_rbd_ff", "pd_acrkn_ff"):
        return make_demo_controller(name, robot, acrkn, horizon, "ilqr")
    if name in ("mpc_ilqr", "mpc_qp"):
        return make_demo_controller("mpc", robot, acrkn, horizon, name.removeprefix("mpc_"))
    if name in SUPERVISED:  # the demo's mpc_ct_fallback with this row's solver
        return make_demo_controller("mpc_ct_fallback", robot, acrkn, horizon, name.split("_")[1])
    if name in INVERSE_EFFORT:  # the model's settings, the effort term toward the inverse head
        config = replace(model_mpc_config(acrkn), horizon=horizon, solver="ilqr")
        return MPC(acrkn, config=replace(config, effort_reference="inverse", effort_weight=INVERSE_EFFORT_WEIGHT))
    if name in NO_TRUST_REGION:
        plain = MPCConfig(**settings_without_pull(acrkn))
        return MPC(acrkn, config=replace(plain, horizon=horizon, solver=NO_TRUST_REGION[name].removeprefix("mpc_")))
    if name == "mpc_ilqr_no_inverse_warm_start":
        return MPC(acrkn, horizon=horizon, solver="ilqr", warm_start="shift")
    if name == "mpc_ffnn":
        return MPC(ffnn, horizon=horizon, solver="ilqr", warm_start="shift")
    if name == "oracle":  # the learned-model MPC's cost (the settings its model carries), on the simulator
        from acrkn_mpc.oracle import OracleMPC

        warm = ORACLE_WARM_START.get(robot.name, "shift")
        config = replace(MPCConfig(**settings_without_pull(acrkn)), horizon=horizon, warm_start=warm)
        return OracleMPC.for_robot(robot, config=config, solver="ilqr")
    raise ValueError(name)


# Which model a controller runs on: its cached runs are keyed by that model's weights, so a
# rebuilt model is never scored with the runs of the one before.
MODEL_OF = {"pd_acrkn_ff": "acrkn", "mpc_ilqr": "acrkn", "mpc_qp": "acrkn", "mpc_ilqr_no_inverse_warm_start": "acrkn"}
MODEL_OF["mpc_ffnn"] = "ffnn"
MODEL_OF.update(dict.fromkeys(SUPERVISED + INVERSE_EFFORT + tuple(NO_TRUST_REGION), "acrkn"))
# Which settings the model carries for a controller (metadata key); the oracle plans with the
# ac-RKN's MPC settings.
SETTINGS_OF = {
    name: "mpc"
    for name in CONTROLLERS + SUPERVISED + INVERSE_EFFORT + tuple(NO_TRUST_REGION)
    if name.startswith("mpc") or name == "oracle"
}
SETTINGS_OF["pd_acrkn_ff"] = "feedforward"


def model_tag(model) -> str:
    """The first 10 hex digits of the SHA-256 of a model's weights."""
    h = hashlib.sha256()
    for key, value in sorted(model.state_dict().items()):
        h.update(key.encode())
        h.update(value.detach().cpu().numpy().tobytes())
    return h.hexdigest()[:10]


def cache_tag(name: str, models: dict, horizon: int | None = None) -> str:
    """What a cached run depends on besides the reference: the weights of the model it runs on,
    the settings that model carries for the controller (:data:`SETTINGS_OF`) and, for a
    planner (the MPC rows and the oracle), its ``horizon`` (``_h<H>``). Not the code: delete
    ``.cache/tracking`` after a change to a controller."""
    tag = f"_{model_tag(models[MODEL_OF[name]])}" if name in MODEL_OF else ""
    key = SETTINGS_OF.get(name)
    if key:
        model = models[MODEL_OF.get(name, "acrkn")]
        drop_pull = name == "oracle" or name in NO_TRUST_REGION
        settings = settings_without_pull(model) if drop_pull else model.metadata.get(key)
        if settings:
            tag += "_" + hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:10]
    if horizon is not None and SETTINGS_OF.get(name) == "mpc":
        tag += f"_h{horizon}"
    if name in INVERSE_EFFORT:
        tag += f"_ie{INVERSE_EFFORT_WEIGHT:g}"
    if name in SUPERVISED:
        tag += "_sup" + hashlib.sha256(json.dumps(SUPERVISOR.__dict__, sort_keys=True).encode()).hexdigest()[:8]
    return tag


def code_version() -> str:
    """The commit the runs are made with (short hash), ``+dirty`` when a tracked Python file has
    uncommitted changes: written into every new cached run and shown per row in the table, since
    the cache is keyed by the model, not by the code."""

    def git(*cmd: str) -> str:
        try:
            return subprocess.run(["git", *cmd], cwd=ROOT, capture_output=True, text=True, check=False).stdout.strip()
        except OSError:  # no git on this machine
            return ""

    head = git("rev-parse", "--short", "HEAD") or "unknown"
    return head + ("+dirty" if git("status", "--porcelain", "--untracked-files=no", "--", "*.py") else "")


NOT_RECORDED = "not recorded"  # runs cached before the code version was written into them


def run_one(robot_name: str, name: str, seed: int, models: dict, args, perturbed: int = 0) -> dict:
    """One closed-loop run (cached); ``perturbed = r > 0``: the r-th run with perturbed
    observations (:class:`PerturbedObservations`, seeded by reference and r)."""
    suffix = f"_perturbed{perturbed}" if perturbed else ""
    horizon = 4 if args.smoke else HORIZON[robot_name]
    stem = NO_TRUST_REGION.get(name, name)  # (cached as the plain row with the same settings)
    path = args.cache / robot_name / f"{stem}_ref{seed}{cache_tag(name, models, horizon)}{suffix}.json"
    if path.is_file():
        return json.loads(path.read_text())
    robot = make_robot(robot_name)
    ref = make_reference(robot, n_waypoints=args.waypoints, seed=seed)
    controller = make_controller(name, robot, models, horizon)
    if perturbed:
        controller = PerturbedObservations(controller, seed=1000 * seed + perturbed)
    t0 = time.perf_counter()
    result = run_closed_loop(robot, controller, ref, seed=seed, n_steps=40 if args.smoke else None)
    m = result.metrics
    rec = {
        "rmse": m["rmse"],
        "max_error": m["max_error"],
        "ee_rmse_mm": m.get("ee_rmse_mm"),
        "solve_ms_p50": m["solve_ms_p50"],
        "solve_ms_p99": m["solve_ms_p99"],
        "violations": int(m["joint_limit_violations"]),
        "limit_hits": int(m["limit_hits"]),
        "action_rate_rms": m["action_rate_rms"],
        "action_rate_max": m["action_rate_max"],
        "missed_period_share": m["missed_period_share"],
        "finite": bool(m["finite"]),
        "steps": int(m["steps"]),
        "wall_s": time.perf_counter() - t0,
        "code": code_version(),
        "fallback_steps": getattr(controller, "fallback_steps", None),
        "error": (result.joint_error().tolist() if seed == args.seeds[0] and not perturbed else None),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rec))
    which = f"ref {seed}" + (f" perturbed {perturbed}" if perturbed else "")
    print(
        f"  {robot_name:9s} {name:32s} {which}: RMSE {rec['rmse']:.4f} rad, p99 {rec['solve_ms_p99']:.1f} ms "
        f"({rec['wall_s']:.0f} s)",
        flush=True,
    )
    return rec


DIVERGED = 10.0  # a k-step RMSE above this (rad, rad/s) is read as diverged predictions on some windows


def k_step_text(test_rmse: dict | None, horizon: int | None = None) -> str:
    """``k=1 0.065, k=10 0.356, k=50 1.4e+15 (...)``: the card's k-step RMSE, saying where a mean
    over the test windows is dominated by a few diverged open-loop predictions."""
    if not test_rmse:
        return "(not on the card)"
    text = ", ".join(f"k={k} {v:.3g}" for k, v in test_rmse.items())
    diverged = [k for k, v in test_rmse.items() if not v <= DIVERGED]
    if diverged:
        text += (
            f" (k={', '.join(diverged)}: a mean over the test windows this large means open-loop predictions "
            "that diverge on some of them; see the model card and docs/notebook/2026-12-panda-model.md"
            + (f"; the MPC plans {horizon} steps ahead" if horizon else "")
            + ")"
        )
    return text


def _fallback_fields(recs: list[dict], seeds: list[int]) -> dict:
    """A supervised row's use of its fallback: the share of all control steps it sent the
    fallback's action, and the references on which it did at all."""
    steps = [r.get("fallback_steps") for r in recs]
    if any(n is None for n in steps):  # not recorded
        return {}
    return {
        "fallback_share": float(sum(steps) / sum(r["steps"] for r in recs)),
        "fallback_seeds": [s for s, n in zip(seeds, steps, strict=True) if n],
        "supervisor": SUPERVISOR.__dict__,
    }


def plot_errors(robot: str, records: dict, dt: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 3.8))
    for name, rec in records.items():
        if rec.get("error"):
            e = np.asarray(rec["error"])
            ax.semilogy(np.arange(len(e)) * dt, np.maximum(e, 1e-6), lw=1, label=name)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("max joint error (rad)")
    ax.set_title(f"{robot}: tracking error over time, first reference")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", nargs="+", default=["hydraulic", "pam", "panda"], choices=list(PRETRAINED_SPECS))
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    p.add_argument(
        "--controllers",
        nargs="+",
        default=list(CONTROLLERS),
        choices=CONTROLLERS + SUPERVISED + INVERSE_EFFORT + tuple(NO_TRUST_REGION),
    )
    p.add_argument("--waypoints", type=int, default=3)
    p.add_argument("--cache", type=Path, default=ROOT / ".cache" / "tracking")
    p.add_argument("--out", type=Path, default=ROOT / "docs")
    p.add_argument("--smoke", action="store_true")
    p.add_argument(
        "--name",
        default="tracking",
        help="the fragment's name: docs/results/NAME.{md,json}, plots NAME_<robot>.png (default tracking, the table)",
    )
    p.add_argument(
        "--perturbed-runs",
        type=int,
        default=None,
        help=f"extra runs of the MPC rows with perturbed observations (default per robot: {PERTURBED_RUNS})",
    )
    p.add_argument(
        "--model",
        nargs="+",
        default=[],
        metavar="ROBOT=CHECKPOINT",
        help="run the ac-RKN rows of ROBOT on another checkpoint (its <stem>.settings.json beside it)",
    )
    p.add_argument(
        "--markdown-only",
        action="store_true",
        help="only rewrite docs/results/NAME.md from its JSON (no runs; after a change of the page's text)",
    )
    args = p.parse_args(argv)
    try:
        args.model = {r: Path(c) for r, c in (item.split("=", 1) for item in args.model)}
    except ValueError:
        p.error(f"--model takes ROBOT=CHECKPOINT, got {args.model}")
    for robot, path in args.model.items():
        if robot not in PRETRAINED_SPECS or not path.is_file():
            p.error(f"--model {robot}={path}: unknown robot or no such file")
    if args.markdown_only:  # the page's name as a run would give it
        source = args.out / "results" / (f"{args.name}_smoke.json" if args.smoke else f"{args.name}.json")
        source.with_suffix(".md").write_text(markdown(json.loads(source.read_text())))
        print(f"wrote {source.with_suffix('.md')} from {source.name}")
        return 0
    torch.set_num_threads(1)
    if args.smoke:
        args.cache = args.cache.parent / (args.cache.name + "_smoke")
    command = "python -m scripts.tracking " + " ".join(sys.argv[1:] if argv is None else argv)
    doc = {
        "scenarios": [{"robot": r, "seed": s} for r in args.robots for s in args.seeds],
        "robots": {},
        "models": {},
        "command": command,
        "horizon": HORIZON,
        "waypoints": args.waypoints,
        "name": args.name,
        "lost_above": LOST_ABOVE,
        "machine": f"{platform.machine()} ({cpu_text()}), torch {torch.__version__}, "
        f"python {platform.python_version()}",
    }
    for robot in args.robots:
        models, info = robot_models(robot, args)
        doc["models"][robot] = info
        per = {name: [run_one(robot, name, s, models, args) for s in args.seeds] for name in args.controllers}
        n_perturbed = PERTURBED_RUNS.get(robot, 0) if args.perturbed_runs is None else args.perturbed_runs
        perturbed = {  # [run 1 records, run 2 records, ...] of the rows that get perturbed runs
            name: [
                [run_one(robot, name, s, models, args, perturbed=i) for s in args.seeds]
                for i in range(1, n_perturbed + 1)
            ]
            for name in args.controllers
            if name in PERTURBED_CONTROLLERS and n_perturbed
        }
        realisations = {  # the table's mean RMSE of each run: unperturbed, then perturbed 1..n
            name: [float(np.mean([r["rmse"] for r in recs])) for recs in [per[name], *runs]]
            for name, runs in perturbed.items()
        }
        doc["robots"][robot] = {
            name: {
                key: float(np.mean([r[key] for r in recs]))
                for key in ("rmse", "max_error", "solve_ms_p50", "solve_ms_p99")
            }
            | {
                "violations": int(sum(r["violations"] for r in recs)),
                "limit_hits": int(sum(r["limit_hits"] for r in recs)),
                "missed_period_share": float(np.mean([r["missed_period_share"] for r in recs])),
                # command chatter (sim.metrics.action_rate_metrics); None for runs cached before it
                **{
                    key: float(np.mean([r[key] for r in recs])) if all(key in r for r in recs) else None
                    for key in ("action_rate_rms", "action_rate_max")
                },
                "all_finite": all(r["finite"] for r in recs),
                "rmse_per_seed": [r["rmse"] for r in recs],
                "max_error_per_seed": [r["max_error"] for r in recs],
                "lost_seeds": [s for s, r in zip(args.seeds, recs, strict=True) if r["max_error"] > LOST_ABOVE],
                "code": sorted({r.get("code", NOT_RECORDED) for r in recs + sum(perturbed.get(name, []), [])}),
            }
            | ({"rmse_realisations": realisations[name], "perturbation": PERTURBATION} if name in realisations else {})
            | (_fallback_fields(recs, args.seeds) if name in SUPERVISED else {})
            for name, recs in per.items()
        }
        dt = make_robot(robot).dt
        plot_errors(
            robot,
            {n: recs[0] for n, recs in per.items()},
            dt,
            args.out / f"{args.name}_{robot}{'_smoke' if args.smoke else ''}.png",
        )
    name = f"{args.name}_smoke" if args.smoke else args.name
    (args.out / "results").mkdir(parents=True, exist_ok=True)
    (args.out / "results" / f"{name}.json").write_text(json.dumps(doc, indent=1))
    (args.out / "results" / f"{name}.md").write_text(markdown(doc))
    print(f"wrote {args.out / 'results' / name}.md")
    return 0


def markdown(doc: dict) -> str:
    seeds = sorted({s["seed"] for s in doc["scenarios"]})
    lost_above = doc.get("lost_above", LOST_ABOVE)
    name = doc.get("name", "tracking")
    title = "on the simulated robots" if name == "tracking" else f"on {len(seeds)} more references (`{name}`)"
    lines = [
        f"## Closed-loop tracking {title}",
        "",
        f"Mean over the references {seeds} (Ruckig, {doc['waypoints']} random "
        "waypoints, speed 0.3 of the robot's limits); joint RMSE and max error in rad; solve time per control step "
        "(ms, the controller's own timing; p50 / p99 are means over the references); violations = joint-limit "
        "violations, limit hits = clipped action components; `command change` = how much the applied command "
        "moves from one control step to the next as a share of the actuator's half range, RMS over steps and "
        "actuators / largest (`sim.metrics.action_rate_metrics`; 1 = half the range in one step). "
        f"MPC horizons {doc['horizon']}; MPC runs one "
        "iteration per control step (real-time iteration) with no time budget: `missed` is the share of steps "
        "whose solve took longer than the control period on this (shared, loaded) 2-core machine. `code` = the "
        "commit(s) whose code ran the row, its perturbed runs included "
        f"(`+dirty`: with uncommitted changes; `{NOT_RECORDED}`: cached before "
        "commits were recorded); the run cache is keyed by the model, its settings and the planner's horizon, "
        "not by the code, so rows may come from older code. "
        "`RMSE, perturbed runs`: where a closed loop amplifies rounding, the learned-model MPC rows are also run "
        "with the observations perturbed by a relative "
        f"{PERTURBATION:g} (seeded): the mean and the range of the table's RMSE over the unperturbed run and "
        f"those (`PERTURBED_RUNS` in the script). `over {lost_above:g}` = the references whose max error exceeds "
        f"{lost_above:g} rad (PD's lag alone exceeds it; so does computed torque on many references of the hydraulic "
        "arm and pam, whose rigid-body models miss their actuators, `tracking_fresh`): a mean "
        "over references hides a controller that tracks most of them well and loses one.",
        "",
    ]
    for robot, rows in doc["robots"].items():
        lines += [
            f"### {robot}",
            "",
            f"![max joint error over time, first reference]({name}_{robot}.png)",
            "",
            f"| controller | RMSE | RMSE, perturbed runs | max error | over {lost_above:g} | command change rms / max "
            "| p50 ms | p99 ms | missed | violations | limit hits | code |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for row, r in rows.items():
            runs = r.get("rmse_realisations")
            spread = f"{np.mean(runs):.4f} ({min(runs):.4f}-{max(runs):.4f})" if runs else ""
            rate = r.get("action_rate_rms")
            rate = f"{rate:.4f} / {r['action_rate_max']:.2f}" if rate is not None else ""
            lost = r.get("lost_seeds")
            lost = "" if lost is None else f"{len(lost)}" + (f" ({', '.join(map(str, lost))})" if lost else "")
            lines.append(
                f"| {row} | {r['rmse']:.4f} | {spread} | {r['max_error']:.4f} | {lost} | {rate} | "
                f"{r['solve_ms_p50']:.2f} | {r['solve_ms_p99']:.2f} "
                f"| {r['missed_period_share']:.0%} | {r['violations']} | {r['limit_hits']} "
                f"| {', '.join(r.get('code', [NOT_RECORDED]))} |"
            )
        lines += [""] if any("fallback_share" in r for r in rows.values()) else []
        for row, r in rows.items():
            if "fallback_share" in r:
                seeds_used = r["fallback_seeds"]
                where = f"on {len(seeds_used)} reference(s) ({', '.join(map(str, seeds_used))})."
                lines.append(
                    f"- `{row}`: the {row.split('_')[1]} MPC row under a `controllers.Supervisor` with computed "
                    f"torque as fallback ({r['supervisor']}): the fallback's action was sent on "
                    f"{r['fallback_share']:.1%} of the steps, " + (where if seeds_used else "never.")
                )
        m = doc["models"][robot]["acrkn"]
        settings = m.get("mpc")
        lines += [
            "",
            f"ac-RKN model: `{m['checkpoint']}` (its model card beside it); test k-step RMSE over all "
            "observation entries (positions in rad and velocities in rad/s) "
            f"{k_step_text(m['test_rmse'], doc['horizon'].get(robot))}."
            + (
                f" Its MPC settings {settings} (its settings file) apply to every MPC row here, the "
                "FFNN's and the oracle's included"
                + (
                    f" (those two, having no inverse head, plan with {without_inverse_effort(settings)}: "
                    "the default effort term)."
                    if without_inverse_effort(settings) != settings
                    else "."
                )
                if settings
                else ""
            ),
            "",
        ]
    lines += [f"Machine: {doc['machine']}. Command: `{doc['command']}`", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
