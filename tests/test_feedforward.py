"""The ac-RKN inverse head as a feed-forward term (``InverseFeedForward``), on the shipped
hydraulic model: it must help PD, not fight it."""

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
