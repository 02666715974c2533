"""The plants: determinism, state round trip, bad input, clipping, registry and overrides."""

from __future__ import annotations

import json

import numpy as np
import pytest

import sim
from sim import ActionError, OverrideError, SimulationError, UnknownRobotError, make_robot

pytestmark = pytest.mark.mujoco
NAMES = sorted(sim.ROBOTS)


def _random_run(robot, seed: int, steps: int = 60) -> np.ndarray:
    robot.reset(seed)
    rng = np.random.default_rng(seed)
    return np.array([robot.step(rng.uniform(robot.action_low, robot.action_high)) for _ in range(steps)])


@pytest.mark.parametrize("name", NAMES)
def test_contract_attributes(name):
    r = make_robot(name)
    n = r.n_joints
    assert r.obs_dim == 2 * n and len(r.obs_names) == r.obs_dim
    assert r.action_low.shape == r.action_high.shape == (r.act_dim,) == (len(r.action_names),)
    for key in ("joint_low", "joint_high", "velocity_limit", "pd_kp", "pd_kd"):
        assert getattr(r, key).shape == (n,), key
    assert np.all(r.joint_low < r.joint_high) and np.all(r.action_low < r.action_high)
    obs = r.reset(0)
    assert obs.shape == (r.obs_dim,)
    assert np.array_equal(obs[r.position_slice], r.observation()[:n])
    meta = r.metadata()
    assert meta["robot"] == name and meta["dt"] == r.dt and meta["obs_names"] == list(r.obs_names)


@pytest.mark.parametrize("name", NAMES)
def test_same_seed_same_trajectory_bit_for_bit(name):
    a = _random_run(make_robot(name), seed=3)
    b = _random_run(make_robot(name), seed=3)
    c = _random_run(make_robot(name), seed=4)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("name", NAMES)
def test_set_state_get_state_round_trip(name):
    r = make_robot(name)
    _random_run(r, seed=1, steps=30)
    state = r.get_state()
    u = 0.5 * (r.action_low + r.action_high) + 0.3 * (r.action_high - r.action_low)
    first = np.array([r.step(u) for _ in range(20)])
    r.set_state(state)
    assert np.array_equal(r.get_state(), state)
    second = np.array([r.step(u) for _ in range(20)])
    assert np.array_equal(first, second)


@pytest.mark.parametrize("name", NAMES)
def test_bad_actions_raise_action_error(name):
    r = make_robot(name)
    good = 0.5 * (r.action_low + r.action_high)
    with pytest.raises(ActionError, match="shape"):
        r.step(np.zeros(r.act_dim + 1))
    bad = good.copy()
    bad[0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        r.step(bad)


@pytest.mark.parametrize("name", NAMES)
def test_out_of_range_actions_are_clipped_and_counted(name):
    r = make_robot(name)
    r.reset(0)
    u = 0.5 * (r.action_low + r.action_high)
    u[0] = r.action_high[0] + 10.0
    u[-1] = r.action_low[-1] - 10.0
    r.step(u)
    assert r.limit_hits == 2
    clipped = np.clip(u, r.action_low, r.action_high)
    after_clip = r.get_state()
    r.reset(0)
    r.step(clipped)
    assert r.limit_hits == 0
    assert np.array_equal(r.get_state()[:-1], after_clip[:-1])  # same physics as clipped


def test_unknown_robot_lists_known_ones():
    with pytest.raises(UnknownRobotError) as err:
        make_robot("kuka")
    assert isinstance(err.value, KeyError)
    for name in NAMES:
        assert name in str(err.value)


def test_unknown_override_lists_known_ones():
    with pytest.raises(OverrideError) as err:
        make_robot("panda", payload=1.0)
    assert isinstance(err.value, TypeError)
    for key in ("payload_kg", "friction_scale", "stiffness_scale", "dt"):
        assert key in str(err.value)
    with pytest.raises(OverrideError, match="number"):
        make_robot("pam", payload_kg="heavy")
    with pytest.raises(OverrideError, match="dt"):
        make_robot("panda", dt=0.0025)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize(
    ("name", "key", "wrap"),
    [
        ("panda", "payload_kg", None),
        ("panda", "lag_s", None),
        ("pam", "co_contraction", None),
        ("panda", "coulomb", 7),
        ("hydraulic", "pd_kp", 3),
    ],
)
def test_non_finite_overrides_are_refused(bad, name, key, wrap):
    """A NaN or infinite override (a scalar, or one entry of a per-joint tuple) is an OverrideError:
    it used to build a robot whose physics or gains were NaN."""
    value = bad if wrap is None else (1.0,) * (wrap - 1) + (bad,)
    with pytest.raises(OverrideError, match=f"override {key!r} must be finite"):
        make_robot(name, **{key: value})
    with pytest.raises(OverrideError, match=f"override {key!r} must be finite"):
        sim.robot_config(name, **{key: value})


def test_a_tuple_override_of_words_is_an_override_error():
    with pytest.raises(OverrideError, match="expects a sequence of 7 numbers"):
        make_robot("panda", coulomb="abcdefg")


def test_overrides_change_the_physics():
    base = make_robot("panda")
    heavy = make_robot("panda", payload_kg=2.0, dt=0.002)
    assert heavy.dt == 0.002 and heavy.n_substeps == 2
    assert heavy.model.body_mass.sum() == pytest.approx(base.model.body_mass.sum() + 2.0)
    # the nominal model stays the nominal one: a payload is an unmodelled mismatch
    assert heavy.nominal.model.body_mass.sum() == pytest.approx(base.nominal.model.body_mass.sum())
    soft = make_robot("panda", stiffness_scale=0.5, friction_scale=2.0)
    assert soft.model.jnt_stiffness[1] == pytest.approx(0.5 * base.model.jnt_stiffness[1])
    assert soft.model.dof_frictionloss[0] == pytest.approx(2.0 * base.model.dof_frictionloss[0])


def test_divergence_raises_simulation_error_with_time_and_state(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warning to ./MUJOCO_LOG.TXT
    r = make_robot("pam")
    r.reset(0)
    r.data.qvel[:] = 1e12  # force an unstable state
    with pytest.raises(SimulationError, match=r"t=.*state="):
        r.step(np.zeros(r.act_dim))


def test_panda_torque_limits_and_physics_rate():
    r = make_robot("panda")
    assert np.allclose(r.action_high, [87, 87, 87, 87, 12, 12, 12])
    assert r.model.opt.timestep == 0.001 and r.dt == 0.005
    assert make_robot("pam").dt == 0.01 and make_robot("hydraulic").dt == 0.01


@pytest.mark.parametrize("name", NAMES)
def test_static_map_round_trip(name):
    r = make_robot(name)
    obs = r.reset(0)
    tau = 0.3 * r.nominal.gravity(obs[: r.n_joints]) + 0.01 * r.pd_kp
    assert np.allclose(r.action_to_torque(r.torque_to_action(tau, obs), obs), tau, atol=1e-8)


def test_pam_split_keeps_co_contraction():
    r = make_robot("pam")
    obs = r.reset(0)
    u = r.torque_to_action(np.zeros(4), obs).reshape(4, 2)
    assert np.allclose(u.sum(axis=1), 2 * r.co_contraction, atol=1e-9)
    assert np.all(u > 0.05)


def test_hydraulic_deadzone_stops_small_commands():
    r = make_robot("hydraulic")
    r.reset(q0=r.home)
    r.set_state(r.get_state())
    u = np.array([0.05, 0.0, 0.0])  # inside the deadzone (0.08)
    x = r.sim_state()
    x_small = r.step_sim_state(x, u)
    x_zero = r.step_sim_state(x, np.zeros(3))
    assert np.array_equal(x_small, x_zero)
    assert not np.array_equal(r.step_sim_state(x, np.array([0.2, 0, 0])), x_zero)


def test_panda_control_period_range():
    assert make_robot("panda", dt=0.001).n_substeps == 1
    assert make_robot("panda", dt=0.01).n_substeps == 10
    with pytest.raises(OverrideError, match="between 0.001 and 0.01"):
        make_robot("panda", dt=0.02)


def test_panda_parameter_file_from_env_var(monkeypatch, tmp_path):
    import json

    from sim.robots import panda

    params = json.loads(panda.ASSET.read_text())
    params["links"]["panda_link7"]["mass"] += 1.0
    path = tmp_path / "p.json"
    path.write_text(json.dumps(params))
    monkeypatch.setenv(panda.ENV_VAR, str(path))
    heavier = make_robot("panda")
    monkeypatch.delenv(panda.ENV_VAR)
    assert heavier.model.body_mass.sum() == pytest.approx(make_robot("panda").model.body_mass.sum() + 1.0)


def test_sim_imports_no_other_layer():
    import subprocess
    import sys

    code = (
        "import sys, sim, sim.gym_env, sim.plots; bad = [m for m in sys.modules if "
        "m.split('.')[0] in ('learned_models', 'controllers', 'acrkn_mpc', 'torch')]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr


@pytest.mark.parametrize(
    ("name", "overrides", "message"),
    [
        ("panda", {"timestep": 0.0}, "timestep must be > 0"),  # (was a ZeroDivisionError)
        ("panda", {"timestep": 1e-6}, "5000 physics steps per control step"),  # (was accepted)
        ("pam", {"dt": 0.02, "timestep": 0.0001}, "200 physics steps per control step"),
        ("pam", {"joint_low": (2.0,) * 4}, "joint_low must be < joint_high in every joint, got joint 1"),
        ("pam", {"joint_low": (1.5, 1.2, 1.5, 1.5)}, "joint_low must be < joint_high"),  # (MuJoCo's ValueError)
        ("pam", {"home": (5.0,) * 4}, r"home must lie within the joint limits, got joint 1: 5.0 outside \[-1.5, 1.5\]"),
        ("hydraulic", {"joint_high": (0.0, -2.0, 1.0)}, "home must lie within the joint limits"),
        ("pam", {"link_mass": (-1.0,) * 4}, "link_mass must be > 0 in every entry"),  # (MuJoCo's ValueError)
        ("pam", {"link_length": (0.0,) * 4}, "link_length must be > 0 in every entry"),  # (MuJoCo's ValueError)
        ("pam", {"co_contraction": 1.5}, r"co_contraction must be in \[0, 1\]"),
        ("hydraulic", {"no_load_speed": (0.0,) * 3}, "no_load_speed must be > 0"),  # (was a ZeroDivisionError)
        ("hydraulic", {"deadzone": 1.0}, r"deadzone must be in \[0, 1\)"),
        ("hydraulic", {"coulomb": (-1.0, 1.0, 1.0)}, "coulomb must be >= 0 in every entry"),
        ("panda", {"lag_s": 0.0}, "lag_s must be > 0"),
        ("panda", {"pd_kp": (-1.0,) * 7}, "pd_kp must be >= 0"),
    ],
)
def test_out_of_range_physical_overrides_are_one_line_override_errors_naming_the_field(name, overrides, message):
    """Zero / negative physical parameters, crossed joint limits, a home outside them and a
    physics step far below the control period: each was accepted, or another exception
    (ZeroDivisionError, MuJoCo's ValueError); now an OverrideError of one line."""
    with pytest.raises(OverrideError, match=message) as err:
        make_robot(name, **overrides)
    assert "\n" not in str(err.value)
    with pytest.raises(OverrideError, match=message):
        sim.robot_config(name, **overrides)  # (checked before anything is built)


def test_the_substep_cap_and_the_field_ranges_leave_the_usual_overrides_alone():
    from sim.registry import MAX_SUBSTEPS

    assert make_robot("pam", dt=0.02, timestep=0.0005).n_substeps == 40
    assert make_robot("hydraulic", dt=0.01, timestep=0.0001).n_substeps == MAX_SUBSTEPS == 100
    make_robot("pam", friction_scale=0.0, stiffness_scale=0.0, payload_kg=2.0, co_contraction=0.0)
    make_robot("hydraulic", deadzone=0.0, backlash_rad=0.0, joint_low=(-0.3, -2.4, -1.5), home=(-0.3, -2.4, -1.5))


@pytest.mark.parametrize("value", ["nope.json", 5, ""])
def test_a_panda_parameters_file_that_cannot_be_read_is_an_override_error(value):
    """It was FileNotFoundError / IsADirectoryError."""
    with pytest.raises(OverrideError, match="parameters_file .* cannot be read"):
        make_robot("panda", parameters_file=value)


def test_a_panda_parameters_file_of_other_contents_is_an_override_error(tmp_path):
    """Other JSON was a KeyError; limits that cross were accepted."""
    other = tmp_path / "other.json"
    other.write_text('{"links": {}}')
    with pytest.raises(OverrideError, match="is not a Panda parameter file"):
        make_robot("panda", parameters_file=str(other))
    from sim.robots import panda

    params = json.loads(panda.ASSET.read_text())
    params["joints"][0]["limit"]["lower"] = params["joints"][0]["limit"]["upper"]
    crossed = tmp_path / "crossed.json"
    crossed.write_text(json.dumps(params))
    with pytest.raises(OverrideError, match="lower < upper"):
        make_robot("panda", parameters_file=str(crossed))


def test_a_model_mujoco_refuses_is_an_override_error(monkeypatch):
    """A last guard: MuJoCo's compiler error on a model the field checks let through is one line."""
    from sim import registry

    def refused(cfg):
        raise ValueError("Error: something MuJoCo dislikes\nElement name 'link1'")

    monkeypatch.setitem(registry.ROBOTS, "pam", (registry.ROBOTS["pam"][0], refused))
    with pytest.raises(OverrideError, match=r"pam: MuJoCo refused the model of overrides \['payload_kg'\]") as err:
        make_robot("pam", payload_kg=1.0)
    assert "\n" not in str(err.value)
