"""Rebuild the shipped pretrained models from nothing: collect data on each simulated robot,
train the ac-RKN (forward + inverse) and the FFNN baseline, score them on fresh episodes, and
write ``learned_models/pretrained/<robot>_<kind>.{pt,json,md}`` (and, beside them, the tuned runtime
settings ``<robot>_<kind>.settings.json``, which a rebuild keeps: they are data, edited by hand).

    python -m scripts.make_pretrained                      # all robots (about 70 min on 2 cores)
    python -m scripts.make_pretrained --robots hydraulic   # one robot
    python -m scripts.make_pretrained --smoke --out /tmp/p # tiny models, checks the pipeline only
    python -m scripts.make_pretrained --settings-only      # cards updated from the settings files

Data and checkpoints are cached in --cache (delete a file there to redo that step).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

import experiments.pretrained as pretrained
from learned_models.pretrained import PRETRAINED_DIR

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--robots", nargs="+", default=list(pretrained.PRETRAINED_SPECS), choices=list(pretrained.PRETRAINED_SPECS)
    )
    p.add_argument("--kinds", nargs="+", default=list(pretrained.KINDS), choices=pretrained.KINDS)
    p.add_argument("--cache", type=Path, default=ROOT / ".cache" / "pretrained")
    p.add_argument("--out", type=Path, default=PRETRAINED_DIR)
    p.add_argument("--smoke", action="store_true", help="tiny data and models (seconds), for the tests")
    p.add_argument(
        "--settings-only",
        action="store_true",
        help="only bring the cards up to date with the settings files (<robot>_<kind>.settings.json)",
    )
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    if args.settings_only:
        for robot in args.robots:
            for kind in args.kinds:
                card = pretrained.update_carried_settings(robot, kind, args.out)
                print(f"{robot} {kind}: settings: mpc {card['mpc']}, feedforward {card['feedforward']}")
        return 0
    if args.smoke:
        smoke = {r: s.smoke() for r, s in pretrained.PRETRAINED_SPECS.items()}
        pretrained.PRETRAINED_SPECS.update(smoke)
        pretrained.FRESH_EPISODES = 2
        args.cache = args.cache.parent / (args.cache.name + "_smoke")
    t_all = time.perf_counter()
    for robot in args.robots:
        for kind in args.kinds:
            t0 = time.perf_counter()
            print(f"{robot} {kind}: collect, train, score ...", flush=True)
            card = pretrained.build_pretrained(robot, kind, args.cache, args.out, progress=not args.smoke)
            fresh = ", ".join(f"k={k} {v:.4f}" for k, v in card["fresh"]["rmse"].items())
            print(
                f"{robot} {kind}: wrote {args.out / card['file']} ({card['size_bytes'] / 1e3:.0f} kB); "
                f"fresh RMSE {fresh}; {time.perf_counter() - t0:.0f} s",
                flush=True,
            )
    print(f"all done in {(time.perf_counter() - t_all) / 60:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
