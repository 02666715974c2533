"""iLQR and the QP on linear-quadratic problems against independent numpy references.

References: the finite-horizon discrete Riccati recursion (time-varying gains), and for the
full cost (reference, feed-forward, rate, terminal weight) the dense least-squares solution of
the stacked problem. No bound is active (bounds at +-1e6).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from controllers import ILQR, OSQPMPC, Bounds, ILQRConfig, QPConfig, TorchDynamics, TrackingCost

NX, NU, NY, T = 4, 2, 3, 12
TIGHT_QP = dict(eps_abs=1e-10, eps_rel=1e-10, polish=True, max_iter=20000)


def _system(seed: int = 0):
    rng = np.random.default_rng(seed)
    A = np.eye(NX) + 0.1 * rng.normal(size=(NX, NX))  # mildly unstable
    B = rng.normal(size=(NX, NU)) * 0.3
    C = rng.normal(size=(NY, NX))
    At, Bt, Ct = (torch.from_numpy(M) for M in (A, B, C))
    dyn = TorchDynamics(lambda x, u: x @ At.T + u @ Bt.T, lambda x: x @ Ct.T, NX, NU, NY)
    return A, B, C, dyn, rng


def _riccati(A, B, Q, QT, R):
    """u_k = -K_k x_k minimising sum_{k<T} u'Ru + sum_{1<=k<=T} x'Q_k x (Q_T = QT)."""
    P = QT
    gains = []
    for k in range(T - 1, -1, -1):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        gains.append(K)
        P = (Q if k > 0 else 0 * Q) + A.T @ P @ (A - B @ K)
    return gains[::-1]


def _wide():
    return Bounds(-1e6 * np.ones(NU), 1e6 * np.ones(NU))


def test_riccati_solution_is_reproduced():
    A, B, C, dyn, rng = _system()
    w, wT, r = rng.uniform(1, 3, NY), rng.uniform(5, 9, NY), rng.uniform(0.1, 0.5, NU)
    gains = _riccati(A, B, C.T @ np.diag(w) @ C, C.T @ np.diag(wT) @ C, np.diag(r))
    x0 = rng.normal(size=NX)
    x, u_ref = x0.copy(), []
    for K in gains:
        u_ref.append(-K @ x)
        x = A @ x + B @ u_ref[-1]
    u_ref = np.array(u_ref)
    cost = TrackingCost(w, effort_weight=r, terminal_weight=wT).build(np.zeros((T, NY)), action_dim=NU)
    ilqr = ILQR(dyn, T, _wide(), ILQRConfig(cost_tolerance=1e-14)).solve(x0, cost)
    scale = np.abs(u_ref).max()
    # iLQR is exact Newton on an LQ problem: equal to rounding
    np.testing.assert_allclose(ilqr.actions, u_ref, atol=1e-9 * scale, rtol=0)
    for form in ("condensed", "sparse"):
        qp = OSQPMPC(dyn, T, _wide(), QPConfig(form=form, **TIGHT_QP)).solve(x0, cost)
        # OSQP (ADMM + polishing) at eps 1e-10
        np.testing.assert_allclose(qp.actions, u_ref, atol=1e-6 * scale, rtol=0)
        assert qp.info["osqp_status"] == "solved"


def _dense_least_squares(A, B, C, x0, cost):
    """Stack y = Phi x0 + Gamma U and solve the full quadratic cost as weighted least squares."""
    Gam = np.zeros((T * NY, T * NU))
    off = np.zeros(T * NY)
    for k in range(T):  # y_{k+1} = C (A^{k+1} x0 + sum_{j<=k} A^{k-j} B u_j)
        off[k * NY : (k + 1) * NY] = C @ np.linalg.matrix_power(A, k + 1) @ x0
        for j in range(k + 1):
            Gam[k * NY : (k + 1) * NY, j * NU : (j + 1) * NU] = C @ np.linalg.matrix_power(A, k - j) @ B
    D = np.eye(T * NU) - np.eye(T * NU, k=-NU)  # (D U)_k = u_k - u_{k-1}
    d0 = np.zeros(T * NU)
    d0[:NU] = cost.u_prev
    sw = np.sqrt(cost.y_weight.ravel())
    su = np.sqrt(np.tile(cost.u_weight, T))
    sd = np.sqrt(np.tile(cost.du_weight, T))
    M = np.vstack([sw[:, None] * Gam, su[:, None] * np.eye(T * NU), sd[:, None] * D])
    rhs = np.concatenate([sw * (cost.y_ref.ravel() - off), su * cost.u_ref.ravel(), sd * d0])
    return np.linalg.lstsq(M, rhs, rcond=None)[0].reshape(T, NU)


@pytest.mark.parametrize("form", ["condensed", "sparse"])
def test_full_cost_matches_dense_least_squares(form):
    A, B, C, dyn, rng = _system(seed=3)
    weights = TrackingCost(
        rng.uniform(1, 3, NY), rng.uniform(0.1, 0.3, NU), rng.uniform(0.2, 1.0, NU), rng.uniform(4, 8, NY)
    )
    cost = weights.build(rng.normal(size=(T, NY)), rng.normal(size=(T, NU)), rng.normal(size=NU))
    x0 = rng.normal(size=NX)
    ref = _dense_least_squares(A, B, C, x0, cost)
    scale = np.abs(ref).max()
    ilqr = ILQR(dyn, T, _wide(), ILQRConfig(cost_tolerance=1e-14)).solve(x0, cost)
    np.testing.assert_allclose(ilqr.actions, ref, atol=1e-9 * scale, rtol=0)
    qp = OSQPMPC(dyn, T, _wide(), QPConfig(form=form, **TIGHT_QP)).solve(x0, cost)
    np.testing.assert_allclose(qp.actions, ref, atol=1e-6 * scale, rtol=0)
    assert abs(qp.cost - ilqr.cost) <= 1e-8 * abs(ilqr.cost)
