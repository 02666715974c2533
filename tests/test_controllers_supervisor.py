"""The tracking-error supervisor: when it hands over, when it hands back, what the primary is
told, and a closed loop in which it keeps a controller that goes wrong from losing the robot."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from controllers import PD, Supervisor, SupervisorConfig
from controllers.supervisor import BLACKOUT_WINDOWS
from sim import make_reference, make_robot, run_closed_loop

N = 2


class Constant:
    """A controller that always sends ``value``; records the steps it only followed."""

    lookahead = 3

    def __init__(self, value: float) -> None:
        self.value, self.diagnostics = value, {"solve_time_s": 0.0}
        self.reset()

    def reset(self) -> None:
        self.followed, self.acted, self.resets = [], 0, getattr(self, "resets", 0) + 1

    def act(self, obs, reference, valid=True):
        self.acted += 1
        return np.full(N, self.value)

    def follow(self, obs, reference, valid, action):
        self.followed.append(np.array(action))


def _window(q_ref: float = 0.0):
    q = np.full((4, N), q_ref)
    return SimpleNamespace(q=q, qd=np.zeros_like(q), qdd=np.zeros_like(q))


def _obs(error: float) -> np.ndarray:
    return np.array([error, 0.0, 0.0, 0.0])  # [q (2), qd (2)]; joint 0 off the reference


def test_hands_over_above_enter_and_back_after_leave_steps_below_leave():
    primary, fallback = Constant(1.0), Constant(-1.0)
    sup = Supervisor(primary, fallback, SupervisorConfig(enter_error=0.03, leave_error=0.02, leave_steps=3))
    assert sup.lookahead == 3
    errors = [0.0, 0.029, 0.031, 0.05, 0.025, 0.01, 0.01, 0.021, 0.01, 0.01, 0.01, 0.0, 0.029]
    sent = [sup.act(_obs(e), _window())[0] for e in errors]
    # the mode is decided on each step's observation before anyone acts: 0.031 > enter, so the
    # fallback's action from that step on; 0.025 is above leave (calm count 0); the 0.021 restarts
    # the count; after three steps in a row below 0.02 the primary acts on the third
    assert sent == [1, 1, -1, -1, -1, -1, -1, -1, -1, -1, 1, 1, 1]
    assert sup.switches == 1 and sup.fallback_steps == 8
    # the primary plans only on its own steps and follows on the fallback's (with that action)
    assert primary.acted == 5 and len(primary.followed) == 8 and all((a == -1.0).all() for a in primary.followed)
    assert fallback.acted == len(errors)  # the fallback acts at every step: its state stays current
    assert sup.diagnostics["supervisor_mode"] == "primary" and sup.diagnostics["supervisor_switches"] == 1


def test_the_error_is_the_largest_joint_error_against_row_0_of_the_reference():
    sup = Supervisor(Constant(1.0), Constant(-1.0), SupervisorConfig(enter_error=0.03, leave_error=0.02))
    near = np.array([0.5, 0.525, 9.0, -9.0])  # positions within 0.03; velocities are not positions
    assert sup.act(near, _window(0.5))[0] == 1.0 and not sup.in_fallback
    far = np.array([0.5, 0.535, 0.0, 0.0])  # joint 1 is 0.035 off row 0
    assert sup.act(far, _window(0.5))[0] == -1.0 and sup.in_fallback
    window = _window(0.5)
    window.q[1:] = 0.535  # later rows are not the current reference
    sup.reset()
    assert sup.act(far, window)[0] == -1.0


def test_a_missing_or_nan_observation_keeps_the_mode():
    sup = Supervisor(Constant(1.0), Constant(-1.0), SupervisorConfig(leave_steps=1))
    assert sup.act(_obs(0.0), _window(), valid=False)[0] == 1.0
    sup.act(_obs(0.1), _window())
    assert sup.in_fallback
    assert sup.act(np.full(2 * N, np.nan), _window())[0] == -1.0
    assert sup.act(_obs(0.0), _window(), valid=False)[0] == -1.0  # a dropped reading is no calm step
    assert sup.act(_obs(0.0), _window())[0] == 1.0


def test_reset_resets_both_controllers_and_the_mode():
    primary, fallback = Constant(1.0), Constant(-1.0)
    sup = Supervisor(primary, fallback)
    sup.act(_obs(0.1), _window())
    sup.reset()
    assert not sup.in_fallback and sup.switches == 0 and sup.fallback_steps == 0
    assert primary.resets == 3 and fallback.resets == 3  # construction, Supervisor.__init__, reset


def test_bad_settings_and_a_primary_that_cannot_follow_are_errors():
    with pytest.raises(ValueError, match="leave_error <= enter_error"):
        SupervisorConfig(enter_error=0.02, leave_error=0.03)
    with pytest.raises(ValueError, match="0 < leave_error"):
        SupervisorConfig(leave_error=0.0)
    with pytest.raises(ValueError, match="leave_steps"):
        SupervisorConfig(leave_steps=0)
    with pytest.raises(TypeError, match="follow"):
        Supervisor(PD.for_robot(make_robot("panda")), Constant(0.0))  # a PD cannot follow


class GoesWrong:
    """PD that, from step ``start`` to ``stop``, pushes joint 0 toward its upper torque limit."""

    def __init__(self, robot, start: int, stop: int) -> None:
        self.pd, self.start, self.stop = PD.for_robot(robot), start, stop
        self.lookahead, self.high = self.pd.lookahead, np.asarray(robot.action_high, dtype=np.float64)
        self.reset()

    @property
    def diagnostics(self):
        return self.pd.diagnostics

    def reset(self) -> None:
        self.pd.reset()
        self.k, self.followed = 0, 0

    def act(self, obs, reference, valid=True):
        a = self.pd.act(obs, reference, valid)
        if self.start <= self.k < self.stop:
            a = a.copy()
            a[0] = self.high[0]
        self.k += 1
        return a

    def follow(self, obs, reference, valid, action):
        self.pd.act(obs, reference, valid)  # keeps its held observation current
        self.k += 1
        self.followed += 1


def test_closed_loop_the_fallback_catches_a_controller_that_goes_wrong():
    robot = make_robot("panda")
    ref = make_reference(robot, n_waypoints=1, seed=0)
    steps = 600
    alone = run_closed_loop(robot, GoesWrong(robot, 200, 320), ref, seed=0, n_steps=steps, record_states=False)
    bad = GoesWrong(robot, 200, 320)
    sup = Supervisor(bad, PD.for_robot(robot), SupervisorConfig(enter_error=0.2, leave_error=0.15, leave_steps=20))
    run = run_closed_loop(robot, sup, ref, seed=0, n_steps=steps, record_states=False)
    assert alone.metrics["max_error"] > 1.0  # unchecked, the push throws joint 0 far off
    assert run.metrics["max_error"] < 0.5 * alone.metrics["max_error"]
    assert sup.switches >= 1 and 0 < sup.fallback_steps < steps and bad.followed == sup.fallback_steps
    assert not sup.in_fallback  # the primary is back in charge once its push is over


def test_a_fallback_that_tracks_worse_than_at_the_switch_hands_back_and_is_then_distrusted():
    primary, fallback = Constant(1.0), Constant(-1.0)
    cfg = SupervisorConfig(enter_error=0.03, leave_error=0.02, leave_steps=3, fallback_patience=4)
    sup = Supervisor(primary, fallback, cfg)
    # switch at 0.04; the fallback's next four errors average 0.05 >= 0.04: back to the primary
    sent = [sup.act(_obs(e), _window())[0] for e in (0.0, 0.04, 0.045, 0.05, 0.05, 0.055)]
    assert sent == [1, -1, -1, -1, -1, 1] and sup.gave_up == 1 and sup.switches == 1
    assert sup.diagnostics["supervisor_gave_up"] == 1
    # distrusted: 0.09 < 2 x 0.05 no longer hands over, 0.11 does
    assert sup.act(_obs(0.09), _window())[0] == 1
    assert sup.act(_obs(0.11), _window())[0] == -1 and sup.switches == 2
    sup.reset()
    assert sup.gave_up == 0 and sup.act(_obs(0.04), _window())[0] == -1  # the trust is back after a reset


def test_a_fallback_that_brings_the_error_down_is_kept_until_it_is_back():
    cfg = SupervisorConfig(enter_error=0.03, leave_error=0.02, leave_steps=3, fallback_patience=4)
    sup = Supervisor(Constant(1.0), Constant(-1.0), cfg)
    errors = [0.05, 0.045, 0.04, 0.035, 0.03, 0.025, 0.022, 0.021, 0.015, 0.01, 0.01]
    sent = [sup.act(_obs(e), _window())[0] for e in errors]
    assert sent == [-1] * 10 + [1] and sup.gave_up == 0  # (means 0.0375 and 0.0223 < 0.05)
    never = Supervisor(Constant(1.0), Constant(-1.0), SupervisorConfig(fallback_patience=None, leave_steps=3))
    assert [never.act(_obs(e), _window())[0] for e in (0.04,) + (0.5,) * 100][-1] == -1


class Flagging(Constant):
    """A primary whose diagnostics say ``model_mismatch`` when ``flag`` is set."""

    flag = False

    def act(self, obs, reference, valid=True):
        self.diagnostics = {"solve_time_s": 0.0, "model_mismatch": self.flag}
        return super().act(obs, reference, valid)

    def follow(self, obs, reference, valid, action):
        self.diagnostics = {"solve_time_s": 0.0, "model_mismatch": self.flag}
        super().follow(obs, reference, valid, action)


def test_on_mismatch_hands_over_on_the_models_flag_before_the_error_grows_and_back_when_it_clears():
    primary = Flagging(1.0)
    sup = Supervisor(primary, Constant(-1.0), SupervisorConfig(leave_steps=2, on_mismatch=True))
    assert sup.act(_obs(0.0), _window())[0] == 1
    primary.flag = True  # this step's diagnostics flag; the next step decides on them
    assert sup.act(_obs(0.0), _window())[0] == 1
    assert [sup.act(_obs(0.0), _window())[0] for _ in range(3)] == [-1, -1, -1]  # calm, but still flagged
    primary.flag = False
    assert [sup.act(_obs(0.0), _window())[0] for _ in range(3)] == [-1, 1, 1]
    off = Supervisor(Flagging(1.0), Constant(-1.0), SupervisorConfig())
    off.primary.flag = True
    assert [off.act(_obs(0.0), _window())[0] for _ in range(3)] == [1, 1, 1]  # (on_mismatch off by default)


@pytest.mark.parametrize(
    "kwargs",
    [{"enter_error": float("inf"), "leave_error": float("inf")}, {"fallback_patience": 0}, {"distrust_factor": 0.5}],
)
def test_config_refuses_infinite_thresholds_and_bad_patience(kwargs):
    with pytest.raises(ValueError):
        SupervisorConfig(**kwargs)


def test_when_most_recent_observations_are_missing_the_primary_acts():
    cfg = SupervisorConfig(leave_steps=3, max_missing_share=0.5, missing_window=4, fallback_patience=None)
    sup = Supervisor(Constant(1.0), Constant(-1.0), cfg)
    sent = [sup.act(_obs(0.1), _window())[0] for _ in range(4)]  # error: the fallback from the first step
    assert sent == [-1, -1, -1, -1]
    # two missing of the last four: not more than half, the mode is kept; a third: the primary acts
    sent = [sup.act(_obs(0.1), _window(), valid=v)[0] for v in (False, False, False)]
    assert sent == [-1, -1, 1] and not sup.in_fallback
    # while starved even a large error does not hand over (three of the last four missing);
    # with two of four it does again
    assert sup.act(_obs(0.5), _window())[0] == 1
    assert sup.act(_obs(0.5), _window())[0] == -1
    never = Supervisor(Constant(1.0), Constant(-1.0), SupervisorConfig(max_missing_share=None, missing_window=4))
    never.act(_obs(0.1), _window())
    assert [never.act(_obs(0.1), _window(), valid=False)[0] for _ in range(6)] == [-1] * 6
    with pytest.raises(ValueError, match="max_missing_share"):
        SupervisorConfig(max_missing_share=1.0)


def test_after_a_blackout_the_fallback_may_take_over_at_once():
    cfg = SupervisorConfig(leave_steps=3, max_missing_share=0.5, missing_window=4, fallback_patience=None)
    sup = Supervisor(Constant(1.0), Constant(-1.0), cfg)
    assert [sup.act(_obs(0.0), _window())[0] for _ in range(4)] == [1] * 4
    gap = BLACKOUT_WINDOWS * 4
    assert [sup.act(_obs(0.0), _window(), valid=False)[0] for _ in range(gap - 1)] == [1] * (gap - 1)
    assert sup.act(_obs(0.5), _window())[0] == 1  # a gap shorter than a blackout still counts: starved
    sup.reset()
    [sup.act(_obs(0.0), _window(), valid=False) for _ in range(gap)]  # a blackout
    assert sup.act(_obs(0.5), _window())[0] == -1  # (the window is not full of the blackout any more)
