"""The box-QP solver of the iLQR backward pass against exhaustive active-set enumeration.

For n <= 5 every assignment of each component to {free, at lower, at upper} is tried: the
free part solves its linear system, an assignment counts if the result is feasible, and the
lowest value over the feasible ones is the exact minimum (3^n candidates). ``box_qp`` must
reach it, report the free set that the KKT conditions give, and fail cleanly on an indefinite
Hessian.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from controllers.boxqp import box_qp


def _exhaustive(H, g, lower, upper):
    n, best, best_x = g.size, np.inf, None
    for states in itertools.product((0, 1, 2), repeat=n):  # 0 free, 1 at lower, 2 at upper
        x = np.where(np.array(states) == 1, lower, np.where(np.array(states) == 2, upper, 0.0))
        f = np.array(states) == 0
        if not np.isfinite(x[~f]).all():
            continue
        if f.any():
            x[f] = np.linalg.solve(H[np.ix_(f, f)], -(g[f] + H[np.ix_(f, ~f)] @ x[~f]))
        if (x < lower - 1e-12).any() or (x > upper + 1e-12).any():
            continue
        value = g @ x + 0.5 * x @ H @ x
        if value < best:
            best, best_x = value, x
    return best, best_x


def _problem(rng, n, scale):
    M = rng.normal(size=(n, n))
    H = M @ M.T + 0.1 * np.eye(n)
    g = rng.normal(size=n) * scale
    lower = -rng.uniform(0.1, 1.0, size=n)
    upper = rng.uniform(0.1, 1.0, size=n)
    lower[rng.random(n) < 0.15] = -np.inf  # some components unbounded on one side
    return H, g, lower, upper


@pytest.mark.parametrize("n", [1, 3, 5])
def test_box_qp_reaches_the_exhaustive_minimum(n):
    rng = np.random.default_rng(n)
    active_seen = reused = 0
    for trial in range(60):
        H, g, lower, upper = _problem(rng, n, scale=[0.1, 3.0, 30.0][trial % 3])
        res = box_qp(H, g, lower, upper)
        best, best_x = _exhaustive(H, g, lower, upper)
        assert res.ok
        assert (res.x >= lower).all() and (res.x <= upper).all()
        value = g @ res.x + 0.5 * res.x @ H @ res.x
        assert value <= best + 1e-9 * max(1.0, abs(best)), (trial, value, best)
        np.testing.assert_allclose(res.x, best_x, atol=1e-7)  # strictly convex: one minimiser
        # KKT: a free component has zero gradient, a clamped one a gradient pushing outward
        grad = g + H @ res.x
        np.testing.assert_allclose(grad[res.free], 0.0, atol=1e-7)
        assert res.free_index == np.flatnonzero(res.free).tolist()
        np.testing.assert_array_equal(res.H_free, H[np.ix_(res.free, res.free)])
        if res.free.any():  # the gains' solve, from the kept factor if there is one
            rhs = np.random.default_rng(trial).normal(size=(int(res.free.sum()), 3))
            np.testing.assert_allclose(res.solve_free(rhs), np.linalg.solve(res.H_free, rhs), rtol=1e-9, atol=1e-12)
            reused += res.factor is not None
        at_lo, at_hi = res.x <= lower, res.x >= upper
        assert (grad[~res.free] * np.where(at_lo[~res.free], 1.0, -1.0) > 0).all()
        assert (at_lo | at_hi)[~res.free].all()
        active_seen += int((~res.free).any())
    assert active_seen > 20  # the bounds mattered in most trials
    assert reused > 10 or n == 1  # the last Newton system's factor kept (n = 1: free means unclamped)


def test_box_qp_given_the_unconstrained_step_matches():
    rng = np.random.default_rng(7)
    for _ in range(20):
        H, g, lower, upper = _problem(rng, 4, 10.0)
        a = box_qp(H, g, lower, upper)
        b = box_qp(H, g, lower, upper, unconstrained=np.linalg.solve(H, -g))
        np.testing.assert_allclose(a.x, b.x, atol=1e-12)
        np.testing.assert_array_equal(a.free, b.free)


def test_box_qp_rejects_an_indefinite_hessian():
    H = np.diag([1.0, -1.0])
    res = box_qp(H, np.ones(2), -np.ones(2), np.ones(2))
    assert not res.ok
    assert np.isfinite(res.x).all()


def test_box_qp_corner_cases():
    H = np.array([[2.0, 0.5], [0.5, 1.0]])
    lower, upper = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    # every component clamped, with a zero gradient tolerance (nothing left to factorise)
    res = box_qp(H, np.array([10.0, -10.0]), lower, upper, grad_tol=0.0)
    np.testing.assert_array_equal(res.x, [-1.0, 1.0])
    assert res.free_index == [] and res.H_free.shape == (0, 0)
    # bounds as lists or scalars, as numpy broadcasting allows
    a = box_qp(H, np.array([3.0, 1.0]), [-1.0, -1.0], [1.0, 1.0])
    b = box_qp(H, np.array([3.0, 1.0]), -1.0, 1.0)
    c = box_qp(H, np.array([3.0, 1.0]), lower, upper)
    np.testing.assert_allclose(a.x, c.x)
    np.testing.assert_allclose(b.x, c.x)
    # the result does not alias the caller's unconstrained step
    step = np.linalg.solve(H, -np.array([0.1, 0.1]))
    res = box_qp(H, np.array([0.1, 0.1]), lower, upper, unconstrained=step)
    res.x[0] = 99.0
    assert step[0] != 99.0
