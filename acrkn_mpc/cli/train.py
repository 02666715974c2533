"""``acrkn-mpc train``: train a learned dynamics model on PAM data or an episode file, score it
on the test split and save a checkpoint.

On a GPU with ``--device cuda``; data-parallel over processes when started by ``torchrun``
(``torchrun --nproc-per-node 2 -m acrkn_mpc.cli train ...``: gloo on the CPU, NCCL on GPUs, each
process trains on its share of every batch, rank 0 prints, scores and saves); ``--resume`` keeps
a per-epoch state file, so that an interrupted run goes on where it stopped."""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from typing import Any

from acrkn_mpc.cli.common import (
    MODEL_NAMES,
    PAM_ACTION_INPUTS,
    UsageError,
    fraction,
    nonnegative_int,
    positive_float,
    positive_int,
    writable_file,
)

HELP = "train a learned dynamics model"


def add_data_arguments(p: argparse.ArgumentParser) -> None:
    """The data flags ``train`` and ``evaluate`` share."""
    p.add_argument("--data", default="pam", help="'pam' (real pneumatic arm) or an episode file (.npz)")
    p.add_argument(
        "--pam-file",
        default=None,
        help="PAM recordings (default: $ACRKN_PAM_DATA, else ../shared/data/pam beside the repo)",
    )
    p.add_argument("--action-input", default="pressure", choices=PAM_ACTION_INPUTS, help="PAM only: the model's input")
    p.add_argument("--window", type=positive_int, default=40, help="window length (steps)")
    p.add_argument("--split-seed", type=nonnegative_int, default=0, help="seed of the by-episode 70/10/20 split")
    p.add_argument("--ks", type=positive_int, nargs="+", default=[1, 3, 5, 10], help="k-step horizons to score")
    p.add_argument("--threads", type=positive_int, default=1, help="torch threads (1 is fastest for these models)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of ``acrkn-mpc train``."""
    p.add_argument("--model", default="acrkn", choices=MODEL_NAMES, help="model family (learned_models.registry)")
    add_data_arguments(p)
    p.add_argument("--lod", type=positive_int, default=30, help="latent observation dimension")
    p.add_argument("--num-basis", type=positive_int, default=15, help="number of basis transition matrices")
    p.add_argument("--encoder", type=positive_int, nargs="+", default=[120], help="encoder hidden layer widths")
    p.add_argument("--decoder", type=positive_int, nargs="+", default=[120], help="decoder hidden layer widths")
    p.add_argument(
        "--control-hidden",
        type=positive_int,
        nargs="+",
        default=[120, 120, 120],
        help="action network hidden layer widths",
    )
    p.add_argument("--epochs", type=positive_int, default=40, help="most training epochs")
    p.add_argument("--batch-size", type=positive_int, default=64, help="windows per batch")
    p.add_argument("--lr", type=positive_float, default=3.1e-3, help="Adam learning rate")
    p.add_argument(
        "--imputation", type=fraction, default=0.75, help="share of observations marked missing during training"
    )
    p.add_argument(
        "--patience", type=positive_int, default=8, help="stop after this many epochs without a validation improvement"
    )
    p.add_argument(
        "--max-minutes",
        type=positive_float,
        default=None,
        help="optional wall-clock limit of the training (the budget is --epochs and --patience, so that a run does "
        "not depend on the machine's speed; default: none)",
    )
    p.add_argument("--seed", type=int, default=0, help="torch seed")
    p.add_argument("--out", type=writable_file, default="runs/model.pt", help="checkpoint to write")
    p.add_argument(
        "--device", default="cpu", help="torch device to train on: cpu, cuda, cuda:1, ..., or auto (cuda when present)"
    )
    p.add_argument(
        "--resume",
        nargs="?",
        const="auto",
        default=None,
        help="keep a state file after every epoch and go on from it if it exists (default path: <out>.resume.pt)",
    )


def run(args: argparse.Namespace) -> int:
    """Train, score on the test split, save."""
    import torch

    from learned_models import distributed
    from learned_models.data import load_dataset, make_windows, split_episodes
    from learned_models.evaluate import k_step_rmse
    from learned_models.registry import ModelSizes, build_model
    from learned_models.train import TrainConfig, train_model

    check_ks(args)  # before the data and the training, not after them
    device = training_device(args.device)
    resume = (
        None if args.resume is None else (args.out.with_suffix(".resume.pt") if args.resume == "auto" else args.resume)
    )
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    parallel = distributed.init_from_environment(device)
    rank, world = distributed.world()
    say = print if rank == 0 else (lambda *a, **k: None)
    episodes = load_dataset(args.data, args.action_input, args.pam_file)
    split = split_episodes(episodes, seed=args.split_seed)
    train, val, test = (make_windows(part, args.window) for part in (split.train, split.val, split.test))
    say(
        f"data {args.data}: {len(episodes)} episodes; "
        f"windows train/val/test {len(train[0])}/{len(val[0])}/{len(test[0])}"
        + (f"; {world} processes, {args.batch_size} windows per batch in all" if parallel else "")
    )
    model = build_model(args.model, episodes.obs_dim, episodes.act_dim, _sizes(args, ModelSizes))
    cfg = TrainConfig(
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        imputation=args.imputation,
        patience=args.patience,
        max_minutes=float("inf") if args.max_minutes is None else args.max_minutes,
        seed=args.seed,
    )
    t0 = time.perf_counter()
    result = train_model(model, train, val, replace(cfg, progress=rank == 0), device=device, resume=resume)
    if rank != 0:  # (the others trained the same weights; rank 0 scores and saves them)
        torch.distributed.destroy_process_group()
        return 0
    print(
        f"trained {args.model}: best validation loss {result.best_val:.4f} at epoch {result.best_epoch} "
        f"({result.epochs_run} epochs, stopped by {result.stopped_by}, {time.perf_counter() - t0:.0f} s)"
    )
    score = k_step_rmse(model, *test, ks=tuple(args.ks))
    print("test k-step RMSE: " + ", ".join(f"k={k}: {v:.4f}" for k, v in score.rmse.items()))
    meta = _metadata(args, result, score, episodes)
    path = model.save(args.out, **json.loads(json.dumps(meta)))
    print(f"wrote {path}")
    if parallel:
        torch.distributed.destroy_process_group()
    return 0


def training_device(text: str):
    """The ``torch.device`` of ``--device`` ("auto": CUDA when present, else the CPU); a
    :class:`UsageError` for a name torch does not know or a device this machine does not have
    (CUDA without a GPU)."""
    import torch

    if text == "auto":
        text = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(text)
    except (RuntimeError, ValueError) as exc:
        raise UsageError(f"--device {text!r}: {exc}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise UsageError(f"--device {text}: this machine has no CUDA device (use --device cpu)")
    if device.type not in ("cpu", "cuda"):
        raise UsageError(f"--device {text}: only cpu and cuda devices are supported")
    return device


def check_ks(args: argparse.Namespace) -> None:
    """A :class:`~acrkn_mpc.cli.common.UsageError` (exit 2, one line) when a k-step horizon does
    not fit the window (``--ks`` and ``--window``), so that the mistake shows before the data is
    read and the training runs, not after them."""
    from learned_models.evaluate import MIN_CONTEXT

    longest = max(args.ks)
    if longest > args.window - MIN_CONTEXT:
        raise UsageError(
            f"--ks {longest} needs --window of at least {longest + MIN_CONTEXT} "
            f"({MIN_CONTEXT} observed steps before the horizon), got --window {args.window}"
        )


def _sizes(args: argparse.Namespace, sizes: type) -> Any:
    """The model sizes the flags ask for (``sizes`` is ``learned_models.registry.ModelSizes``)."""
    return sizes(
        lod=args.lod,
        num_basis=args.num_basis,
        encoder_hidden=tuple(args.encoder),
        decoder_hidden=tuple(args.decoder),
        control_hidden=tuple(args.control_hidden),
    )


def _metadata(args: argparse.Namespace, result: Any, score: Any, episodes: Any) -> dict[str, Any]:
    """What the checkpoint records about its data, training and test score."""
    return {
        "data": args.data,
        "action_input": args.action_input if args.data == "pam" else None,
        "window": args.window,
        "split_seed": args.split_seed,
        "model_name": args.model,
        "seed": args.seed,
        "train": {
            "best_val": result.best_val,
            "best_epoch": result.best_epoch,
            "epochs_run": result.epochs_run,
            "stopped_by": result.stopped_by,
            "seconds": result.seconds,
            "epochs": args.epochs,
            "patience": args.patience,
            "max_minutes": args.max_minutes,
            "device": args.device,
            "processes": _world_size(),
        },
        "test_rmse": {str(k): v for k, v in score.rmse.items()},
        "command": "acrkn-mpc train " + " ".join(sys.argv[2:]),
        **{k: v for k, v in episodes.metadata.items() if isinstance(v, (str, int, float, list, dict))},
    }


def _world_size() -> int:
    from learned_models import distributed

    return distributed.world()[1]
