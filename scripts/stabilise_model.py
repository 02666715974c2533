"""Bound a shipped ac-RKN's transition and retrain it over open-loop rollouts (issue 29's stage).

    python -m scripts.stabilise_model --robot panda --out /tmp/stable

Data and checkpoints are cached in --cache (delete a file there to redo that step); the result
is ``<out>/<robot>_acrkn.pt`` with the shipped settings file copied beside it, so that
``learned_models.pretrained.load_model`` and ``scripts.tracking --model`` take it as it is.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import torch

from acrkn_mpc.mpc_collect import MPCCollectConfig
from experiments.pretrained import PRETRAINED_SPECS
from experiments.stabilise import StabiliseStage, stabilise
from learned_models.pretrained import pretrained_path, settings_path
from learned_models.train import TrainConfig
from sim.collect import CollectConfig

ROOT = Path(__file__).resolve().parents[1]


def default_stage(
    robot: str,
    epochs: int,
    horizon: int,
    norm_bound: float | None = 1.0,
    mpc_seed: int = 71,
    earlier: tuple[str, ...] = (),
    rollout_steps: int | None = None,
    references: int = 16,
    max_obs_z: float | None = None,
) -> StabiliseStage:
    """PD tracking of references from random starts (the recipe's seed-41 excitation, with the
    default 20 % of open-loop segments) and the base model's own MPC on ``references`` references
    (the states its planner visits, its losses included), plus the data files of earlier rounds.
    ``rollout_steps``: the rollout loss's length (default ``horizon``; 0 = the plain loss, a data
    aggregation round)."""
    spec = PRETRAINED_SPECS[robot]
    mpc = dict((spec.aggregate.collections[-1][1].mpc if spec.aggregate else {}) or {})
    mpc["horizon"] = horizon
    collections = (
        (41, CollectConfig(speed=(0.15, 0.45), noise_frac=0.15, noise_cutoff_hz=10.0, start="random")),
        (mpc_seed, MPCCollectConfig(references=references, steps=1600, mpc=mpc)),
    )
    train = TrainConfig(
        epochs=epochs,
        batch_size=32,
        lr=1e-3,
        patience=epochs,
        max_minutes=60,
        rollout_steps=horizon if rollout_steps is None else rollout_steps,
        rollout_weight=1.0,
    )
    return StabiliseStage(collections, train, norm_bound=norm_bound, earlier_data=earlier, max_obs_z=max_obs_z)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="panda", choices=list(PRETRAINED_SPECS))
    p.add_argument("--epochs", type=int, default=20, help="training epochs of the stage (default 20)")
    p.add_argument("--horizon", type=int, default=15, help="rollout length of the loss = planning horizon (15)")
    p.add_argument("--norm-bound", type=float, default=1.0, help="bound on ||A(z)||_2 (default 1.0)")
    p.add_argument("--no-bound", action="store_true", help="leave the transition unbounded (the rollout loss alone)")
    p.add_argument("--base", type=Path, default=None, help="checkpoint to start from (default: the shipped one)")
    p.add_argument("--mpc-seed", type=int, default=71, help="seed of the base's MPC collection (default 71)")
    p.add_argument(
        "--rollout-steps", type=int, default=None, help="rollout loss length (default: --horizon; 0 = the plain loss)"
    )
    p.add_argument("--references", type=int, default=16, help="references of the base's MPC collection (16)")
    p.add_argument(
        "--max-obs-z", type=float, default=None, help="drop added episodes beyond this many normaliser stds (keep all)"
    )
    p.add_argument("--earlier-data", nargs="*", default=[], help="data files of earlier rounds in the cache folder")
    p.add_argument("--cache", type=Path, default=ROOT / ".cache" / "stabilise")
    p.add_argument("--out", type=Path, required=True, help="folder for <robot>_acrkn.pt and its settings file")
    args = p.parse_args(argv)
    if args.epochs < 1 or args.horizon < 1 or args.references < 1 or not args.norm_bound > 0:
        p.error("--epochs, --horizon and --references must be >= 1, --norm-bound > 0")
    if args.rollout_steps is not None and args.rollout_steps < 0:
        p.error("--rollout-steps must be >= 0")
    if args.max_obs_z is not None and not args.max_obs_z > 0:
        p.error("--max-obs-z must be > 0")
    torch.set_num_threads(1)
    spec = PRETRAINED_SPECS[args.robot]
    base = args.base or pretrained_path(args.robot, "acrkn")
    bound = None if args.no_bound else args.norm_bound
    stage = default_stage(
        args.robot,
        args.epochs,
        args.horizon,
        bound,
        args.mpc_seed,
        tuple(args.earlier_data),
        args.rollout_steps,
        args.references,
        args.max_obs_z,
    )
    trained = stabilise(spec, base, stage, args.cache / args.robot)
    args.out.mkdir(parents=True, exist_ok=True)
    target = args.out / pretrained_path(args.robot, "acrkn").name
    shutil.copyfile(trained.checkpoint, target)
    shutil.copyfile(settings_path(args.robot, "acrkn"), args.out / settings_path(args.robot, "acrkn").name)
    record = trained.model.metadata["stabilise"]
    print(json.dumps({k: record[k] for k in ("test_rmse_base", "test_rmse_bounded_before_training")}, indent=1))
    print("after:", json.dumps(trained.model.metadata["test_rmse"]))
    print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
