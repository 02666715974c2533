"""Analytic Jacobians of the ac-RKN planning step along a whole horizon, from its structure.

The step (see :mod:`acrkn_mpc.dynamics`) is ``z' = A(z) z + b(u)``, ``mem' = mem + S dec(z') + c``
with ``A(z) = sum_k alpha_k(z) A_k`` and ``alpha = softmax(W z + c)``. Hence

    dz'/dz   = A(z) + sum_k (A_k z) (d alpha_k / dz),   d alpha/dz = (diag(alpha) - alpha alpha^T) W
    dz'/du   = db/du                                      (an MLP Jacobian, or B, or B(z))
    dmem'/dx = [S J_dec(z') dz'/dz , I],   dmem'/du = S J_dec(z') dz'/du

All of it is batched over the horizon in numpy on the weights of a
:class:`~learned_models.acrkn_numpy.NumpyACRKNStep` (no autograd, no loop over time), float64. The MLP
Jacobians are returned transposed, ``(T, d_in, d_out)``, and each layer is one matrix product
over the whole horizon. Autograd through :class:`controllers.TorchDynamics` gives the same
numbers (tested) but is much slower on CPU.
"""

from __future__ import annotations

import numpy as np

from learned_models.acrkn_numpy import NumpyACRKNStep, softmax


def mlp_forward_and_jacobian_t(layers, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Output ``(T, d_out)`` and transposed Jacobian ``(T, d_in, d_out)`` of a Linear/ReLU MLP
    (``(W (d_in, d_out), b, relu_after)`` per layer) at ``x (T, d_in)``.

    The Jacobian is the product ``W_1 D_1 W_2 D_2 ... W_L`` (``D_i`` the ReLU masks). It is
    accumulated from the narrower end: from the input (``(T, d_in, width)`` carried, the control
    MLP: few actions in) or from the output (the decoder: fewer observations out than latent
    states in; carried untransposed, ``(T, d_out, width)``, so that each layer's product needs no
    copy, and returned as a transposed view). Either way each layer is one matrix product over the horizon.
    """
    T = x.shape[0]
    h, masks = x, []
    for W, b, relu in layers:
        h = h @ W + b
        if relu:
            mask = h > 0
            h = h * mask
        masks.append(mask if relu else None)
    d_in, d_out = layers[0][0].shape[0], layers[-1][0].shape[1]
    if d_out < d_in:  # from the output: J_i = J_{i+1} D_i W_i', J (T, d_out, width_i)
        J = None
        for (W, _, _), mask in zip(layers[::-1], masks[::-1], strict=True):
            if J is None:
                Wt = np.ascontiguousarray(W.T)  # (contiguous: the products below are slower on the transposed view)
                J = np.broadcast_to(Wt, (T, *Wt.shape))
                J = J * mask[:, :, None] if mask is not None else J
                continue
            if mask is not None:
                J = J * mask[:, None, :]  # D_i acts on the columns of J_{i+1}
            J = (J.reshape(-1, W.shape[1]) @ W.T).reshape(T, d_out, W.shape[0])  # one product, no copies
        if J is None:
            raise ValueError("an MLP without layers has no Jacobian")
        return h, J.transpose(0, 2, 1)
    JT = None
    for (W, _, _), mask in zip(layers, masks, strict=True):
        if JT is None:
            JT = np.broadcast_to(W, (T, *W.shape))
        else:  # one product over the whole horizon
            JT = (JT.reshape(-1, W.shape[0]) @ W).reshape(T, -1, W.shape[1])
        if mask is not None:
            JT = JT * mask[:, None, :]
    if JT is None:
        raise ValueError("an MLP without layers has no Jacobian")
    return h, JT


def _softmax_jacobian(alpha: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """``d softmax(W z + c) / dz`` for ``alpha (T, K)``, ``W (K, n)`` -> ``(T, K, n)``."""
    return alpha[:, :, None] * (weight[None] - (alpha @ weight)[:, None, :])


def control_and_jacobians(s: NumpyACRKNStep, z: np.ndarray, u: np.ndarray):
    """``b (T, n)``, ``db/du (T, n, d_a)`` (physical u) and ``db/dz (T, n, n)`` or None."""
    u_n = (u - s.act_mean) / s.act_std
    inv_std = 1.0 / s.act_std  # du_n / du
    T, n = z.shape
    if s.control_kind is None:
        return np.zeros((T, n)), np.zeros((T, n, u.shape[-1])), None
    if s.control_kind == "nonlinear":
        b, JT = mlp_forward_and_jacobian_t(s.control, u_n)  # JT (T, d_a, n)
        return b, (JT * inv_std[None, :, None]).transpose(0, 2, 1), None
    if s.control_kind == "linear":
        W = s.control_W  # (d_a, n)
        return u_n @ W, np.broadcast_to(W.T * inv_std, (T, n, W.shape[0])), None
    beta = softmax(z @ s.ll_W + s.ll_b)  # (T, K)
    B = np.einsum("tk,kna->tna", beta, s.ll_basis)  # (T, n, d_a)
    Bk_u = np.einsum("kna,ta->tkn", s.ll_basis, u_n)  # (T, K, n)
    dbeta = _softmax_jacobian(beta, s.ll_W.T)  # (T, K, n)
    return (B @ u_n[..., None])[..., 0], B * inv_std, np.einsum("tkn,tkj->tnj", Bk_u, dbeta)


def step_jacobians(s: NumpyACRKNStep, x: np.ndarray, u: np.ndarray):
    """Next states and Jacobians of the planning step at ``x (T, nx)``, ``u (T, d_a)``.

    Returns:
        ``f (T, nx)``, ``A (T, nx, nx)``, ``B (T, nx, d_a)``.
    """
    n = s.n
    z, mem = x[:, :n], x[:, n:]
    T, K = z.shape[0], s.A_k.shape[0]
    alpha = softmax(z @ s.coef_W + s.coef_b)  # (T, K)
    A_z = (alpha @ s.A_k.reshape(K, n * n)).reshape(T, n, n)
    Akz = (z @ s.A_k.reshape(K * n, n).T).reshape(T, K, n)
    Jz = A_z + Akz.transpose(0, 2, 1) @ _softmax_jacobian(alpha, s.coef_W.T)
    b, Jb_u, Jb_z = control_and_jacobians(s, z, u)
    if Jb_z is not None:
        Jz = Jz + Jb_z
    z_next = (A_z @ z[..., None])[..., 0] + b
    diff, JT_dec = mlp_forward_and_jacobian_t(s.decoder, z_next)  # (T, d_o), (T, n, d_o)
    mem_next = mem + diff * s.diff_std + s.diff_mean
    S_dec = (JT_dec * s.diff_std).transpose(0, 2, 1)  # (T, d_o, n)
    d_o, d_a = mem.shape[-1], u.shape[-1]
    A = np.zeros((T, n + d_o, n + d_o))
    A[:, :n, :n] = Jz
    A[:, n:, :n] = S_dec @ Jz
    A[:, n:, n:] = np.eye(d_o)
    B = np.concatenate([Jb_u, S_dec @ Jb_u], axis=1)  # (T, nx, d_a)
    assert B.shape == (T, n + d_o, d_a)
    return np.concatenate([z_next, mem_next], axis=1), A, B
