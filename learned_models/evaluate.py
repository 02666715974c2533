"""Multi-step prediction metrics and plots.

The k-step protocol (the paper's, ``docs/evaluation.md`` section 1): for every window
and every context length ``c = min_context ... T - k``, observations ``0..c-1`` are valid and
the rest missing; the prediction of ``o_{c-1+k}`` (rolled forward from ``o_{c-1}`` with the
predicted differences) is compared with the truth. RMSE over all (window, c) pairs and all
observation dimensions, in physical units. One forward pass per ``c`` gives every ``k`` at once.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from learned_models.base import SequenceModel


@dataclass(frozen=True)
class KStepResult:
    """k-step RMSE and diagnostics.

    Attributes:
        rmse: ``{k: RMSE}`` (physical units).
        mae: ``{k: mean absolute error}``.
        worst_share: ``{k: share of the squared error carried by the worst 1 % of windows}``.
        pairs: ``{k: number of (window, context) pairs}``.
    """

    rmse: dict[int, float]
    mae: dict[int, float]
    worst_share: dict[int, float]
    pairs: dict[int, int]


# Observed steps before a k-step horizon starts (the shortest context scored).
MIN_CONTEXT = 5


@torch.no_grad()
def k_step_rmse(
    model: SequenceModel,
    obs: np.ndarray,
    act: np.ndarray,
    ks: Sequence[int] = (1, 3, 5, 10),
    min_context: int = MIN_CONTEXT,
    batch: int = 1024,
) -> KStepResult:
    """k-step-ahead errors of ``model`` on windows ``obs (N, T, d_o)``, ``act (N, T, d_a)``."""
    model.eval()
    N, T, _ = obs.shape
    if max(ks) > T - min_context:
        raise ValueError(f"k={max(ks)} needs windows longer than {min_context + max(ks)} steps (T={T})")
    obs_t, act_t = torch.as_tensor(obs), torch.as_tensor(act)
    sq = {k: np.zeros(N) for k in ks}
    ab = {k: np.zeros(N) for k in ks}
    pairs = dict.fromkeys(ks, 0)
    steps = torch.arange(T)
    for c in range(min_context, T):
        wanted = [k for k in ks if c <= T - k]
        if not wanted:
            break
        for s in range(0, N, batch):
            o, a = obs_t[s : s + batch], act_t[s : s + batch]
            valid = (steps < c).expand(len(o), T)
            pred = model(o, a, valid).pred_obs  # pred[:, t] predicts o_{t+1}
            for k in wanted:
                err = (pred[:, c + k - 2] - o[:, c + k - 1]).double().numpy()  # (b, d_o)
                sq[k][s : s + len(o)] += (err**2).sum(-1)
                ab[k][s : s + len(o)] += np.abs(err).sum(-1)
        for k in wanted:
            pairs[k] += N
    d = obs.shape[-1]
    n_worst = max(1, N // 100)
    return KStepResult(
        rmse={k: float(np.sqrt(sq[k].sum() / (pairs[k] * d))) for k in ks},
        mae={k: float(ab[k].sum() / (pairs[k] * d)) for k in ks},
        worst_share={k: float(np.sort(sq[k])[-n_worst:].sum() / max(sq[k].sum(), 1e-300)) for k in ks},
        pairs=pairs,
    )


@torch.no_grad()
def plot_predictions(
    model: SequenceModel,
    obs: np.ndarray,
    act: np.ndarray,
    path: str | Path,
    context: int = 10,
    n_windows: int = 3,
    names: Sequence[str] | None = None,
    columns: Sequence[int] | None = None,
) -> Path:
    """Plot open-loop predictions after ``context`` observed steps against the truth, with the
    predicted 2-sigma band where the model has a variance decoder (the band grows with the
    horizon because the variances of the predicted differences add up). ``columns``: which
    observation entries to draw (default all)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    model.eval()
    o, a = torch.as_tensor(obs[:n_windows]), torch.as_tensor(act[:n_windows])
    T, d = o.shape[1], o.shape[2]
    valid = (torch.arange(T) < context).expand(len(o), T)
    out = model(o, a, valid)
    pred = out.pred_obs.numpy()
    std = None
    if out.pred_var is not None:
        var = model.normalizer.denorm_var("obs_diff", out.pred_var).numpy()
        var = np.where(np.arange(T)[None, :, None] >= context - 1, var, 0.0)
        std = np.sqrt(np.cumsum(var, axis=1))
    names = list(names) if names else [f"obs {j}" for j in range(d)]
    cols = list(columns) if columns is not None else list(range(d))
    fig, axes = plt.subplots(len(o), len(cols), figsize=(3.2 * len(cols), 2.4 * len(o)), squeeze=False)
    t_true, t_pred = np.arange(T), np.arange(1, T + 1)
    for i in range(len(o)):
        for c, j in enumerate(cols):
            ax = axes[i, c]
            ax.plot(t_true, obs[i, :, j], "k-", lw=1.2, label="true")
            ax.plot(t_pred[context - 1 :], pred[i, context - 1 :, j], "C0-", lw=1.2, label="predicted")
            if std is not None:
                lo = pred[i, context - 1 :, j] - 2 * std[i, context - 1 :, j]
                hi = pred[i, context - 1 :, j] + 2 * std[i, context - 1 :, j]
                ax.fill_between(t_pred[context - 1 :], lo, hi, color="C0", alpha=0.25, label="2 sigma")
            ax.axvline(context - 1, color="grey", ls=":", lw=0.8)
            if i == 0:
                ax.set_title(names[j])
            if i == len(o) - 1:
                ax.set_xlabel("step")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{model.model_type}: open-loop prediction after {context} observed steps")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
