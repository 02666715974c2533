"""Benchmark: ac-RKN training throughput against torch.nn.LSTM (same state size, batch 256,
length 150, forward + backward), lod 15, 30, 60. Writes docs/results/train_throughput.{json,md}.

    python -m scripts.bench_train_throughput [--threads 2] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

import torch

from learned_models.benchmark import training_throughput

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--length", type=int, default=150)
    p.add_argument("--lods", type=int, nargs="+", default=[15, 30, 60])
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "results")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    load_start = os.getloadavg()[0]
    rows = training_throughput(tuple(args.lods), args.batch, args.length, repeats=args.repeats)
    machine = (
        f"{platform.machine()} {torch.get_num_threads()} torch threads of {os.cpu_count()} cores, "
        f"torch {torch.__version__}, python {platform.python_version()}, "
        f"1-minute load average {load_start:.1f} at the start, {os.getloadavg()[0]:.1f} at the end"
    )
    for r in rows:
        print(
            f"lod {r['lod']:3d}: ac-RKN {r['acrkn_steps_per_s']:9.0f} steps/s, LSTM {r['lstm_steps_per_s']:9.0f} "
            f"steps/s, ratio {r['ratio']:.2f}"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    command = "python -m scripts.bench_train_throughput " + " ".join(sys.argv[1:] if argv is None else argv)
    (args.out / "train_throughput.json").write_text(
        json.dumps(
            {"rows": rows, "machine": machine, "batch": args.batch, "length": args.length, "command": command}, indent=1
        )
    )
    lines = [
        "## Training throughput: ac-RKN against torch.nn.LSTM",
        "",
        f"Forward + backward of the training loss, batch {args.batch}, length {args.length}, 75 % of the "
        "observations missing; LSTM = the project's LSTM baseline (`torch.nn.LSTM`, hidden size 2 lod = the "
        f"ac-RKN's state size, same encoder/decoder). Median of {args.repeats} passes. Machine: {machine}.",
        "",
        "| lod | ac-RKN steps/s | LSTM steps/s | ac-RKN / LSTM | ac-RKN time per step vs lod 15 |",
        "|---|---|---|---|---|",
    ]
    base = rows[0]["acrkn_steps_per_s"]
    lines += [
        f"| {r['lod']} | {r['acrkn_steps_per_s']:.0f} | {r['lstm_steps_per_s']:.0f} | {r['ratio']:.2f} | "
        f"{base / r['acrkn_steps_per_s']:.2f}x |"
        for r in rows
    ]
    lines += ["", f"Command: `{command}`", ""]
    (args.out / "train_throughput.md").write_text("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
