"""PAM (real pneumatic muscle arm) k-step prediction table: ac-RKN vs RKN, LSTM, GRU, FFNN,
copy-last, and the control-model ablation; mean and std over seeds.

Writes ``docs/results/pam_prediction.json``, ``docs/results/pam_prediction.md`` (a fragment of
``docs/RESULTS.md``; run ``python -m scripts.make_results`` afterwards) and ``docs/pam_prediction.png``.
Resumable: every run is cached in ``--cache`` (outside git) and skipped when present.

    python -m scripts.pam_prediction --workers 2            # full table (about an hour on 2 cores)
    python -m scripts.pam_prediction --smoke                # seconds, for the test suite
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from learned_models.data import load_pam, make_windows, split_episodes
from learned_models.evaluate import k_step_rmse, plot_predictions
from learned_models.experiment import RunSpec, aggregate_runs, load_run, run_cached
from learned_models.registry import ModelSizes, build_model
from learned_models.train import TrainConfig

ROOT = Path(__file__).resolve().parents[1]

MODELS = ("acrkn", "rkn", "lstm", "gru", "ffnn", "copy_last")
ABLATION = {"linear": "acrkn_linear", "locally_linear": "acrkn_locally_linear", "nonlinear": "acrkn"}
KS = (1, 3, 5, 10)
ACTION_INPUTS = {
    "pressure": "measured muscle pressures `ob[:, 8:16]`, the physical driver of the motion",
    "action": "the policy's 8 commands",
    "action_cumsum": "the authors' loader: `cumsum(action, axis=1)` over the 8 muscle channels",
}
WINDOW = 40
SPLIT_SEED = 0


def parse(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=None, help="pam_episodes.npz (default: $ACRKN_PAM_DATA or ../shared/data/pam)")
    p.add_argument("--action-input", default="pressure", choices=("pressure", "action", "action_cumsum"))
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--lod", type=int, default=30)
    p.add_argument("--max-minutes", type=float, default=20.0, help="safety wall-clock cap per run (epochs decide)")
    p.add_argument("--epochs", type=int, default=10, help="epochs per run (with early stopping)")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument(
        "--cache",
        type=Path,
        default=ROOT / ".cache" / "pam_prediction",
        help="run cache; one sub-folder per action input",
    )
    p.add_argument("--models", nargs="+", default=None, help="only these models (default: the full table)")
    p.add_argument("--out", type=Path, default=ROOT / "docs")
    p.add_argument("--smoke", action="store_true", help="tiny data and budgets: checks the pipeline only")
    return p.parse_args(argv)


def load_split(args):
    episodes = load_pam(args.data, action_input=args.action_input, drop_last=True)
    if args.smoke:
        episodes = episodes.subset(np.arange(60))
    split = split_episodes(episodes, seed=SPLIT_SEED)
    return split, [make_windows(part, WINDOW) for part in (split.train, split.val, split.test)]


def _worker(job):
    import torch

    torch.set_num_threads(1)
    args, spec = job
    _, (train, val, test) = load_split(args)
    t0 = time.perf_counter()
    rec = run_cached(spec, train, val, test, args.cache, {"data": "pam", "action_input": args.action_input})
    print(
        f"  {spec.key():28s} k=10 RMSE {rec['rmse']['10']:.4f}  ({time.perf_counter() - t0:.0f} s, "
        f"{rec['train']['epochs_run']} epochs, {rec['train']['stopped_by']})",
        flush=True,
    )
    return rec


def specs(args) -> list[RunSpec]:
    sizes = ModelSizes(lod=args.lod)
    train = TrainConfig(epochs=args.epochs, max_minutes=args.max_minutes, progress=False, lr=3.1e-3)
    if args.smoke:
        sizes = ModelSizes(lod=8, num_basis=3, encoder_hidden=(16,), decoder_hidden=(16,), control_hidden=(16,))
        train = replace(train, epochs=1, max_minutes=0.2)
    names = args.models or list(MODELS) + [n for n in ABLATION.values() if n not in MODELS]
    out = []
    for seed in args.seeds:  # seed-major: a partial run already covers every model
        out += [RunSpec(n, seed, sizes, train, KS) for n in names if not (n == "copy_last" and seed != args.seeds[0])]
    return out


def anchor_copy_last(args) -> dict:
    """Copy-last under the authors' windowing (evaluation.md): checks our evaluator against the
    published copy-last figures (0.0203, 0.0607, 0.1003, 0.1390, 0.1957)."""
    ep = load_pam(args.data, action_input="action_cumsum", drop_last=False)
    ow, aw = [], []
    for o, a in zip(ep.obs, ep.act, strict=True):
        s = 0
        while s + WINDOW < len(o) - 1:
            ow.append(o[s : s + WINDOW])
            aw.append(a[s : s + WINDOW])
            s += WINDOW
    model = build_model("copy_last", 4, 8)
    res = k_step_rmse(model, np.stack(ow), np.stack(aw), ks=(1, 3, 5, 7, 10))
    return {str(k): v for k, v in res.rmse.items()}


def machine() -> str:
    import torch

    return (
        f"{platform.node()} {platform.machine()} {platform.processor() or ''} {mp.cpu_count()} cores, "
        f"torch {torch.__version__}, numpy {np.__version__}, python {platform.python_version()}"
    )


def write_outputs(args, split, windows, records, command: str) -> None:
    models = {n: aggregate_runs(records, n, KS) for n in MODELS if any(r["model"] == n for r in records)}
    ablation = {k: aggregate_runs(records, n, KS) for k, n in ABLATION.items() if any(r["model"] == n for r in records)}
    anchor = None if args.smoke else anchor_copy_last(args)
    doc = {
        "action_input": args.action_input,
        "seeds": args.seeds,
        "command": command,
        "models": models,
        "ablation": ablation,
        "split": {
            "seed": SPLIT_SEED,
            "by": "episode",
            "fractions": [0.7, 0.1, 0.2],
            "windows": {n: int(len(w[0])) for n, w in zip(("train", "val", "test"), windows, strict=True)},
            "window_length": WINDOW,
            "drop_last_step": True,
        },
        "protocol": (
            "k-step: contexts c=5..40-k observed, next k-1 missing, RMSE over (window, c) pairs and 4 joints, rad"
        ),
        "lod": args.lod,
        "epochs": args.epochs,
        "max_minutes_per_run": args.max_minutes,
        "anchor_copy_last_authors_windows": anchor,
        "machine": machine(),
    }
    results = args.out / "results"
    results.mkdir(parents=True, exist_ok=True)
    name = "pam_prediction_smoke" if args.smoke else "pam_prediction"
    if args.action_input != "pressure" or args.models:
        name += f"_{args.action_input}" + ("_partial" if args.models else "")
    (results / f"{name}.json").write_text(json.dumps(doc, indent=1))
    (results / f"{name}.md").write_text(markdown(doc))
    if "acrkn" in models:
        model = load_run(args.cache, "acrkn", args.seeds[0])
        plot_predictions(
            model,
            *(w[:3] for w in windows[2]),
            args.out / f"{name}.png",
            context=10,
            names=["joint 1", "joint 2", "joint 3", "joint 4"],
        )


def markdown(doc: dict) -> str:
    def row(name, m):
        cells = " | ".join(f"{m['rmse'][str(k)]:.4f} ± {m['rmse_std'][str(k)]:.4f}" for k in KS)
        return f"| {name} | {cells} | {m['worst_1pct_share']['10']:.2f} | {', '.join(map(str, m['epochs_run']))} |"

    title = "## Real pneumatic muscle arm (PAM): k-step prediction RMSE (rad)"
    if doc["action_input"] != "pressure":
        title += f", action input `{doc['action_input']}`"
    lines = [
        title,
        "",
        f"Test split: {doc['split']['windows']['test']} windows of {WINDOW} steps from 20 % of the episodes "
        f"(split by episode, seed {SPLIT_SEED}; each episode's last step dropped). Action input: "
        f"**{doc['action_input']}** ({ACTION_INPUTS[doc['action_input']]}) for every model. "
        f"Mean ± std over seeds {doc['seeds']}; lod {doc['lod']}, "
        f"{doc['epochs']} epochs per run (batch 64, Adam 3.1e-3, imputation 75 %; best validation epoch kept). "
        "Protocol: " + doc["protocol"] + ".",
        "",
        "| model | " + " | ".join(f"k={k}" for k in KS) + " | worst 1 % share (k=10) | epochs |",
        "|---" * (len(KS) + 3) + "|",
    ]
    lines += [row(n, m) for n, m in doc["models"].items()]
    if len(doc["ablation"]) == len(ABLATION):
        lines += [
            "",
            "Control-model ablation (ac-RKN):",
            "",
            "| control model | " + " | ".join(f"k={k}" for k in KS) + " | worst 1 % share (k=10) | epochs |",
            "|---" * (len(KS) + 3) + "|",
        ]
        lines += [row(n, m) for n, m in doc["ablation"].items()]
    if doc.get("anchor_copy_last_authors_windows"):
        a = doc["anchor_copy_last_authors_windows"]
        lines += [
            "",
            "Evaluator check on the authors' windowing (evaluation.md): copy-last gives "
            + ", ".join(f"k={k}: {v:.4f}" for k, v in a.items())
            + " (published: 0.0203, 0.0607, 0.1003, 0.1390, 0.1957). The authors' ac-RKN checkpoint "
            "(k=1..10: 0.0065, 0.0198, 0.0332, 0.0460, 0.0643, action input `cumsum(action)`) "
            "was trained on ~80 % of all windows, so it is not comparable to a model scored on a held-out split.",
        ]
    lines += ["", f"Machine: {doc['machine']}.", "", f"Command: `{doc['command']}`", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    args = parse(argv)
    args.cache = args.cache / (args.action_input + ("_smoke" if args.smoke else ""))
    command = "python -m scripts.pam_prediction " + " ".join(sys.argv[1:] if argv is None else argv)
    split, windows = load_split(args)
    print(f"PAM windows train/val/test: {[len(w[0]) for w in windows]}; machine: {machine()}", flush=True)
    jobs = [(args, s) for s in specs(args)]
    if args.workers > 1:
        with mp.get_context("spawn").Pool(args.workers) as pool:
            records = pool.map(_worker, jobs, chunksize=1)
    else:
        records = [_worker(j) for j in jobs]
    write_outputs(args, split, windows, records, command)
    print(f"wrote {args.out / 'results'}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
