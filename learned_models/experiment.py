"""One training run, end to end and cached: build, train, save, score k-step RMSE.

Used by ``acrkn-mpc train`` and by the results scripts (``scripts/pam_prediction.py``); a run
whose checkpoint and score file already exist in the cache is skipped (resumable).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from learned_models.base import SequenceModel
from learned_models.evaluate import k_step_rmse
from learned_models.registry import ModelSizes, build_model
from learned_models.train import TrainConfig, train_model


@dataclass(frozen=True)
class RunSpec:
    """What one cached run is: model name, seed, sizes, training config, k values."""

    model: str
    seed: int
    sizes: ModelSizes
    train: TrainConfig
    ks: tuple[int, ...] = (1, 3, 5, 10)

    def key(self) -> str:
        return f"{self.model}_seed{self.seed}"


def run_cached(
    spec: RunSpec,
    train: tuple[np.ndarray, np.ndarray],
    val: tuple[np.ndarray, np.ndarray],
    test: tuple[np.ndarray, np.ndarray],
    cache: Path,
    metadata: dict | None = None,
) -> dict:
    """Train and score ``spec`` unless ``cache/<key>.json`` exists; returns the score record.

    The record holds ``rmse``/``mae``/``worst_share`` per k (test split), the training summary
    and the seconds spent.
    """
    cache.mkdir(parents=True, exist_ok=True)
    score_path, ckpt_path = cache / f"{spec.key()}.json", cache / f"{spec.key()}.pt"
    if score_path.is_file() and ckpt_path.is_file():
        return json.loads(score_path.read_text())
    torch.manual_seed(spec.seed)
    obs_dim, act_dim = train[0].shape[-1], train[1].shape[-1]
    model = build_model(spec.model, obs_dim, act_dim, spec.sizes)
    cfg = TrainConfig(**{**asdict(spec.train), "seed": spec.seed})
    result = train_model(model, train, val, cfg)
    model.save(ckpt_path, **(metadata or {}), model_name=spec.model, seed=spec.seed)
    t0 = time.perf_counter()
    score = k_step_rmse(model, *test, ks=spec.ks)
    record = {
        "model": spec.model,
        "seed": spec.seed,
        "rmse": {str(k): v for k, v in score.rmse.items()},
        "mae": {str(k): v for k, v in score.mae.items()},
        "worst_share": {str(k): v for k, v in score.worst_share.items()},
        "pairs": {str(k): v for k, v in score.pairs.items()},
        "train": {
            "best_epoch": result.best_epoch,
            "best_val": result.best_val,
            "epochs_run": result.epochs_run,
            "seconds": result.seconds,
            "stopped_by": result.stopped_by,
        },
        "eval_seconds": time.perf_counter() - t0,
        "parameters": sum(p.numel() for p in model.parameters()),
    }
    score_path.write_text(json.dumps(record, indent=1))
    return record


def aggregate_runs(records: list[dict], name: str, ks) -> dict:
    """Mean (and std) over seeds of the :func:`run_cached` records of model ``name``: k-step
    RMSE, MAE and worst-1 % share per k, with the seeds, epochs, stop reasons and train times."""
    rows = [r for r in records if r["model"] == name]
    rmse = {str(k): [r["rmse"][str(k)] for r in rows] for k in ks}
    return {
        "rmse": {k: float(np.mean(v)) for k, v in rmse.items()},
        "rmse_std": {k: float(np.std(v)) for k, v in rmse.items()},
        "mae": {str(k): float(np.mean([r["mae"][str(k)] for r in rows])) for k in ks},
        "worst_1pct_share": {str(k): float(np.mean([r["worst_share"][str(k)] for r in rows])) for k in ks},
        "seeds": [r["seed"] for r in rows],
        "epochs_run": [r["train"]["epochs_run"] for r in rows],
        "stopped_by": [r["train"]["stopped_by"] for r in rows],
        "train_seconds": [round(r["train"]["seconds"], 1) for r in rows],
        "parameters": rows[0]["parameters"],
    }


def load_run(cache: Path, model: str, seed: int) -> SequenceModel:
    """The checkpoint of a cached run."""
    return SequenceModel.load(cache / f"{model}_seed{seed}.pt")
