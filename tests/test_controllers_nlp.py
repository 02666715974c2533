"""iLQR and the SQP on OSQP reach the CasADi/IPOPT optimum of small nonlinear problems.

The dynamics are written twice, in torch and in CasADi, with the same formulas; the active
bounds (actuator, rate, soft output) make the problems genuinely constrained.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import torch

from controllers import (
    ILQR,
    OSQPMPC,
    Bounds,
    CasadiNLP,
    ILQRConfig,
    QPConfig,
    TorchDynamics,
    TrackingCost,
    evaluate_cost,
    rollout,
)

DT, T = 0.05, 30
REL_COST_TOL = 1e-6  # relative cost gap to IPOPT (observed ~1e-9 .. 1e-12)


def _pendulum():
    def step(x, u):
        om2 = x[:, 1] + DT * (-9.81 * torch.sin(x[:, 0]) - 0.1 * x[:, 1] + u[:, 0])
        return torch.stack([x[:, 0] + DT * om2, om2], dim=1)

    xs, us = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    om2 = xs[1] + DT * (-9.81 * ca.sin(xs[0]) - 0.1 * xs[1] + us[0])
    f = ca.Function("f", [xs, us], [ca.vertcat(xs[0] + DT * om2, om2)])
    h = ca.Function("h", [xs], [xs[0]])
    return TorchDynamics(step, lambda x: x[:, :1], 2, 1, 1), f, h


def _mlp(nx=3, nu=2, hidden=8, seed=0):
    rng = np.random.default_rng(seed)
    W1, b1 = rng.normal(size=(hidden, nx + nu)) * 0.8, rng.normal(size=hidden) * 0.3
    W2 = rng.normal(size=(nx, hidden)) * 0.3
    W1t, b1t, W2t = (torch.from_numpy(a) for a in (W1, b1, W2))

    def step(x, u):
        return x + DT * torch.tanh(torch.cat([x, u], dim=-1) @ W1t.T + b1t) @ W2t.T * 10

    xs, us = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    nxt = xs + DT * ca.mtimes(W2, ca.tanh(ca.mtimes(W1, ca.vertcat(xs, us)) + b1)) * 10
    f = ca.Function("f", [xs, us], [nxt])
    h = ca.Function("h", [xs], [xs[:2]])
    return TorchDynamics(step, lambda x: x[:, :2], nx, nu, 2), f, h


# name: (system, bounds, target, x0, relative cost tolerance iLQR, the same for the SQP)
CASES = {
    "pendulum_box": (_pendulum, Bounds([-5.0], [5.0]), [1.0], None, 1e-6, 1e-6),
    "pendulum_rate_soft": (
        _pendulum,
        Bounds([-5.0], [5.0], rate_max=[0.5], output_low=[-0.5], output_high=[0.8]),
        [1.0],
        None,
        1e-6,
        1e-6,
    ),
    # strongly nonlinear tanh model: from a cold start the Gauss-Newton SQP converges only
    # linearly (and OSQP needs many iterations), so the SQP is checked from iLQR's plan: the
    # optimum must be a fixed point of the SQP (same problem), tol_qp None.
    "mlp_rate_soft": (
        _mlp,
        Bounds([-1, -1], [1, 1], rate_max=[0.4, 0.4], output_low=[-0.6, -1], output_high=[0.6, 1], slack_quadratic=1e3),
        [0.8, -0.6],
        [0.3, 0.0, -0.2],
        1e-6,
        None,
    ),
}


@pytest.mark.parametrize("name", list(CASES))
def test_ilqr_and_qp_reach_the_ipopt_optimum(name):
    make, bounds, target, x0, tol_ilqr, tol_qp = CASES[name]
    dyn, f, h = make()
    x0 = np.zeros(dyn.state_dim) if x0 is None else np.asarray(x0)
    weights = TrackingCost(np.full(dyn.output_dim, 10.0), 0.01, 0.01)
    cost = weights.build(np.tile(target, (T, 1)), action_dim=dyn.action_dim)
    ref = CasadiNLP(f, h, T, bounds).solve(x0, cost)
    assert ref.status.value == "converged"
    # the shared cost function agrees with IPOPT's own objective at IPOPT's solution
    assert abs(ref.cost - ref.info["ipopt_objective"]) <= 1e-6 * ref.cost
    ilqr = ILQR(dyn, T, bounds, ILQRConfig(max_iterations=300)).solve(x0, cost)
    assert ilqr.status.value == "converged"
    qp_config = QPConfig(
        sqp_iterations=30,
        eps_abs=1e-7,
        eps_rel=1e-7,
        max_iter=4000,
        polish=True,
        step_tolerance=1e-8,
        line_search=(1.0, 0.5, 0.25, 0.1, 0.0),
    )
    qp = OSQPMPC(dyn, T, bounds, qp_config)
    if tol_qp is None:
        qp, tol_qp = qp.solve(x0, cost, warm_start=ilqr.actions), 1e-6
        assert qp.status.value == "converged"
    else:
        qp = qp.solve(x0, cost)
    for sol, tol in ((ilqr, tol_ilqr), (qp, tol_qp)):
        assert sol.cost <= ref.cost * (1 + tol)
        assert sol.cost >= ref.cost * (1 - 1e-6)  # nobody beats a converged IPOPT
        # the reported cost is the cost of the reported plan
        _, ys = rollout(dyn, x0, sol.actions[None])
        assert sol.cost == pytest.approx(float(evaluate_cost(cost, bounds, ys, sol.actions[None])[0]), rel=1e-12)


@pytest.mark.parametrize("form", ["condensed", "sparse"])
def test_qp_with_exact_l1_slack_penalty_matches_ipopt(form):
    """slack_linear > 0 (split slacks s+, s- >= 0 in the QP): non-smooth, so QP only."""
    dyn, f, h = _pendulum()
    bounds = Bounds([-5.0], [5.0], output_low=[-0.5], output_high=[0.8], slack_linear=100.0)
    cost = TrackingCost([10.0], 0.01, 0.01).build(np.full((T, 1), 1.0), action_dim=1)
    ref = CasadiNLP(f, h, T, bounds).solve(np.zeros(2), cost)
    config = QPConfig(form=form, sqp_iterations=30, eps_abs=1e-8, eps_rel=1e-8, polish=True)
    qp = OSQPMPC(dyn, T, bounds, config).solve(np.zeros(2), cost)
    assert ref.output_violation < 1e-6  # the exact penalty keeps the bound (rho1 large enough)
    assert qp.cost == pytest.approx(ref.cost, rel=1e-6)
    assert qp.output_violation < 1e-4
