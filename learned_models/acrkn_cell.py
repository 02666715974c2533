"""The ac-RKN cell: factorised Kalman update and the locally linear, action-conditioned predict.

Equations: ``docs/model.md``. Notation: latent observation size ``m`` (lod),
latent state ``n = 2m``, bandwidth ``w``, ``K`` basis matrices, batch ``B``.

Everything here works on normalised quantities and latent tensors; the model in ``acrkn.py``
adds the encoder, decoders and the observation memory.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from learned_models.banded import band_identity, band_to_dense, band_validity, shifted
from learned_models.nets import elup1, elup1_inverse, mlp


class LatentBelief(NamedTuple):
    """The factorised Gaussian belief over the latent state.

    Attributes:
        mean: ``(B, 2m)``, ``[z_u ; z_l]``.
        cov_u: ``(B, m)``, diagonal of the upper block ``S_uu``.
        cov_l: ``(B, m)``, diagonal of the lower block ``S_ll``.
        cov_s: ``(B, m)``, diagonal of the side block ``S_ul``.
    """

    mean: torch.Tensor
    cov_u: torch.Tensor
    cov_l: torch.Tensor
    cov_s: torch.Tensor


def kalman_update(prior: LatentBelief, w: torch.Tensor, r: torch.Tensor, valid: torch.Tensor) -> LatentBelief:
    """Factorised Kalman update with observation model ``H = [I, 0]``.

    Args:
        prior: belief before the observation.
        w: ``(B, m)`` latent observation.
        r: ``(B, m)`` its variance (positive).
        valid: ``(B,)`` bool; where False the posterior equals the prior.
    """
    m = w.shape[-1]
    z_u, z_l = prior.mean[:, :m], prior.mean[:, m:]
    denom = prior.cov_u + r
    q_u = prior.cov_u / denom
    q_l = prior.cov_s / denom
    e = w - z_u
    post = LatentBelief(
        mean=torch.cat([z_u + q_u * e, z_l + q_l * e], dim=-1),
        cov_u=(1.0 - q_u) * prior.cov_u,
        cov_l=prior.cov_l - q_l * prior.cov_s,
        cov_s=(1.0 - q_u) * prior.cov_s,
    )
    keep = valid[:, None]  # (B, 1) against (B, m) / (B, 2m): never (B, 1, 1)
    return LatentBelief(*(torch.where(keep, a, b) for a, b in zip(post, prior, strict=True)))


class ControlModel(nn.Module):
    """``b(a)`` of the predict step: ``linear``, ``locally_linear`` or ``nonlinear`` (an MLP)."""

    KINDS = ("linear", "locally_linear", "nonlinear")
    net: nn.Linear | nn.Sequential  # "linear" (no bias) / "nonlinear"
    basis: nn.Parameter  # "locally_linear": (K, n, d_a)
    coefficients: nn.Linear  # "locally_linear": z -> K logits

    def __init__(self, kind: str, act_dim: int, n: int, num_basis: int, hidden: tuple[int, ...]):
        super().__init__()
        if kind not in self.KINDS:
            raise ValueError(f"control model must be one of {self.KINDS}, got {kind!r}")
        self.kind = kind
        if kind == "linear":
            self.net = nn.Linear(act_dim, n, bias=False)
        elif kind == "nonlinear":
            self.net = mlp(act_dim, hidden, n)
        else:
            self.basis = nn.Parameter(torch.randn(num_basis, n, act_dim) * (0.1 / act_dim**0.5))
            self.coefficients = nn.Linear(n, num_basis)

    def forward(self, a: torch.Tensor, z: torch.Tensor | None) -> torch.Tensor:
        """``(..., d_a)`` normalised action, ``(B, n)`` posterior mean (used only by the locally
        linear model) -> ``(..., n)``."""
        if self.kind != "locally_linear":
            return self.net(a)
        beta = torch.softmax(self.coefficients(z), dim=-1)  # (B, K)
        b_mat = torch.einsum("bk,kna->bna", beta, self.basis)  # (B, n, d_a)
        return (b_mat @ a[..., None])[..., 0]


def spectral_norms(basis: torch.Tensor) -> torch.Tensor:
    """Spectral norm ``||A_k||_2`` of each full transition matrix ``A = [[F11, F12], [F21, F22]]``
    given in band storage ``(K, 4, m, 2w+1)`` -> ``(K,)`` (an SVD of K dense ``2m x 2m`` matrices)."""
    d = band_to_dense(basis, (basis.shape[-1] - 1) // 2)
    full = torch.cat([torch.cat([d[:, 0], d[:, 1]], -1), torch.cat([d[:, 2], d[:, 3]], -1)], -2)
    return torch.linalg.matrix_norm(full, ord=2)


class Transition(nn.Module):
    """Locally linear banded transition ``A(z)`` with K basis matrices and learned noise.

    With ``norm_bound`` set, each basis matrix is scaled down (never up) so that its spectral
    norm is at most ``norm_bound``. A norm is convex and ``A(z)`` is a convex blend of the
    ``A_k``, so ``rho(A(z)) <= ||A(z)||_2 <= norm_bound`` for every ``z``: with a bound of 1 an
    open-loop rollout cannot grow faster than its inputs add up.
    """

    valid_band: torch.Tensor  # buffer (m, 2w+1): 1 where a band entry lies inside the matrix
    eye_band: torch.Tensor  # buffer (m, 2w+1): the identity in band layout

    def __init__(
        self, lod: int, num_basis: int, bandwidth: int, noise_init: float = 0.1, norm_bound: float | None = None
    ):
        super().__init__()
        if norm_bound is not None and not norm_bound > 0:
            raise ValueError(f"norm_bound must be positive or None, got {norm_bound!r}")
        m, width = lod, 2 * bandwidth + 1
        self.lod, self.bandwidth, self.norm_bound = lod, bandwidth, norm_bound
        basis = torch.zeros(num_basis, 4, m, width)  # blocks 11, 12, 21, 22 (without I)
        basis[:, 1, :, bandwidth] = 0.2
        basis[:, 2, :, bandwidth] = -0.2
        self.basis = nn.Parameter(basis)
        self.coefficients = nn.Linear(2 * m, num_basis)
        self.register_buffer("valid_band", band_validity(m, bandwidth))
        self.register_buffer("eye_band", band_identity(m, bandwidth))
        self.log_noise = nn.Parameter(torch.full((2 * m,), elup1_inverse(noise_init)))

    def masked_basis(self) -> torch.Tensor:
        """``(K, 4, m, 2w+1)`` basis with the out-of-matrix band entries zeroed and ``I`` added to
        the diagonal blocks; compute once per sequence and pass to :meth:`blocks`."""
        eye = self.eye_band
        eye4 = torch.stack([eye, torch.zeros_like(eye), torch.zeros_like(eye), eye])
        basis = self.basis * self.valid_band + eye4  # softmax weights sum to 1: I passes through
        if self.norm_bound is None:
            return basis
        scale = torch.clamp(self.norm_bound / spectral_norms(basis), max=1.0)
        return basis * scale[:, None, None, None]

    def blocks(self, z: torch.Tensor, basis: torch.Tensor | None = None) -> torch.Tensor:
        """The four full blocks ``(I + A11, A12, A21, I + A22)`` for ``z (B, 2m)`` -> ``(B, 4, m, 2w+1)``."""
        alpha = torch.softmax(self.coefficients(z), dim=-1)  # (B, K)
        basis = self.masked_basis() if basis is None else basis
        return torch.einsum("bk,kjiw->bjiw", alpha, basis)

    def noise(self) -> torch.Tensor:
        """Transition noise variances ``(2m,)``."""
        return elup1(self.log_noise)

    def mean(self, blocks: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """``A(z) z`` without the control term: ``(B, 4, m, W)``, ``(B, 2m)`` -> ``(B, 2m)``."""
        zs = shifted(z.unflatten(-1, (2, self.lod)), self.bandwidth)  # (B, 2, m, W): z_u, z_l
        f11, f12, f21, f22 = blocks.unbind(1)
        zu, zl = zs.unbind(1)
        return torch.cat([(f11 * zu + f12 * zl).sum(-1), (f21 * zu + f22 * zl).sum(-1)], dim=-1)

    def covariance(self, blocks: torch.Tensor, post: LatentBelief) -> tuple[torch.Tensor, ...]:
        """Propagate the factorised covariance; returns ``(cov_u, cov_l, cov_s)``, each ``(B, m)``.

        ``s_u' = F11^2 s_u + 2 F11F12 s_s + F12^2 s_l + q_u`` (and likewise ``s_l'``),
        ``s_s' = F21F11 s_u + (F22F11 + F21F12) s_s + F22F12 s_l``, with ``AoB`` the elementwise
        product of two full blocks applied as a matrix; factored to share the products.
        """
        f11, f12, f21, f22 = blocks.unbind(1)
        su, sl, ss = shifted(torch.stack([post.cov_u, post.cov_l, post.cov_s], 1), self.bandwidth).unbind(1)
        u_in = f11 * su + f12 * ss  # F11 s_u + F12 s_s (per band entry)
        l_in = f21 * ss + f22 * sl  # F21 s_s + F22 s_l
        cov_u = (f11 * (u_in + f12 * ss) + f12 * (f12 * sl)).sum(-1)
        cov_l = (f22 * (l_in + f21 * ss) + f21 * (f21 * su)).sum(-1)
        cov_s = (f21 * u_in + f22 * (f11 * ss + f12 * sl)).sum(-1)
        q = self.noise()
        m = self.lod
        return cov_u + q[:m], cov_l + q[m:], cov_s
