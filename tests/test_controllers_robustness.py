"""Warm starting, time budgets, bad input, failing models and the receding-horizon fallback."""

from __future__ import annotations

import itertools
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from controllers import (
    ILQR,
    OSQPMPC,
    Bounds,
    ILQRConfig,
    ProblemError,
    QPConfig,
    RecedingHorizon,
    SolveStatus,
    TorchDynamics,
    TrackingCost,
    shift_plan,
)
from controllers.dynamics import rollout
from controllers.objective import evaluate_cost

DT, T = 0.05, 20


def pendulum() -> TorchDynamics:
    def step(x, u):
        om2 = x[:, 1] + DT * (-9.81 * torch.sin(x[:, 0]) - 0.1 * x[:, 1] + u[:, 0])
        return torch.stack([x[:, 0] + DT * om2, om2], dim=1)

    return TorchDynamics(step, None, 2, 1)


BOUNDS = Bounds([-4.0], [4.0], rate_max=[1.0], output_low=[-2.0, -8.0], output_high=[2.0, 8.0])
WEIGHTS = TrackingCost([10.0, 0.1], 1e-3, 1e-2)


def _reference(t: int, w: float = 0.15) -> np.ndarray:
    """(T, 2) [angle, rate] samples of 0.8 sin(w k), for the outputs y_{t+1} .. y_{t+T}."""
    k = np.arange(t + 1, t + 1 + T)
    return np.stack([0.8 * np.sin(w * k), 0.8 * w / DT * np.cos(w * k)], axis=1)


def _closed_loop_osqp_iterations(form: str, warm: bool, steps: int = 15) -> int:
    config = QPConfig(form=form, warm_start=warm, eps_abs=1e-4, eps_rel=1e-4)
    mpc = OSQPMPC(pendulum(), T, BOUNDS, config)
    x, u_prev, total, guess = np.array([0.3, 0.0]), np.zeros(1), 0, None
    for t in range(steps):  # the receding-horizon loop's warm start: the shifted previous plan
        sol = mpc.solve(x, WEIGHTS.build(_reference(t), u_prev=u_prev), guess)
        total += sol.info["osqp_iterations"] if t > 0 else 0  # the first solve is cold in both
        u_prev, x, guess = sol.first_action, sol.states[1], shift_plan(sol.actions)
    return total


@pytest.mark.parametrize("form", ["condensed", "sparse"])
def test_warm_start_lowers_osqp_iterations(form):
    # RTI steps on the model itself: OSQP started at the shifted plan with its last rho, vs from zero.
    cold = _closed_loop_osqp_iterations(form, warm=False)
    warm = _closed_loop_osqp_iterations(form, warm=True)
    assert warm < 0.95 * cold, (warm, cold)


def test_ilqr_time_budget_returns_valid_plan():
    mpc = ILQR(pendulum(), T, BOUNDS, ILQRConfig(time_budget_s=1e-9))
    guess = np.full((T, 1), 10.0)  # infeasible guess: must be projected
    sol = mpc.solve(np.array([0.3, 0.0]), WEIGHTS.build(_reference(0), u_prev=[0.0]), guess)
    assert sol.status is SolveStatus.TIME_BUDGET and sol.iterations == 0
    assert np.isfinite(sol.actions).all() and np.isfinite(sol.cost)
    assert (np.abs(sol.actions) <= 4.0).all()
    assert (np.abs(np.diff(sol.actions[:, 0], prepend=0.0)) <= 1.0 + 1e-12).all()


def test_ilqr_anytime_budget_keeps_best_plan_so_far(monkeypatch):
    """On a fake clock (one tick per reading) the budget stops the solve between iterations:
    the plan is the one its completed iterations reached (the same as a solve capped at that many
    iterations), better than the start, and its cost is its own rollout's."""
    import controllers.ilqr as ilqr_module

    x0, cost = np.array([0.3, 0.0]), WEIGHTS.build(_reference(0), u_prev=[0.0])
    ticks = itertools.count()
    monkeypatch.setattr(ilqr_module, "time", SimpleNamespace(perf_counter=lambda: float(next(ticks))))
    sol = ILQR(pendulum(), T, BOUNDS, ILQRConfig(max_iterations=50, time_budget_s=12.0)).solve(x0, cost)
    monkeypatch.undo()
    assert sol.status is SolveStatus.TIME_BUDGET and 2 <= sol.iterations < 50, (sol.status, sol.iterations)
    capped = ILQR(pendulum(), T, BOUNDS, ILQRConfig(max_iterations=sol.iterations)).solve(x0, cost)
    assert capped.status is SolveStatus.MAX_ITERATIONS
    np.testing.assert_array_equal(sol.actions, capped.actions)
    first = ILQR(pendulum(), T, BOUNDS, ILQRConfig(max_iterations=1)).solve(x0, cost)
    assert sol.cost < first.cost
    _, ys = rollout(pendulum(), x0, sol.actions[None])
    assert sol.cost == pytest.approx(float(evaluate_cost(cost, BOUNDS, ys, sol.actions[None])[0]), rel=1e-12)
    assert (np.abs(sol.actions) <= 4.0).all()


@pytest.mark.parametrize("form", ["condensed", "sparse"])
def test_qp_time_budget_returns_valid_plan(form):
    mpc = OSQPMPC(pendulum(), T, BOUNDS, QPConfig(form=form, time_budget_s=1e-9))
    sol = mpc.solve(np.array([0.3, 0.0]), WEIGHTS.build(_reference(0), u_prev=[0.0]), np.full((T, 1), -9.0))
    assert sol.status is SolveStatus.TIME_BUDGET
    assert np.isfinite(sol.actions).all() and (np.abs(sol.actions) <= 4.0).all()
    assert (np.abs(np.diff(sol.actions[:, 0], prepend=0.0)) <= 1.0 + 1e-12).all()


@pytest.mark.parametrize("make", [lambda: ILQR(pendulum(), T, BOUNDS), lambda: OSQPMPC(pendulum(), T, BOUNDS)])
def test_nan_state_raises_problem_error(make):
    with pytest.raises(ProblemError, match="x0"):
        make().solve(np.array([np.nan, 0.0]), WEIGHTS.build(_reference(0), action_dim=1))


def test_nan_reference_raises_problem_error():
    ref = _reference(0)
    ref[3, 0] = np.nan
    with pytest.raises(ProblemError, match="y_ref"):
        WEIGHTS.build(ref, action_dim=1)
    with pytest.raises(ProblemError, match="x0: expected shape"):
        ILQR(pendulum(), T, BOUNDS).solve(np.zeros(3), WEIGHTS.build(_reference(0), action_dim=1))


def test_model_returning_nan_gives_failed_status_with_valid_actions():
    dyn = TorchDynamics(lambda x, u: x * np.nan + u, None, 2, 1)
    cost = WEIGHTS.build(_reference(0), u_prev=[0.5])
    for solver in (ILQR(dyn, T, BOUNDS), OSQPMPC(dyn, T, BOUNDS)):
        sol = solver.solve(np.zeros(2), cost, np.full((T, 1), 7.0))
        assert sol.status is SolveStatus.FAILED
        assert np.isfinite(sol.actions).all() and (np.abs(sol.actions) <= 4.0).all()


def test_receding_horizon_fallbacks():
    solver = ILQR(pendulum(), T, BOUNDS, ILQRConfig(max_iterations=3))
    helper = RecedingHorizon(BOUNDS, fallback=lambda: np.array([99.0]))
    bad = np.array([np.nan, 0.0])
    # 1. no previous plan: the fallback controller's action, clipped into the bounds
    action, sol = helper.step(lambda: solver.solve(bad, WEIGHTS.build(_reference(0), action_dim=1)))
    assert sol.status is SolveStatus.FAILED_FALLBACK and "x0" in sol.info["reason"]
    np.testing.assert_array_equal(action, [4.0])
    # 2. a good solve is used as is
    good = solver.solve(np.array([0.3, 0.0]), WEIGHTS.build(_reference(0), u_prev=[0.0]))
    action, sol = helper.step(lambda: good)
    np.testing.assert_array_equal(action, good.first_action)
    # 3. then a failure: the previous plan shifted by one step
    action, sol = helper.step(lambda: solver.solve(bad, WEIGHTS.build(_reference(1), action_dim=1)))
    assert sol.status is SolveStatus.FALLBACK_SHIFTED_PLAN
    np.testing.assert_array_equal(action, good.actions[1])
    np.testing.assert_array_equal(sol.actions, shift_plan(good.actions))
    # 4. over the deadline: also the shifted plan
    late = RecedingHorizon(BOUNDS, fallback=lambda: np.zeros(1), deadline_s=0.0)
    late.previous = good
    _, sol = late.step(lambda: good)
    assert sol.status is SolveStatus.FALLBACK_SHIFTED_PLAN and sol.info["reason"] == "over_deadline"


def test_with_a_rate_bound_every_source_of_the_action_keeps_the_rate_window():
    """The fallback controller's 99 (clipped to 4 by the actuator bound alone) and a shifted plan
    both leave at most ``rate_max`` from the last applied action."""
    bounds = Bounds([-4.0], [4.0], rate_max=[0.5])
    helper = RecedingHorizon(bounds, fallback=lambda: np.array([99.0]))
    failed = ILQR(pendulum(), T, bounds, ILQRConfig(max_iterations=3))
    bad = np.array([np.nan, 0.0])
    action, sol = helper.step(lambda: failed.solve(bad, WEIGHTS.build(_reference(0), action_dim=1)), np.array([1.0]))
    assert sol.status is SolveStatus.FAILED_FALLBACK
    np.testing.assert_array_equal(action, [1.5])
    helper.previous = replace(sol, actions=np.array([[-4.0], [-4.0]]), status=SolveStatus.CONVERGED)
    action, sol = helper.step(lambda: failed.solve(bad, WEIGHTS.build(_reference(1), action_dim=1)), np.array([1.5]))
    assert sol.status is SolveStatus.FALLBACK_SHIFTED_PLAN
    np.testing.assert_array_equal(action, [1.0])


def test_shift_plan_repeats_last():
    plan = np.arange(6.0).reshape(3, 2)
    np.testing.assert_array_equal(shift_plan(plan), [[2, 3], [4, 5], [4, 5]])


def _nan_jacobian_step(x, u):  # finite values, NaN derivatives (the torch.where gradient trap)
    safe = torch.where(x > 1e9, torch.sqrt(-x), x)
    return safe + DT * torch.cat([u, u], dim=-1)


def test_ilqr_with_nan_jacobians_reports_failure_and_keeps_a_valid_plan():
    mpc = ILQR(TorchDynamics(_nan_jacobian_step, None, 2, 1), T, BOUNDS)
    guess = np.full((T, 1), 0.5)
    sol = mpc.solve(np.zeros(2), WEIGHTS.build(_reference(0), u_prev=[0.0]), guess)
    assert sol.status is SolveStatus.FAILED and sol.info["reason"] == "non-finite linearisation"
    np.testing.assert_allclose(sol.actions, guess)
    assert np.isfinite(sol.cost)


def test_qp_with_nan_jacobians_reports_failure_and_keeps_a_valid_plan():
    mpc = OSQPMPC(TorchDynamics(_nan_jacobian_step, None, 2, 1), T, BOUNDS)
    guess = np.full((T, 1), 0.5)
    sol = mpc.solve(np.zeros(2), WEIGHTS.build(_reference(0), u_prev=[0.0]), guess)
    assert sol.status is SolveStatus.FAILED
    assert sol.info["osqp_status"] == "non-finite linearisation"
    np.testing.assert_allclose(sol.actions, guess)  # the (feasible) linearisation point
    assert np.isfinite(sol.cost)
    sol = mpc.solve(np.zeros(2), WEIGHTS.build(_reference(1), u_prev=sol.first_action), shift_plan(sol.actions))
    assert sol.status is SolveStatus.FAILED and np.isfinite(sol.actions).all()
