"""Compiled (numba) kernels of the ac-RKN planning step: one call per batched step or rollout.

The numpy step (:class:`~learned_models.acrkn_numpy.NumpyACRKNStep`) spends most of its time in
the overhead of some twenty small numpy calls per model step, not in arithmetic; these kernels
run the same recursion as one compiled loop, on the same (folded) weights, and are the path the
solvers use when numba is importable. The numpy implementation stays the reference the tests
compare against (equal to 1e-9). Compiled code is cached on disk (``cache=True``, numba's
``__pycache__`` beside this file or ``NUMBA_CACHE_DIR``), so a second process starts without
compiling.

Contract of both kernels: float64 C-contiguous inputs; the MLPs are tuples of ``W (d_in,
d_out)``, ``b (d_out,)`` and a ReLU flag per layer; ``cols (n, w)`` and ``band_vals (K, n w)``
hold each latent row's nonzero columns of the transition basis and their values.

Set ``ACRKN_MPC_COMPILED=0`` to run the numpy reference everywhere (``compiled_available()``
is then False).
"""

from __future__ import annotations

import os

import numpy as np

try:  # numba is a declared dependency; the numpy reference runs where it cannot be imported
    from numba import njit

    _NUMBA = os.environ.get("ACRKN_MPC_COMPILED", "1") != "0"
except ImportError:  # pragma: no cover - exercised only on installs without numba
    _NUMBA = False

    def njit(*args, **kwargs):  # type: ignore[no-redef]
        def wrap(fn):
            return fn

        return wrap if not args or not callable(args[0]) else args[0]


def compiled_available() -> bool:
    """Whether the compiled kernels are used (numba importable and not switched off)."""
    return _NUMBA


@njit(cache=True)
def _mlp(h, Ws, bs, relu):  # pragma: no cover - compiled
    for i in range(len(Ws)):
        h = h @ Ws[i] + bs[i]
        if relu[i]:
            h = np.maximum(h, 0.0)
    return h


@njit(cache=True)
def _transition(z, coef_W, coef_b, cols, band_vals, out):  # pragma: no cover - compiled
    """``out[b] = A(z_b) z_b`` with ``A(z) = sum_k softmax(W z + c)_k A_k`` from the band
    (``band_vals (K, n w)``): the two products as BLAS calls, the band's gather as a loop."""
    B, n = z.shape
    w = cols.shape[1]
    logits = z @ coef_W + coef_b  # (B, K)
    for b in range(B):
        top = logits[b].max()
        total = 0.0
        for k in range(logits.shape[1]):
            logits[b, k] = np.exp(logits[b, k] - top)
            total += logits[b, k]
        logits[b] /= total
    rows = logits @ band_vals  # (B, n w): A(z)'s nonzeros
    for b in range(B):
        for i in range(n):
            acc = 0.0
            for j in range(w):
                acc += rows[b, i * w + j] * z[b, cols[i, j]]
            out[b, i] = acc


@njit(cache=True)
def acrkn_step(
    x, u, n, coef_W, coef_b, cols, band_vals, has_control, ctrl_Ws, ctrl_bs, ctrl_relu, dec_Ws, dec_bs, dec_relu
):  # pragma: no cover - compiled
    """``x (B, nx)``, ``u (B, d_a)`` -> the next states ``(B, nx)`` (latent step, then
    ``mem' = mem + dec(z')``); the control MLP is folded with the action normalisation and the
    decoder with the observation-difference one."""
    out = np.empty_like(x)
    z_next = np.empty((x.shape[0], n))
    _transition(np.ascontiguousarray(x[:, :n]), coef_W, coef_b, cols, band_vals, z_next)
    if has_control:
        z_next += _mlp(u, ctrl_Ws, ctrl_bs, ctrl_relu)
    out[:, :n] = z_next
    out[:, n:] = x[:, n:] + _mlp(z_next, dec_Ws, dec_bs, dec_relu)
    return out


@njit(cache=True)
def acrkn_rollout(
    x0, us, n, coef_W, coef_b, cols, band_vals, has_control, ctrl_Ws, ctrl_bs, ctrl_relu, dec_Ws, dec_bs, dec_relu
):  # pragma: no cover - compiled
    """States ``(B, T+1, nx)`` from ``x0 (B, nx)`` under ``us (B, T, d_a)``: the control MLP and
    the decoder run once over the horizon, the latent recursion step by step, the memory is the
    running sum of the decoded differences."""
    B, T, d_a = us.shape
    nx = x0.shape[1]
    d_o = nx - n
    out = np.empty((B, T + 1, nx))
    zs = np.empty((T + 1, B, n))
    zs[0] = x0[:, :n]
    b_u = np.zeros((T, B, n))
    if has_control:
        flat = np.empty((T * B, d_a))
        for k in range(T):
            flat[k * B : (k + 1) * B] = us[:, k]
        b_u = _mlp(flat, ctrl_Ws, ctrl_bs, ctrl_relu).reshape(T, B, n)
    for k in range(T):
        _transition(zs[k], coef_W, coef_b, cols, band_vals, zs[k + 1])
        zs[k + 1] += b_u[k]
    diffs = _mlp(zs[1:].reshape(T * B, n), dec_Ws, dec_bs, dec_relu).reshape(T, B, d_o)
    for b in range(B):
        out[b, 0, :n] = zs[0, b]
        out[b, 0, n:] = x0[b, n:]
        for k in range(T):
            out[b, k + 1, :n] = zs[k + 1, b]
            out[b, k + 1, n:] = out[b, k, n:] + diffs[k, b]
    return out
