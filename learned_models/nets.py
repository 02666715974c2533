"""Small building blocks shared by the models: MLPs and the elu+1 activation."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from torch.nn import functional as F


def elup1(x: torch.Tensor) -> torch.Tensor:
    """``elu(x) + 1``: positive, about ``exp(x)`` below zero and ``x + 1`` above."""
    return F.elu(x) + 1.0


def elup1_inverse(y: float) -> float:
    """The pre-activation ``x`` with ``elup1(x) == y`` (for initialising positive parameters)."""
    if y <= 0:
        raise ValueError(f"elup1 is positive; cannot invert y={y}")
    return float(torch.log(torch.tensor(y))) if y < 1.0 else y - 1.0


def mlp(d_in: int, hidden: Sequence[int], d_out: int) -> nn.Sequential:
    """A ReLU MLP with a linear output layer. ``hidden=()`` gives a single linear map."""
    layers: list[nn.Module] = []
    d = d_in
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU()]
        d = h
    layers.append(nn.Linear(d, d_out))
    return nn.Sequential(*layers)
