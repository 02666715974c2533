"""``acrkn-mpc demo``: PD, PD + rigid-body feed-forward, PD + ac-RKN inverse feed-forward and the
ac-RKN MPC on one seeded Ruckig reference, with the shipped pretrained model (no training)."""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from acrkn_mpc.cli import positive_int
from acrkn_mpc.demo import DEFAULT_HORIZON, DEMO_CONTROLLERS, EXTRA_CONTROLLERS, DemoConfig, format_table, run_demo


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default=DemoConfig.robot, choices=sorted(DEFAULT_HORIZON), help="simulated robot")
    p.add_argument(
        "--controllers",
        nargs="+",
        default=list(DEMO_CONTROLLERS),
        choices=DEMO_CONTROLLERS + EXTRA_CONTROLLERS,
        help="mpc_ct_fallback (not run by default): the MPC with computed torque as a fallback (a Supervisor)",
    )
    p.add_argument("--seed", type=int, default=1, help="seed of the Ruckig reference (and of the reset)")
    p.add_argument("--waypoints", type=positive_int, default=3, help="waypoints of the reference")
    p.add_argument(
        "--horizon",
        type=positive_int,
        default=None,
        help="MPC horizon in control steps (default: 15, acrkn_mpc.demo.DEFAULT_HORIZON)",
    )
    p.add_argument("--solver", default="ilqr", choices=("ilqr", "qp"))
    p.add_argument("--model", type=Path, default=None, help="a checkpoint to use instead of the shipped model")
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder (plot, summary, video)")
    p.add_argument("--no-video", action="store_true", help="skip the GIF even when a GL backend exists")
    p.add_argument("--steps", type=positive_int, default=None, help="stop after this many control steps")


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(1)
    config = DemoConfig(
        robot=args.robot,
        controllers=tuple(args.controllers),
        seed=args.seed,
        waypoints=args.waypoints,
        horizon=args.horizon,
        solver=args.solver,
        out=args.out,
        video=not args.no_video,
        model=args.model,
        n_steps=args.steps,
    )
    summary = run_demo(config)
    print()
    print(format_table(summary))
    print()
    print(f"wrote {summary['plot']} and {Path(summary['plot']).with_name('summary.json')}")
    if summary["video"]:
        print(f"wrote {summary['video']}")
    elif args.no_video:
        print("no video (--no-video)")
    elif "mpc" not in args.controllers:
        print("no video (the GIF shows the mpc run, which --controllers left out)")
    else:
        print("no video (no GL backend; try MUJOCO_GL=egl)")
    return 0
