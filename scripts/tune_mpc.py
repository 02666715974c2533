"""MPC settings on tuning references (not the tables' 1-5): joint RMSE of MPC variants, with PD
and computed torque for scale. This is how the shipped models' MPC settings were chosen
(the ``"mpc"`` entry of ``learned_models/pretrained/<robot>_<kind>.settings.json``; numbers in
docs/notebook/2026-12-panda-model.md).

Each ``--set`` is one variant, ``field=value,field=value`` of ``acrkn_mpc.mpc.MPCConfig`` on
top of the settings the model loads with (``-`` alone: those settings unchanged):

    python -m scripts.tune_mpc --robot panda --set - --set rate_weight=10 --feedforward
    python -m scripts.tune_mpc --robot panda --model other.pt \
        --set position_weight=2e5,terminal_factor=1,rate_weight=100   # the shipped panda settings
"""

from __future__ import annotations

import argparse
import json
import re
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from acrkn_mpc import (
    MPC,
    PD,
    ComputedTorque,
    InverseFeedForward,
    make_reference,
    make_robot,
    run_closed_loop,
)
from acrkn_mpc.mpc import model_mpc_config
from learned_models.pretrained import load_model, load_pretrained
from sim.metrics import LOST_ABOVE

ROOT = Path(__file__).resolve().parents[1]


def parse_setting(text: str) -> dict:
    """``"rate_weight=100,solver=qp"`` -> ``{"rate_weight": 100.0, "solver": "qp"}`` (``-``: {});
    a value may be a JSON list (``rate_limit=[0.05,0.4]``): items split at commas before a name."""
    if text.strip() == "-":
        return {}
    out = {}
    for item in re.split(r",(?=\s*[A-Za-z_]\w*\s*=)", text):
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--set expects field=value[,field=value], got {item!r}")
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value.strip()
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="panda")
    p.add_argument("--model", type=Path, default=None, help="a checkpoint (default: the shipped ac-RKN)")
    p.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13], help="tuning reference seeds")
    p.add_argument("--steps", type=int, default=None, help="control steps per reference (default: all)")
    p.add_argument("--horizon", type=int, default=None, help="default: the demo's, acrkn_mpc.demo.DEFAULT_HORIZON")
    p.add_argument("--solver", default="qp", choices=("ilqr", "qp"))
    p.add_argument("--set", dest="settings", action="append", default=None, help="one MPC variant (repeatable)")
    p.add_argument("--feedforward", action="store_true", help="also PD + the model's inverse head")
    p.add_argument(
        "--fail-above",
        type=float,
        default=LOST_ABOVE,
        help=f"list the references whose max joint error exceeds this (rad; default {LOST_ABOVE:g}, sim.metrics)",
    )
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    from acrkn_mpc.demo import DEFAULT_HORIZON

    robot = make_robot(args.robot)
    model = load_model(args.model) if args.model else load_pretrained(args.robot)
    horizon = args.horizon or DEFAULT_HORIZON[args.robot]
    refs = [make_reference(robot, n_waypoints=3, seed=s) for s in args.seeds]
    variants = {"PD": lambda: PD.for_robot(robot), "computed torque": lambda: ComputedTorque.for_robot(robot)}
    if args.feedforward:
        variants["PD + inverse head"] = lambda: InverseFeedForward.for_robot(robot, model)
    for text in args.settings or ["-"]:
        fields = {"horizon": horizon, "solver": args.solver, **parse_setting(text)}
        config = replace(model_mpc_config(model), **fields)
        variants[f"MPC {text}"] = lambda c=config: MPC(model, config=c)
    print(f"{args.robot}, references {args.seeds}, {args.steps or 'all'} steps, horizon {horizon}, {args.solver}")
    for name, make in variants.items():
        t0 = time.perf_counter()
        metrics = [
            run_closed_loop(robot, make(), ref, seed=s, n_steps=args.steps, record_states=False).metrics
            for s, ref in zip(args.seeds, refs, strict=True)
        ]
        rmse = [m["rmse"] for m in metrics]
        per = " / ".join(f"{r:.4f}" for r in rmse)
        rate = np.mean([m["action_rate_rms"] for m in metrics])  # command chatter, share of the half range
        largest = max(m["action_rate_max"] for m in metrics)  # the largest single change, any reference
        worst = max(m["max_error"] for m in metrics)
        lost = [s for s, m in zip(args.seeds, metrics, strict=True) if m["max_error"] > args.fail_above]
        # steps beyond the robot's actuator rate limit (sim.metrics), summed over the references
        over = sum(m.get("rate_violations", 0) for m in metrics)
        print(
            f"  {name:32s} mean {np.mean(rmse):.4f} rad ({per}), median {np.median(rmse):.4f}, command change rms "
            f"{rate:.4f} (largest {largest:.2f}, {over} steps over the rate limit), max error {worst:.4f} rad, "
            f"above {args.fail_above:g} on {len(lost)} of {len(metrics)} {lost}, {time.perf_counter() - t0:.0f} s",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
