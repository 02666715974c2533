"""The closed-loop runner: PD tracking on every robot, hand-checkable metrics, faults."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from sim import ClosedLoopResult, make_reference, make_robot, run_closed_loop
from sim.reference import Reference

NAMES = sorted(sim.ROBOTS)
# Measured PD tracking RMSE (rad) on make_reference(robot, 2, seed=1) with the stated gains:
# panda 0.0526, pam 0.0368, hydraulic 0.0513; bound = 1.5 x measured.
PD_RMSE_BOUND = {"panda": 0.079, "pam": 0.056, "hydraulic": 0.078}


class PD:
    """Joint PD in torque units through the robot's static map; holds on dropped samples."""

    lookahead = 1

    def __init__(self, robot):
        self.robot = robot
        self.last = None

    def reset(self):
        self.last = None

    def act(self, obs, reference, valid=True):
        r = self.robot
        if not valid and self.last is not None:
            return self.last
        if not valid:
            obs = np.concatenate([reference.q[0], reference.qd[0]])
        n = r.n_joints
        tau = r.pd_kp * (reference.q[0] - obs[:n]) + r.pd_kd * (reference.qd[0] - obs[n:])
        self.last = r.torque_to_action(tau, obs)
        return self.last


@pytest.mark.mujoco
@pytest.mark.parametrize("name", NAMES)
def test_pd_tracks_a_reference(name, tmp_path):
    robot = make_robot(name)
    ref = make_reference(robot, n_waypoints=2, seed=1)
    res = run_closed_loop(robot, PD(robot), ref)
    m = res.metrics
    assert isinstance(res, ClosedLoopResult) and m["finite"] and res.error is None
    assert m["steps"] == len(ref) and res.obs.shape == (len(ref), robot.obs_dim)
    assert m["rmse"] < PD_RMSE_BOUND[name]
    assert m["rmse"] > 0.1 * PD_RMSE_BOUND[name]  # PD is imperfect: room for better control
    assert m["max_error"] >= m["rmse"] and m["ee_rmse_mm"] > 0
    assert 0.0 <= m["missed_period_share"] <= 1.0 and m["solve_ms_p99"] >= m["solve_ms_p50"]
    if name == "panda":
        path = res.plot(tmp_path / "pd.png")
        assert path.exists() and path.stat().st_size > 10_000


class _FakeRobot:
    """A hand-checkable plant: the position jumps to the action's value, velocity 0."""

    name, dt, n_joints, obs_dim, act_dim = "fake", 0.1, 2, 4, 2
    position_slice, velocity_slice = slice(0, 2), slice(2, 4)
    joint_low, joint_high = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    action_low, action_high = np.array([-1.5, -1.5]), np.array([1.5, 1.5])

    def reset(self, seed=None, q0=None):
        self.limit_hits = 0
        self.q = np.array(q0, dtype=float)
        return np.concatenate([self.q, np.zeros(2)])

    def step(self, action):
        if action[0] > 5:
            raise sim.SimulationError("fake divergence at t=... state=...")
        self.q = np.array(action, dtype=float)
        self.limit_hits += int(np.count_nonzero(np.abs(action) > 1.5))
        return np.concatenate([self.q, np.zeros(2)])


class _Offset:
    """Commands the reference plus a known offset, reports a fixed solve time."""

    lookahead = 2

    def __init__(self, offset, solve_s=0.05):
        self.offset, self.diagnostics, self.calls = offset, {"solve_time_s": solve_s}, []

    def reset(self):
        self.calls = []

    def act(self, obs, reference, valid=True):
        self.calls.append((obs.copy(), valid, reference.q.shape))
        return reference.q[1] + self.offset


def _line_reference(n=11, dt=0.1, slope=0.05):
    t = np.arange(n) * dt
    q = np.stack([slope * np.arange(n), np.zeros(n)], axis=1)
    return Reference(t=t, q=q, qd=np.zeros_like(q), qdd=np.zeros_like(q), dt=dt)


def test_metrics_on_a_hand_checkable_case():
    ref = _line_reference()
    ctrl = _Offset(np.array([0.3, -0.4]))
    res = run_closed_loop(_FakeRobot(), ctrl, ref)
    m = res.metrics
    # obs 0 equals the reference; obs 1..10 are off by (0.3, -0.4): squared error 0.25 per step
    assert m["rmse"] == pytest.approx(np.sqrt(10 * 0.25 / (11 * 2)))
    assert m["max_error"] == pytest.approx(0.4)
    np.testing.assert_allclose(res.joint_error(), [0.0] + [0.4] * 10)  # the larger joint's error per step
    assert m["solve_ms_p50"] == pytest.approx(50.0) and m["missed_period_share"] == 0.0
    assert m["joint_limit_violations"] == 0 and m["finite"] and m["limit_hits"] == 0
    assert np.isnan(m["ee_rmse_mm"]) and ctrl.calls[0][2] == (3, 2)
    # commands ref.q[k + 1] + offset: joint 0 moves 0.05 a step (half range 1.5), joint 1 not at all
    assert m["action_rate_max"] == pytest.approx(0.05 / 1.5)
    assert m["action_rate_rms"] == pytest.approx(0.05 / 1.5 / np.sqrt(2))
    slow = run_closed_loop(_FakeRobot(), _Offset(np.zeros(2), solve_s=0.2), ref)
    assert slow.metrics["missed_period_share"] == 1.0
    big = run_closed_loop(_FakeRobot(), _Offset(np.array([1.2, 0.0])), ref)
    # q1 = 0.05 k + 1.2 > 1 for every step k >= 1 (k from 1 to 10): 10 violations; > 1.5 from k=7
    assert big.metrics["joint_limit_violations"] == 10 and big.metrics["limit_hits"] == 4
    # the rate is of the commands as applied: clipped at 1.5 from step 5 on, 5 of 9 changes remain
    assert big.metrics["action_rate_rms"] == pytest.approx(np.sqrt(5 * (0.05 / 1.5) ** 2 / 18))
    assert "rate_violations" not in m  # the fake robot states no rate limit


def test_rate_violations_count_the_steps_over_the_robots_rate_limit():
    """Commands ``ref.q[k + 1] + offset``: joint 0 moves 0.05 a step; a limit of 0.04 is broken on
    every one of the 9 changes between its 10 commands, 0.05 (to rounding) and 0.06 on none."""
    ref = _line_reference()
    robot = _FakeRobot()
    for limit, expected, ratio in ((0.04, 9, 1.25), (0.05, 0, 1.0), (0.06, 0, 0.05 / 0.06)):
        robot.action_rate_limit = np.array([limit, 1.0])
        m = run_closed_loop(robot, _Offset(np.array([0.3, -0.4])), ref).metrics
        assert m["rate_violations"] == expected, limit
        assert m["rate_limit_ratio_max"] == pytest.approx(ratio)


def test_divergence_is_recorded_not_raised():
    ref = _line_reference()
    res = run_closed_loop(_FakeRobot(), _Offset(np.array([5.8, 0.0])), ref)
    # step 0 commands 0.05 + 5.8 > 5: the fake plant diverges immediately
    assert not res.metrics["finite"] and "divergence" in res.error and res.metrics["steps"] == 1
    nan_ctrl = _Offset(np.array([np.nan, 0.0]))
    res = run_closed_loop(_FakeRobot(), nan_ctrl, ref)
    assert not res.metrics["finite"] and "invalid action" in res.error


def test_dropped_and_noisy_observations():
    ref = _line_reference(n=81, slope=0.01)  # q stays inside the fake joint limits (|q| <= 1)
    ctrl = _Offset(np.zeros(2))
    res = run_closed_loop(_FakeRobot(), ctrl, ref, seed=3, drop_rate=0.3, obs_noise_std=0.01)
    valid = np.array([c[1] for c in ctrl.calls])
    assert res.error is None and len(valid) == 80 and np.array_equal(valid, res.valid)
    assert 0.15 < 1 - valid.mean() < 0.45
    assert all(np.all(np.isnan(c[0])) for c in ctrl.calls if not c[1])
    seen = np.array([c[0] for c in ctrl.calls if c[1]])
    true = res.obs[:-1][valid]
    assert 0.005 < np.std(seen - true) < 0.015
    again = run_closed_loop(_FakeRobot(), _Offset(np.zeros(2)), ref, seed=3, drop_rate=0.3, obs_noise_std=0.01)
    assert np.array_equal(again.valid, res.valid)


@pytest.mark.mujoco
def test_pd_survives_dropped_observations_on_the_pam():
    robot = make_robot("pam")
    ref = make_reference(robot, n_waypoints=1, seed=2)
    res = run_closed_loop(robot, PD(robot), ref, drop_rate=0.3, seed=1)
    assert res.metrics["finite"] and res.metrics["rmse"] < 0.08  # measured 0.044


@pytest.mark.mujoco
def test_save_video_degrades_gracefully_without_gl(tmp_path, monkeypatch, capsys):
    import mujoco

    robot = make_robot("pam")
    res = run_closed_loop(robot, PD(robot), make_reference(robot, n_waypoints=1, seed=0), n_steps=20)

    def no_gl(*args, **kwargs):
        raise RuntimeError("no display")

    monkeypatch.setattr(mujoco, "Renderer", no_gl)
    assert res.save_video(tmp_path / "run.gif") is False
    assert not (tmp_path / "run.gif").exists()
    assert "no OpenGL backend available (no display)" in capsys.readouterr().err


@pytest.mark.mujoco
def test_save_video_writes_an_animated_gif_where_gl_works(tmp_path):
    from PIL import Image

    robot = make_robot("pam")
    res = run_closed_loop(robot, PD(robot), make_reference(robot, n_waypoints=1, seed=0), n_steps=20)
    if not res.save_video(tmp_path / "run.gif", fps=30):
        pytest.skip("no GL backend on this machine (the test above covers that path)")
    with Image.open(tmp_path / "run.gif") as gif:
        assert gif.n_frames > 1 and gif.size == (480, 360)


@pytest.mark.parametrize("preset", [None, "osmesa"])
def test_headless_gl_default_picks_egl_only_when_nothing_is_set(preset):
    import ctypes.util
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    if preset:
        env["MUJOCO_GL"] = preset
    code = "import os, sim; print(os.environ.get('MUJOCO_GL'))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    expected = preset or ("egl" if ctypes.util.find_library("EGL") else "None")
    assert out.stdout.strip() == expected
