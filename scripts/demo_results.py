"""The demo's table as a results fragment (the README's demo table): docs/results/demo.{md,json}.

Runs ``acrkn-mpc demo``'s default comparison (``acrkn_mpc.demo.run_demo(DemoConfig())``: the
Panda, reference seed 1, the shipped model) without video and writes its rows. Tracking figures
are deterministic on a given CPU; the solve times are this machine's.

    python -m scripts.demo_results
"""

from __future__ import annotations

import scripts.single_thread_blas  # noqa: F401  (first, as acrkn-mpc demo: one BLAS thread before numpy loads)

# isort: split
import argparse
import json
import os
import platform
import tempfile
from pathlib import Path

import numpy as np
import torch

from acrkn_mpc.demo import DemoConfig, format_table, run_demo
from scripts.machine_info import cpu_text

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default=DemoConfig.robot, help="robot (default: %(default)s)")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "demo", help="path without suffix")
    p.add_argument("--steps", type=int, default=None, help="stop after N control steps (tests; default: all)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)  # (as acrkn-mpc demo does: the figures are the command's)
    with tempfile.TemporaryDirectory() as tmp:
        config = DemoConfig(robot=args.robot, out=Path(tmp), video=False, n_steps=args.steps)
        summary = run_demo(config)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    machine = (
        f"{platform.machine()} ({cpu_text()}), {os.cpu_count()} CPU cores, load avg {load:.1f}; "
        f"torch {torch.__version__}, numpy {np.__version__}, Python {platform.python_version()}"
    )
    command = "python -m scripts.demo_results" + ("" if args.robot == DemoConfig.robot else f" --robot {args.robot}")
    command += "" if args.steps is None else f" --steps {args.steps}"
    doc = {"command": command, "machine": machine, **summary}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(doc, indent=1, default=str))
    md = [
        "## The demo (`acrkn-mpc demo`)",
        "",
        f"{summary['robot']}, Ruckig reference seed {summary['seed']}, {summary['steps']} control steps of "
        f"{summary['dt'] * 1e3:.0f} ms, MPC horizon {summary['horizon']} ({summary['solver']}). Solve times and "
        "missed periods (steps whose solve took longer than the control period) are this machine's.",
        "",
        format_table(summary),
        "",
        f"Machine: {machine}. Command: `{command}`",
    ]
    args.out.with_suffix(".md").write_text("\n".join(md) + "\n")
    print(f"wrote {args.out}.{{json,md}}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
