"""Z-scoring with training statistics, kept inside the model as buffers (saved with the weights).

Four statistics, each with its own mean and standard deviation: observations, actions,
observation differences ``o_{t+1} - o_t`` and action differences ``a_t - a_{t-1}``.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

_STD_FLOOR = 1e-6


class Normalizer(nn.Module):
    """Holds the four (mean, std) pairs as buffers; identity until :meth:`fit` is called."""

    # the buffers registered in __init__, (d_o,) or (d_a,) each
    obs_mean: torch.Tensor
    obs_std: torch.Tensor
    act_mean: torch.Tensor
    act_std: torch.Tensor
    obs_diff_mean: torch.Tensor
    obs_diff_std: torch.Tensor
    act_diff_mean: torch.Tensor
    act_diff_std: torch.Tensor

    def __init__(self, obs_dim: int, act_dim: int) -> None:
        super().__init__()
        for name, d in (("obs", obs_dim), ("act", act_dim), ("obs_diff", obs_dim), ("act_diff", act_dim)):
            self.register_buffer(f"{name}_mean", torch.zeros(d))
            self.register_buffer(f"{name}_std", torch.ones(d))

    @torch.no_grad()
    def fit(self, obs_windows: np.ndarray, act_windows: np.ndarray) -> Normalizer:
        """Fit every statistic on training windows.

        Args:
            obs_windows: ``(N, T, d_o)`` observations of the training windows.
            act_windows: ``(N, T, d_a)`` actions of the same windows.
        """
        stats = {
            "obs": obs_windows.reshape(-1, obs_windows.shape[-1]),
            "act": act_windows.reshape(-1, act_windows.shape[-1]),
            "obs_diff": np.diff(obs_windows, axis=1).reshape(-1, obs_windows.shape[-1]),
            "act_diff": np.diff(act_windows, axis=1).reshape(-1, act_windows.shape[-1]),
        }
        for name, x in stats.items():
            x = x.astype(np.float64)
            getattr(self, f"{name}_mean").copy_(torch.as_tensor(x.mean(0)))
            getattr(self, f"{name}_std").copy_(torch.as_tensor(np.maximum(x.std(0), _STD_FLOOR)))
        return self

    def norm(self, name: str, x: torch.Tensor) -> torch.Tensor:
        """Z-score ``x`` with the statistic ``name`` (obs, act, obs_diff, act_diff)."""
        return (x - getattr(self, f"{name}_mean")) / getattr(self, f"{name}_std")

    def denorm(self, name: str, x: torch.Tensor) -> torch.Tensor:
        """Undo :meth:`norm`."""
        return x * getattr(self, f"{name}_std") + getattr(self, f"{name}_mean")

    def denorm_var(self, name: str, var: torch.Tensor) -> torch.Tensor:
        """Scale a variance in normalised units back to physical units."""
        return var * getattr(self, f"{name}_std") ** 2
