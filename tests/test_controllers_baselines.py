"""PD, FeedForwardPD and ComputedTorque on a small fake robot written inline (duck-typed)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from controllers import PD, ComputedTorque, Controller, FeedForwardPD, ProblemError

DT, GEAR = 0.01, 2.0  # action = torque / GEAR


class _Nominal:
    def __init__(self, robot: _FakeRobot) -> None:
        self.robot = robot

    def inverse_dynamics(self, q, qd, qdd):
        r = self.robot
        return (r.mass * qdd + r.gravity * np.sin(q) + r.damping * qd) / GEAR


class _FakeRobot:
    """Two independent pendulum joints, semi-implicit Euler, with the robot contract's names."""

    n_joints = 2
    position_slice, velocity_slice = slice(0, 2), slice(2, 4)
    pd_kp, pd_kd = np.array([40.0, 60.0]), np.array([4.0, 6.0])
    action_low, action_high = np.array([-5.0, -5.0]), np.array([5.0, 5.0])
    mass, gravity, damping = np.array([1.0, 2.0]), np.array([3.0, 5.0]), np.array([0.1, 0.2])

    def __init__(self) -> None:
        self.nominal = _Nominal(self)
        self.obs = np.zeros(4)

    def torque_to_action(self, tau, obs):
        return np.asarray(tau) / GEAR

    def action_to_torque(self, action, obs):
        return np.asarray(action) * GEAR

    def step(self, action):
        action = np.clip(action, self.action_low, self.action_high)
        q, qd = self.obs[:2], self.obs[2:]
        qdd = (self.action_to_torque(action, self.obs) - self.gravity * np.sin(q) - self.damping * qd) / self.mass
        qd = qd + DT * qdd
        self.obs = np.concatenate([q + DT * qd, qd])
        return self.obs


@dataclass
class Window:
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray


def _reference(n: int = 200):
    """A reference consistent with the robot's own integrator: q, qd, qdd (n + 1, 2)."""
    t = np.arange(n + 1) * DT
    qdd = np.stack([2.0 * np.sin(3 * t), -1.5 * np.cos(2 * t)], axis=1)
    q, qd = np.zeros((n + 1, 2)), np.zeros((n + 1, 2))
    for k in range(n):
        qd[k + 1] = qd[k] + DT * qdd[k]
        q[k + 1] = q[k] + DT * qd[k + 1]
    return q, qd, qdd


def _track(controller, n=200, offset=0.0):
    robot = _FakeRobot()
    q, qd, qdd = _reference(n)
    robot.obs = np.concatenate([q[0] + offset, qd[0]])
    controller.reset()
    errors = []
    for k in range(n):
        window = Window(q[k : k + 2], qd[k : k + 2], qdd[k : k + 2])
        robot.step(controller.act(robot.obs, window))
        errors.append(np.abs(robot.obs[:2] - q[k + 1]).max())
    return np.array(errors)


def test_controllers_satisfy_the_protocol():
    robot = _FakeRobot()
    for c in (PD.for_robot(robot), ComputedTorque.for_robot(robot)):
        assert isinstance(c, Controller) and c.lookahead >= 1


def test_computed_torque_with_exact_model_tracks_exactly():
    err = _track(ComputedTorque.for_robot(_FakeRobot()))
    assert err.max() < 1e-10  # on the reference from the start, exact model: rounding only
    pd_err = _track(PD.for_robot(_FakeRobot()))
    assert pd_err.max() > 1e-2  # PD alone lags the same reference
    # from an initial offset the error decays
    off = _track(ComputedTorque.for_robot(_FakeRobot()), offset=0.2)
    assert off[-1] < 0.05 * off[0]


def test_feedforward_in_action_space_equals_torque_space_for_a_linear_actuator():
    robot = _FakeRobot()
    ff = lambda obs, ref: robot.nominal.inverse_dynamics(ref.q[0], ref.qd[0], ref.qdd[0])  # noqa: E731
    a = FeedForwardPD(PD.for_robot(robot), ff)
    b = FeedForwardPD(PD.for_robot(robot), ff, action_to_torque=robot.action_to_torque)
    obs, w = np.array([0.1, -0.2, 0.3, 0.0]), Window(*(x[:2] for x in _reference(2)))
    np.testing.assert_allclose(a.act(obs, w), b.act(obs, w), atol=1e-14)
    tau = robot.pd_kp * (w.q[0] - obs[:2]) + robot.pd_kd * (w.qd[0] - obs[2:])
    np.testing.assert_allclose(a.act(obs, w), ff(obs, w) + tau / GEAR, atol=1e-14)


def test_pd_clips_to_limits_and_counts():
    pd = PD.for_robot(_FakeRobot())
    w = Window(np.array([[3.0, -3.0]] * 2), np.zeros((2, 2)), np.zeros((2, 2)))
    action = pd.act(np.zeros(4), w)
    np.testing.assert_array_equal(action, [5.0, -5.0])  # 40*3/2 = 60 -> 5; -90 -> -5
    assert pd.diagnostics["clipped"] == 2 and pd.diagnostics["clip_count"] == 2
    assert pd.diagnostics["solve_time_s"] >= 0.0
    pd.act(np.zeros(4), Window(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2))))
    assert pd.diagnostics["clipped"] == 0 and pd.diagnostics["clip_count"] == 2


@pytest.mark.parametrize("make", [PD.for_robot, ComputedTorque.for_robot])
def test_dropped_observation_holds_the_last_valid_one(make):
    c = make(_FakeRobot())
    w = Window(*(x[:2] + 0.1 for x in _reference(2)))
    obs = np.array([0.05, -0.02, 0.1, 0.0])
    first = c.act(obs, w)
    held = c.act(np.full(4, np.nan), w, valid=False)
    np.testing.assert_array_equal(held, first)
    assert c.diagnostics["held"]
    garbage = c.act(np.array([np.inf, 0, 0, 0]), w, valid=True)  # non-finite: also held
    np.testing.assert_array_equal(garbage, first)
    c.reset()
    before_any = c.act(np.full(4, np.nan), w, valid=False)
    assert np.isfinite(before_any).all()
    assert (before_any >= -5).all() and (before_any <= 5).all()


@pytest.mark.parametrize("make", [PD.for_robot, ComputedTorque.for_robot])
def test_a_column_or_row_observation_is_a_vector_and_a_wrong_size_one_is_refused(make):
    """An observation with the right number of entries in any orientation acts like the (d,)
    vector; one of another size is a ProblemError that leaves the controller as it was."""
    w = Window(*(x[:2] + 0.1 for x in _reference(2)))
    obs = np.array([0.05, -0.02, 0.1, 0.0])
    expected = make(_FakeRobot()).act(obs, w)
    c = make(_FakeRobot())
    for shaped in (obs[:, None], obs[None, :]):
        action = c.act(shaped, w)
        assert action.shape == (2,)
        np.testing.assert_array_equal(action, expected)
    c.reset()
    for bad in (obs[:3], np.zeros(0), np.float64(0.1)):
        with pytest.raises(ProblemError, match="observation"):
            c.act(bad, w)
    # nothing was held from the refused observations: before any valid one, the action is zero
    np.testing.assert_array_equal(c.act(np.full(4, np.nan), w, valid=False), np.zeros(2))
    np.testing.assert_array_equal(c.act(obs, w), expected)
    with_size = PD(
        *(getattr(_FakeRobot(), f) for f in ("pd_kp", "pd_kd", "position_slice", "velocity_slice")),
        None,
        [-5, -5],
        [5, 5],
        obs_dim=4,
    )
    with pytest.raises(ProblemError, match="takes observations of 4 entries, got shape \\(5,\\)"):
        with_size.act(np.zeros(5), w)
    with pytest.raises(ProblemError, match="obs_dim"):
        PD([1.0, 1.0], [1.0, 1.0], slice(0, 2), slice(2, 4), None, [-5, -5], [5, 5], obs_dim=3)


@pytest.mark.parametrize("make", [PD.for_robot, ComputedTorque.for_robot])
@pytest.mark.parametrize("field", ["q", "qd", "qdd"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_non_finite_reference_row_is_refused_not_turned_into_a_zero_command(make, field, bad):
    """Row 0 is what the baselines act on: a NaN there gave a zero command for that joint."""
    c = make(_FakeRobot())
    w = Window(*(x[:2] + 0.1 for x in _reference(2)))
    getattr(w, field)[0, 1] = bad
    with pytest.raises(ProblemError, match=f"reference {field} row 0 .*finite"):
        c.act(np.array([0.05, -0.02, 0.1, 0.0]), w)
    assert c.clip_count == 0 if isinstance(c, PD) else c.pd.clip_count == 0


@pytest.mark.parametrize("make", [PD.for_robot, ComputedTorque.for_robot])
def test_a_reference_of_the_wrong_shape_is_refused(make):
    c = make(_FakeRobot())
    q = np.zeros((2, 2))
    for bad in (Window(np.zeros(2), q, q), Window(np.zeros((2, 3)), q, q), Window(np.zeros((0, 2)), q, q)):
        with pytest.raises(ProblemError, match="reference q: expected shape|reference window has 0 rows"):
            c.act(np.zeros(4), bad)
