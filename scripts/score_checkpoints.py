"""k-step RMSE of several checkpoints on the same test splits (one data set's, and the joined split
of several), so that models trained on different data are compared on the same windows.

    python -m scripts.score_checkpoints --data .cache/stabilise/panda/*.npz \
        --checkpoints learned_models/pretrained/panda_acrkn.pt /tmp/stable/panda_acrkn.pt

The first ``--data`` file is the "first data" (its own test split is scored alone); the joined
split splits every file by episode (seed 0) and joins the test parts, as the training stages do.
Prints one markdown table (k-step RMSE over all observation entries).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from experiments.pipeline import joined_split
from learned_models.base import SequenceModel
from learned_models.data import load_episodes, make_windows, split_episodes
from learned_models.evaluate import k_step_rmse


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, nargs="+", required=True, help="episode files; the first is the first data")
    p.add_argument("--checkpoints", type=Path, nargs="+", required=True)
    p.add_argument("--ks", type=int, nargs="+", default=[1, 10, 15, 50])
    p.add_argument("--window", type=int, default=60)
    p.add_argument("--stride", type=int, default=30)
    args = p.parse_args(argv)
    if max(args.ks) + 5 >= args.window:
        p.error(f"--ks up to {max(args.ks)} need --window > {max(args.ks) + 5}")
    torch.set_num_threads(1)
    sets = [load_episodes(f) for f in args.data]
    splits = {
        f"test split of {args.data[0].name}": split_episodes(sets[0], seed=0).test,
        f"joined test split of the {len(sets)} files": joined_split(sets).test,
    }
    lines = ["| checkpoint | test split | " + " | ".join(f"k={k}" for k in args.ks) + " |"]
    lines.append("|---|---|" + "---|" * len(args.ks))
    for path in args.checkpoints:
        model = SequenceModel.load(path)
        for name, test in splits.items():
            rmse = k_step_rmse(model, *make_windows(test, args.window, args.stride), ks=args.ks).rmse
            lines.append(f"| `{path}` | {name} | " + " | ".join(f"{rmse[k]:.3g}" for k in args.ks) + " |")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
