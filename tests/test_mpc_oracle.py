"""The oracle MPC on the true MuJoCo plant: its Jacobians, its tracking, and that planning
leaves the real plant alone."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from acrkn_mpc.mpc import MPC, MPCConfig, tracking_cost
from acrkn_mpc.oracle import OracleMPC, SimulatorDynamics
from controllers import PD, finite_difference_linearize
from learned_models.registry import ModelSizes, build_model
from sim import make_reference, make_robot, run_closed_loop

pytestmark = pytest.mark.mujoco


def _moving_robot(name: str, steps: int = 5):
    robot = make_robot(name)
    robot.reset(1)
    u = robot.action_low + 0.7 * (robot.action_high - robot.action_low)
    for _ in range(steps):
        robot.step(u)
    return robot


def test_simulator_jacobians_match_finite_differences_of_its_own_step():
    robot = _moving_robot("pam")
    dyn = SimulatorDynamics(robot)
    g = np.random.default_rng(0)
    T = 3
    us = robot.action_low + (robot.action_high - robot.action_low) * g.uniform(0.3, 0.7, size=(T, robot.act_dim))
    xs = [robot.sim_state()]
    for u in us:
        xs.append(robot.step_sim_state(xs[-1], u))
    xs = np.stack(xs)
    lin = dyn.linearize(xs, us)
    fd = finite_difference_linearize(dyn.step, dyn.output, xs, us, eps=1e-6)
    for key in ("A", "B"):
        a, b = getattr(lin, key), getattr(fd, key)
        assert np.abs(a - b).max() <= 1e-5 * max(1.0, np.abs(b).max()), key
    np.testing.assert_allclose(lin.f, xs[1:], rtol=0, atol=1e-12)  # f is the plant's own step
    np.testing.assert_allclose(lin.y, xs[1:] @ robot.obs_jacobian().T, atol=1e-12)
    np.testing.assert_allclose(lin.C[0], robot.obs_jacobian(), atol=0)
    assert np.abs(lin.B).max() > 1e-3  # the actions do move the state


def test_tracking_cost_weights_by_hand():
    """One formula serves MPC and the oracle (acrkn_mpc.mpc.tracking_cost); check it by hand."""
    model = build_model("acrkn", 6, 3, ModelSizes(lod=4, num_basis=2, encoder_hidden=(8,), decoder_hidden=(8,)))
    low, high = np.array([-1.0, 0.0, -3.0]), np.array([1.0, 2.0, 5.0])  # half ranges 1, 1, 4
    model.metadata.update(dt=0.01, action_low=low.tolist(), action_high=high.tolist())
    config = MPCConfig(
        horizon=4,
        warm_start="shift",
        position_weight=7.0,
        velocity_weight=0.3,
        effort_weight=0.2,
        rate_weight=0.5,
        terminal_factor=2.0,
    )
    got = tracking_cost(config, 6, low, high)
    np.testing.assert_array_equal(got.output_weight, [7, 7, 7, 0.3, 0.3, 0.3])
    np.testing.assert_array_equal(got.terminal_weight, [14, 14, 14, 0.6, 0.6, 0.6])
    np.testing.assert_allclose(got.effort_weight, [0.2, 0.2, 0.2 / 16])
    np.testing.assert_allclose(got.rate_weight, [0.5, 0.5, 0.5 / 16])
    np.testing.assert_array_equal(MPC(model, config=config).weights.output_weight, got.output_weight)


@pytest.mark.parametrize(
    ("name", "n_steps", "config", "ratio"),
    [
        # PAM: observed RMSE ~2e-5 rad against PD's 0.08 rad
        ("pam", 30, MPCConfig(horizon=8, max_iterations=3), 0.1),
        # hydraulic: the oracle linearises with the deadzone's outer slope (the exact derivative is
        # 0 inside it and pinned plans at rest: 0.57 rad RMSE); observed 3e-5 rad over 150 steps.
        ("hydraulic", 40, MPCConfig(horizon=8, max_iterations=3, warm_start="shift"), 0.1),
    ],
)
def test_oracle_tracks_better_than_pd(name, n_steps, config, ratio):
    robot = make_robot(name)
    ref = make_reference(robot, n_waypoints=1, seed=0, speed=0.5)
    pd = run_closed_loop(robot, PD.for_robot(robot), ref, n_steps=n_steps)
    oracle = OracleMPC.for_robot(robot, config=config)
    res = run_closed_loop(robot, oracle, ref, n_steps=n_steps)
    assert res.metrics["finite"] and res.metrics["error"] is None
    assert res.metrics["steps"] == pd.metrics["steps"]
    assert pd.metrics["rmse"] > 1e-3  # the reference does move
    assert res.metrics["rmse"] < ratio * pd.metrics["rmse"], (res.metrics["rmse"], pd.metrics["rmse"])
    assert oracle.diagnostics["status"] in ("converged", "max_iterations")


@pytest.mark.parametrize("solver", ["ilqr", "qp"])
def test_planning_leaves_the_real_plant_unchanged(solver):
    robot = _moving_robot("pam")
    oracle = OracleMPC(robot, horizon=5, solver=solver, config=MPCConfig(max_iterations=2))
    ref = make_reference(robot, n_waypoints=1, seed=0)
    before, obs = robot.get_state(), robot.observation()
    qacc = robot.data.qacc.copy()
    action = oracle.act(obs, ref.window(30, oracle.lookahead))
    assert np.array_equal(robot.get_state(), before)
    assert np.array_equal(robot.data.qacc, qacc)
    assert oracle.diagnostics["plant_state_restored"] is False
    assert action.shape == (robot.act_dim,) and np.isfinite(action).all()
    assert np.all(action >= robot.action_low) and np.all(action <= robot.action_high)
    assert oracle.diagnostics["status"] in ("converged", "max_iterations")
    assert oracle.diagnostics["solve_time_s"] > 0


def test_a_planner_that_steps_the_real_plant_is_undone(monkeypatch):
    robot = _moving_robot("pam")
    original = robot.step_sim_state

    def intrusive(x, u):  # a plant whose oracle step also advanced the real MjData
        mujoco.mj_step(robot.model, robot.data)
        return original(x, u)

    monkeypatch.setattr(robot, "step_sim_state", intrusive)
    oracle = OracleMPC(robot, horizon=3, config=MPCConfig(max_iterations=1))
    before = robot.get_state()
    oracle.act(robot.observation(), make_reference(robot, n_waypoints=1, seed=0).window(0, 3))
    assert oracle.diagnostics["plant_state_restored"] is True
    assert np.array_equal(robot.get_state(), before)


def test_oracle_actions_are_bounded_and_it_falls_back_on_a_broken_plant(monkeypatch):
    robot = _moving_robot("pam")
    monkeypatch.setattr(robot, "sim_state", lambda: np.full(robot.state_dim, np.nan))  # a broken oracle
    oracle = OracleMPC(robot, horizon=4)
    ref = make_reference(robot, n_waypoints=1, seed=0).window(0, 4)
    action = oracle.act(robot.observation(), ref)
    assert oracle.diagnostics["status"] == "failed_fallback"
    expected = PD.for_robot(robot).act(robot.observation(), ref)
    np.testing.assert_allclose(action, np.clip(expected, robot.action_low, robot.action_high))


def test_a_planner_that_moves_the_plant_and_then_raises_is_still_undone(monkeypatch):
    """Not only a ControllerError: any exception out of the solve leaves the plant as it was."""
    robot = _moving_robot("pam")
    oracle = OracleMPC(robot, horizon=3, config=MPCConfig(max_iterations=1))

    def broken(*args, **kwargs):
        mujoco.mj_step(robot.model, robot.data)
        raise RuntimeError("simulator crashed mid-plan")

    monkeypatch.setattr(oracle.solver, "solve", broken)
    before = robot.get_state()
    with pytest.raises(RuntimeError, match="mid-plan"):
        oracle.act(robot.observation(), make_reference(robot, n_waypoints=1, seed=0).window(0, 3))
    assert np.array_equal(robot.get_state(), before)
