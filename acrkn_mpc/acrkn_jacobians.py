"""Analytic Jacobians of the ac-RKN planning step along a whole horizon, from its structure.

The step (see :mod:`acrkn_mpc.dynamics`) is ``z' = A(z) z + b(u)``, ``mem' = mem + S dec(z') + c``
with ``A(z) = sum_k alpha_k(z) A_k`` and ``alpha = softmax(W z + c)``. Hence

    dz'/dz   = A(z) + sum_k (A_k z) (d alpha_k / dz),   d alpha/dz = (diag(alpha) - alpha alpha^T) W
    dz'/du   = db/du                                      (an MLP Jacobian, or B, or B(z))
    dmem'/dx = [S J_dec(z') dz'/dz , I],   dmem'/du = S J_dec(z') dz'/du

All of it is batched over the horizon with einsum (no autograd, no loop over time or rows),
float64. Autograd through :class:`controllers.TorchDynamics` gives the same numbers (tested)
but, on CPU, an order of magnitude slower.
"""

from __future__ import annotations

import torch
from torch import nn

from learned_models.acrkn import ACRKN
from learned_models.banded import band_to_dense


def dense_basis(model: ACRKN) -> torch.Tensor:
    """The K full transition matrices ``A_k`` (identity included), ``(K, 2m, 2m)``."""
    tr = model.transition
    blocks = band_to_dense(tr.masked_basis(), tr.bandwidth)  # (K, 4, m, m)
    top = torch.cat([blocks[:, 0], blocks[:, 1]], dim=-1)
    bottom = torch.cat([blocks[:, 2], blocks[:, 3]], dim=-1)
    return torch.cat([top, bottom], dim=-2)


def mlp_forward_and_jacobian(net: nn.Sequential, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Output ``(T, d_out)`` and Jacobian ``(T, d_out, d_in)`` of a Linear/ReLU MLP at ``x (T, d_in)``."""
    h, J = x, None
    for layer in net:
        if isinstance(layer, nn.Linear):
            h = layer(h)
            J = layer.weight.expand(x.shape[0], -1, -1) if J is None else layer.weight @ J
        elif isinstance(layer, nn.ReLU):
            mask = (h > 0).to(h.dtype)
            h = h * mask
            J = J * mask[..., None]
        else:
            raise TypeError(f"unsupported layer {type(layer).__name__} in an MLP Jacobian")
    return h, J


def _softmax_jacobian(alpha: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``d softmax(W z + c) / dz`` for ``alpha (T, K)``, ``W (K, n)`` -> ``(T, K, n)``."""
    return alpha[:, :, None] * (weight[None] - (alpha @ weight)[:, None, :])


def control_and_jacobians(model: ACRKN, z: torch.Tensor, u: torch.Tensor):
    """``b (T, n)``, ``db/du (T, n, d_a)`` (physical u) and ``db/dz (T, n, n)`` or None."""
    norm = model.normalizer
    u_n = norm.norm("act", u)
    inv_std = 1.0 / norm.act_std  # du_n / du
    ctrl = model.control
    if ctrl is None:
        n = z.shape[-1]
        return z.new_zeros(z.shape), z.new_zeros(z.shape[0], n, u.shape[-1]), None
    if ctrl.kind == "nonlinear":
        b, J = mlp_forward_and_jacobian(ctrl.net, u_n)
        return b, J * inv_std, None
    if ctrl.kind == "linear":
        W = ctrl.net.weight  # (n, d_a)
        return u_n @ W.T, (W * inv_std).expand(z.shape[0], -1, -1), None
    beta = torch.softmax(ctrl.coefficients(z), dim=-1)  # (T, K)
    B = torch.einsum("tk,kna->tna", beta, ctrl.basis)  # (T, n, d_a)
    Bk_u = torch.einsum("kna,ta->tkn", ctrl.basis, u_n)  # (T, K, n)
    dbeta = _softmax_jacobian(beta, ctrl.coefficients.weight)  # (T, K, n)
    return (B @ u_n[..., None])[..., 0], B * inv_std, torch.einsum("tkn,tkj->tnj", Bk_u, dbeta)


@torch.no_grad()
def step_jacobians(model: ACRKN, A_k: torch.Tensor, x: torch.Tensor, u: torch.Tensor):
    """Next states and Jacobians of the planning step at ``x (T, nx)``, ``u (T, d_a)``.

    Returns:
        ``f (T, nx)``, ``A (T, nx, nx)``, ``B (T, nx, d_a)``.
    """
    n = A_k.shape[-1]
    z, mem = x[:, :n], x[:, n:]
    W = model.transition.coefficients.weight  # (K, n)
    alpha = torch.softmax(model.transition.coefficients(z), dim=-1)  # (T, K)
    A_z = torch.einsum("tk,kij->tij", alpha, A_k)  # (T, n, n)
    Akz = torch.einsum("kij,tj->tki", A_k, z)  # (T, K, n)
    Jz = A_z + torch.einsum("tki,tkj->tij", Akz, _softmax_jacobian(alpha, W))
    b, Jb_u, Jb_z = control_and_jacobians(model, z, u)
    if Jb_z is not None:
        Jz = Jz + Jb_z
    z_next = (A_z @ z[..., None])[..., 0] + b
    diff, J_dec = mlp_forward_and_jacobian(model.decoder, z_next)
    std = model.normalizer.obs_diff_std
    mem_next = mem + model.normalizer.denorm("obs_diff", diff)
    S_dec = std[:, None] * J_dec  # (T, d_o, n)
    T, d_o, d_a = x.shape[0], mem.shape[-1], u.shape[-1]
    A = x.new_zeros(T, n + d_o, n + d_o)
    A[:, :n, :n] = Jz
    A[:, n:, :n] = S_dec @ Jz
    A[:, n:, n:] = torch.eye(d_o, dtype=x.dtype)
    B = torch.cat([Jb_u, S_dec @ Jb_u], dim=1)  # (T, nx, d_a)
    assert B.shape == (T, n + d_o, d_a)
    return torch.cat([z_next, mem_next], dim=-1), A, B
