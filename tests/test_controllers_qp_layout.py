"""The condensed QP layout against a plain condensing written out here: random affine models,
with and without the structure a model can declare (accumulator columns, outputs that are
states), with and without soft output bounds, horizons that are and are not a multiple of the
Hessian's chunk."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import Bounds, ProblemError, TrackingCost
from controllers.problem import LinearizedDynamics
from controllers.qp_layout import CondensedLayout, effort_hessian

NX, NU, NY = 8, 2, 3


def _plain_condensing(lin: LinearizedDynamics, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``G`` and ``y0`` of ``y = G u + y0`` by the textbook recursion on the full matrices."""
    T = lin.A.shape[0]
    M, e = np.zeros((NX, T * NU)), x0.copy()
    G, y0 = np.zeros((T, NY, T * NU)), np.zeros((T, NY))
    for k in range(T):
        M = lin.A[k] @ M
        M[:, k * NU : (k + 1) * NU] += lin.B[k]
        e = lin.A[k] @ e + lin.c[k]
        G[k], y0[k] = lin.C[k] @ M, lin.C[k] @ e + lin.d[k]
    return G, y0


def _problem(T: int, accumulators: int, selected: bool, soft: str | None, seed: int):
    g = np.random.default_rng(seed)
    A = g.normal(size=(T, NX, NX)) * 0.5
    n = NX - accumulators
    A[:, :, n:] = 0.0
    A[:, n:, n:] = np.eye(accumulators)
    index = g.choice(NX, NY, replace=False) if selected else None
    if selected:
        C = np.zeros((T, NY, NX))
        C[:, np.arange(NY), index] = 1.0
    else:
        C = g.normal(size=(T, NY, NX))
    B, c, d = g.normal(size=(T, NX, NU)), g.normal(size=(T, NX)), g.normal(size=(T, NY))
    lin = LinearizedDynamics(A, B, c, C, d, np.zeros((T, NX)), np.zeros((T, NY)))
    soft_kw = {}
    if soft:
        soft_kw = {"output_low": [-1, -np.inf, -1], "output_high": [1, np.inf, 1], "slack_linear": float(soft == "l1")}
    bounds = Bounds(np.full(NU, -1.0), np.full(NU, 1.0), rate_max=np.full(NU, 0.3), **soft_kw)
    weights = TrackingCost(g.uniform(1, 10, NY), np.full(NU, 1e-2), np.full(NU, 1e-1))
    cost = weights.build(g.normal(size=(T, NY)), u_prev=g.normal(size=NU) * 0.1)
    return lin, bounds, cost, g.normal(size=NX), index


@pytest.mark.parametrize("T", [1, 4, 7, 9])
@pytest.mark.parametrize("accumulators", [0, 3])
@pytest.mark.parametrize("selected", [False, True])
@pytest.mark.parametrize("soft", [None, "quadratic", "l1"])
def test_condensed_layout_equals_the_plain_condensing(T, accumulators, selected, soft):
    seed = T * 100 + accumulators * 10 + selected
    lin, bounds, cost, x0, index = _problem(T, accumulators, selected, soft, seed)
    layout = CondensedLayout(T, NX, NU, NY, bounds, accumulators, index)
    G, y0 = layout.condense(lin, x0)
    G_ref, y0_ref = _plain_condensing(lin, x0)
    np.testing.assert_allclose(G, G_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(y0, y0_ref, rtol=1e-12, atol=1e-12)
    G2 = G_ref.reshape(T * NY, -1)
    P_ref = 2 * G2.T @ (cost.y_weight.reshape(-1, 1) * G2) + effort_hessian(cost)
    iu, ju = np.triu_indices(T * NU)
    np.testing.assert_allclose(layout._hessian_upper(G, cost)[iu, ju], P_ref[iu, ju], rtol=1e-12, atol=1e-11)
    # the QP data against the layout told nothing (which multiplies by C and by every column)
    told_nothing = CondensedLayout(T, NX, NU, NY, bounds)
    for got, want in zip(layout.values(lin, cost, x0), told_nothing.values(lin, cost, x0), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-11)


def test_condensed_layout_rejects_more_accumulators_than_states():
    with pytest.raises(ValueError, match="accumulators"):
        CondensedLayout(4, NX, NU, NY, Bounds(np.full(NU, -1.0), np.full(NU, 1.0)), accumulators=NX)


def test_condensed_layout_refuses_a_C_other_than_the_declared_selection():
    lin, bounds, _, x0, index = _problem(5, 3, True, None, seed=1)
    layout = CondensedLayout(5, NX, NU, NY, bounds, 3, index)
    C = lin.C.copy()
    C[2, 0, index[0]] = 0.5
    with pytest.raises(ProblemError, match="output_state_index"):
        layout.condense(LinearizedDynamics(lin.A, lin.B, lin.c, C, lin.d, lin.f, lin.y), x0)
