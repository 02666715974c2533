"""Calibrate each shipped ac-RKN's model-consistency threshold and write it into its settings file.

    python -m scripts.calibrate_monitor --robots panda pam hydraulic

The threshold (``"monitor": {"nis_threshold": ...}`` of ``<robot>_acrkn.settings.json``, read by
``MPC(model)``) is 1.5 x the 99.9th percentile of the smoothed normalised innovation statistic on
the test split of the model's first data set (:func:`acrkn_mpc.monitor.calibrate_nis_threshold`):
the recipe's own collection (``experiments.pretrained.PRETRAINED_SPECS``), collected into
``--cache`` unless it is there, split by episode as the card's test split (seed 0). The other
entries of the settings file are kept; run ``python -m scripts.make_pretrained --settings-only``
afterwards to bring the cards up to date.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from acrkn_mpc.monitor import calibrate_nis_threshold
from experiments.pipeline import collection_name
from experiments.pretrained import PRETRAINED_SPECS
from learned_models.data import load_episodes, split_episodes
from learned_models.pretrained import load_pretrained, read_settings, settings_path
from sim.collect import CollectConfig, collect_episodes

ROOT = Path(__file__).resolve().parents[1]


def calibrate(robot: str, cache: Path, quantile: float, factor: float) -> dict:
    """The robot's monitor entry (threshold and what it was computed from)."""
    spec = PRETRAINED_SPECS[robot]
    folder = cache / robot
    folder.mkdir(parents=True, exist_ok=True)
    data = folder / collection_name(spec.robot, spec.data_seed, spec.episodes, spec.steps, spec.collect)
    if not data.is_file():  # (the recipe's own first collection, as the pipeline makes it)
        collect_episodes(
            spec.robot,
            spec.episodes,
            spec.steps,
            spec.data_seed,
            data,
            progress=True,
            config=spec.collect or CollectConfig(),
        )
    test = split_episodes(load_episodes(data), seed=0).test
    cal = calibrate_nis_threshold(load_pretrained(robot), test, quantile=quantile, factor=factor)
    return {
        "nis_threshold": round(cal["nis_threshold"], 4),
        "calibration": f"{factor:g} x the {quantile:g} quantile ({cal['nis_quantile']:.4f}) of the smoothed NIS "
        f"on the test split of {data.name} ({cal['steps']} steps; median {cal['nis_median']:.4f})",
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", nargs="+", default=list(PRETRAINED_SPECS), choices=list(PRETRAINED_SPECS))
    p.add_argument("--quantile", type=float, default=0.999)
    p.add_argument("--factor", type=float, default=1.5)
    p.add_argument("--cache", type=Path, default=ROOT / ".cache" / "pretrained")
    p.add_argument("--dry-run", action="store_true", help="print the entries, write nothing")
    args = p.parse_args(argv)
    if not 0 < args.quantile < 1 or args.factor < 1:
        p.error("--quantile must be in (0, 1) and --factor >= 1")
    for robot in args.robots:
        entry = calibrate(robot, args.cache, args.quantile, args.factor)
        print(f"{robot}: {json.dumps(entry)}", flush=True)
        if not args.dry_run:
            path = settings_path(robot, "acrkn")
            settings = read_settings(path)
            settings["monitor"] = entry
            path.write_text(json.dumps(settings, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
