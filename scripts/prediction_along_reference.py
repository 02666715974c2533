"""Where along a task the shipped model predicts poorly (diagnosis script, not a test): the model's
k-step open-loop prediction error along computed torque's closed-loop run of each reference.

Windows of ``context`` filtered steps followed by ``k`` predicted ones start every ``stride``
steps; the error of a window is the largest joint position (and velocity) error at its k-th
predicted step. Per reference: the median and 95th percentile over the windows, the windows with
the largest velocity error, and, for segments given with ``--segments``, their median error and
where it lies in the reference's distribution (the mean share of the reference's windows below
the segment's windows). This is the measurement behind docs/notebook/2026-12-command-chatter.md:

    python -m scripts.prediction_along_reference --robot panda --seeds 1 5 13 \\
        --segments 1:680-800 5:1580-1640 13:1540-1640
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from acrkn_mpc import ComputedTorque, load_pretrained, make_reference, make_robot, run_closed_loop
from learned_models.pretrained import load_model


def window_errors(model, obs: np.ndarray, act: np.ndarray, n_joints: int, context: int, k: int, stride: int):
    """``(end_steps, position_error, velocity_error)`` of the windows along one run: ``obs (K+1,
    d_o)`` (row t before ``act[t]``), ``act (K, d_a)``; positions are the first ``n_joints``
    observation entries, velocities the next ``n_joints``."""
    n = context + k
    starts = np.arange(0, len(act) - n + 1, stride)
    if starts.size == 0:
        raise SystemExit(f"the run has {len(act)} steps, fewer than context + k = {n}")
    dtype = next(model.parameters()).dtype
    o = torch.as_tensor(np.stack([obs[s : s + n] for s in starts]), dtype=dtype)
    a = torch.as_tensor(np.stack([act[s : s + n] for s in starts]), dtype=dtype)
    valid = (torch.arange(n) < context).expand(len(starts), n)
    model.eval()
    with torch.no_grad():
        pred = model(o, a, valid).pred_obs.double().numpy()  # pred[:, t] predicts o[:, t + 1]
    err = np.abs(pred[:, n - 2] - o[:, n - 1].double().numpy())
    pos, vel = err[:, :n_joints].max(1), err[:, n_joints : 2 * n_joints].max(1)
    return starts + n - 1, pos, vel


def parse_segments(items: list[str]) -> dict[int, list[tuple[int, int]]]:
    """``["1:680-800", "5:1580-1640"]`` -> ``{1: [(680, 800)], 5: [(1580, 1640)]}``."""
    out: dict[int, list[tuple[int, int]]] = {}
    for item in items:
        try:
            seed, span = item.split(":")
            lo, hi = (int(v) for v in span.split("-"))
        except ValueError:
            raise SystemExit(f"--segments expects SEED:FIRST-LAST, got {item!r}") from None
        if hi <= lo:
            raise SystemExit(f"--segments: {item!r} is empty")
        out.setdefault(int(seed), []).append((lo, hi))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="panda")
    p.add_argument("--model", type=Path, default=None, help="a checkpoint (default: the shipped ac-RKN)")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5], help="reference seeds")
    p.add_argument("--k", type=int, default=15, help="predicted steps (default 15, the demo's horizon)")
    p.add_argument("--context", type=int, default=40, help="filtered steps before the prediction")
    p.add_argument("--stride", type=int, default=5, help="steps between window starts")
    p.add_argument("--steps", type=int, default=None, help="control steps per reference (default: all)")
    p.add_argument("--segments", nargs="*", default=[], help="SEED:FIRST-LAST control-step segments to rate")
    p.add_argument("--worst", type=int, default=3, help="windows with the largest velocity error to list")
    args = p.parse_args(argv)
    if min(args.k, args.context, args.stride) < 1:
        raise SystemExit("--k, --context and --stride must be >= 1")
    segments = parse_segments(args.segments)
    torch.set_num_threads(1)
    robot = make_robot(args.robot)
    model = load_model(args.model) if args.model else load_pretrained(args.robot)
    nj = robot.n_joints
    print(f"{args.robot}: {args.k}-step prediction after {args.context} filtered steps, along computed torque's runs")
    for seed in args.seeds:
        ref = make_reference(robot, n_waypoints=3, seed=seed)
        run = run_closed_loop(robot, ComputedTorque.for_robot(robot), ref, seed=seed, n_steps=args.steps)
        ends, pos, vel = window_errors(model, run.obs[:-1], run.actions, nj, args.context, args.k, args.stride)
        print(
            f"reference {seed}: position error median {np.median(pos):.4f} rad, p95 {np.percentile(pos, 95):.4f}; "
            f"velocity error median {np.median(vel):.3f} rad/s, p95 {np.percentile(vel, 95):.3f}"
        )
        for lo, hi in segments.get(seed, []):
            inside = (ends >= lo) & (ends < hi)
            if not inside.any():
                print(f"  segment {lo}-{hi}: no window ends there")
                continue
            share = float((pos[inside][:, None] > pos[None, :]).mean())
            print(
                f"  segment {lo}-{hi}: position error median {np.median(pos[inside]):.4f} rad "
                f"(share of the reference's windows below it {share:.2f}), velocity {np.median(vel[inside]):.3f}"
            )
        for i in np.argsort(vel)[::-1][: args.worst]:
            step = int(ends[i])
            q, qd = run.obs[step, :nj], run.obs[step, nj : 2 * nj]
            print(
                f"  worst: step {step}, velocity error {vel[i]:.3f}, position error {pos[i]:.4f}, "
                f"q {np.round(q, 2).tolist()}, |qd| max {np.abs(qd).max():.2f}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
