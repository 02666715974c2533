"""Why the shipped pam and panda inverse heads are refitted on white-noise data (results script, not a
test): PD + the inverse head as a feed-forward term (belief filtered on the reference), on the
tuning references 11-13, for heads fitted by ``learned_models.inverse_head`` on different data,
the forward model the same in every row.

Rows per robot (the same fit settings as the shipped stage, ``spec.inverse_head.fit``):

- ``joint``: the head of the joint training (the model before the inverse-head stage);
- ``refit_first_data``: refitted on the first collection (band-limited command noise) at the
  model's training imputation;
- ``refit_first_data_all_observed``: the same with no observation dropped (the beliefs then
  remember more of the previous commands);
- ``refit_white`` (shipped): the shipped model, refitted on the stage's white-noise collections;
- ``refit_white_smooth<w>``: the shipped head with the term averaged over ``w`` steps.

PD and computed torque on the same references give the scale.

    OPENBLAS_NUM_THREADS=1 python -m scripts.inverse_head_study      # docs/results/inverse_head_study.{json,md}
    python -m scripts.inverse_head_study --smoke --out /tmp/ih       # tiny models, checks the script runs
"""

from __future__ import annotations

import scripts.single_thread_blas  # noqa: F401  (first: one BLAS thread, before numpy loads)

# isort: split
import argparse
import copy
import json
import platform
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from acrkn_mpc import PD, ComputedTorque, InverseFeedForward, make_reference, make_robot, run_closed_loop
from experiments.pipeline import collect_and_train, collection_name
from experiments.pretrained import spec_for
from learned_models.data import load_episodes, split_episodes
from learned_models.inverse_head import fit_inverse_head

ROOT = Path(__file__).resolve().parents[1]

SMOOTHING = (3, 5)


def models(robot: str, cache: Path, smoke: bool) -> tuple[dict, dict]:
    """The base model (before the inverse-head stage), the shipped-recipe model (after it) and the
    first collection's data file, from the pretrained-model cache (collected / trained if
    missing; ``smoke``: tiny ones)."""
    # the head stage on the forward stages it was chosen on: without a later aggregation round
    # (which would train the forward model on and refit the head again)
    spec = replace(spec_for(robot), aggregate=None)
    if spec.inverse_head is None:
        raise SystemExit(f"{robot}'s shipped spec has no inverse-head stage")
    if smoke:
        spec = spec.smoke()
    out = cache / robot
    final = collect_and_train(spec, out, progress=False)
    base = collect_and_train(replace(spec, inverse_head=None), out, progress=False)
    first = out / collection_name(robot, spec.data_seed, spec.episodes, spec.steps, spec.collect)
    return {"spec": spec, "base": base.model, "final": final.model, "first_data": first}, {
        "base": base.checkpoint.name,
        "final": final.checkpoint.name,
        "first_data": first.name,
    }


def refit(base, data_path: Path, fit) -> tuple:
    model = copy.deepcopy(base)
    split = split_episodes(load_episodes(data_path), seed=0)
    result = fit_inverse_head(model, split.train, split.val, fit)
    return model, {"val_loss": result.val_loss, "val_loss_before": result.val_loss_before, "seconds": result.seconds}


def runs(robot_name: str, make, seeds: list[int], steps: int | None) -> dict:
    """``make(robot)``'s closed loop on each reference: mean RMSE, per reference, command change."""
    robot = make_robot(robot_name)
    metrics = [
        run_closed_loop(robot, make(robot), make_reference(robot, n_waypoints=3, seed=s), seed=s, n_steps=steps).metrics
        for s in seeds
    ]
    return {
        "rmse": float(np.mean([m["rmse"] for m in metrics])),
        "rmse_per_reference": [m["rmse"] for m in metrics],
        "action_rate_rms": float(np.mean([m["action_rate_rms"] for m in metrics])),
        "finite": all(m["finite"] for m in metrics),
    }


def feedforward(model, window: int):
    """PD + ``model``'s inverse head, the belief on the reference, averaged over ``window`` steps."""
    return lambda robot: InverseFeedForward.for_robot(robot, model, belief="reference", smoothing_window=window)


def study(robot: str, args) -> dict:
    t0 = time.perf_counter()
    m, files = models(robot, args.cache, args.smoke)
    fit = replace(m["spec"].inverse_head.fit, seed=m["spec"].model_seed, progress=False)
    out = {"files": files, "fit": asdict(fit), "rows": {}, "fits": {}}
    seeds, steps = args.seeds, args.steps
    out["rows"]["pd"] = runs(robot, PD.for_robot, seeds, steps)
    out["rows"]["computed_torque"] = runs(robot, ComputedTorque.for_robot, seeds, steps)
    out["rows"]["joint"] = runs(robot, feedforward(m["base"], 1), seeds, steps)
    for name, imputation in (("refit_first_data", fit.imputation), ("refit_first_data_all_observed", 0.0)):
        model, info = refit(m["base"], m["first_data"], replace(fit, imputation=imputation))
        out["fits"][name] = info | {"imputation": imputation}
        out["rows"][name] = runs(robot, feedforward(model, 1), seeds, steps)
        print(f"{robot} {name}: {out['rows'][name]['rmse']:.4f} rad", flush=True)
    out["rows"]["refit_white"] = runs(robot, feedforward(m["final"], 1), seeds, steps)
    for w in SMOOTHING:
        out["rows"][f"refit_white_smooth{w}"] = runs(robot, feedforward(m["final"], w), seeds, steps)
    out["seconds"] = time.perf_counter() - t0
    print(f"{robot}: refit_white {out['rows']['refit_white']['rmse']:.4f} rad ({out['seconds']:.0f} s)", flush=True)
    return out


WORDS = {
    "pd": "PD",
    "computed_torque": "PD + rigid-body feed-forward",
    "joint": "inverse head of the joint training",
    "refit_first_data": "refitted on the first collection (band-limited noise)",
    "refit_first_data_all_observed": "the same, every observation in the beliefs",
    "refit_white": "refitted on white-noise data (shipped)",
}


def markdown(doc: dict) -> str:
    length = "" if doc["steps"] is None else f" (first {doc['steps']} steps)"
    lines = [
        "## The inverse head as a feed-forward term: which data to refit it on",
        "",
        f"PD + inverse head (belief filtered on the reference) on tuning references {doc['seeds']}"
        f"{length}: joint RMSE (rad), mean over the "
        "references (per reference in brackets), and the command change (RMS of the per-step change as a share "
        "of the half range). Every refit uses `learned_models.inverse_head.fit_inverse_head` with the shipped "
        "stage's settings and the same forward model (docs/notebook/2026-12-inverse-feedforward.md, "
        '"The inverse head refitted on white-noise data").',
        "",
    ]
    for robot, r in doc["robots"].items():
        lines += [f"### {robot}", "", "| head | RMSE | command change | head loss (val) |", "|---|---|---|---|"]
        for name, row in r["rows"].items():
            window = name.rsplit("smooth", 1)[-1]
            label = WORDS.get(name) or f"refitted on white-noise data, averaged over {window} steps"
            per = " / ".join(f"{v:.4f}" for v in row["rmse_per_reference"])
            loss = r["fits"].get(name, {}).get("val_loss")
            lines.append(
                f"| {label} | {row['rmse']:.4f} ({per}) | {row['action_rate_rms']:.3f} | "
                f"{'' if loss is None else f'{loss:.3f}'} |"
            )
        lines += ["", f"Models: {r['files']}; {r['seconds']:.0f} s.", ""]
    lines += [f"Machine: {doc['machine']}. Command: `{doc['command']}`", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", nargs="+", default=["pam", "panda"])
    p.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13])
    p.add_argument("--steps", type=int, default=None, help="control steps per reference (default: all)")
    p.add_argument("--cache", type=Path, default=ROOT / ".cache" / "pretrained")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "inverse_head_study")
    p.add_argument("--smoke", action="store_true", help="tiny models in --cache + _smoke (seconds)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    if args.smoke:
        args.cache = args.cache.parent / (args.cache.name + "_smoke")
    command = "python -m scripts.inverse_head_study " + " ".join(sys.argv[1:] if argv is None else argv)
    doc = {
        "seeds": args.seeds,
        "steps": args.steps,
        "robots": {robot: study(robot, args) for robot in args.robots},
        "machine": f"{platform.machine()}, torch {torch.__version__}, python {platform.python_version()}",
        "command": command.strip(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    args.out.with_suffix(".md").write_text(markdown(doc))
    print(f"wrote {args.out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
