"""``acrkn-mpc collect``: collect episodes from a simulated robot into one episode file (PD on
seeded references with command noise, or a trained model's MPC in the loop with --mpc-model)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from acrkn_mpc.cli.common import (
    ROBOTS,
    UsageError,
    nonnegative_float,
    nonnegative_int,
    positive_float,
    positive_fraction,
    positive_int,
    share,
    writable_output,
)

HELP = "collect episodes from a simulated robot"
# Defaults of sim.collect.CollectConfig (PD) and acrkn_mpc.mpc_collect.MPCCollectConfig
# (--mpc-model); an unset flag keeps them. tests/test_cli.py checks that these agree.
PD_EXCITATION = {"noise_frac": 0.05, "noise_cutoff_hz": 3.0, "open_loop_share": 0.2, "speed": (0.2, 0.5)}
MPC_EXCITATION = {"noise_frac": 0.05, "noise_cutoff_hz": 10.0, "speed": (0.2, 0.45), "references": 16, "steps": 1600}


def _show(value: object) -> str:
    return " ".join(map(str, value)) if isinstance(value, tuple) else str(value)


def _default(field: str) -> str:
    """``(default: PD's; with --mpc-model MPC's)`` for an excitation flag."""
    text = f"(default: {_show(PD_EXCITATION[field])}"
    if field in MPC_EXCITATION:
        text += f"; with --mpc-model {_show(MPC_EXCITATION[field])}"
    return text + ")"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``acrkn-mpc collect``."""
    parser.add_argument("--robot", default="panda", choices=ROBOTS, help="simulated robot")
    parser.add_argument("--episodes", type=positive_int, default=10, help="number of episodes")
    parser.add_argument("--steps", type=positive_int, default=1000, help="control steps per episode")
    parser.add_argument("--seed", type=nonnegative_int, default=0, help="master seed")
    parser.add_argument("--out", type=writable_output, default="data", help="output directory (or a .npz file)")
    parser.add_argument("--workers", type=positive_int, default=1, help="parallel processes")
    parser.add_argument(
        "--override",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="physical override, e.g. payload_kg=1.0 (repeatable)",
    )
    # excitation (sim.collect.CollectConfig); unset flags keep its defaults
    parser.add_argument(
        "--noise-frac",
        type=nonnegative_float,
        help=f"command noise std, share of the half action range, >= 0 {_default('noise_frac')}",
    )
    parser.add_argument(
        "--noise-cutoff-hz",
        type=positive_float,
        help=f"low-pass cutoff of the command noise (Hz), > 0 {_default('noise_cutoff_hz')}",
    )
    parser.add_argument(
        "--open-loop-share",
        type=share,
        help=f"share of open-loop segments in [0, 1], PD only {_default('open_loop_share')}",
    )
    parser.add_argument(
        "--speed",
        type=positive_fraction,
        nargs=2,
        metavar=("LO", "HI"),
        help=f"reference speed range, shares of the limits in (0, 1], LO <= HI {_default('speed')}",
    )
    parser.add_argument(
        "--start",
        choices=("home", "random"),
        help="episode start: near home or a uniform pose inside the joint limits (default: home)",
    )
    # data aggregation: a trained model's own MPC in the loop
    parser.add_argument(
        "--mpc-model", help="collect with this checkpoint's MPC in the loop instead of PD (default: PD)"
    )
    parser.add_argument(
        "--references",
        type=positive_int,
        help=f"with --mpc-model: number of seeded references (default: {MPC_EXCITATION['references']})",
    )
    parser.add_argument(
        "--run-steps",
        type=positive_int,
        help=f"with --mpc-model: control steps per reference (default: {MPC_EXCITATION['steps']})",
    )
    parser.add_argument(
        "--mpc",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="with --mpc-model: an MPCConfig field, repeatable (default: the model's tuned settings)",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def _overrides(items: list[str], flag: str = "--override") -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise UsageError(f"{flag} expects KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:  # a word: make_robot says whether the field takes one
            out[key] = value
    return out


def _run_mpc(args: argparse.Namespace, excitation: dict) -> int:
    from pathlib import Path

    from acrkn_mpc.mpc_collect import MPCCollectConfig, collect_mpc_episodes, mpc_collection_name
    from learned_models.pretrained import load_model

    if args.override or args.open_loop_share is not None:
        raise UsageError("--mpc-model collects on the nominal robot in closed loop: no --override, --open-loop-share")
    excitation.pop("open_loop_share", None)
    sizes = {k: v for k, v in (("references", args.references), ("steps", args.run_steps)) if v is not None}
    config = MPCCollectConfig(**excitation, **sizes, mpc=_overrides(args.mpc, "--mpc"))
    out = Path(args.out)
    if out.suffix != ".npz":
        kind = load_model(args.mpc_model).metadata.get("model_name", "model")
        out = out / mpc_collection_name(args.robot, kind, args.seed, args.steps, config)
    out.parent.mkdir(parents=True, exist_ok=True)
    progress = not args.no_progress
    print(collect_mpc_episodes(args.mpc_model, args.robot, args.seed, args.steps, out, config, args.workers, progress))
    return 0


def run(args: argparse.Namespace) -> int:
    """Collect and print the written path (the flags' combinations checked first: a
    :class:`~acrkn_mpc.cli.common.UsageError` before any episode runs)."""
    from sim import collect_episodes
    from sim.collect import CollectConfig

    if args.speed is not None and args.speed[0] > args.speed[1]:
        raise UsageError(f"--speed LO HI needs LO <= HI, got {args.speed[0]:g} {args.speed[1]:g}")
    excitation: dict[str, Any] = {
        k: v
        for k, v in (
            ("noise_frac", args.noise_frac),
            ("noise_cutoff_hz", args.noise_cutoff_hz),
            ("open_loop_share", args.open_loop_share),
            ("speed", None if args.speed is None else tuple(args.speed)),
        )
        if v is not None
    }
    if args.mpc_model:
        if args.start is not None:
            raise UsageError("--start is for PD collections; --mpc-model runs start at home")
        return _run_mpc(args, excitation)
    if args.references is not None or args.run_steps is not None or args.mpc:
        raise UsageError("--references, --run-steps and --mpc need --mpc-model")
    path = collect_episodes(
        args.robot,
        args.episodes,
        args.steps,
        args.seed,
        args.out,
        overrides=_overrides(args.override),
        workers=args.workers,
        progress=not args.no_progress,
        config=CollectConfig(**excitation, **({} if args.start is None else {"start": args.start})),
    )
    print(path)
    return 0
