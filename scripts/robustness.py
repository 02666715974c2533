"""Fault injection per robot: blackouts, dropout, noise, absurd samples, plant mismatch.

    python -m scripts.robustness                       # all robots, the default cases, 2 workers
    python -m scripts.robustness --robots hydraulic --cases nominal blackout_100 --seeds 4001

Writes ``docs/results/robustness.{json,md}`` (``--out``). Every run is one closed loop of a
controller on a fresh reference (Ruckig, ``--waypoints``; seeds 4001.. by default, which no
tuning used) with one fault, for four controllers built on the *nominal* robot as a user would:
``pd``, computed torque (``pd_rbd_ff``), the plain MPC on the shipped model (``mpc``) and the MPC
under the demo's supervisor with computed torque as its fallback (``mpc_ct_fallback``). The plant
carries the mismatch cases' changes; the controllers never see them.

Cases (:data:`CASES`): ``nominal``; ``blackout_L`` (every observation missing, ``valid=False``
and NaN, for ``L`` control steps from step :data:`BLACKOUT_START`; the reference is made long
enough for ``L`` plus :data:`AFTER_S` of tracking after it); ``dropout_P`` (each observation
dropped with probability ``P`` %); ``noise`` (Gaussian, :data:`NOISE_STD` rad and rad/s);
``absurd`` (:data:`ABSURD_SHARE` of the samples replaced by :data:`ABSURD_VALUE` with
``valid=True``: a sensor fault the controllers must refuse); ``payload``, ``friction``,
``stiffness`` (the plant's ``payload_kg``, ``friction_scale``, ``stiffness_scale``,
:data:`MISMATCH`).

Per run: RMSE and max joint error (rad), lost (max error > :data:`LOST_ABOVE`), invalid commands
(non-finite or outside the actuator limits: must be 0). Blackouts also: ``recovery_s``, the time
from the blackout's end until the error is back under the same controller's no-fault level
(``max(2 x`` its nominal max error on that reference, :data:`RECOVERED_FLOOR` ``)``) and stays
there for :data:`RECOVERED_HOLD_S` (None: never), and ``max_error_after``, the max error from 1 s
after the blackout to the end. Runs are cached in ``--cache`` (one JSON each; delete to redo).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CONTROLLERS = ("pd", "pd_rbd_ff", "mpc", "mpc_ct_fallback")
LOST_ABOVE = 0.05  # rad, as in scripts.tracking
BLACKOUT_START = 200  # control steps of normal tracking before a blackout
AFTER_S = 2.0  # seconds of reference after a blackout
RECOVERED_FLOOR = 0.01  # rad
RECOVERED_HOLD_S = 0.2
NOISE_STD = 0.002
ABSURD_SHARE = 0.01
ABSURD_VALUE = 1e6
MISMATCH = {"payload": {"payload_kg": 2.0}, "friction": {"friction_scale": 3.0}, "stiffness": {"stiffness_scale": 0.5}}
CASES = (
    "nominal",
    "blackout_10",
    "blackout_100",
    "blackout_1000",
    "blackout_10000",
    "dropout_20",
    "dropout_50",
    "dropout_80",
    "noise",
    "absurd",
    *MISMATCH,
)


class Faulty:
    """A controller wrapper that replaces observations before the controller sees them:
    ``missing(k)`` -> a NaN sample with ``valid=False``; ``absurd(k)`` -> :data:`ABSURD_VALUE`
    with ``valid=True``."""

    def __init__(self, controller: Any, missing=lambda k: False, absurd=lambda k: False) -> None:
        self.controller, self.missing, self.absurd = controller, missing, absurd
        self.lookahead = getattr(controller, "lookahead", 1)
        self.k = 0

    @property
    def diagnostics(self) -> dict:
        return getattr(self.controller, "diagnostics", {})

    def reset(self) -> None:
        self.controller.reset()
        self.k = 0

    def act(self, obs: np.ndarray, reference: Any, valid: bool = True) -> np.ndarray:
        k, self.k = self.k, self.k + 1
        if self.missing(k):
            obs, valid = np.full_like(obs, np.nan), False
        elif self.absurd(k):
            obs, valid = np.full_like(obs, ABSURD_VALUE), True
        return self.controller.act(obs, reference, valid)


def _blackout_length(case: str) -> int:
    return int(case.split("_")[1]) if case.startswith("blackout_") else 0


def make_case_reference(robot: Any, case: str, seed: int, waypoints: int):
    """The run's reference: ``waypoints`` random waypoints, more until a blackout fits."""
    from sim import make_reference

    need = BLACKOUT_START + _blackout_length(case) + int(AFTER_S / robot.dt) if case.startswith("blackout_") else 0
    n = waypoints
    ref = make_reference(robot, n_waypoints=n, seed=seed)
    while len(ref) < need:
        n = int(np.ceil(n * need / len(ref))) + 1
        ref = make_reference(robot, n_waypoints=n, seed=seed)
    return ref


def run_case(robot_name: str, case: str, controller_name: str, seed: int, waypoints: int) -> dict:
    """One closed loop with one fault (see the module docstring); the record of :data:`CASES`."""
    from acrkn_mpc import load_pretrained, make_robot, run_closed_loop
    from acrkn_mpc.demo import DEFAULT_HORIZON, make_demo_controller
    from scripts.tracking import code_version

    nominal = make_robot(robot_name)
    plant = make_robot(robot_name, **MISMATCH.get(case, {}))
    ref = make_case_reference(nominal, case, seed, waypoints)
    model = load_pretrained(robot_name)
    inner = make_demo_controller(controller_name, nominal, model, DEFAULT_HORIZON[robot_name], "ilqr")
    rng = np.random.default_rng([seed, 7])
    absurd_steps = set(np.flatnonzero(rng.random(len(ref)) < ABSURD_SHARE).tolist()) if case == "absurd" else set()
    length = _blackout_length(case)
    controller = Faulty(
        inner,
        missing=lambda k: BLACKOUT_START <= k < BLACKOUT_START + length,
        absurd=lambda k: k in absurd_steps,
    )
    drop = int(case.split("_")[1]) / 100 if case.startswith("dropout_") else 0.0
    noise = NOISE_STD if case == "noise" else 0.0
    t0 = time.perf_counter()
    result = run_closed_loop(plant, controller, ref, seed=seed, drop_rate=drop, obs_noise_std=noise)
    error = result.joint_error()
    actions = result.actions
    low, high = np.asarray(plant.action_low), np.asarray(plant.action_high)
    invalid = int(
        (~np.isfinite(actions).all(axis=1) | (actions < low).any(axis=1) | (actions > high).any(axis=1)).sum()
    )
    rec = {
        "robot": robot_name,
        "case": case,
        "controller": controller_name,
        "seed": seed,
        "steps": len(actions),
        "rmse": float(result.metrics["rmse"]),  # (over all joints and steps, as every table of the project)
        "max_error": float(result.metrics["max_error"]),
        "invalid_commands": invalid,
        "finite": bool(result.metrics["finite"]),
        "rejected_observations": inner.diagnostics.get("rejected_observations")
        if hasattr(inner, "diagnostics")
        else None,
        "wall_s": time.perf_counter() - t0,
        "code": code_version(),
    }
    if length:
        rec["blackout_end"] = BLACKOUT_START + length
        rec["error"] = error.tolist()  # for the recovery against the nominal run
    return rec


def recovery(rec: dict, nominal_max: float, dt: float) -> tuple[float | None, float]:
    """``(recovery_s, max_error_after)`` of a blackout run against its controller's nominal max
    error on the same reference."""
    error = np.asarray(rec["error"])
    end = rec["blackout_end"]
    level = max(2.0 * nominal_max, RECOVERED_FLOOR)
    hold = max(int(round(RECOVERED_HOLD_S / dt)), 1)
    after = error[end + int(round(1.0 / dt)) :]
    max_after = float(np.max(after)) if after.size else float("nan")
    below = error[end:] <= level
    for k in range(len(below) - hold + 1):
        if below[k : k + hold].all():
            return k * dt, max_after
    return None, max_after


def _cached(path: Path, job: tuple) -> dict:
    if path.is_file():
        return json.loads(path.read_text())
    rec = run_case(*job)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rec))
    return rec


def _job(args: tuple) -> dict:
    path, job = args
    return _cached(Path(path), job)


def summarise(records: list[dict], dt: dict[str, float]) -> dict:
    """``{robot: {case: {controller: figures}}}``: means and worst cases over the references."""
    nominal = {(r["robot"], r["controller"], r["seed"]): r["max_error"] for r in records if r["case"] == "nominal"}
    out: dict[str, dict[str, dict[str, dict]]] = {}
    for robot in dict.fromkeys(r["robot"] for r in records):
        present = {r["case"] for r in records if r["robot"] == robot}
        for case in [c for c in CASES if c in present]:
            for name in dict.fromkeys(r["controller"] for r in records):
                runs = [r for r in records if (r["robot"], r["case"], r["controller"]) == (robot, case, name)]
                if not runs:
                    continue
                row = {
                    "rmse": float(np.mean([r["rmse"] for r in runs])),
                    "max_error": float(np.max([r["max_error"] for r in runs])),
                    "lost": int(sum(r["max_error"] > LOST_ABOVE for r in runs)),
                    "references": len(runs),
                    "invalid_commands": int(sum(r["invalid_commands"] for r in runs)),
                    "seeds": [r["seed"] for r in runs],
                }
                if case.startswith("blackout_"):
                    rec = [recovery(r, nominal.get((robot, name, r["seed"]), 0.0), dt[robot]) for r in runs]
                    times = [t for t, _ in rec]
                    row["recovery_s"] = None if any(t is None for t in times) else float(max(times))
                    row["recovered"] = int(sum(t is not None for t in times))
                    row["max_error_after"] = float(np.nanmax([m for _, m in rec]))
                out.setdefault(robot, {}).setdefault(case, {})[name] = row
    return out


def markdown(doc: dict) -> str:
    lines = [
        "## Robustness: faults and plant mismatch per robot (`robustness`)",
        "",
        "Generated by `python -m scripts.robustness` (do not edit by hand). Each cell: mean RMSE / worst max "
        f"error (rad) over the references, then `lost` (max error > {LOST_ABOVE} rad) of the references and, where "
        "any, the invalid commands (non-finite or outside the limits; the goal is none). Blackouts: recovery = the "
        "time from the blackout's end until the error is back under max(2 x the controller's nominal max error, "
        f"{RECOVERED_FLOOR} rad) for {RECOVERED_HOLD_S} s (worst over the references; `never` if one did not), "
        "after = the max error from 1 s after it to the end. Controllers are built on the nominal robot; the "
        "mismatch cases change only the plant "
        + ", ".join(f"`{k}`: " + ", ".join(f"{f} {v:g}" for f, v in m.items()) for k, m in MISMATCH.items())
        + f". Noise: {NOISE_STD} rad and rad/s; absurd: {ABSURD_SHARE:.0%} of the samples set to {ABSURD_VALUE:g} "
        "with valid=True.",
        "",
        f"Machine: {doc['machine']}. Seeds: {doc['seeds']}. Command: `{doc['command']}`",
        "",
    ]
    for robot, cases in doc["robots"].items():
        names = list(dict.fromkeys(n for rows in cases.values() for n in rows))
        lines += [f"### {robot}", "", "| case | " + " | ".join(f"`{n}`" for n in names) + " |"]
        lines.append("|---" * (len(names) + 1) + "|")
        for case, rows in cases.items():
            cells = []
            for n in names:
                r = rows.get(n)
                if r is None:
                    cells.append("-")
                    continue
                cell = f"{r['rmse']:.4f} / {r['max_error']:.3f}, lost {r['lost']}/{r['references']}"
                if r["invalid_commands"]:
                    cell += f", **{r['invalid_commands']} invalid**"
                if "recovery_s" in r:
                    rec = "never" if r["recovery_s"] is None else f"{r['recovery_s']:.2f} s"
                    cell += f"; recovery {rec}, after {r['max_error_after']:.3f}"
                cells.append(cell)
            lines.append(f"| {case} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", nargs="+", default=["hydraulic", "pam", "panda"], choices=["hydraulic", "pam", "panda"])
    p.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    p.add_argument("--controllers", nargs="+", default=list(CONTROLLERS), choices=list(CONTROLLERS))
    p.add_argument("--seeds", nargs="+", type=int, default=[4001, 4002])
    p.add_argument("--long-seeds", type=int, default=1, help="references of the 1000- and 10000-step blackouts (1)")
    p.add_argument("--waypoints", type=int, default=3)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--cache", type=Path, default=ROOT / ".cache" / "robustness")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "results")
    args = p.parse_args(argv)
    if args.workers < 1 or args.long_seeds < 1 or args.waypoints < 1:
        p.error("--workers, --long-seeds and --waypoints must be >= 1")
    import torch

    from acrkn_mpc import make_robot
    from scripts.machine_info import cpu_text

    cases = (
        list(dict.fromkeys(["nominal", *args.cases]))
        if any(c.startswith("blackout") for c in args.cases)
        else args.cases
    )
    jobs = []
    for robot in args.robots:
        for case in cases:
            seeds = args.seeds[: args.long_seeds] if _blackout_length(case) >= 1000 else args.seeds
            for name in args.controllers:
                for seed in seeds:
                    path = args.cache / robot / f"{case}_{name}_{seed}_w{args.waypoints}.json"
                    jobs.append((str(path), (robot, case, name, seed, args.waypoints)))
    jobs.sort(key=lambda j: -_blackout_length(j[1][1]))  # the long runs first
    print(f"{len(jobs)} closed loops ({sum(Path(j[0]).is_file() for j in jobs)} cached)", flush=True)
    from tqdm import tqdm

    records = []
    with ProcessPoolExecutor(args.workers) as pool:
        for rec in tqdm(pool.map(_job, jobs), total=len(jobs), unit="run"):
            records.append(rec)
    dt = {robot: make_robot(robot).dt for robot in args.robots}
    given = argv if argv is not None else sys.argv[1:]
    doc = {
        "command": " ".join(["python -m scripts.robustness", *given]),
        "machine": f"{platform.machine()} ({cpu_text()}), torch {torch.__version__}, "
        f"python {platform.python_version()}",
        "seeds": args.seeds,
        "lost_above": LOST_ABOVE,
        "robots": summarise(records, dt),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "robustness.json").write_text(json.dumps(doc, indent=1) + "\n")
    (args.out / "robustness.md").write_text(markdown(doc) + "\n")
    print(f"wrote {args.out / 'robustness.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
