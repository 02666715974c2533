"""``acrkn-mpc evaluate``: k-step prediction RMSE of a saved model on a data split, and a
prediction plot."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from acrkn_mpc.cli.train import add_data_arguments, check_ks

HELP = "k-step prediction RMSE of a trained model"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of ``acrkn-mpc evaluate``."""
    p.add_argument("checkpoint", type=Path, help="a model saved by acrkn-mpc train")
    add_data_arguments(p)
    p.add_argument("--split", default="test", choices=("train", "val", "test"), help="which split to score")
    p.add_argument(
        "--plot",
        type=Path,
        default=None,
        help="prediction plot (default: beside the checkpoint, <checkpoint>.prediction.png)",
    )
    p.add_argument("--json", type=Path, default=None, help="also write the scores as JSON (default: no JSON)")


def run(args: argparse.Namespace) -> int:
    """Score the checkpoint and write the plot."""
    import torch

    from learned_models.base import SequenceModel
    from learned_models.data import load_dataset, make_windows, split_episodes
    from learned_models.evaluate import k_step_rmse, plot_predictions

    check_ks(args)
    torch.set_num_threads(args.threads)
    model = SequenceModel.load(args.checkpoint)
    action_input = model.metadata.get("action_input") or args.action_input
    episodes = load_dataset(args.data, action_input, args.pam_file)
    trained_on, recorded_on = model.metadata.get("robot"), episodes.metadata.get("robot")
    if trained_on and recorded_on and trained_on != recorded_on:
        raise SystemExit(
            f"acrkn-mpc evaluate: error: the model was trained on {trained_on!r}, the data {args.data} "
            f"were recorded on {recorded_on!r}"
        )
    part = getattr(split_episodes(episodes, seed=args.split_seed), args.split)
    obs, act = make_windows(part, args.window)
    score = k_step_rmse(model, obs, act, ks=tuple(args.ks))
    print(f"{args.checkpoint} ({model.model_type}) on {args.data} {args.split} split, {len(obs)} windows:")
    print("| k | RMSE | MAE | worst 1 % share |\n|---|---|---|---|")
    for k in args.ks:
        print(f"| {k} | {score.rmse[k]:.5f} | {score.mae[k]:.5f} | {score.worst_share[k]:.2f} |")
    plot = args.plot or args.checkpoint.with_suffix(".prediction.png")
    plot_predictions(model, obs, act, plot, context=min(10, args.window // 2), names=episodes.metadata.get("obs_names"))
    print(f"wrote {plot}")
    if args.json:
        args.json.write_text(
            json.dumps({"rmse": score.rmse, "mae": score.mae, "worst_share": score.worst_share}, indent=1)
        )
    return 0
