"""Banded matrices stored by their diagonals.

A banded ``m x m`` matrix with bandwidth ``w`` is stored as ``band`` of shape ``(..., m, 2w+1)``
with ``band[..., i, d] = A[i, i + d - w]``; entries whose column falls outside ``0..m-1`` are
kept at zero. Products and matrix-vector products then cost ``O(m w)``, not ``O(m^2)``.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F


def band_validity(m: int, bandwidth: int) -> torch.Tensor:
    """``(m, 2w+1)`` 0/1 mask of the band entries that lie inside the matrix."""
    rows = torch.arange(m)[:, None]
    cols = rows + torch.arange(-bandwidth, bandwidth + 1)[None, :]
    return ((cols >= 0) & (cols < m)).to(torch.get_default_dtype())


def band_identity(m: int, bandwidth: int) -> torch.Tensor:
    """The identity matrix in band storage, ``(m, 2w+1)``."""
    eye = torch.zeros(m, 2 * bandwidth + 1)
    eye[:, bandwidth] = 1.0
    return eye


def shifted(x: torch.Tensor, bandwidth: int) -> torch.Tensor:
    """Neighbourhoods of a batch of vectors: ``(B, m) -> (B, m, 2w+1)``, ``out[b, i, d] = x[b, i+d-w]``
    (zero outside). Compute once per vector, then reuse for every band that multiplies it."""
    return F.pad(x, (bandwidth, bandwidth)).unfold(-1, 2 * bandwidth + 1, 1)


def band_matvec(band: torch.Tensor, x_shifted: torch.Tensor) -> torch.Tensor:
    """``A x`` for ``band (B, m, 2w+1)`` and ``x_shifted = shifted(x)`` ``(B, m, 2w+1)`` -> ``(B, m)``."""
    return (band * x_shifted).sum(-1)


def band_to_dense(band: torch.Tensor, bandwidth: int) -> torch.Tensor:
    """Dense ``(..., m, m)`` matrix from band storage ``(..., m, 2w+1)`` (for tests and export)."""
    m = band.shape[-2]
    dense = band.new_zeros(*band.shape[:-2], m, m + 2 * bandwidth)
    rows = torch.arange(m)[:, None]
    cols = rows + torch.arange(2 * bandwidth + 1)[None, :]
    dense[..., rows, cols] = band
    return dense[..., bandwidth : bandwidth + m]
