"""``acrkn-mpc demo``: classical controllers against the ac-RKN MPC on one seeded Ruckig reference,
with the shipped pretrained model (no training). Writes a table, tracking.png and summary.json
(and mpc.gif when a GL backend exists) into --out."""

from __future__ import annotations

import argparse
from pathlib import Path

from acrkn_mpc.cli.common import ROBOTS, SOLVERS, nonnegative_int, positive_int, writable_folder

HELP = "closed-loop tracking demo on a shipped pretrained model"

# The short names of acrkn_mpc.demo.DEMO_CONTROLLERS + EXTRA_CONTROLLERS, one line each
# (tests/test_cli.py checks that the two agree). The parser must not import the demo itself.
CONTROLLERS = {
    "pd": "joint-space PD feedback alone (the robot's own gains)",
    "pd_rbd_ff": "PD + rigid-body feed-forward: inverse dynamics of the nominal model at the reference "
    "(computed torque)",
    "pd_acrkn_ff": "PD + ac-RKN inverse feed-forward: the learned inverse head predicts the command "
    "for the next reference sample",
    "mpc": "ac-RKN MPC: receding-horizon optimal control on the learned forward model (--solver, --horizon)",
    "mpc_ct_fallback": "the ac-RKN MPC under a supervisor that hands control to computed torque while "
    "the joint error is above 0.03 rad (back below 0.02 rad for 40 steps); not run by default",
}
DEFAULT_CONTROLLERS = ("pd", "pd_rbd_ff", "pd_acrkn_ff", "mpc")
DEFAULT_ROBOT = "panda"
DEFAULT_HORIZON = 15


def _epilog() -> str:
    import textwrap

    width = max(map(len, CONTROLLERS))
    lines = [
        textwrap.fill(text, 96, initial_indent=f"  {name:<{width}}  ", subsequent_indent=" " * (width + 4))
        for name, text in CONTROLLERS.items()
    ]
    return "controllers (--controllers NAME ...):\n" + "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of ``acrkn-mpc demo``."""
    p.epilog = _epilog()
    p.add_argument("--robot", default=DEFAULT_ROBOT, choices=ROBOTS, help="simulated robot")
    p.add_argument(
        "--controllers",
        nargs="+",
        default=list(DEFAULT_CONTROLLERS),
        choices=tuple(CONTROLLERS),
        metavar="NAME",
        help="controllers to compare, in table order (names below)",
    )
    p.add_argument("--seed", type=nonnegative_int, default=1, help="seed of the Ruckig reference (and of the reset)")
    p.add_argument("--waypoints", type=positive_int, default=3, help="waypoints of the reference")
    p.add_argument(
        "--horizon",
        type=positive_int,
        default=None,
        help=f"MPC horizon in control steps (default: {DEFAULT_HORIZON} on every robot)",
    )
    p.add_argument("--solver", default="ilqr", choices=SOLVERS, help="MPC solver: box-DDP iLQR or RTI on OSQP")
    p.add_argument(
        "--model", type=Path, default=None, help="a checkpoint instead of the shipped model (default: shipped model)"
    )
    p.add_argument("--out", type=writable_folder, default="runs/demo", help="output folder (plot, summary, video)")
    p.add_argument("--no-video", action="store_true", help="skip the GIF even when a GL backend exists")
    p.add_argument(
        "--steps",
        type=positive_int,
        default=None,
        help="stop after this many control steps (default: the whole reference)",
    )


def run(args: argparse.Namespace) -> int:
    """Run the demo and print its table."""
    import torch

    from acrkn_mpc.demo import DemoConfig, format_table, run_demo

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
