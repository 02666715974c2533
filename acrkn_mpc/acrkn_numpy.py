"""The ac-RKN planning step in plain numpy, for the solvers' rollouts.

The solvers roll the model out many times per control step (line search, SQP); at these sizes
(a few hundred numbers per state) torch's per-op overhead dominates, so the rollouts run on
numpy copies of the weights. The numbers equal :meth:`acrkn_mpc.dynamics.ACRKNDynamics.step`
(tested to 1e-12).
"""

from __future__ import annotations

import numpy as np
from torch import nn

from acrkn_mpc.acrkn_jacobians import dense_basis
from learned_models.acrkn import ACRKN


def _mlp_layers(net: nn.Sequential) -> list[tuple[np.ndarray, np.ndarray, bool]]:
    """``(W, b, relu_after)`` per linear layer of a Linear/ReLU MLP, float64."""
    layers = []
    for layer in net:
        if isinstance(layer, nn.Linear):
            layers.append(
                [layer.weight.detach().double().numpy().T.copy(), layer.bias.detach().double().numpy(), False]
            )
        elif isinstance(layer, nn.ReLU):
            layers[-1][2] = True
        else:
            raise TypeError(f"unsupported layer {type(layer).__name__}")
    return [tuple(x) for x in layers]


def _mlp(layers, x: np.ndarray) -> np.ndarray:
    for W, b, relu in layers:
        x = x @ W + b
        if relu:
            x = np.maximum(x, 0.0)
    return x


class NumpyACRKNStep:
    """``step(x (B, nx), u (B, d_a)) -> (B, nx)`` on numpy float64 copies of the weights."""

    def __init__(self, model: ACRKN) -> None:
        n = 2 * model.config.lod
        self.n = n
        norm = model.normalizer
        f64 = lambda t: t.detach().double().numpy().copy()  # noqa: E731
        self.act_mean, self.act_std = f64(norm.act_mean), f64(norm.act_std)
        self.diff_mean, self.diff_std = f64(norm.obs_diff_mean), f64(norm.obs_diff_std)
        self.A_k = f64(dense_basis(model))  # (K, n, n)
        self.A_k_flat = self.A_k.reshape(-1, n)  # (K n, n): one matmul gives every A_k z
        self.coef_W, self.coef_b = f64(model.transition.coefficients.weight).T, f64(model.transition.coefficients.bias)
        self.decoder = _mlp_layers(model.decoder)
        ctrl = model.control
        self.control_kind = None if ctrl is None else ctrl.kind
        if self.control_kind == "nonlinear":
            self.control = _mlp_layers(ctrl.net)
        elif self.control_kind == "linear":
            self.control_W = f64(ctrl.net.weight).T  # (d_a, n)
        elif self.control_kind == "locally_linear":
            self.ll_basis = f64(ctrl.basis)  # (K, n, d_a)
            self.ll_W, self.ll_b = f64(ctrl.coefficients.weight).T, f64(ctrl.coefficients.bias)

    @staticmethod
    def _softmax(logits: np.ndarray) -> np.ndarray:
        e = np.exp(logits - logits.max(axis=-1, keepdims=True))
        return e / e.sum(axis=-1, keepdims=True)

    def _control(self, z: np.ndarray, u_n: np.ndarray) -> np.ndarray:
        if self.control_kind is None:
            return 0.0
        if self.control_kind == "nonlinear":
            return _mlp(self.control, u_n)
        if self.control_kind == "linear":
            return u_n @ self.control_W
        beta = self._softmax(z @ self.ll_W + self.ll_b)  # (B, K)
        return np.einsum("bk,kna,ba->bn", beta, self.ll_basis, u_n)

    def __call__(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        n = self.n
        z, mem = x[:, :n], x[:, n:]
        alpha = self._softmax(z @ self.coef_W + self.coef_b)  # (B, K)
        Akz = (z @ self.A_k_flat.T).reshape(len(z), -1, n)  # (B, K, n)
        z_next = np.einsum("bk,bkn->bn", alpha, Akz) + self._control(z, (u - self.act_mean) / self.act_std)
        mem_next = mem + _mlp(self.decoder, z_next) * self.diff_std + self.diff_mean
        return np.concatenate([z_next, mem_next], axis=1)
