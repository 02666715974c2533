"""The ac-RKN planning step as CasADi functions, from the trained weights (for IPOPT).

Reproduces :class:`acrkn_mpc.dynamics.ACRKNDynamics` exactly (same formulas, float64 copies of
the weights): with ``x = [z (2m) ; mem (d_o)]`` and ``u`` the physical action (d_a,),

    u_n     = (u - act_mean) / act_std
    alpha   = softmax(W z + c)                       (K,)
    z'      = sum_k alpha_k A_k z + b(u_n, z)        A_k dense incl. identity (dense_basis)
    mem'    = mem + dec(z') * obs_diff_std + obs_diff_mean

``b`` is the control model: a ReLU MLP ("nonlinear", ``relu = fmax(h, 0)``), ``W_b u_n``
("linear"), ``sum_k beta_k(z) B_k u_n`` with ``beta = softmax(W_b z + c_b)`` ("locally_linear"),
or zero (no control model). The banded ``A_k`` are stored as sparse constants (structural zeros
dropped), so the expression graph is O(K m w) and not O(K m^2).

:func:`acrkn_smoothed_step_function` is the same step with every ReLU replaced by the softplus
``log(1 + exp(s h)) / s`` of sharpness ``s`` (an input): a smooth problem that tends to the
model's as ``s`` grows (at most ``log 2 / s`` from the ReLU per unit), for IPOPT by continuation
in ``s``, since IPOPT's Newton steps cycle at the ReLU kinks (docs/notebook/2026-12-mpc-optimality.md).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import casadi as ca
import numpy as np
import torch
from torch import nn

from learned_models.acrkn import ACRKN
from learned_models.acrkn_numpy import dense_basis


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().to(torch.float64).cpu().numpy().copy()


def _const(a: np.ndarray) -> ca.DM:
    """A (sparse where it has zeros) CasADi constant matrix."""
    return ca.sparsify(ca.DM(np.atleast_2d(a)))


def _softmax(a: ca.SX) -> ca.SX:
    e = ca.exp(a - ca.mmax(a))  # the shift cancels exactly; it only prevents overflow
    return e / ca.sum1(e)


def softplus(h: ca.SX, sharpness: ca.SX) -> ca.SX:
    """``log(1 + exp(s h)) / s``, written ``max(h, 0) + log1p(exp(-s |h|)) / s`` (no overflow)."""
    return ca.fmax(h, 0) + ca.log1p(ca.exp(-sharpness * ca.fabs(h))) / sharpness


def mlp_expression(net: nn.Module, h: ca.SX, sharpness: ca.SX | None = None) -> ca.SX:
    """A Linear/ReLU ``nn.Sequential`` applied to the column ``h (d_in, 1)`` -> ``(d_out, 1)``;
    with ``sharpness`` each ReLU is the softplus of that sharpness.

    Raises:
        TypeError: ``net`` is not an ``nn.Sequential`` or holds another kind of layer.
    """
    if not isinstance(net, nn.Sequential):
        raise TypeError(f"expected a Linear/ReLU nn.Sequential in a CasADi MLP export, got {type(net).__name__}")
    for layer in net:
        if isinstance(layer, nn.Linear):
            h = ca.mtimes(_const(_np(layer.weight)), h)
            if layer.bias is not None:
                h = h + ca.DM(_np(layer.bias))
        elif isinstance(layer, nn.ReLU):
            h = ca.fmax(h, 0) if sharpness is None else softplus(h, sharpness)
        else:
            raise TypeError(f"unsupported layer {type(layer).__name__} in a CasADi MLP export")
    return h


def _control_expression(model: ACRKN, z: ca.SX, u_n: ca.SX, sharpness: ca.SX | None) -> ca.SX | None:
    ctrl = model.control
    if ctrl is None:
        return None
    if ctrl.kind == "nonlinear":
        return mlp_expression(ctrl.net, u_n, sharpness)
    if ctrl.kind == "linear":
        if not isinstance(ctrl.net, nn.Linear):
            raise TypeError(f"a linear control model holds an nn.Linear, got {type(ctrl.net).__name__}")
        return ca.mtimes(ca.DM(_np(ctrl.net.weight)), u_n)
    basis = _np(ctrl.basis)  # (K, n, d_a)
    beta = _softmax(ca.mtimes(ca.DM(_np(ctrl.coefficients.weight)), z) + ca.DM(_np(ctrl.coefficients.bias)))
    Bu = ca.horzcat(*[ca.mtimes(ca.DM(basis[k]), u_n) for k in range(basis.shape[0])])  # (n, K)
    return ca.mtimes(Bu, beta)


def _step_expression(model: ACRKN, x: ca.SX, u: ca.SX, sharpness: ca.SX | None = None) -> ca.SX:
    m = model.config.lod
    n = 2 * m
    z, mem = x[:n], x[n:]
    norm = model.normalizer
    u_n = (u - ca.DM(_np(norm.act_mean))) / ca.DM(_np(norm.act_std))
    tr = model.transition
    alpha = _softmax(ca.mtimes(ca.DM(_np(tr.coefficients.weight)), z) + ca.DM(_np(tr.coefficients.bias)))
    A_k = _np(dense_basis(model))  # (K, n, n)
    Akz = ca.horzcat(*[ca.mtimes(_const(A_k[k]), z) for k in range(A_k.shape[0])])  # (n, K)
    z_next = ca.mtimes(Akz, alpha)
    b = _control_expression(model, z, u_n, sharpness)
    if b is not None:
        z_next = z_next + b
    diff = mlp_expression(model.decoder, z_next, sharpness)
    mem_next = mem + diff * ca.DM(_np(norm.obs_diff_std)) + ca.DM(_np(norm.obs_diff_mean))
    return ca.vertcat(z_next, mem_next)


def _frozen(model: ACRKN) -> ACRKN:
    """A float64 eval copy: sums such as ``I + A_k`` must be formed in float64 (as the adapter does)."""
    if not isinstance(model, ACRKN):
        raise TypeError(f"a CasADi export needs an ACRKN model, got {type(model).__name__}")
    return copy.deepcopy(model).double().eval()


def acrkn_step_function(model: ACRKN) -> ca.Function:
    """``casadi.Function('f', [x (nx,), u (d_a,)], [x_next (nx,)])`` of the planning step.

    Args:
        model: a trained ac-RKN (read only; its weights are copied as float64 constants).

    Returns:
        The step of :class:`~acrkn_mpc.dynamics.ACRKNDynamics`, ``nx = 2 lod + obs_dim``, in
        physical action units; SX-based, so CasADi's AD (and IPOPT's exact Hessian) apply.
    """
    model = _frozen(model)
    with torch.no_grad():
        nx = 2 * model.config.lod + model.obs_dim
        x, u = ca.SX.sym("x", nx), ca.SX.sym("u", model.act_dim)
        return ca.Function("f", [x, u], [_step_expression(model, x, u)], ["x", "u"], ["x_next"])


def acrkn_smoothed_step_function(model: ACRKN) -> ca.Function:
    """``casadi.Function('f_smooth', [x, u, sharpness (1,)], [x_next])``: the planning step with
    every ReLU (decoder and control model) replaced by the softplus of the given sharpness.

    Not the model the MPC plans with, but a smooth problem close to it: IPOPT can converge on it,
    and its plan is then scored on the real model (``scripts/mpc_optimality.py``).
    """
    model = _frozen(model)
    with torch.no_grad():
        nx = 2 * model.config.lod + model.obs_dim
        x, u, s = ca.SX.sym("x", nx), ca.SX.sym("u", model.act_dim), ca.SX.sym("sharpness")
        return ca.Function(
            "f_smooth", [x, u, s], [_step_expression(model, x, u, s)], ["x", "u", "sharpness"], ["x_next"]
        )


def acrkn_output_function(model: ACRKN, output_index: Sequence[int] | None = None) -> ca.Function:
    """``casadi.Function('h', [x (nx,)], [y (ny,)])``: the memory entries ``output_index``
    (default: the whole observation), like ``ACRKNDynamics(model, output_index).output``."""
    model = _frozen(model)
    n_z = 2 * model.config.lod
    index = list(range(model.obs_dim)) if output_index is None else [int(i) for i in output_index]
    x = ca.SX.sym("x", n_z + model.obs_dim)
    return ca.Function("h", [x], [x[[n_z + i for i in index]]], ["x"], ["y"])
