"""Input validation at the public entries (issue 27, finding 3 and the bugs found beside it):
declared sensor ranges (an absurd but finite observation is a missing sample for every
controller, and counted), references checked against the joint limits, no silent zero command,
numpy numbers as robot overrides, and an unwritable output path as a usage error."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from acrkn_mpc import MPC, InverseFeedForward, MPCConfig
from acrkn_mpc.belief import BeliefTracker
from acrkn_mpc.cli import main as cli_main
from acrkn_mpc.mpc import NORMALISER_SIGMAS, model_observation_range
from controllers import (
    PD,
    ComputedTorque,
    FeedForwardPD,
    ProblemError,
    Supervisor,
    SupervisorConfig,
    observation_range,
    plausible_observation,
)
from learned_models.registry import ModelSizes, build_model

SIZES = ModelSizes(lod=8, num_basis=4, encoder_hidden=(24,), decoder_hidden=(24,), control_hidden=(24, 24))
N_J = 2
D_O = 2 * N_J
# finite but absurd samples (rad): a sensor fault, not a state
ABSURD = (1e6, -1e6, 1e300)


def _model(name: str = "acrkn_inverse", **metadata):
    torch.manual_seed(0)
    model = build_model(name, D_O, N_J, SIZES)
    g = np.random.default_rng(0)
    model.normalizer.fit(
        np.cumsum(g.normal(size=(8, 20, D_O)) * 0.05, 1).astype(np.float32),
        g.uniform(-1, 1, size=(8, 20, N_J)).astype(np.float32),
    )
    model.metadata.update(dt=0.01, action_low=[0.0] * N_J, action_high=[2.0] * N_J, robot="toy", **metadata)
    return model.eval()


def _window(rows: int, value: float = 0.5):
    q = np.full((rows, N_J), value)
    return SimpleNamespace(q=q, qd=np.zeros_like(q), qdd=np.zeros_like(q))


def _absurd(value: float) -> np.ndarray:
    obs = np.full(D_O, 0.1)
    obs[1] = value
    return obs


GOOD = [np.full(D_O, 0.02 * k) for k in range(3)]
RANGE = (np.array([-3.0, -3.0, -30.0, -30.0]), np.array([3.0, 3.0, 30.0, 30.0]))


# ---------------------------------------------------------------- the shared range check


def test_the_range_check_refuses_non_finite_and_outside_entries_and_bad_ranges():
    bounds = observation_range(*RANGE, D_O)
    assert plausible_observation(np.zeros(D_O), bounds)
    assert plausible_observation(RANGE[1], bounds)  # the edges are inside
    for value in (*ABSURD, 3.0001, np.nan, np.inf):
        assert not plausible_observation(_absurd(value), bounds), value
    assert plausible_observation(_absurd(1e300), None) and not plausible_observation(_absurd(np.nan), None)
    assert observation_range(None, None) is None
    for low, high, match in (
        (RANGE[0], None, "give both"),
        (RANGE[0][:3], RANGE[1], r"shape \(4,\)"),
        (RANGE[1], RANGE[0], "low < high"),
        (np.full(D_O, np.nan), RANGE[1], "low < high"),
    ):
        with pytest.raises(ProblemError, match=match):
            observation_range(low, high, D_O)


# ---------------------------------------------------------------- the robots declare a range


@pytest.mark.mujoco
@pytest.mark.parametrize("name", ["panda", "pam", "hydraulic"])
def test_every_robot_declares_a_wide_observation_range_and_writes_it_into_its_metadata(name):
    from sim import make_robot
    from sim.robots.base import OBSERVATION_POSITION_MARGIN, OBSERVATION_VELOCITY_FACTOR

    robot = make_robot(name)
    low, high = robot.observation_low, robot.observation_high
    assert low.shape == high.shape == (robot.obs_dim,)
    q, qd = robot.position_slice, robot.velocity_slice
    np.testing.assert_allclose(low[q], robot.joint_low - OBSERVATION_POSITION_MARGIN)
    np.testing.assert_allclose(high[q], robot.joint_high + OBSERVATION_POSITION_MARGIN)
    np.testing.assert_allclose(high[qd], OBSERVATION_VELOCITY_FACTOR * robot.velocity_limit)
    np.testing.assert_allclose(low[qd], -high[qd])
    meta = robot.metadata()
    assert meta["observation_low"] == low.tolist() and meta["observation_high"] == high.tolist()
    # a real run never leaves it: saturated alternating commands (the worst a controller can send)
    robot.reset(0)
    for k in range(300):
        obs = robot.step(robot.action_high if (k // 20) % 2 else robot.action_low)
        assert plausible_observation(obs, (low, high)), (k, obs)


# ---------------------------------------------------------------- PD and computed torque


def _fake_robot():
    """The part of the plant contract the for_robot constructors read, with a declared range."""
    from controllers.protocol import PDRobot  # noqa: F401  (the contract this mirrors)

    def inverse_dynamics(q, qd, qdd):
        return 0.5 * np.asarray(qdd) + 0.1

    return SimpleNamespace(
        pd_kp=np.array([40.0, 60.0]),
        pd_kd=np.array([4.0, 6.0]),
        position_slice=slice(0, N_J),
        velocity_slice=slice(N_J, D_O),
        action_low=np.full(N_J, -5.0),
        action_high=np.full(N_J, 5.0),
        torque_to_action=lambda tau, obs: np.asarray(tau) / 2.0,
        obs_dim=D_O,
        observation_low=RANGE[0],
        observation_high=RANGE[1],
        nominal=SimpleNamespace(inverse_dynamics=inverse_dynamics),
    )


@pytest.mark.parametrize("build", [PD.for_robot, ComputedTorque.for_robot])
@pytest.mark.parametrize("value", ABSURD)
def test_pd_and_computed_torque_treat_an_absurd_observation_as_missing_and_count_it(build, value):
    """A 1e6 rad sample used to be filtered in as valid and sent the command to the actuator limit;
    now it is held over like a dropped one, and counted."""
    robot = _fake_robot()
    ref = _window(2, value=0.05)
    dropped, absurd = build(robot), build(robot)
    for controller, (obs, valid) in ((dropped, (np.full(D_O, np.nan), False)), (absurd, (_absurd(value), True))):
        first = controller.act(GOOD[1], ref)
        held = controller.act(obs, ref, valid=valid)
        np.testing.assert_array_equal(held, first)  # the last usable sample, held
        assert controller.diagnostics["held"] and np.abs(held).max() < 5.0
    assert absurd.diagnostics["rejected_observations"] == 1 and dropped.diagnostics["rejected_observations"] == 0
    assert build(robot).act(_absurd(value), ref).tolist() == build(robot).act(GOOD[0], ref, valid=False).tolist()
    absurd.reset()
    assert absurd.diagnostics["rejected_observations"] == 0


def test_pd_with_a_range_of_another_size_is_refused():
    with pytest.raises(ProblemError, match=r"shape \(4,\)"):
        PD([1.0] * N_J, [0.1] * N_J, slice(0, 2), slice(2, 4), None, [-1.0] * N_J, [1.0] * N_J, 4, *RANGE[0:1], [1.0])


@pytest.mark.mujoco
def test_for_robot_takes_the_simulated_robot_s_range():
    from sim import make_robot

    robot = make_robot("hydraulic")
    for controller in (PD.for_robot(robot), ComputedTorque.for_robot(robot)):
        low, high = controller.observation_range
        np.testing.assert_array_equal(low, robot.observation_low)
        np.testing.assert_array_equal(high, robot.observation_high)
        obs = robot.reset(0)
        first = controller.act(obs, SimpleNamespace(q=obs[None, :3], qd=np.zeros((1, 3)), qdd=np.zeros((1, 3))))
        bad = obs.copy()
        bad[0] = 1e6
        again = controller.act(bad, SimpleNamespace(q=obs[None, :3], qd=np.zeros((1, 3)), qdd=np.zeros((1, 3))))
        np.testing.assert_array_equal(again, first)
        assert controller.diagnostics["rejected_observations"] == 1


# ---------------------------------------------------------------- the inverse feed-forward


def _feedforward(belief: str, with_range: bool) -> InverseFeedForward:
    extra = {"observation_low": RANGE[0], "observation_high": RANGE[1]} if with_range else {}
    pd = PD([1.0] * N_J, [0.1] * N_J, slice(0, N_J), slice(N_J, D_O), None, [0.0] * N_J, [2.0] * N_J, **extra)
    return InverseFeedForward(_model(), pd, belief=belief)


@pytest.mark.parametrize("belief", ["robot", "reference"])
@pytest.mark.parametrize("with_range", [True, False])
@pytest.mark.parametrize("value", ABSURD)
def test_inverse_feedforward_treats_an_absurd_observation_as_missing_and_counts_it(belief, with_range, value):
    """The belief and the PD both take it as a dropped sample: the same actions as with
    ``valid=False``, then and afterwards (the range is the PD's, else the model's box)."""
    ref = _window(2)
    dropped, absurd = _feedforward(belief, with_range), _feedforward(belief, with_range)
    seen = [GOOD[0], GOOD[1], GOOD[2], GOOD[2]]
    a = [dropped.act(o, ref, valid=k != 1) for k, o in enumerate([GOOD[0], np.full(D_O, np.nan), *seen[2:]])]
    b = [absurd.act(o, ref) for o in [GOOD[0], _absurd(value), *seen[2:]]]
    np.testing.assert_array_equal(np.array(b), np.array(a))
    assert absurd.diagnostics["rejected_observations"] == 1 and dropped.diagnostics["rejected_observations"] == 0
    if not with_range:
        np.testing.assert_array_equal(absurd.observation_range[1], model_observation_range(_model())[1])


# ---------------------------------------------------------------- the MPC and its estimators


@pytest.mark.parametrize("kind", ["acrkn_inverse", "ffnn"])
@pytest.mark.parametrize("value", ABSURD)
def test_mpc_treats_an_absurd_observation_as_missing_and_counts_it(kind, value):
    """Filtered in as valid, a 1e6 rad sample sent the plan to the actuator limit; now the belief
    predicts through it, exactly as through a dropped sample, and the MPC counts it."""
    warm = "inverse" if kind == "acrkn_inverse" else "shift"

    def run(second, valid):
        mpc = MPC(_model(kind), horizon=4, warm_start=warm)
        out = [mpc.act(o, _window(5), valid=v) for o, v in ((GOOD[0], True), (second, valid), (GOOD[2], True))]
        return np.array(out), mpc

    expected, dropped = run(np.full(D_O, np.nan), False)
    actions, mpc = run(_absurd(value), True)
    np.testing.assert_array_equal(actions, expected)
    assert mpc.diagnostics["rejected_observations"] == 1 and dropped.diagnostics["rejected_observations"] == 0
    assert mpc.diagnostics["missing_observations"] == 1
    mpc.reset()
    mpc.act(GOOD[0], _window(5))
    assert mpc.diagnostics["rejected_observations"] == 0


def test_mpc_range_comes_from_the_argument_else_the_metadata_else_the_normaliser():
    model = _model()
    low, high = model_observation_range(model)
    mean, std = (t.double().numpy() for t in (model.normalizer.obs_mean, model.normalizer.obs_std))
    np.testing.assert_allclose(high, mean + np.maximum(NORMALISER_SIGMAS * std, 1.0))
    np.testing.assert_allclose(low, mean - np.maximum(NORMALISER_SIGMAS * std, 1.0))
    meta = _model(observation_low=[-0.5] * D_O, observation_high=[0.5] * D_O)
    assert model_observation_range(meta)[1].tolist() == [0.5] * D_O
    mpc = MPC(meta, horizon=3, observation_low=RANGE[0], observation_high=RANGE[1])
    np.testing.assert_array_equal(mpc.observation_range[1], RANGE[1])
    np.testing.assert_array_equal(mpc.tracker.observation_range[1], RANGE[1])
    # inside the normaliser's box but outside the metadata's: refused by the MPC that reads it
    narrow = MPC(meta, horizon=3)
    narrow.act(GOOD[0], _window(4))
    narrow.act(np.full(D_O, 0.7), _window(4))
    assert narrow.diagnostics["rejected_observations"] == 1
    with pytest.raises(ValueError, match="observation range"):
        MPC(model, horizon=3, observation_low=RANGE[0][:3], observation_high=RANGE[1][:3])


def test_belief_tracker_with_a_range_predicts_through_an_absurd_sample():
    model = _model()
    mid = np.ones(N_J)
    a, b = BeliefTracker(model, mid, observation_low=RANGE[0], observation_high=RANGE[1]), BeliefTracker(model, mid)
    for tracker, second, valid in ((a, _absurd(1e6), True), (b, np.full(D_O, np.nan), False)):
        tracker.update(GOOD[0])
        tracker.update(second, valid)
    assert a.rejected and not b.rejected and a.missing_count == b.missing_count == 1
    np.testing.assert_array_equal(a.state(), b.state())
    a.update(GOOD[1])
    assert not a.rejected


# ---------------------------------------------------------------- the supervisor


class _Recorder:
    """A controller that checks nothing and records what it was given."""

    lookahead = 1

    def __init__(self, value: float) -> None:
        self.value, self.diagnostics = value, {"solve_time_s": 0.0}
        self.reset()

    def reset(self) -> None:
        self.calls = []

    def act(self, obs, reference, valid=True):
        self.calls.append("act")
        return np.full(N_J, self.value)

    def follow(self, obs, reference, valid, action):
        self.calls.append("follow")


def test_supervisor_keeps_its_mode_on_an_absurd_observation():
    fallback = _Recorder(-1.0)
    fallback.observation_range = observation_range(*RANGE)  # (what PD.for_robot has)
    sup = Supervisor(_Recorder(1.0), fallback, SupervisorConfig(0.03, 0.02, 3))
    assert sup.act(_absurd(1e6), _window(2, value=0.1))[0] == 1.0  # the primary still acts
    assert sup.switches == 0 and sup.diagnostics["supervisor_mode"] == "primary"
    assert sup.act(np.full(D_O, 0.5), _window(2, value=0.1))[0] == -1.0  # a real error still hands over


@pytest.mark.parametrize(("field", "bad"), [("q", np.nan), ("qd", np.inf), ("qdd", np.nan)])
def test_supervisor_refuses_a_non_finite_reference_row_before_anyone_acts(field, bad):
    """It read ``reference.q[0]`` unchecked: with parts that do not check either, a NaN row became
    a comparison with NaN and a command."""
    primary, fallback = _Recorder(1.0), _Recorder(-1.0)
    sup = Supervisor(primary, fallback)
    ref = _window(2)
    getattr(ref, field)[0, 1] = bad
    with pytest.raises(ProblemError, match=f"reference {field} row 0 must be finite"):
        sup.act(np.zeros(D_O), ref)
    assert primary.calls == [] and fallback.calls == []
    with pytest.raises(ProblemError, match="the reference window has 0 rows"):
        sup.act(np.zeros(D_O), SimpleNamespace(q=np.zeros((0, N_J)), qd=np.zeros((0, N_J)), qdd=np.zeros((0, N_J))))


# ---------------------------------------------------------------- no silent zero command


@pytest.mark.parametrize("where", [0, 1])
def test_a_non_finite_feedforward_is_an_error_not_a_zero_command(where):
    """``PD.finish`` replaced a NaN action by 0 (computed torque's joint-2 torque 0 instead of the
    model's): a broken feed-forward must be reported, as the module's input checks are."""
    robot = _fake_robot()

    def feedforward(obs, ref):
        out = np.full(N_J, 0.5)
        out[where] = np.nan
        return out

    ff = FeedForwardPD(PD.for_robot(robot), feedforward)
    with pytest.raises(ProblemError, match="must be finite"):
        ff.act(GOOD[0], _window(2))
    ct = ComputedTorque(PD.for_robot(robot), lambda q, qd, qdd: feedforward(q, None))
    with pytest.raises(ProblemError, match="must be finite"):
        ct.act(GOOD[0], _window(2))
    nan_map = PD(robot.pd_kp, robot.pd_kd, slice(0, 2), slice(2, 4), lambda tau, obs: tau * np.nan, [-5] * 2, [5] * 2)
    with pytest.raises(ProblemError, match="must be finite"):
        nan_map.act(GOOD[0], _window(2))


# ---------------------------------------------------------------- the MPC's reference window


@pytest.mark.parametrize(("field", "row"), [("q", 0), ("q", 3), ("qd", 4), ("qdd", 0)])
@pytest.mark.parametrize("step", ["act", "follow"])
def test_mpc_refuses_a_non_finite_reference_row_before_its_belief_moves(field, row, step):
    """``RecedingHorizonMPC.act`` did not check its window (row 0 and ``qdd`` were never read, a
    NaN there passed); now every row the horizon reads is checked first, as the baselines do."""
    H = 4
    bad = _window(H + 1)
    getattr(bad, field)[row, 0] = np.nan
    clean, mpc = MPC(_model(), horizon=H), MPC(_model(), horizon=H)
    for m in (clean, mpc):
        m.act(GOOD[0], _window(H + 1))
    with pytest.raises(ProblemError, match=f"reference {field} row {row} must be finite"):
        if step == "act":
            mpc.act(GOOD[1], bad)
        else:
            mpc.follow(GOOD[1], bad, True, np.ones(N_J))
    assert mpc.diagnostics["missing_observations"] == 0
    np.testing.assert_array_equal(mpc.act(GOOD[2], _window(H + 1)), clean.act(GOOD[2], _window(H + 1)))


# ---------------------------------------------------------------- observations that are not arrays


NOT_NUMBERS = ({"q": 0.0}, object(), [[0.0] * (D_O - 1), [0.0]], ["x"] * D_O)


@pytest.mark.parametrize("obs", NOT_NUMBERS, ids=["dict", "object", "ragged", "strings"])
def test_mpc_and_feedforward_refuse_an_observation_that_is_not_numbers_with_a_value_error(obs):
    """A dict or an object was numpy's TypeError from the belief's conversion (the docs promise a
    ValueError, as for the wrong size); the refusal leaves no trace."""
    controllers = {
        "mpc": (MPC(_model(), horizon=3), MPC(_model(), horizon=3)),
        "ff": (_feedforward("robot", True), _feedforward("robot", True)),
    }
    for seen, twin in controllers.values():
        seen.act(GOOD[0], _window(4))
        twin.act(GOOD[0], _window(4))
        with pytest.raises(ValueError, match="observation"):
            seen.act(obs, _window(4))
        np.testing.assert_array_equal(seen.act(GOOD[1], _window(4)), twin.act(GOOD[1], _window(4)))


@pytest.mark.parametrize("obs", NOT_NUMBERS, ids=["dict", "object", "ragged", "strings"])
def test_supervisor_refuses_an_observation_that_is_not_numbers_before_anyone_acts(obs):
    primary, fallback = _Recorder(1.0), _Recorder(-1.0)
    sup = Supervisor(primary, fallback)
    with pytest.raises(ProblemError, match="observation: expected an array of numbers"):
        sup.act(obs, _window(2))
    assert primary.calls == [] and fallback.calls == [] and sup.switches == 0


# ---------------------------------------------------------------- absurd reference rows


@pytest.mark.parametrize("value", [1e6, 1e308, -float(np.finfo(np.float64).max)])
@pytest.mark.parametrize("kind", ["mpc_inverse_effort", "mpc", "ff_robot", "ff_reference"])
def test_a_reference_row_outside_the_observation_range_is_refused_before_anything_moves(kind, value):
    """A finite but absurd reference row (found by the fuzz suite once a short window was padded):
    fed to the model as an observation (the inverse chain's belief, the head's desired sample) it
    overflowed to NaN for good, and every later step failed; now it is a ProblemError before any
    state moves, and the steps after it are those of a controller that never saw it."""

    def build():
        if kind.startswith("mpc"):
            effort = "inverse" if kind == "mpc_inverse_effort" else "zero"
            return MPC(_model(), config=MPCConfig(horizon=3, effort_reference=effort, effort_weight=1.0))
        return _feedforward(kind.split("_")[1], with_range=False)

    seen, twin = build(), build()
    rows = seen.lookahead + 1
    for c in (seen, twin):
        c.act(GOOD[0], _window(rows))
    bad = _window(rows)
    bad.q[-1, 0] = value  # (the last row read: the chain's and the head's)
    with pytest.raises(ProblemError, match="outside the plausible observation range"):
        seen.act(GOOD[1], bad)
    for k in (1, 2):
        np.testing.assert_array_equal(seen.act(GOOD[k], _window(rows)), twin.act(GOOD[k], _window(rows)))


# ---------------------------------------------------------------- references against the joint limits


@pytest.mark.mujoco
def test_a_reference_beyond_the_joint_limits_is_refused_where_it_meets_the_robot():
    """A reference 11 rad past a limit was accepted, and the MPC reported "converged" on it."""
    from sim import Reference, SimError, make_reference, make_robot, reference_from_waypoints, run_closed_loop

    robot = make_robot("panda")
    far = np.vstack([robot.home, robot.home])
    far[1, 0] = robot.joint_high[0] + 11.0
    with pytest.raises(SimError, match=r"waypoint row 1 joint 1: 13\.897.* rad is outside panda's joint limits"):
        reference_from_waypoints(robot, far)
    with pytest.raises(SimError, match=r"margin must be a fraction of the joint range in \[0, 0\.5\)"):
        make_reference(robot, n_waypoints=2, seed=0, margin=-0.5)  # (it would put waypoints past the limits)
    edge = make_reference(robot, n_waypoints=3, seed=0, margin=0.0)  # up to the limits: fine
    ref = make_reference(robot, n_waypoints=1, seed=0)
    q = ref.q.copy()
    q[len(q) // 2 :, 3] += 11.0
    beyond = Reference(t=ref.t, q=q, qd=ref.qd, qdd=ref.qdd, dt=ref.dt)
    with pytest.raises(SimError, match=r"reference row \d+ joint 4: .* outside panda's joint limits"):
        run_closed_loop(robot, PD.for_robot(robot), beyond, n_steps=5)
    assert run_closed_loop(robot, PD.for_robot(robot), edge, n_steps=5).metrics["finite"]
    assert "\n" not in str(pytest.raises(SimError, run_closed_loop, robot, PD.for_robot(robot), beyond).value)


def test_waypoints_are_checked_only_against_limits_the_robot_has():
    from sim import SimError, reference_from_waypoints

    limits = SimpleNamespace(
        dt=0.01, velocity_limit=np.ones(2), acceleration_limit=np.full(2, 4.0), jerk_limit=np.full(2, 40.0)
    )
    wp = np.array([[0.0, 0.0], [2.0, 0.0]])
    assert len(reference_from_waypoints(limits, wp)) > 2  # no joint limits: nothing to check
    limits.joint_low, limits.joint_high = np.full(2, -1.0), np.full(2, 1.0)
    with pytest.raises(SimError, match="waypoint row 1 joint 1: 2 rad is outside"):
        reference_from_waypoints(limits, wp)


# ---------------------------------------------------------------- numpy numbers as overrides


def test_make_robot_takes_numpy_integers_and_floats_as_overrides():
    import sim

    cfg = sim.robot_config("pam", payload_kg=np.int64(1), friction_scale=np.float32(0.5), dt=np.float64(0.01))
    assert (cfg.payload_kg, cfg.friction_scale, cfg.dt) == (1.0, 0.5, 0.01)
    assert all(type(v) is float for v in (cfg.payload_kg, cfg.friction_scale, cfg.dt))
    for bad in (np.bool_(True), True, np.float64(np.nan), np.int64(-1)):
        with pytest.raises(sim.OverrideError):
            sim.robot_config("pam", payload_kg=bad)


@pytest.mark.mujoco
def test_make_robot_builds_with_numpy_overrides():
    import sim

    robot = sim.make_robot("hydraulic", payload_kg=np.int32(2), stiffness_scale=np.float16(1.5))
    assert robot.spec.parameters["payload_kg"] == 2.0


# ---------------------------------------------------------------- the command line's --out


def _never(*args, **kwargs):
    raise AssertionError("the long work started before --out was checked")


def _block_the_work(monkeypatch):
    import acrkn_mpc.demo
    import learned_models.data
    import sim

    monkeypatch.setattr(learned_models.data, "load_dataset", _never)
    monkeypatch.setattr(sim, "collect_episodes", _never)
    monkeypatch.setattr(sim, "make_robot", _never)
    monkeypatch.setattr(acrkn_mpc.demo, "run_demo", _never)


def _bad_outs(tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    return {
        "train": ["/proc/x/model.pt", str(a_file / "model.pt"), str(tmp_path)],
        "collect": ["/proc/x", str(a_file / "data"), str(a_file / "sub" / "x.npz"), str(a_file)],
        "demo": ["/proc/x/demo", str(a_file / "demo"), str(a_file)],
        "bench": ["/proc/x/bench.json", str(a_file / "b.json"), str(tmp_path)],
    }


@pytest.mark.parametrize("command", ["train", "collect", "demo", "bench"])
def test_an_unwritable_out_is_a_one_line_usage_error_before_any_work(command, tmp_path, monkeypatch, capsys):
    """``--out`` under /proc or under a file gave a traceback, for train only after the whole
    training; now it is a usage error (exit 2) before anything starts."""
    _block_the_work(monkeypatch)
    flag = "--json" if command == "bench" else "--out"  # (bench's one output)
    for out in _bad_outs(tmp_path)[command]:
        with pytest.raises(SystemExit) as exc:
            cli_main([command, flag, out])
        err = capsys.readouterr().err
        assert exc.value.code == 2, out
        lines = [line for line in err.splitlines() if "error:" in line]
        assert len(lines) == 1, err
        assert lines[0].startswith(f"acrkn-mpc {command}: error: argument {flag}: cannot write {out!r}: ")
        assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]  # the checks created nothing


@pytest.mark.parametrize("command", ["train", "collect", "demo", "bench"])
def test_a_writable_out_passes_the_check_and_creates_nothing(command, tmp_path, monkeypatch):
    _block_the_work(monkeypatch)
    flag = "--json" if command == "bench" else "--out"
    out = tmp_path / "new" / ("x.npz" if command == "collect" else "x.json" if command == "bench" else "model.pt")
    with pytest.raises(AssertionError, match="long work started"):
        cli_main([command, flag, str(out)])
    assert list(tmp_path.iterdir()) == []


def test_a_read_only_folder_is_refused(tmp_path, monkeypatch, capsys):
    import os

    if os.geteuid() == 0:
        pytest.skip("root writes into read-only folders (the /proc and file cases cover root)")
    _block_the_work(monkeypatch)
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        with pytest.raises(SystemExit) as exc:
            cli_main(["train", "--out", str(folder / "model.pt")])
    finally:
        folder.chmod(0o700)
    assert exc.value.code == 2 and "cannot create files in" in capsys.readouterr().err


@pytest.mark.mujoco
def test_a_hydraulic_arm_without_end_stop_stiffness_is_refused():
    """Its links hang on the motors through the backlash's end stops: at stiffness 0 they would
    fall free (an infinite stop time constant), so 0 is out of range there, unlike on pam."""
    import sim

    with pytest.raises(sim.OverrideError, match="stiffness_scale"):
        sim.make_robot("hydraulic", stiffness_scale=0.0)
    sim.make_robot("pam", stiffness_scale=0.0)  # (the passive spring off: still a robot)
