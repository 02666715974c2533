"""Training: Adam, gradient-norm clipping, imputation masking, early stopping on validation,
the best checkpoint kept (really the best), a progress bar with the running losses; on any
torch device, data-parallel over ``torchrun`` processes (:mod:`learned_models.distributed`), and
resumable from a per-epoch state file."""

from __future__ import annotations

import math
import numbers
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from learned_models import distributed
from learned_models.base import SequenceModel, SequenceOutput
from learned_models.errors import CheckpointError, TrainingDiverged

#: what a resume file holds; another version is refused, not guessed at
RESUME_FORMAT = "acrkn-train-resume-1"


@dataclass(frozen=True)
class TrainConfig:
    """Training hyperparameters.

    Attributes:
        epochs: maximum number of passes over the training windows.
        batch_size: windows per step.
        lr: Adam learning rate.
        grad_clip: gradient-norm clip.
        imputation: fraction of observations marked missing at random (models that use it).
        keep_first: the first steps of every window are always observed.
        patience: stop after this many epochs without a validation improvement.
        max_minutes: wall-clock budget (the best model so far is kept).
        seed: seeds the masks and the batch order (seed the model's init yourself).
        progress: show a progress bar.
        variance_weight: weight of the Gaussian NLL that trains the variance decoder (on the
            detached residual, so the mean is trained by the paper's RMSE alone).
        rollout_steps: H > 0 hides the last H observations of every window (training and
            validation) and adds the RMSE of the open-loop predictions over them, in normalised
            observation units: a loss over rollouts as long as a planning horizon.
        rollout_weight: weight of that rollout term.
    """

    epochs: int = 60
    batch_size: int = 64
    lr: float = 3.1e-3
    grad_clip: float = 5.0
    imputation: float = 0.75
    keep_first: int = 5
    patience: int = 8
    max_minutes: float = 5.0
    seed: int = 0
    progress: bool = True
    variance_weight: float = 0.1
    rollout_steps: int = 0
    rollout_weight: float = 1.0

    def __post_init__(self) -> None:
        """Raises ``ValueError`` for a field no training can run with (a ``TypeError`` for a value
        that is not a number): counts that are not integers (``epochs``, ``batch_size``,
        ``patience`` >= 1; ``keep_first``, ``rollout_steps`` >= 0; ``seed`` any), an ``lr`` that is
        not finite and > 0, a ``grad_clip`` or ``max_minutes`` that is not > 0 (inf: no clip, no
        budget), an ``imputation`` outside [0, 1), weights that are not finite and >= 0."""
        for name, low in (("epochs", 1), ("batch_size", 1), ("patience", 1), ("keep_first", 0), ("rollout_steps", 0)):
            _check_count(name, getattr(self, name), low)
        _check_count("seed", self.seed, None)
        for field_name, strict, inf_ok in (
            ("lr", True, False),
            ("grad_clip", True, True),
            ("max_minutes", True, True),
            ("imputation", False, False),
            ("variance_weight", False, False),
            ("rollout_weight", False, False),
        ):
            value = getattr(self, field_name)
            number = _real(field_name, value)
            ok = (number > 0 if strict else number >= 0) and (math.isfinite(number) or (inf_ok and number > 0))
            if not ok:
                kind = "finite and " if not inf_ok else ""
                raise ValueError(f"{field_name} must be {kind}{'>' if strict else '>='} 0, got {value!r:.40}")
        if not self.imputation < 1:
            raise ValueError(
                f"imputation must be in [0, 1) (the share of observations hidden), got {self.imputation!r}"
            )


def _real(name: str, value: object) -> float:
    """``value`` as a float (an int beyond the float range as +-inf); ``TypeError`` unless it is a
    real number (Python or numpy, not a bool)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a number, got {value!r}")
    try:
        return float(value)
    except OverflowError:
        return -math.inf if str(value).startswith("-") else math.inf


def _check_count(name: str, value: object, low: int | None) -> None:
    """``ValueError`` unless ``value`` is an integer (Python or numpy, not a bool) >= ``low``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer{'' if low is None else f' >= {low}'}, got {value!r}")
    if low is not None and value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")


@dataclass
class TrainResult:
    """What a training run did; ``history`` holds ``(epoch, train_loss, val_loss)`` rows."""

    best_epoch: int
    best_val: float
    epochs_run: int
    seconds: float
    stopped_by: str
    history: list[tuple[int, float, float]] = field(default_factory=list)


def imputation_mask(
    shape: tuple[int, int], fraction: float, keep_first: int, generator: torch.Generator
) -> torch.Tensor:
    """``(B, T)`` bool: True = observed. A ``fraction`` is dropped, the first steps always kept."""
    valid = torch.rand(shape, generator=generator) >= fraction
    valid[:, :keep_first] = True
    return valid


def sequence_loss(
    model: SequenceModel, out: SequenceOutput, obs: torch.Tensor, act: torch.Tensor, variance_weight: float = 0.0
) -> torch.Tensor:
    """The paper's loss: RMSE of the normalised next-step differences over all steps; with an
    inverse head ``RMSE(normalised action differences) + lambda * forward loss`` (for an ac-RKN
    with ``inverse_target="absolute"``: the RMSE of the normalised actions).

    With ``variance_weight > 0`` and a variance decoder, adds ``variance_weight`` times the
    Gaussian NLL of the detached residual under the predicted variance: it trains the variance
    head (and, through it, the covariance path) without changing the mean's objective.
    """
    target = model.normalizer.norm("obs_diff", obs[:, 1:] - obs[:, :-1])  # (B, T-1, d_o)
    residual = out.pred_diff[:, :-1] - target
    fwd = torch.sqrt(torch.mean(residual**2))
    if variance_weight > 0 and out.pred_var is not None:
        var = out.pred_var[:, :-1]
        fwd = fwd + variance_weight * 0.5 * torch.mean(torch.log(var) + residual.detach() ** 2 / var)
    if out.pred_action_diff is None:
        return fwd
    if getattr(model.config, "inverse_target", "difference") == "absolute":  # steps 1..T-2, as below
        if out.pred_action is None:
            raise ValueError("an absolute inverse head must return pred_action")
        residual = model.normalizer.norm("act", out.pred_action[:, 1:-1]) - model.normalizer.norm("act", act[:, 1:-1])
    else:
        residual = out.pred_action_diff[:, 1:-1] - model.normalizer.norm("act_diff", act[:, 1:-1] - act[:, :-2])
    inv = torch.sqrt(torch.mean(residual**2))
    return inv + getattr(model.config, "inverse_weight", 0.0) * fwd  # inverse-only baselines: no forward term


def rollout_loss(model: SequenceModel, out: SequenceOutput, obs: torch.Tensor, steps: int) -> torch.Tensor:
    """RMSE of the open-loop predictions of the last ``steps`` observations (hidden from the
    model), in normalised observation units: ``out.pred_obs[:, t]`` predicts ``obs[:, t + 1]``."""
    T = obs.shape[1]
    pred = model.normalizer.norm("obs", out.pred_obs[:, T - steps - 1 : T - 1])
    return torch.sqrt(torch.mean((pred - model.normalizer.norm("obs", obs[:, T - steps :])) ** 2))


def training_loss(
    model: SequenceModel, out: SequenceOutput, obs: torch.Tensor, act: torch.Tensor, config: TrainConfig, variance: bool
) -> torch.Tensor:
    """:func:`sequence_loss` plus, with ``config.rollout_steps``, the weighted :func:`rollout_loss`."""
    loss = sequence_loss(model, out, obs, act, config.variance_weight if variance else 0.0)
    if config.rollout_steps:
        loss = loss + config.rollout_weight * rollout_loss(model, out, obs, config.rollout_steps)
    return loss


def _valid_for(model: SequenceModel, shape: tuple[int, int], config: TrainConfig, gen: torch.Generator) -> torch.Tensor:
    if not model.uses_imputation or config.imputation <= 0:
        valid = torch.ones(shape, dtype=torch.bool)
    else:
        valid = imputation_mask(shape, config.imputation, config.keep_first, gen)
    if config.rollout_steps:
        if config.rollout_steps + config.keep_first >= shape[1]:
            raise ValueError(f"rollout_steps {config.rollout_steps} leave no context in windows of {shape[1]} steps")
        valid[:, shape[1] - config.rollout_steps :] = False
    return valid


@torch.no_grad()
def evaluate_loss(
    model: SequenceModel,
    obs: torch.Tensor,
    act: torch.Tensor,
    valid: torch.Tensor,
    batch: int = 512,
    config: TrainConfig | None = None,
) -> float:
    """Mean of :func:`training_loss` (without the variance term) over batches, in eval mode:
    early stopping watches the prediction error (the rollout term included when ``config`` has one)."""
    model.eval()
    config = config or TrainConfig(rollout_steps=0)
    losses, weights = [], []
    for s in range(0, len(obs), batch):
        o, a, v = obs[s : s + batch], act[s : s + batch], valid[s : s + batch]
        losses.append(float(training_loss(model, model(o, a, v), o, a, config, variance=False)))
        weights.append(len(o))
    return float(np.average(losses, weights=weights))


def train_model(
    model: SequenceModel,
    train: tuple[np.ndarray, np.ndarray],
    val: tuple[np.ndarray, np.ndarray],
    config: TrainConfig = TrainConfig(),
    fit_normalizer: bool = True,
    device: str | torch.device = "cpu",
    resume: str | Path | None = None,
) -> TrainResult:
    """Train ``model`` in place on windows ``(obs (N, T, d_o), act (N, T, d_a))``; on return the
    model holds the weights of the epoch with the lowest validation loss (on the CPU).

    Args:
        model, train, val, config: what to train on what, how.
        fit_normalizer: fit the model's normaliser on ``train`` first.
        device: where the model and the data live while training ("cpu", "cuda", ...).
        resume: a state file written after every epoch (model, optimiser, random state, best
            weights, history). If it exists when training starts, the run goes on from the
            epoch after the one it holds, with the same result as a run that was never
            interrupted; it is kept after the run.

    Inside a ``torch.distributed`` process group every process must call this with the same
    arguments: each trains on its share of every batch and the gradients are averaged
    (:mod:`learned_models.distributed`); only rank 0 shows progress and writes ``resume``.

    Raises:
        TrainingDiverged: a batch's loss is NaN or infinite (before its step spoils the weights).
        CheckpointError: ``resume`` holds another run (other data shapes, config or model).

    Models without parameters (copy-last) only get their normaliser fitted.
    """
    if fit_normalizer:
        model.normalizer.fit(*train)
    device = torch.device(device)
    model.to(device)
    gen = torch.Generator().manual_seed(config.seed)  # (on the CPU: the same draws on every device)
    obs, act = (torch.as_tensor(x).to(device) for x in train)
    v_obs, v_act = (torch.as_tensor(x).to(device) for x in val)
    v_valid = _valid_for(
        model, (v_obs.shape[0], v_obs.shape[1]), config, torch.Generator().manual_seed(10_000 + config.seed)
    ).to(device)
    params = [p for p in model.parameters() if p.requires_grad]
    start = time.perf_counter()
    if not params:
        val_loss = evaluate_loss(model, v_obs, v_act, v_valid, config=config)
        model.to("cpu")
        return TrainResult(0, val_loss, 0, time.perf_counter() - start, "no_parameters", [(0, math.nan, val_loss)])
    opt = torch.optim.Adam(params, lr=config.lr)
    best = (math.inf, -1, _cpu_state(model))
    history: list[tuple[int, float, float]] = []
    fingerprint = _fingerprint(model, obs, act, v_obs, config)
    resume_path = None if resume is None else Path(resume)
    spent = 0.0  # seconds of the epochs a resume file holds
    if resume_path is not None and resume_path.exists():
        best, history, spent = _load_resume(resume_path, fingerprint, model, opt, gen)
    rank, _ = distributed.world()
    ended = _stop_reason(history, best[1], config, spent)  # (a resumed run that had already ended)
    stopped_by = ended or "epochs"
    first = config.epochs if ended else len(history)
    bar = tqdm(
        range(first, config.epochs),
        desc=f"train {model.model_type}",
        disable=not config.progress or rank != 0,
        leave=False,
        initial=len(history),
        total=config.epochs,
    )
    for epoch in bar:
        train_loss = _train_epoch(model, opt, obs, act, config, gen, params)
        val_loss = evaluate_loss(model, v_obs, v_act, v_valid, config=config)
        history.append((epoch, train_loss, val_loss))
        if val_loss < best[0]:
            best = (val_loss, epoch, _cpu_state(model))
        bar.set_postfix(train=f"{train_loss:.4f}", val=f"{val_loss:.4f}", best=f"{best[0]:.4f}@{best[1]}")
        elapsed = spent + time.perf_counter() - start
        if resume_path is not None and rank == 0:
            _save_resume(resume_path, fingerprint, model, opt, gen, best, history, elapsed)
        reason = _stop_reason(history, best[1], config, elapsed)
        if reason is not None:
            stopped_by = reason
            break
    bar.close()
    model.to("cpu")
    model.load_state_dict(best[2])
    model.eval()
    seconds = spent + time.perf_counter() - start
    return TrainResult(best[1], best[0], len(history), seconds, stopped_by, history)


def _stop_reason(history: list, best_epoch: int, config: TrainConfig, elapsed: float) -> str | None:
    """Why training stops after the last epoch of ``history``: early stopping, the time budget,
    the epoch count, or None (go on)."""
    if not history:
        return None
    if history[-1][0] - best_epoch >= config.patience:
        return "early_stopping"
    if elapsed > 60 * config.max_minutes:
        return "time_budget"
    if len(history) >= config.epochs:
        return "epochs"
    return None


def _cpu_state(model: SequenceModel) -> dict[str, torch.Tensor]:
    """A copy of the weights on the CPU (the best epoch's; what a resume file stores)."""
    return {k: v.detach().to("cpu", copy=True) for k, v in model.state_dict().items()}


def _fingerprint(model: SequenceModel, obs, act, v_obs, config: TrainConfig) -> dict:
    """What a resume file must match: the model's class and parameter shapes, the data's shapes
    and sums, the config (but the fields that only bound the run: epochs, patience, time)."""
    cfg = {k: v for k, v in asdict(config).items() if k not in ("epochs", "patience", "max_minutes", "progress")}
    return {
        "format": RESUME_FORMAT,
        "model": type(model).__name__,
        "parameters": {k: list(v.shape) for k, v in model.state_dict().items()},
        "data": [
            list(obs.shape),
            list(act.shape),
            list(v_obs.shape),
            float(obs.double().sum()),
            float(act.double().sum()),
        ],
        "config": cfg,
    }


def _save_resume(path: Path, fingerprint: dict, model, opt, gen, best, history, elapsed: float) -> None:
    state = {
        "fingerprint": fingerprint,
        "model": _cpu_state(model),
        "optimizer": opt.state_dict(),
        "generator": gen.get_state(),
        "best": best,
        "history": history,
        "elapsed": elapsed,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)  # (atomic: an interruption while saving leaves the previous epoch's file)


def _load_resume(path: Path, fingerprint: dict, model, opt, gen):
    """Restore a run from its resume file: ``(best, history, elapsed)``, the model, optimiser and
    generator set to the end of its last epoch."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # (a truncated or foreign file: say which, not a pickle traceback)
        raise CheckpointError(f"{path}: not a readable resume file ({type(exc).__name__}: {exc})") from exc
    if not isinstance(state, dict) or state.get("fingerprint") != fingerprint:
        raise CheckpointError(
            f"{path} holds another training run (other data, model or settings); delete it or give another --resume"
        )
    device = next(model.parameters()).device
    model.load_state_dict(state["model"])
    model.to(device)
    opt.load_state_dict(state["optimizer"])
    gen.set_state(state["generator"])
    val, epoch, weights = state["best"]
    history = [tuple(row) for row in state["history"]]
    return (float(val), int(epoch), weights), history, float(state["elapsed"])


def _train_epoch(model, opt, obs, act, config: TrainConfig, gen: torch.Generator, params) -> float:
    """One pass over the training windows; the mean loss per window (over every process's rows)."""
    model.train()
    perm = torch.randperm(len(obs), generator=gen)
    total, count = 0.0, 0
    _, size = distributed.world()
    for s in range(0, len(obs), config.batch_size):
        idx = perm[s : s + config.batch_size]
        valid = _valid_for(model, (len(idx), obs.shape[1]), config, gen)  # (the whole batch's, every process)
        if size > 1 and len(idx) >= size:
            rows = distributed.shard(torch.arange(len(idx)))
            idx, valid = idx[rows], valid[rows]
        o, a = obs[idx.to(obs.device)], act[idx.to(obs.device)]
        valid = valid.to(obs.device)
        loss = training_loss(model, model(o, a, valid), o, a, config, variance=True)
        if not torch.isfinite(loss):
            raise TrainingDiverged(
                f"training loss {loss.item()} at batch {s // config.batch_size} of an epoch: NaN or inf in the "
                "training windows, or predictions that overflow (a lower lr, or a bounded transition, "
                "ACRKNConfig.transition_norm_bound, for a rollout loss)"
            )
        opt.zero_grad(set_to_none=True)
        loss.backward()
        distributed.average_gradients(params)
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        opt.step()
        total += loss.item() * len(idx)
        count += len(idx)
    return distributed.weighted_mean(total, count)
