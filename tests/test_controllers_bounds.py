"""Actuator / rate bounds are active when they should be and never exceeded; soft output bounds."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controllers import (
    ILQR,
    OSQPMPC,
    Bounds,
    ILQRConfig,
    QPConfig,
    TorchDynamics,
    TrackingCost,
    output_violation,
)

DT = 0.1


def double_integrator(n: int = 1) -> TorchDynamics:
    """n independent double integrators: x = [q (n), qd (n)], u = qdd (n), y = q."""

    def step(x, u):
        qd = x[:, n:] + DT * u
        return torch.cat([x[:, :n] + DT * qd, qd], dim=1)

    return TorchDynamics(step, lambda x: x[:, :n], 2 * n, n, n)


def _solvers(dyn, T, bounds):
    return {
        "ilqr": ILQR(dyn, T, bounds, ILQRConfig(max_iterations=300)),
        "condensed": OSQPMPC(dyn, T, bounds, QPConfig("condensed", sqp_iterations=3)),
        "sparse": OSQPMPC(dyn, T, bounds, QPConfig("sparse", sqp_iterations=3)),
    }


@pytest.mark.parametrize("name", ["ilqr", "condensed", "sparse"])
def test_far_reference_saturates_first_actions(name):
    dyn, T = double_integrator(), 15
    bounds = Bounds([-1.0], [2.0])
    cost = TrackingCost([1.0], 1e-3).build(np.full((T, 1), 100.0), action_dim=1)
    sol = _solvers(dyn, T, bounds)[name].solve(np.zeros(2), cost)
    # on the bound: exactly for box-DDP, to OSQP's tolerance (eps 1e-5) for the QP
    np.testing.assert_allclose(sol.actions[:5, 0], 2.0, atol=0 if name == "ilqr" else 1e-4)
    assert np.all(sol.actions <= 2.0) and np.all(sol.actions >= -1.0)


@pytest.mark.parametrize("name", ["ilqr", "condensed", "sparse"])
def test_rate_bound_is_active_from_the_previous_action(name):
    dyn, T = double_integrator(), 10
    bounds = Bounds([-1.0], [1.0], rate_max=[0.2])
    cost = TrackingCost([1.0], 1e-3).build(np.full((T, 1), 100.0), u_prev=[-0.5])
    sol = _solvers(dyn, T, bounds)[name].solve(np.zeros(2), cost)
    # ramps up at the rate limit from u_prev = -0.5, then saturates at 1
    expected = np.minimum(-0.5 + 0.2 * np.arange(1, T + 1), 1.0)
    np.testing.assert_allclose(sol.actions[:, 0], expected, atol=1e-12 if name == "ilqr" else 1e-4)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    high=st.floats(0.05, 3.0),
    rate=st.floats(0.02, 1.0),
    ref_scale=st.floats(0.1, 50.0),
)
def test_random_problems_never_exceed_bounds(seed, high, rate, ref_scale):
    rng = np.random.default_rng(seed)
    dyn, T = double_integrator(2), 8
    low = -high * rng.uniform(0.2, 1.0, 2)
    bounds = Bounds(low, np.full(2, high), rate_max=np.full(2, rate))
    u_prev = rng.uniform(-2, 2, 2)  # may lie outside the actuator range
    cost = TrackingCost([1.0, 2.0], 1e-2, 1e-2).build(ref_scale * rng.normal(size=(T, 2)), u_prev=u_prev)
    x0 = rng.normal(size=4)
    for solver in _solvers(dyn, T, bounds).values():
        us = solver.solve(x0, cost).actions
        assert np.isfinite(us).all()
        assert (us >= bounds.action_low).all() and (us <= bounds.action_high).all()
        # first step: the rate window around u_prev, clipped into the actuator range
        lo0, hi0 = bounds.first_window(u_prev)
        assert (us[0] >= lo0 - 1e-12).all() and (us[0] <= hi0 + 1e-12).all()
        assert (np.abs(np.diff(us, axis=0)) <= rate + 1e-9).all()


@pytest.mark.parametrize("name", ["ilqr", "condensed", "sparse"])
def test_soft_output_bound_reports_violation_and_slack_weight_works(name):
    dyn, T = double_integrator(), 15
    cost = TrackingCost([10.0], 1e-3).build(np.full((T, 1), 2.0), action_dim=1)
    violations = []
    for rho in (1e1, 1e3, 1e5):
        bounds = Bounds([-5.0], [5.0], output_low=[-1.0], output_high=[1.0], slack_quadratic=rho)
        solver = _solvers(dyn, T, bounds)[name]
        if name != "ilqr":
            solver = OSQPMPC(dyn, T, bounds, QPConfig(name, sqp_iterations=3, eps_abs=1e-8, eps_rel=1e-8))
        sol = solver.solve(np.zeros(2), cost)
        reported = sol.output_violation
        assert reported == pytest.approx(float(output_violation(bounds, sol.outputs).max()), abs=1e-12)
        violations.append(reported)
    # reference beyond the bound: the bound is violated a little, less with a larger slack weight
    assert violations[0] > violations[1] > violations[2] > 0
    # a static compromise 10 (y-2)^2 + rho v^2 would give v = 10 / (10 + rho): 0.5 and 1e-4
    # (the transient overshoots a little, hence the ranges)
    assert 0.4 < violations[0] < 0.7
    assert violations[2] < 1e-3


def test_ilqr_and_qp_agree_with_soft_bounds():
    dyn, T = double_integrator(), 15
    bounds = Bounds([-1.0], [1.0], rate_max=[0.3], output_low=[-1.0], output_high=[1.0])
    cost = TrackingCost([10.0], 1e-3, 1e-2).build(np.full((T, 1), 2.0), action_dim=1)
    ilqr = ILQR(dyn, T, bounds, ILQRConfig(max_iterations=200)).solve(np.zeros(2), cost)
    qp = OSQPMPC(dyn, T, bounds, QPConfig(sqp_iterations=5, eps_abs=1e-9, eps_rel=1e-9, polish=True))
    qp = qp.solve(np.zeros(2), cost)
    assert qp.cost == pytest.approx(ilqr.cost, rel=1e-6)
    np.testing.assert_allclose(qp.actions, ilqr.actions, atol=1e-4)
