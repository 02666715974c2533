"""The compiled iLQR backward pass against the numpy sweep it replaces (the reference).

Every branch of the sweep is exercised: no bound active, actuator bounds active (the box QP),
rate bounds active (the clamped gains that follow the previous action), and a Hessian that needs
regularisation; whole solves must give the same plans, costs and iteration counts to 1e-9.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controllers import ILQR, Bounds, ILQRConfig, TorchDynamics, TrackingCost, ilqr_kernels

pytestmark = pytest.mark.skipif(not ilqr_kernels.compiled_available(), reason="numba switched off or missing")

DT = 0.1


def _pendulums(n: int = 2) -> TorchDynamics:
    """n coupled damped pendulums (nonlinear, so the linearisation changes along the plan)."""

    def step(x, u):
        q, qd = x[:, :n], x[:, n:]
        coupling = torch.roll(q, 1, dims=1) - q
        qdd = -3.0 * torch.sin(q) - 0.2 * qd + 0.5 * coupling + u
        qd = qd + DT * qdd
        return torch.cat([q + DT * qd, qd], dim=1)

    return TorchDynamics(step, lambda x: x, 2 * n, n, 2 * n)


def _both(bounds: Bounds, iterations: int, T: int = 10):
    dyn = _pendulums()
    return [ILQR(dyn, T, bounds, ILQRConfig(max_iterations=iterations, compiled=c)) for c in (True, False)]


def _assert_same(a, b):
    np.testing.assert_allclose(a.actions, b.actions, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(a.states, b.states, rtol=1e-9, atol=1e-9)
    assert a.cost == pytest.approx(b.cost, rel=1e-9, abs=1e-12)
    assert (a.iterations, a.status) == (b.iterations, b.status)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    high=st.floats(0.2, 5.0),
    rate=st.one_of(st.none(), st.floats(0.05, 1.0)),
    ref_scale=st.floats(0.1, 3.0),
    iterations=st.integers(1, 8),
)
def test_compiled_and_numpy_sweeps_plan_the_same(seed, high, rate, ref_scale, iterations):
    rng = np.random.default_rng(seed)
    T = 10
    rate_max = None if rate is None else np.full(2, rate)
    bounds = Bounds(-np.full(2, high), np.full(2, high), rate_max=rate_max)
    y_ref = ref_scale * rng.normal(size=(T, 4))
    cost = TrackingCost([10.0, 10.0, 0.1, 0.1], 1e-2, 1e-1).build(y_ref, u_prev=rng.uniform(-high, high, 2))
    x0 = rng.normal(size=4) * 0.5
    compiled, reference = _both(bounds, iterations)
    _assert_same(compiled.solve(x0, cost), reference.solve(x0, cost))


def test_each_branch_of_the_sweep_is_taken_and_agrees():
    """A far reference saturates the actuators (box QP, gains 0 at a bound); a tight rate bound
    holds actions at its edge (gains that follow the previous action); both agree exactly."""
    T = 10
    cost = TrackingCost([10.0, 10.0, 0.1, 0.1], 1e-3).build(np.full((T, 4), 3.0), u_prev=np.zeros(2))
    for bounds in (Bounds([-1.0, -1.0], [1.0, 1.0]), Bounds([-5.0, -5.0], [5.0, 5.0], rate_max=[0.1, 0.3])):
        compiled, reference = _both(bounds, 5)
        a, b = compiled.solve(np.zeros(4), cost), reference.solve(np.zeros(4), cost)
        _assert_same(a, b)
        if bounds.rate_max is None:
            assert np.isclose(np.abs(a.actions), 1.0).any()  # at an actuator bound
        else:
            assert np.isclose(np.abs(np.diff(np.vstack([np.zeros(2), a.actions]), axis=0)), [0.1, 0.3]).any()


def test_a_hessian_that_is_not_positive_definite_is_refused_by_both():
    """``Q_uu + mu I`` with a negative curvature: both sweeps refuse it (the solver then raises
    the regularisation), and a kernel call with ``mu`` large enough succeeds."""
    nx, nu, T = 2, 1, 3
    F = np.zeros((T, nx, nx + nu))
    F[:, :, :nx] = np.eye(nx)
    l_ext = np.zeros((T, nx, nx + nu + 1))
    luu = np.array([[-1.0]])  # negative effort curvature
    zeros = np.zeros((T, nu))
    lo, hi = np.full((T, nu), -np.inf), np.full((T, nu), np.inf)
    edge = np.zeros((T, 2, nu), dtype=bool)
    args = (F, l_ext, zeros, zeros, luu, np.zeros((nu, nu)), lo, hi, edge)
    assert not ilqr_kernels.backward_pass(*args, 0.5, nx)[0]
    ok, ks, Ks, _, _ = ilqr_kernels.backward_pass(*args, 2.0, nx)
    assert ok and np.isfinite(ks).all() and Ks.shape == (T, nu, nx + nu)


def test_compiled_true_needs_numba(monkeypatch):
    monkeypatch.setattr(ilqr_kernels, "_NUMBA", False)
    with pytest.raises(ValueError, match="numba"):
        ILQR(_pendulums(), 5, Bounds([-1.0, -1.0], [1.0, 1.0]), ILQRConfig(compiled=True))
    assert not ILQR(_pendulums(), 5, Bounds([-1.0, -1.0], [1.0, 1.0])).compiled
