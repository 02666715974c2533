"""Your own robot from an MJCF: the plant with effects, its nominal model, the registry.

Independent references: MuJoCo's own dynamics of the MJCF as written (gear included) for the
nominal model, the compiled plant's fields for the effects, and closed-loop tracking (computed
torque on a plant without effects must track to rounding: its model is then exact).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from acrkn_mpc import PD, ComputedTorque, Effects, make_reference, register_robot, robot_from_mjcf, run_closed_loop
from sim import OverrideError, collect_episodes, make_robot, read_episodes
from sim.registry import USER_ROBOTS
from sim.robots.user import PLANAR_ARM_MJCF

pytestmark = pytest.mark.mujoco

ARM = PLANAR_ARM_MJCF.read_text()  # the arm of examples/05_your_robot.py

EFFECTS = Effects(actuator_lag_s=0.03, coulomb=(0.5, 0.2), viscous=0.3, payload_kg=0.5, deadzone=0.05)


def test_without_effects_computed_torque_tracks_to_rounding_and_the_nominal_model_is_mujocos():
    robot = robot_from_mjcf(ARM, dt=0.01, ee_site="tip", velocity_limit=1.5)
    ref = make_reference(robot, n_waypoints=3, seed=1)
    ct = run_closed_loop(robot, ComputedTorque.for_robot(robot), ref, seed=1, record_states=False).metrics
    pd = run_closed_loop(robot, PD.for_robot(robot), ref, seed=1, record_states=False).metrics
    assert ct["max_error"] < 2e-3 < pd["max_error"], (ct["max_error"], pd["max_error"])
    # gravity hold in command units = MuJoCo's bias force of the MJCF as written, divided by its gear
    m = mujoco.MjModel.from_xml_string(ARM)
    d = mujoco.MjData(m)
    q = np.array([0.4, -0.7])
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    hold = robot.nominal.inverse_dynamics(q, np.zeros(2), np.zeros(2))
    np.testing.assert_allclose(hold, d.qfrc_bias / m.actuator_gear[:, 0], rtol=1e-9, atol=1e-9)
    assert robot.ee_position(q) is not None and robot.action_names == ("m1", "m2")
    np.testing.assert_allclose(robot.action_high, [15.0, 8.0])
    np.testing.assert_allclose(robot.joint_low, [-2.5, -2.5])


def test_the_effects_are_in_the_plant_and_not_in_the_nominal_model():
    robot = robot_from_mjcf(ARM, dt=0.01, effects=EFFECTS)
    plant, nominal = robot.model, robot.nominal.model
    np.testing.assert_allclose(plant.dof_frictionloss, [0.5, 0.2])
    np.testing.assert_allclose(plant.dof_damping, [0.3, 0.3])
    assert plant.na == 2 and list(plant.actuator_dyntype) == [int(mujoco.mjtDyn.mjDYN_FILTEREXACT)] * 2
    np.testing.assert_allclose(plant.actuator_dynprm[:, 0], [0.03, 0.03])
    assert plant.body("acrkn_payload").mass[0] == pytest.approx(0.5)
    assert nominal.na == 0 and not nominal.dof_frictionloss.any() and nominal.nbody == plant.nbody - 1
    # the deadzone: 5 % of the half range around the middle does nothing, the limits still act fully
    np.testing.assert_allclose(robot._command_to_ctrl(np.array([0.7, -0.3])), [0.0, 0.0])
    np.testing.assert_allclose(robot._command_to_ctrl(np.array([15.0, -8.0])), [15.0, -8.0])
    ref = make_reference(robot, n_waypoints=3, seed=1)
    ct = run_closed_loop(robot, ComputedTorque.for_robot(robot), ref, seed=1, record_states=False).metrics
    assert ct["max_error"] > 0.02  # the rigid-body model is now wrong: something for a learned model to do


@pytest.mark.parametrize(
    ("xml", "match"),
    [
        ("not xml at all, nor a file", "no such MJCF file"),
        ("<mujoco><worldbody><body><joint/><geom size='.1'/></body></worldbody></mujoco>", "no actuators"),
        (ARM.replace(' ctrlrange="-8 8"', ""), "needs a ctrlrange"),
        (ARM.replace('<motor name="m2" joint="j2" gear="1" ctrlrange="-8 8"/>', ""), "one hinge or slide joint per"),
        (ARM.replace('<motor name="m1"', '<position name="m1"'), "not a motor|bias"),
        (ARM.replace("<mujoco", "<mujocoo", 1), "cannot read"),
    ],
)
def test_an_mjcf_outside_the_contract_is_one_clear_error(xml, match):
    with pytest.raises(OverrideError, match=match):
        robot_from_mjcf(xml)


def test_bad_settings_are_one_clear_error():
    with pytest.raises(OverrideError, match="dt"):
        robot_from_mjcf(ARM, dt=0.0105)
    with pytest.raises(OverrideError, match="home"):
        robot_from_mjcf(ARM, home=[3.0, 0.0])
    with pytest.raises(OverrideError, match="coulomb"):
        robot_from_mjcf(ARM, effects=Effects(coulomb=(0.1, 0.2, 0.3)))
    with pytest.raises(OverrideError, match="payload"):
        robot_from_mjcf(ARM, effects=Effects(payload_kg=1.0, payload_site="nowhere"))
    with pytest.raises(OverrideError, match=">= 0"):
        Effects(viscous=-1.0)


def test_a_registered_robot_is_built_by_name_and_collected_like_a_shipped_one(tmp_path):
    register_robot("test_planar2", lambda **kw: robot_from_mjcf(ARM, name="test_planar2", effects=EFFECTS, **kw))
    try:
        with pytest.raises(ValueError, match="registered already"):
            register_robot("test_planar2", lambda **kw: None)
        with pytest.raises(ValueError, match="shipped robot"):
            register_robot("panda", lambda **kw: None)
        robot = make_robot("test_planar2", dt=0.02)
        assert robot.name == "test_planar2" and robot.dt == 0.02
        path = collect_episodes("test_planar2", 2, 30, 0, tmp_path / "d.npz", progress=False)
        arrays, meta = read_episodes(path)
        assert meta["robot"] == "test_planar2" and meta["obs_names"] == ["q1", "q2", "qd1", "qd2"]
        assert meta["parameters"]["effects"]["actuator_lag_s"] == 0.03 and np.isfinite(arrays["obs"]).all()
    finally:
        USER_ROBOTS.pop("test_planar2", None)
