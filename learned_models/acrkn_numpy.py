"""The ac-RKN planning step in plain numpy, for the solvers' rollouts.

The solvers roll the model out many times per control step (line search, SQP); at these sizes
(a few hundred numbers per state) torch's per-op overhead dominates, so the rollouts run on
numpy copies of the weights. The numbers equal :meth:`acrkn_mpc.dynamics.ACRKNDynamics.step`
(tested to 1e-12).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from learned_models import acrkn_kernels
from learned_models.acrkn import ACRKN
from learned_models.banded import band_to_dense


def dense_basis(model: ACRKN) -> torch.Tensor:
    """The K full transition matrices ``A_k`` (identity included), ``(K, 2m, 2m)``."""
    tr = model.transition
    blocks = band_to_dense(tr.masked_basis(), tr.bandwidth)  # (K, 4, m, m)
    top = torch.cat([blocks[:, 0], blocks[:, 1]], dim=-1)
    bottom = torch.cat([blocks[:, 2], blocks[:, 3]], dim=-1)
    return torch.cat([top, bottom], dim=-2)


def softmax(logits: np.ndarray) -> np.ndarray:
    """Softmax over the last axis."""
    e = np.exp(logits - logits.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


def mlp_layers(net: nn.Module) -> list[tuple[np.ndarray, np.ndarray, bool]]:
    """``(W, b, relu_after)`` per linear layer of a Linear/ReLU MLP (an ``nn.Sequential``), float64.

    Raises:
        TypeError: ``net`` is not an ``nn.Sequential`` or holds another kind of layer.
    """
    if not isinstance(net, nn.Sequential):
        raise TypeError(f"expected a Linear/ReLU nn.Sequential, got {type(net).__name__}")
    layers: list[tuple[np.ndarray, np.ndarray, bool]] = []
    for layer in net:
        if isinstance(layer, nn.Linear):
            layers.append(
                (layer.weight.detach().double().numpy().T.copy(), layer.bias.detach().double().numpy(), False)
            )
        elif isinstance(layer, nn.ReLU):
            W, b, _ = layers[-1]
            layers[-1] = (W, b, True)
        else:
            raise TypeError(f"unsupported layer {type(layer).__name__}")
    return layers


def mlp_apply(layers, x: np.ndarray) -> np.ndarray:
    for W, b, relu in layers:
        x = x @ W + b
        if relu:
            x = np.maximum(x, 0.0)
    return x


def _row_band(A_k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Column indices ``(n, w)`` of each row's nonzeros in any of the ``A_k (K, n, n)`` (padded
    with a zero-valued column 0) and their values ``(K, n w)``."""
    K, n, _ = A_k.shape
    nonzero = (A_k != 0).any(axis=0)  # (n, n)
    w = max(int(nonzero.sum(axis=1).max()), 1)
    cols = np.zeros((n, w), dtype=np.intp)
    for i in range(n):
        c = np.flatnonzero(nonzero[i])
        cols[i, : c.size] = c
    vals = np.take_along_axis(A_k, np.broadcast_to(cols, (K, n, w)), axis=2)  # (K, n, w)
    counts = nonzero.sum(axis=1)
    vals[:, np.arange(w)[None, :] >= counts[:, None]] = 0.0  # the padding adds nothing
    return cols, vals.reshape(K, n * w)


def _kernel_mlp(layers) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...], np.ndarray]:
    """An MLP's layers as the compiled kernels take them: tuples of ``W``, of ``b``, the ReLU flags."""
    return (
        tuple(np.ascontiguousarray(W) for W, _, _ in layers),
        tuple(np.ascontiguousarray(b) for _, b, _ in layers),
        np.array([relu for _, _, relu in layers], dtype=np.bool_),
    )


class NumpyACRKNStep:
    """``step(x (B, nx), u (B, d_a)) -> (B, nx)`` on numpy float64 copies of the weights, and
    :meth:`rollout` of whole action sequences.

    Args:
        model: the trained ac-RKN (its weights are copied).
        compiled: run :meth:`__call__` and :meth:`rollout` as the numba kernels of
            :mod:`learned_models.acrkn_kernels` (the same numbers to rounding); None = wherever
            they are available and support the model's control kind (action-only MLP or none).
            False runs the numpy reference.
    """

    def __init__(self, model: ACRKN, compiled: bool | None = None) -> None:
        n = 2 * model.config.lod
        self.n = n
        norm = model.normalizer
        f64 = lambda t: t.detach().double().numpy().copy()  # noqa: E731
        self.act_mean, self.act_std = f64(norm.act_mean), f64(norm.act_std)
        self.diff_mean, self.diff_std = f64(norm.obs_diff_mean), f64(norm.obs_diff_std)
        self.A_k = f64(dense_basis(model))  # (K, n, n)
        # The A_k are banded blocks: keep each row's nonzero columns (same pattern for every k),
        # so that A(z) z costs K n w instead of K n^2 (w = 4 bandwidth + 2 columns per row).
        self.cols, self.band_vals = _row_band(self.A_k)  # (n, w), (K, n w)
        self.coef_W, self.coef_b = f64(model.transition.coefficients.weight).T, f64(model.transition.coefficients.bias)
        self.decoder = mlp_layers(model.decoder)
        ctrl = model.control
        self.control_kind = None if ctrl is None else ctrl.kind
        if ctrl is None:
            pass
        elif self.control_kind == "nonlinear":
            self.control = mlp_layers(ctrl.net)
        elif self.control_kind == "linear":
            self.control_W = f64(ctrl.net.weight).T  # (d_a, n)
        elif self.control_kind == "locally_linear":
            self.ll_basis = f64(ctrl.basis)  # (K, n, d_a)
            self.ll_W, self.ll_b = f64(ctrl.coefficients.weight).T, f64(ctrl.coefficients.bias)
        # The rollout step runs the MLPs with the normalisations folded into their outer layers
        # (fewer small numpy calls; the Jacobians keep the plain layers).
        (W, b, relu), *rest = self.decoder[::-1]
        self._decoder_folded = [*rest[::-1], (W * self.diff_std, b * self.diff_std + self.diff_mean, relu)]
        if self.control_kind == "nonlinear":
            (W, b, relu), *rest = self.control
            scale = 1.0 / self.act_std
            self._control_folded = [(W * scale[:, None], b - (self.act_mean * scale) @ W, relu), *rest]
        supported = self.control_kind in (None, "nonlinear")
        if compiled and not (supported and acrkn_kernels.compiled_available()):
            raise ValueError(
                "compiled=True needs numba (see learned_models.acrkn_kernels) and an action-only control "
                f"model or none, got control kind {self.control_kind!r}"
            )
        # the switch the tests and benchmarks flip (True only where the kernels' arguments exist)
        self.compiled = bool(supported and acrkn_kernels.compiled_available()) if compiled is None else compiled
        if supported and acrkn_kernels.compiled_available():
            none = ((np.zeros((1, 1)),), (np.zeros(1),), np.zeros(1, dtype=np.bool_))
            kernel_ctrl = _kernel_mlp(self._control_folded) if self.control_kind == "nonlinear" else none
            self._kernel_args = (
                n,
                np.ascontiguousarray(self.coef_W),
                np.ascontiguousarray(self.coef_b),
                np.ascontiguousarray(self.cols),
                np.ascontiguousarray(self.band_vals),
                self.control_kind is not None,
                *kernel_ctrl,
                *_kernel_mlp(self._decoder_folded),
            )

    def _control(self, z: np.ndarray, u_n: np.ndarray) -> np.ndarray:
        """``b`` of the linear and locally linear control models (the MLP runs folded)."""
        if self.control_kind == "linear":
            return u_n @ self.control_W
        beta = softmax(z @ self.ll_W + self.ll_b)  # (B, K)
        return np.einsum("bk,kna,ba->bn", beta, self.ll_basis, u_n)

    def _transition(self, z: np.ndarray, out: np.ndarray) -> None:
        """``out = A(z) z`` for ``z (B, n)``, from the band's nonzeros."""
        alpha = softmax(z @ self.coef_W + self.coef_b)  # (B, K)
        A_rows = (alpha @ self.band_vals).reshape(len(z), self.n, -1)  # (B, n, w): A(z)'s nonzeros
        np.einsum("bnw,bnw->bn", A_rows, np.take(z, self.cols, axis=1), out=out)

    def __call__(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        if self.compiled:
            return acrkn_kernels.acrkn_step(np.ascontiguousarray(x), np.ascontiguousarray(u), *self._kernel_args)
        n = self.n
        z = x[:, :n]
        out = np.empty(x.shape)
        z_next = out[:, :n]
        self._transition(z, z_next)
        if self.control_kind == "nonlinear":
            z_next += mlp_apply(self._control_folded, u)
        elif self.control_kind is not None:
            z_next += self._control(z, (u - self.act_mean) / self.act_std)
        np.add(x[:, n:], mlp_apply(self._decoder_folded, z_next), out=out[:, n:])
        return out

    def rollout(self, x0: np.ndarray, us: np.ndarray) -> np.ndarray:
        """States ``(B, T+1, nx)`` from ``x0 (B, nx)`` under ``us (B, T, d_a)``: the same numbers
        as :meth:`__call__` step by step, cheaper. The memory does not feed back into the latent
        state, and an action-only control model does not depend on it either, so only the latent
        recursion runs in the loop; the control model and the decoder each run once over the
        whole horizon, and the memory is their running sum."""
        if self.compiled:
            return acrkn_kernels.acrkn_rollout(np.ascontiguousarray(x0), np.ascontiguousarray(us), *self._kernel_args)
        B, T, _ = us.shape
        n = self.n
        if self.control_kind == "nonlinear":
            b_u = mlp_apply(self._control_folded, us.reshape(B * T, -1)).reshape(B, T, n)
        elif self.control_kind == "linear":
            b_u = (((us - self.act_mean) / self.act_std) @ self.control_W).reshape(B, T, n)
        zs = np.empty((B, T + 1, n))
        zs[:, 0] = x0[:, :n]
        for k in range(T):
            z, z_next = zs[:, k], zs[:, k + 1]
            self._transition(z, z_next)
            if self.control_kind in ("nonlinear", "linear"):
                z_next += b_u[:, k]
            elif self.control_kind is not None:
                z_next += self._control(z, (us[:, k] - self.act_mean) / self.act_std)
        diffs = mlp_apply(self._decoder_folded, zs[:, 1:].reshape(B * T, n)).reshape(B, T, -1)
        mem = np.cumsum(np.concatenate([x0[:, None, n:], diffs], axis=1), axis=1)  # sequential sums
        return np.concatenate([zs, mem], axis=2)
