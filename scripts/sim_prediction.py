"""The paper's prediction figures on the simulated robots.

Forward dynamics (each robot): k-step RMSE of ac-RKN, RKN, LSTM, GRU, FFNN and the nominal
rigid-body model, mean and std over seeds. Inverse dynamics (panda only): action (torque) RMSE
per joint of the ac-RKN inverse head, the same model without action feedback, an LSTM and an FFNN
inverse model, and the rigid-body inverse dynamics.

Data: each robot's shipped-model collection (``experiments.pretrained.PRETRAINED_SPECS``: episodes,
steps, seed 0), split by episode 70/10/20 (seed 0), windows of the spec's length. Every learned
model gets the same sizes, epochs and wall-clock cap; runs are cached in --cache (resumable).

Writes docs/results/sim_prediction.{json,md}, docs/results/inverse.{json,md}.

    python -m scripts.sim_prediction --workers 2      # about an hour on 2 cores
    python -m scripts.sim_prediction --smoke          # seconds, for the test suite
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import platform
import sys
import time
from pathlib import Path

import numpy as np

from experiments.pretrained import PRETRAINED_SPECS
from learned_models.data import load_episodes, make_windows, split_episodes
from learned_models.evaluate import plot_predictions
from learned_models.experiment import RunSpec, aggregate_runs, load_run, run_cached
from learned_models.registry import ModelSizes
from learned_models.train import TrainConfig
from sim import collect_episodes, make_robot

ROOT = Path(__file__).resolve().parents[1]

FORWARD = ("acrkn", "rkn", "lstm", "gru", "ffnn")
INVERSE = ("acrkn_inverse", "acrkn_inverse_no_feedback", "lstm_inverse", "ffnn_inverse")
SIZES = ModelSizes(lod=32, num_basis=15, encoder_hidden=(128,), decoder_hidden=(128,), control_hidden=(128, 128))
NOMINAL_STARTS = 5  # nominal model: every 5th context of every window (MuJoCo rollouts are slow)


def parse(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", nargs="+", default=["hydraulic", "pam", "panda"], choices=list(PRETRAINED_SPECS))
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--epochs", type=int, default=15)
    p.add_argument("--max-minutes", type=float, default=2.5, help="wall-clock cap per run")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--no-inverse", action="store_true", help="skip the panda inverse-dynamics table")
    p.add_argument("--cache", type=Path, default=ROOT / ".cache" / "sim_prediction")
    p.add_argument("--data-cache", type=Path, default=ROOT / ".cache" / "pretrained")
    p.add_argument("--out", type=Path, default=ROOT / "docs")
    p.add_argument("--smoke", action="store_true")
    return p.parse_args(argv)


def robot_spec(robot: str, smoke: bool):
    spec = PRETRAINED_SPECS[robot]
    return spec.smoke() if smoke else spec


def data_path(robot: str, args) -> Path:
    spec = robot_spec(robot, args.smoke)
    path = args.data_cache / robot / f"{robot}_seed{spec.data_seed}_{spec.episodes}x{spec.steps}.npz"
    if not path.is_file():
        collect_episodes(robot, spec.episodes, spec.steps, spec.data_seed, path, progress=False)
    return path


def windows(robot: str, args):
    spec = robot_spec(robot, args.smoke)
    split = split_episodes(load_episodes(data_path(robot, args)), seed=0)
    return split, [make_windows(p, spec.window, spec.stride) for p in (split.train, split.val, split.test)]


def run_specs(robot: str, args) -> list[RunSpec]:
    spec = robot_spec(robot, args.smoke)
    sizes = spec.sizes if args.smoke else SIZES
    train = TrainConfig(
        epochs=1 if args.smoke else args.epochs,
        batch_size=32,
        lr=2e-3,
        imputation=spec.train.imputation,
        max_minutes=args.max_minutes,
        progress=False,
    )
    names = list(FORWARD) + (list(INVERSE) if robot == "panda" and not args.no_inverse else [])
    out = []
    for seed in args.seeds:
        out += [RunSpec(n, seed, sizes, train, spec.ks) for n in names]
    return out


def _worker(job):
    import torch

    torch.set_num_threads(1)
    robot, args, spec = job
    _, (train, val, test) = windows(robot, args)
    t0 = time.perf_counter()
    rec = run_cached(spec, train, val, test, args.cache / robot, {"data": robot})
    k = str(max(spec.ks))
    print(
        f"  {robot:9s} {spec.key():34s} k={k} RMSE {rec['rmse'][k]:.4f} ({time.perf_counter() - t0:.0f} s)", flush=True
    )
    return robot, rec


def nominal_kstep(robot_name: str, obs: np.ndarray, act: np.ndarray, ks, min_context: int = 5) -> dict[str, float]:
    """k-step RMSE of the nominal rigid-body model on windows, with the protocol of
    ``learned_models.evaluate.k_step_rmse`` (observed up to ``c - 1``, then ``k`` commands)
    at every ``NOMINAL_STARTS``-th context ``c``."""
    nominal = make_robot(robot_name).nominal
    sq, n = dict.fromkeys(ks, 0.0), dict.fromkeys(ks, 0)
    N, T, d = obs.shape
    for w in range(N):
        for c in range(min_context, T, NOMINAL_STARTS):
            kmax = max((k for k in ks if c <= T - k), default=0)
            if not kmax:
                break
            pred = nominal.predict(obs[w, c - 1], act[w, c - 1 : c - 1 + kmax])
            for k in ks:
                if k <= kmax:
                    sq[k] += float(np.sum((pred[k - 1] - obs[w, c + k - 1]) ** 2))
                    n[k] += d
    return {str(k): float(np.sqrt(sq[k] / n[k])) for k in ks}


def inverse_per_joint(model, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
    """Action RMSE per action dimension, teacher-forced on the true next observation (steps 1..T-2)."""
    import torch

    with torch.no_grad():
        out = model(torch.as_tensor(obs), torch.as_tensor(act))
    pred = out.pred_action[:, 1:-1].double().numpy()
    return np.sqrt(np.mean((pred - act[:, 1:-1]) ** 2, axis=(0, 1)))


def rbd_inverse_per_joint(robot_name: str, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
    """The nominal model's inverse dynamics against the command, on the windows the learned models
    see: ``a_t`` from ``q_t, qd_t`` and ``qdd_t = (qd_{t+1} - qd_t) / dt`` (steps 1..T-2)."""
    robot = make_robot(robot_name)
    n, err = robot.n_joints, []
    for o, a in zip(obs, act, strict=True):
        for t in range(1, len(o) - 1):
            qdd = (o[t + 1, n:] - o[t, n:]) / robot.dt
            err.append(robot.nominal.inverse_dynamics(o[t, :n], o[t, n:], qdd) - a[t])
    return np.sqrt(np.mean(np.square(err), axis=0))


def machine() -> str:
    import torch

    return (
        f"{platform.node()} {platform.machine()} {mp.cpu_count()} cores, torch {torch.__version__}, "
        f"numpy {np.__version__}, python {platform.python_version()}"
    )


def main(argv=None) -> int:
    args = parse(argv)
    if args.smoke:
        args.cache = args.cache.parent / (args.cache.name + "_smoke")
        args.data_cache = args.data_cache.parent / (args.data_cache.name + "_smoke")
    command = "python -m scripts.sim_prediction " + " ".join(sys.argv[1:] if argv is None else argv)
    jobs = [(r, args, s) for r in args.robots for s in run_specs(r, args)]
    for r in args.robots:
        data_path(r, args)  # collect once, before the workers start
    if args.workers > 1:
        with mp.get_context("spawn").Pool(args.workers) as pool:
            done = pool.map(_worker, jobs, chunksize=1)
    else:
        done = [_worker(j) for j in jobs]
    fwd = {"robots": {}, "seeds": args.seeds, "command": command, "machine": machine(), "sizes": str(SIZES)}
    inv = {"robots": {}, "seeds": args.seeds, "command": command, "machine": machine()}
    for robot in args.robots:
        spec = robot_spec(robot, args.smoke)
        split, (_, _, test) = windows(robot, args)
        recs = [rec for r, rec in done if r == robot]
        models = {n: aggregate_runs(recs, n, spec.ks) for n in FORWARD}
        sub = slice(None, 8) if args.smoke else slice(None, 200)
        models["nominal_rbd"] = {"rmse": nominal_kstep(robot, test[0][sub], test[1][sub], spec.ks)}
        fwd["robots"][robot] = {
            "models": models,
            "ks": list(spec.ks),
            "dt": make_robot(robot).dt,
            "data": f"{spec.episodes} episodes x {spec.steps} steps, seed {spec.data_seed}",
            "windows": {"length": spec.window, "stride": spec.stride, "test": int(len(test[0]))},
            "protocol": "k-step RMSE over all observation entries (q rad, qd rad/s); nominal_rbd on the first "
            f"{len(test[0][sub])} test windows, every {NOMINAL_STARTS}th context",
        }
        names = make_robot(robot).metadata().get("obs_names")
        plot = args.out / f"sim_prediction_{robot}{'_smoke' if args.smoke else ''}.png"
        model = load_run(args.cache / robot, "acrkn", args.seeds[0])
        n_plot = min(4, test[0].shape[-1] // 2)  # the first joints' positions and velocities
        cols = list(range(n_plot)) + [test[0].shape[-1] // 2 + j for j in range(n_plot)]
        plot_predictions(model, test[0][:2], test[1][:2], plot, context=10, n_windows=2, names=names, columns=cols)
        if robot == "panda" and not args.no_inverse:
            per = {}
            for n in INVERSE:
                per[n] = np.mean([inverse_per_joint(load_run(args.cache / robot, n, s), *test) for s in args.seeds], 0)
            per["rbd_inverse"] = rbd_inverse_per_joint(robot, test[0][sub], test[1][sub])
            inv["robots"][robot] = {
                "models": {
                    n: {"rmse_per_joint": v.tolist(), "rmse": float(np.sqrt(np.mean(v**2)))} for n, v in per.items()
                },
                "units": "Nm (joint torque commands)",
                "protocol": "teacher-forced on the true next observation, test split; rbd_inverse: the nominal "
                "model's inverse dynamics at (q_t, qd_t, finite-difference qdd_t), "
                f"first {len(test[0][sub])} test windows",
            }
    results = args.out / "results"
    results.mkdir(parents=True, exist_ok=True)
    suffix = "_smoke" if args.smoke else ""
    (results / f"sim_prediction{suffix}.json").write_text(json.dumps(fwd, indent=1))
    (results / f"sim_prediction{suffix}.md").write_text(forward_markdown(fwd))
    if inv["robots"]:
        (results / f"inverse{suffix}.json").write_text(json.dumps(inv, indent=1))
        (results / f"inverse{suffix}.md").write_text(inverse_markdown(inv))
    print(f"wrote {results}/sim_prediction{suffix}.*" + (f" and inverse{suffix}.*" if inv["robots"] else ""))
    return 0


def forward_markdown(doc: dict) -> str:
    lines = [
        "## Forward prediction on the simulated robots",
        "",
        f"k-step RMSE (mean ± std over seeds {doc['seeds']}); every learned model: {doc['sizes']}, the same "
        "epochs and wall-clock cap. `nominal_rbd` is the rigid-body model the simulator's nominal model gives "
        "(no flexibility, friction, lag, deadzone, ...), deterministic.",
        "",
    ]
    for robot, r in doc["robots"].items():
        ks = r["ks"]
        lines += [
            f"### {robot} (dt {r['dt']} s; {r['data']}; {r['protocol']})",
            "",
            f"![ac-RKN open-loop prediction with 2-sigma bands](sim_prediction_{robot}.png)",
            "",
            "| model | " + " | ".join(f"k={k}" for k in ks) + " |",
            "|---|" + "---|" * len(ks),
        ]
        for name, m in r["models"].items():
            std = m.get("rmse_std")
            cells = [f"{m['rmse'][str(k)]:.4g}" + (f" ± {std[str(k)]:.2g}" if std else "") for k in ks]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [f"Machine: {doc['machine']}. Command: `{doc['command']}`", ""]
    return "\n".join(lines)


def inverse_markdown(doc: dict) -> str:
    lines = ["## Inverse dynamics on the simulated panda", ""]
    for r in doc["robots"].values():
        first = next(iter(r["models"].values()))
        n = len(first["rmse_per_joint"])
        lines += [
            f"Action RMSE per joint ({r['units']}), {r['protocol']}; learned models averaged over seeds "
            f"{doc['seeds']}. `acrkn_inverse_no_feedback` is the ablation without action feedback.",
            "",
            "| model | " + " | ".join(f"j{j + 1}" for j in range(n)) + " | all |",
            "|---|" + "---|" * (n + 1),
        ]
        for name, m in r["models"].items():
            lines.append(f"| {name} | " + " | ".join(f"{v:.3g}" for v in m["rmse_per_joint"]) + f" | {m['rmse']:.3g} |")
        lines.append("")
    lines += [f"Machine: {doc['machine']}. Command: `{doc['command']}`", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
