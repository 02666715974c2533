"""The ac-RKN inverse head as a feed-forward term (``InverseFeedForward``), on the shipped
models: it must help PD, not fight it."""

from __future__ import annotations

import numpy as np
import pytest

from acrkn_mpc import (
    PD,
    ComputedTorque,
    InverseFeedForward,
    load_pretrained,
    make_reference,
    make_robot,
    run_closed_loop,
)

pytestmark = pytest.mark.mujoco


def test_inverse_feedforward_halves_pd_error_on_the_hydraulic_arm():
    robot = make_robot("hydraulic")
    ref = make_reference(robot, n_waypoints=3, seed=2)
    pd = run_closed_loop(robot, PD.for_robot(robot), ref, n_steps=400).metrics["rmse"]
    ff = run_closed_loop(robot, InverseFeedForward.for_robot(robot, load_pretrained("hydraulic")), ref, n_steps=400)
    assert ff.metrics["finite"]
    assert ff.metrics["rmse"] < 0.5 * pd, (ff.metrics["rmse"], pd)


def test_learned_feedforward_beats_the_rigid_body_feedforward_on_a_whole_reference():
    """The independent reference is computed torque: PD + the nominal rigid-body inverse
    dynamics at the reference, with the same PD gains."""
    robot = make_robot("hydraulic")
    ref = make_reference(robot, n_waypoints=3, seed=3)
    ct = run_closed_loop(robot, ComputedTorque.for_robot(robot), ref).metrics["rmse"]
    ff = run_closed_loop(robot, InverseFeedForward.for_robot(robot, load_pretrained("hydraulic")), ref).metrics
    assert ff["finite"]
    assert ff["rmse"] < 0.5 * ct, (ff["rmse"], ct)


def test_feedforward_does_not_sum_up_the_pd_term():
    """Holding still at the start pose, the feed-forward stays bounded and changes slowly; the
    integrating form (head output used as is) drifted to the actuator limits here."""
    robot = make_robot("hydraulic")
    ref = make_reference(robot, n_waypoints=2, seed=5)
    ctrl = InverseFeedForward.for_robot(robot, load_pretrained("hydraulic"))
    res = run_closed_loop(robot, ctrl, ref, n_steps=150)
    jumps = np.abs(np.diff(res.actions, axis=0)).max()
    assert res.metrics["finite"] and jumps < 0.5, jumps


def test_reference_driven_feedforward_beats_pd_on_the_muscle_arm():
    """On pam the shipped model carries ``belief="reference"``; the robot-driven belief made the
    feed-forward worse than PD there (0.20 against 0.04 rad on references 11-13)."""
    robot = make_robot("pam")
    model = load_pretrained("pam")
    ref = make_reference(robot, n_waypoints=3, seed=2)
    ctrl = InverseFeedForward.for_robot(robot, model)
    assert ctrl.belief == "reference"
    pd = run_closed_loop(robot, PD.for_robot(robot), ref, n_steps=400).metrics["rmse"]
    ff = run_closed_loop(robot, ctrl, ref, n_steps=400).metrics
    assert ff["finite"]
    # 0.46x with the head refitted on white-noise data; the head before the refit gave 0.71x
    assert ff["rmse"] < 0.55 * pd, (ff["rmse"], pd)


def test_refitted_panda_feedforward_halves_pd_error_and_is_smoothed():
    """The shipped panda head (refitted on white-noise data) with its 5-step smoothing: under
    half of PD's error on the first 400 steps of reference 4 (0.44x; the head before the refit
    0.52x), and its command moves little from step to step (0.055 of the half range, RMS;
    unsmoothed 0.50, the head before the refit 0.22)."""
    robot = make_robot("panda")
    ctrl = InverseFeedForward.for_robot(robot, load_pretrained("panda"))
    assert ctrl.lookahead == 3  # the smoothing runs the chain two steps ahead
    ref = make_reference(robot, n_waypoints=3, seed=4)
    pd = run_closed_loop(robot, PD.for_robot(robot), ref, n_steps=400).metrics["rmse"]
    ff = run_closed_loop(robot, ctrl, ref, n_steps=400).metrics
    assert ff["finite"]
    assert ff["rmse"] < 0.5 * pd, (ff["rmse"], pd)
    assert ff["action_rate_rms"] < 0.1, ff["action_rate_rms"]


def test_reference_driven_feedforward_ignores_the_observations():
    """With the belief filtered on the reference, the feed-forward term is the same whatever
    the robot does, and a dropped (NaN) observation changes nothing in it."""
    robot = make_robot("panda")
    model = load_pretrained("panda")
    ref = make_reference(robot, n_waypoints=2, seed=4)
    a = InverseFeedForward(model, PD.for_robot(robot), belief="reference")
    b = InverseFeedForward(model, PD.for_robot(robot), belief="reference")
    rng = np.random.default_rng(0)
    obs = robot.reset(0)
    terms = []
    for k in range(30):
        window = ref.window(k, a.lookahead)
        noisy = obs + rng.normal(scale=0.05, size=obs.shape)
        act_b = b.act(np.full_like(obs, np.nan) if k in (5, 6) else noisy, window, valid=k not in (5, 6))
        act_a = a.act(obs, window)
        assert np.all(np.isfinite(act_a)) and np.all(np.isfinite(act_b))
        assert a._ff is not None
        np.testing.assert_array_equal(a._ff, b._ff)
        terms.append(a._ff.copy())
        obs = robot.step(act_a)
    assert np.ptp(np.array(terms), axis=0).max() > 1e-3  # the term moves along the reference


def test_smoothed_term_is_the_centred_mean_of_the_unsmoothed_chain():
    """``smoothing_window=5``: the term at step k is the mean of the plain chain's terms at
    k-2 .. k+2 (fewer at the start), computed from the reference's coming samples."""
    robot = make_robot("panda")
    model = load_pretrained("panda")
    ref = make_reference(robot, n_waypoints=2, seed=4)
    plain = InverseFeedForward(model, PD.for_robot(robot), belief="reference")
    smooth = InverseFeedForward(model, PD.for_robot(robot), belief="reference", smoothing_window=5)
    assert (plain.lookahead, smooth.lookahead) == (1, 3)
    obs = robot.reset(0)
    terms, smoothed = [], []
    for k in range(40):
        plain.act(obs, ref.window(k, plain.lookahead))
        smooth.act(obs, ref.window(k, smooth.lookahead))
        terms.append(plain._ff.copy())
        smoothed.append(smooth._ff.copy())
    terms = np.array(terms)
    for k in range(38):
        np.testing.assert_allclose(smoothed[k], terms[max(0, k - 2) : k + 3].mean(0), rtol=1e-12, atol=1e-12)
    assert np.abs(np.diff(terms, axis=0)).mean() > 2 * np.abs(np.diff(smoothed, axis=0)).mean()


def test_feedforward_settings_are_checked():
    robot = make_robot("hydraulic")
    model = load_pretrained("hydraulic")
    with pytest.raises(ValueError, match="belief must be one of"):
        InverseFeedForward(model, PD.for_robot(robot), belief="plan")
    with pytest.raises(ValueError, match="odd integer"):
        InverseFeedForward(model, PD.for_robot(robot), belief="reference", smoothing_window=4)
    with pytest.raises(ValueError, match="needs belief='reference'"):
        InverseFeedForward(model, PD.for_robot(robot), belief="robot", smoothing_window=3)
    smooth = InverseFeedForward(model, PD.for_robot(robot), belief="reference", smoothing_window=3)
    with pytest.raises(ValueError, match="window has 2 rows; the inverse chain needs lookahead \\+ 1 = 3"):
        smooth.act(robot.reset(0), make_reference(robot, n_waypoints=2, seed=1).window(0, 1))
    model.metadata["feedforward"] = {"belief": "reference", "gain": 2}
    with pytest.raises(ValueError, match="unknown feed-forward settings \\['gain'\\]"):
        InverseFeedForward.for_robot(robot, model)
    model.metadata["feedforward"] = {"belief": "reference"}
    assert InverseFeedForward.for_robot(robot, model).belief == "reference"
    assert InverseFeedForward.for_robot(robot, model, belief="robot").belief == "robot"


@pytest.mark.parametrize("belief", ["robot", "reference"])
def test_feedforward_solve_time_includes_the_filter(belief):
    """The reported step time covers the belief update too (it once covered only the PD and
    the head, so the robot-driven filter step went uncounted)."""
    import time

    robot = make_robot("hydraulic")
    ctrl = InverseFeedForward(load_pretrained("hydraulic"), PD.for_robot(robot), belief=belief)
    update = ctrl.tracker.update

    def slow_update(*args, **kwargs):
        time.sleep(0.02)
        return update(*args, **kwargs)

    ctrl.tracker.update = slow_update
    ref = make_reference(robot, n_waypoints=2, seed=1)
    ctrl.act(robot.reset(0), ref.window(0, ctrl.lookahead))
    assert ctrl.diagnostics["solve_time_s"] >= 0.02
