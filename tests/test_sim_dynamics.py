"""Nominal model, unmodelled effects and the oracle Jacobians."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import sim
from sim import make_robot

pytestmark = pytest.mark.mujoco
NAMES = sorted(sim.ROBOTS)

# Measured once (see docs/sim.md): position RMSE (rad) between the full plant and the nominal
# model over the fixed 50-step open-loop scenario below (from static equilibrium at home):
# panda 0.380, pam 0.0367, hydraulic 0.0153. The tests assert half of that.
UNMODELLED_LOWER_BOUND = {"panda": 0.19, "pam": 0.018, "hydraulic": 0.0077}


def _open_loop_scenario(robot, steps: int = 50) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """From rest at home: gravity hold plus a 1 Hz sinusoid of amplitude 5 % of the PD gain
    (in Nm, i.e. the PD torque of a 0.05 rad error), fixed in advance, through the static map."""
    obs0 = robot.reset(q0=robot.home)
    n = robot.n_joints
    k = np.arange(steps)[:, None]
    tau = robot.nominal.gravity(robot.home) + 0.05 * robot.pd_kp * np.sin(2 * np.pi * k * robot.dt + np.arange(n))
    actions = np.array([robot.torque_to_action(t, obs0) for t in tau])
    return obs0, actions, np.array([robot.step(u) for u in actions])


@pytest.mark.parametrize("name", NAMES)
def test_unmodelled_effects_are_real(name):
    robot = make_robot(name)
    obs0, actions, true_obs = _open_loop_scenario(robot)
    pred = robot.nominal.predict(obs0, actions)
    n = robot.n_joints
    rmse = np.sqrt(np.mean((pred[:, :n] - true_obs[:, :n]) ** 2))
    assert pred.shape == true_obs.shape
    assert rmse > UNMODELLED_LOWER_BOUND[name]


@pytest.mark.parametrize("name", NAMES)
def test_nominal_inverse_dynamics_reproduces_commanded_torques(name):
    """Simulate the nominal plant one physics step at a time (semi-implicit Euler) under random
    torques; the accelerations (qd' - qd) / h fed to inverse_dynamics give the torques back."""
    robot = make_robot(name)
    nom = robot.nominal
    rng = np.random.default_rng(0)
    n = robot.n_joints
    obs = np.concatenate([robot.home, 0.3 * rng.standard_normal(n)])
    h = nom.model.opt.timestep
    scale = np.maximum(np.abs(nom.gravity(robot.home)), 0.1 * robot.pd_kp)
    for _ in range(10):
        tau = scale * rng.uniform(-1, 1, n)
        nxt = nom.step_torque(obs, tau, n_substeps=1)
        qdd = (nxt[n:] - obs[n:]) / h
        assert np.allclose(nom.inverse_torque(obs[:n], obs[n:], qdd), tau, rtol=1e-6, atol=1e-6 * scale.max())
        action = nom.inverse_dynamics(obs[:n], obs[n:], qdd)
        tau_back = robot.action_to_torque(action, obs)
        feasible = np.allclose(robot.torque_to_action(tau, obs), action)
        assert feasible and np.allclose(tau_back, tau, rtol=1e-5, atol=1e-5 * scale.max())
        obs = nxt


def test_panda_nominal_batch_inverse_dynamics():
    r = make_robot("panda")
    q = np.tile(r.home, (3, 1))
    out = r.nominal.inverse_dynamics(q, np.zeros((3, 7)), np.zeros((3, 7)))
    assert out.shape == (3, 7) and np.allclose(out[0], r.nominal.gravity(r.home))


@pytest.mark.parametrize("name", NAMES)
def test_control_period_jacobians_match_finite_differences(name):
    robot = make_robot(name)
    obs = robot.reset(2)
    n = robot.n_joints
    for _ in range(10):  # a state with velocity, away from rest
        tau = robot.pd_kp * (robot.home + 0.2 - obs[:n]) - robot.pd_kd * obs[n:]
        obs = robot.step(robot.torque_to_action(tau + robot.nominal.gravity(obs[:n]), obs))
    x = robot.sim_state()
    if name == "hydraulic":  # centre the backlash: FD across the end-stop contact is not smooth
        x[1 : 2 * n : 2] = 0.0
    u = robot.torque_to_action(robot.nominal.gravity(obs[:n]), obs) + 0.15
    u = np.clip(u, robot.action_low + 0.01, robot.action_high - 0.01)
    a_mat, b_mat = robot.linearize(x, u)
    eps = 1e-6
    a_fd = np.column_stack(
        [(robot.step_sim_state(x + e, u) - robot.step_sim_state(x - e, u)) / (2 * eps) for e in eps * np.eye(len(x))]
    )
    b_fd = np.column_stack(
        [(robot.step_sim_state(x, u + e) - robot.step_sim_state(x, u - e)) / (2 * eps) for e in eps * np.eye(len(u))]
    )
    assert a_mat.shape == (robot.state_dim, robot.state_dim)
    assert b_mat.shape == (robot.state_dim, robot.act_dim)
    assert np.abs(a_mat - a_fd).max() <= 1e-5 * max(np.abs(a_fd).max(), 1.0)
    assert np.abs(b_mat - b_fd).max() <= 1e-5 * max(np.abs(b_fd).max(), 1e-3)
    assert np.abs(b_fd).max() > 0  # the action does act within one period


@pytest.mark.parametrize("name", NAMES)
def test_observation_is_linear_in_the_oracle_state(name):
    robot = make_robot(name)
    robot.reset(1)
    for _ in range(5):
        robot.step(0.5 * (robot.action_low + robot.action_high))
    x = robot.sim_state()
    c = robot.obs_jacobian()
    assert c.shape == (robot.obs_dim, robot.state_dim)
    assert np.array_equal(robot.state_to_obs(x), c @ x)
    assert np.allclose(c @ x, robot.observation())
    u = robot.action_low + 0.7 * (robot.action_high - robot.action_low)
    x_next = robot.step_sim_state(x, u)
    assert np.allclose(robot.state_to_obs(x_next), robot.step(u), atol=1e-9)


def test_panda_flexible_joint_lag_and_friction_present():
    r = make_robot("panda")
    m = r.model
    motor = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"j{i}_motor") for i in range(1, 8)]
    link = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"j{i}") for i in range(1, 8)]
    assert np.all(m.dof_armature[motor] > 0) and np.all(m.jnt_stiffness[link] > 0)
    assert np.all(m.dof_frictionloss[motor] > 0) and np.all(m.dof_damping[motor] > 0)
    assert m.na == 7 and np.allclose(m.actuator_dynprm[:, 0], 0.005)


def test_panda_actuator_lag_is_first_order():
    r = make_robot("panda")
    r.reset(q0=r.home)
    hold = r.nominal.gravity(r.home)
    r.step(hold + np.array([5.0, 0, 0, 0, 0, 0, 0]))
    # filterexact: act(t) = hold + 5 (1 - exp(-t / tau)) after one 5 ms period with tau = 5 ms
    assert r.data.act[0] == pytest.approx(hold[0] + 5.0 * (1 - np.exp(-1.0)), abs=1e-9)


def test_hydraulic_backlash_slack_is_bounded_and_used():
    r = make_robot("hydraulic")
    r.reset(q0=r.home)
    slack = []
    for k in range(200):
        u = np.array([0.5, 0.0, 0.0]) * (1 if (k // 25) % 2 else -1) + r.torque_to_action(
            r.nominal.gravity(r.observation()[:3]), r.observation()
        )
        r.step(u)
        slack.append(r.data.qpos[[1, 3, 5]].copy())  # deflections (motors at qpos 0, 2, 4)
    slack = np.array(slack)
    b = r.spec.parameters["backlash_rad"]
    # the soft end stops hold (measured penetration up to 24 % of the slack)
    assert np.all(np.abs(slack) < 1.5 * b)
    # joints 2 and 3 cross the slack when the command reverses; gravity keeps joint 1 on its
    # lower stop (measured ranges: 0.0003, 0.0218, 0.0238 rad)
    span = slack.max(axis=0) - slack.min(axis=0)
    assert np.all(span[1:] > 1.5 * b) and span[0] < 0.1 * b


@pytest.mark.mujoco
def test_smooth_linearization_differs_only_inside_the_hydraulic_deadzone():
    robot = make_robot("hydraulic")
    robot.reset(seed=0)
    x = robot.sim_state()
    outside, inside = np.array([0.5, -0.4, 0.3]), np.array([0.02, -0.01, 0.0])
    A, B = robot.linearize(x, outside)
    A_s, B_s = robot.linearize(x, outside, smooth=True)
    np.testing.assert_array_equal(A, A_s)
    np.testing.assert_array_equal(B, B_s)
    _, B_in = robot.linearize(x, inside)
    _, B_in_s = robot.linearize(x, inside, smooth=True)
    assert np.all(B_in == 0.0) and np.abs(B_in_s).max() > 1e-4
