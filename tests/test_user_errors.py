"""What a user gets for a plausible mistake or an edge case: a clear error that names the problem,
or a safe action; never a bare numpy traceback or a silently changed setting."""

from __future__ import annotations

import re
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from acrkn_mpc import MPC, PD, ComputedTorque, InverseFeedForward, MPCConfig
from acrkn_mpc.cli import main as cli_main
from learned_models.errors import CheckpointError
from learned_models.pretrained import load_pretrained
from learned_models.registry import ModelSizes, build_model

SIZES = ModelSizes(lod=8, num_basis=4, encoder_hidden=(24,), decoder_hidden=(24,), control_hidden=(24, 24))
N_J = 2


def _model(name: str = "acrkn_inverse"):
    torch.manual_seed(0)
    model = build_model(name, 2 * N_J, N_J, SIZES)
    g = np.random.default_rng(0)
    model.normalizer.fit(
        np.cumsum(g.normal(size=(8, 20, 2 * N_J)) * 0.05, 1).astype(np.float32),
        g.uniform(-1, 1, size=(8, 20, N_J)).astype(np.float32),
    )
    # action limits whose middle is not 0, so that "mid-range" and "zero" differ
    model.metadata.update(dt=0.01, action_low=[0.0] * N_J, action_high=[2.0] * N_J, robot="toy")
    return model.eval()


def _reference(H: int, value: float = 1.5):
    q = np.full((H + 1, N_J), value)
    return SimpleNamespace(q=q, qd=np.zeros_like(q), qdd=np.zeros_like(q))


@pytest.mark.parametrize("solver", ["ilqr", "qp"])
@pytest.mark.parametrize("kind", ["acrkn_inverse", "ffnn"])
def test_mpc_holds_mid_range_until_the_first_usable_observation_then_plans(solver, kind):
    """Before any usable observation the belief is the prior: a plan from it is arbitrary (on the
    shipped panda model it was every torque at its limit), so the MPC holds the mid-range action
    with status "no_observation" and plans from the first real observation on."""
    warm = "inverse" if kind == "acrkn_inverse" else "shift"
    mpc = MPC(_model(kind), horizon=6, solver=solver, warm_start=warm)
    nan = np.full(2 * N_J, np.nan)
    inf_entry = np.zeros(2 * N_J)
    inf_entry[1] = np.inf
    for obs, valid in ((nan, False), (nan, True), (inf_entry, True), (np.zeros(2 * N_J), False)):
        a = mpc.act(obs, _reference(6), valid=valid)
        np.testing.assert_array_equal(a, np.ones(N_J))  # the middle of [0, 2]
        assert mpc.diagnostics["status"] == "no_observation"
    assert mpc.diagnostics["missing_observations"] == 4
    a = mpc.act(np.zeros(2 * N_J), _reference(6), valid=True)
    assert mpc.diagnostics["status"] not in ("no_observation", None)
    assert np.abs(a - 1.0).max() > 1e-3, "the reference asks for a move: the plan should differ from holding"
    # a NaN after the first real observation is a drop that the model predicts through (a plan)
    mpc.act(nan, _reference(6), valid=True)
    assert mpc.diagnostics["status"] != "no_observation"
    mpc.reset()  # and after a reset the MPC waits for an observation again
    mpc.act(nan, _reference(6), valid=False)
    assert mpc.diagnostics["status"] == "no_observation"


def test_mpc_horizon_and_solver_overrides_are_checked_not_dropped():
    model = _model()
    for bad in (0, -3, 2.5, "15", True):
        with pytest.raises(ValueError, match="horizon must be an integer >= 1"):
            MPC(model, horizon=bad)
    with pytest.raises(ValueError, match="solver must be"):
        MPC(model, solver="")
    for field in ("max_iterations", "sqp_iterations", "qp_max_iterations"):
        with pytest.raises(ValueError, match=f"{field} must be an integer >= 1"):
            MPCConfig(**{field: 0})
    assert MPC(model, horizon=np.int64(4)).config.horizon == 4


@pytest.mark.parametrize(
    "field", ["position_weight", "velocity_weight", "terminal_factor", "effort_weight", "rate_weight"]
)
@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_mpc_weights_must_be_finite_and_not_negative(field, bad):
    with pytest.raises(ValueError, match=f"{field} must be finite and >= 0"):
        MPCConfig(**{field: bad})
    assert getattr(MPCConfig(**{field: 0.0}), field) == 0.0


@pytest.mark.parametrize("bad", [0.0, -1e-3, float("nan"), float("inf")])
def test_mpc_time_budget_and_jump_threshold_are_checked(bad):
    with pytest.raises(ValueError, match="time_budget_s must be"):
        MPCConfig(time_budget_s=bad)
    with pytest.raises(ValueError, match="jump_threshold must be"):
        MPCConfig(jump_threshold=bad)
    assert MPCConfig(time_budget_s=1e-9).time_budget_s == 1e-9  # tiny but valid: the step reports its status


@pytest.mark.parametrize("thing", [None, "panda", torch.nn.Linear(3, 3), lambda x: x])
def test_mpc_on_something_that_is_not_a_model_says_what_it_needs(thing):
    with pytest.raises(TypeError, match="MPC plans on a trained ACRKN or FFNN model"):
        MPC(thing)


def test_an_observation_of_the_wrong_size_names_what_the_model_takes():
    mpc = MPC(_model(), horizon=4)
    with pytest.raises(ValueError, match=r"trained on 'toy'\) takes observations of 4 entries, got shape \(7,\)"):
        mpc.act(np.zeros(7), _reference(4))
    mpc = MPC(_model("ffnn"), horizon=4, warm_start="shift")
    with pytest.raises(ValueError, match="takes observations of 4 entries"):
        mpc.act(np.zeros(3), _reference(4))


@pytest.mark.parametrize("build", [PD.for_robot, ComputedTorque.for_robot])
def test_baselines_for_robot_need_a_robot_object(build):
    with pytest.raises(TypeError, match=r"for_robot needs a robot object \(e.g. sim.make_robot\('panda'\)\), got str"):
        build("panda")


@pytest.mark.mujoco
def test_inverse_feedforward_checks_its_model_and_robot():
    from sim import make_robot

    robot = make_robot("panda")
    with pytest.raises(TypeError, match="needs a trained ACRKN"):
        InverseFeedForward.for_robot(robot, "x")
    with pytest.raises(ValueError, match="trained on 'hydraulic', not on 'panda'"):
        InverseFeedForward.for_robot(robot, load_pretrained("hydraulic"))


@pytest.mark.mujoco
def test_closed_loop_and_reference_arguments_are_checked():
    from sim import make_reference, make_robot, run_closed_loop
    from sim.errors import SimError

    robot = make_robot("hydraulic")
    ref = make_reference(robot, n_waypoints=1, seed=0)
    for bad in (0, -5, 2.5):
        with pytest.raises(ValueError, match="n_steps must be an integer >= 1"):
            run_closed_loop(robot, PD.for_robot(robot), ref, n_steps=bad)
    with pytest.raises(ValueError, match="drop_rate is a probability"):
        run_closed_loop(robot, PD.for_robot(robot), ref, drop_rate=5)
    with pytest.raises(ValueError, match="obs_noise_std"):
        run_closed_loop(robot, PD.for_robot(robot), ref, obs_noise_std=-1.0)
    with pytest.raises(SimError, match="n_waypoints must be an integer >= 1"):
        make_reference(robot, n_waypoints=0)


def test_load_pretrained_suggests_the_name_for_a_typo_and_a_rebuild_for_a_missing_kind(tmp_path):
    with pytest.raises(CheckpointError, match="did you mean 'panda'"):
        load_pretrained("Panda")
    with pytest.raises(CheckpointError, match="the names are"):
        load_pretrained("quadrotor")
    with pytest.raises(CheckpointError, match="build it with `python -m scripts.make_pretrained --robots panda`"):
        load_pretrained("panda", kind="lstm")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["demo", "--steps", "0"], "--steps: expected an integer >= 1, got 0"),
        (["demo", "--steps", "-3"], "--steps: expected an integer >= 1, got -3"),
        (["demo", "--waypoints", "0"], "--waypoints: expected an integer >= 1"),
        (["demo", "--horizon", "0"], "--horizon: expected an integer >= 1"),
        (["collect", "--episodes", "0"], "--episodes: expected an integer >= 1"),
        (["collect", "--robot", "quadrotor"], "invalid choice: 'quadrotor'"),
        (["bench", "--horizons", "10", "0"], "--horizons: expected an integer >= 1"),
        (["train", "--epochs", "0"], "--epochs: expected an integer >= 1"),
        (["train", "--lr", "nan"], "--lr: expected a finite number > 0, got 'nan'"),
        (["train", "--lr", "-0.001"], "--lr: expected a finite number > 0"),
        (["train", "--max-minutes", "-1"], "--max-minutes: expected a finite number > 0"),
        (["train", "--imputation", "1.5"], "--imputation: expected a number in [0, 1), got '1.5'"),
        (["train", "--imputation", "1"], "--imputation: expected a number in [0, 1)"),
        (["train", "--ks", "0"], "--ks: expected an integer >= 1, got 0"),
        (["evaluate", "x.pt", "--ks", "-2"], "--ks: expected an integer >= 1"),
        (["bench", "--warmup", "-5"], "--warmup: expected an integer >= 0, got -5"),
        # (these passed the parser and failed after the data was read or during the collection)
        (["train", "--encoder", "-5"], "--encoder: expected an integer >= 1, got -5"),
        (["train", "--decoder", "0"], "--decoder: expected an integer >= 1, got 0"),
        (["train", "--control-hidden", "120", "-1"], "--control-hidden: expected an integer >= 1, got -1"),
        (["train", "--split-seed", "-1"], "--split-seed: expected an integer >= 0, got -1"),
        (["collect", "--noise-frac", "nan"], "--noise-frac: expected a finite number >= 0, got 'nan'"),
        (["collect", "--noise-frac", "-1"], "--noise-frac: expected a finite number >= 0, got '-1'"),
        (["collect", "--noise-cutoff-hz", "-5"], "--noise-cutoff-hz: expected a finite number > 0, got '-5'"),
        (["collect", "--open-loop-share", "2"], "--open-loop-share: expected a number in [0, 1], got '2'"),
        (["collect", "--speed", "0", "5"], "--speed: expected a number in (0, 1], got '0'"),
        (["collect", "--seed", "-1"], "--seed: expected an integer >= 0, got -1"),
        (["demo", "--seed", "-1"], "--seed: expected an integer >= 0, got -1"),
    ],
)
def test_cli_rejects_out_of_range_numbers_with_a_usage_error(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        cli_main(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("command", [["train"], ["evaluate", "x.pt"]])
def test_a_k_step_horizon_longer_than_the_window_is_refused_before_any_data_is_read(command, monkeypatch, capsys):
    """A usage error as the parser's own (exit 2, the usage, one prefixed line); it was exit 1 with
    a bare message."""
    import learned_models.data

    def never(*args, **kwargs):
        raise AssertionError("the data was read before the arguments were checked")

    monkeypatch.setattr(learned_models.data, "load_dataset", never)
    with pytest.raises(SystemExit) as exc:
        cli_main([*command, "--ks", "1", "500", "--window", "40"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: acrkn-mpc ") and "Traceback" not in err
    assert re.fullmatch(
        rf"acrkn-mpc {command[0]}: error: --ks 500 needs --window of at least 505.*got --window 40",
        err.splitlines()[-1],
    )


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["collect", "--references", "3"], "--references, --run-steps and --mpc need --mpc-model"),
        (["collect", "--mpc", "horizon=3"], "--references, --run-steps and --mpc need --mpc-model"),
        (["collect", "--mpc-model", "m.pt", "--start", "random"], "--start is for PD collections"),
        (["collect", "--mpc-model", "m.pt", "--override", "payload_kg=1"], "no --override, --open-loop-share"),
        (["collect", "--mpc-model", "m.pt", "--open-loop-share", "0.5"], "no --override, --open-loop-share"),
        (["collect", "--override", "payload_kg"], "--override expects KEY=VALUE, got 'payload_kg'"),
        (["collect", "--speed", "0.5", "0.2"], "--speed LO HI needs LO <= HI, got 0.5 0.2"),
    ],
)
def test_collect_flags_that_do_not_go_together_are_usage_errors_before_any_episode(argv, message, capsys, monkeypatch):
    """Checked after parsing, reported as the parser reports: exit 2, one ``acrkn-mpc collect:
    error:`` line (they were exit 1 with a bare message); no episode runs, no model is read."""
    import acrkn_mpc.mpc_collect
    import learned_models.pretrained
    import sim

    def never(*args, **kwargs):
        raise AssertionError("the collection started before the flags were checked")

    for module, name in ((sim, "collect_episodes"), (acrkn_mpc.mpc_collect, "collect_mpc_episodes")):
        monkeypatch.setattr(module, name, never)
    monkeypatch.setattr(learned_models.pretrained, "load_model", never)
    with pytest.raises(SystemExit) as exc:
        cli_main(argv)
    assert exc.value.code == 2
    last = capsys.readouterr().err.splitlines()[-1]
    assert last.startswith("acrkn-mpc collect: error: ") and message in last


def test_collect_override_with_a_word_for_a_number_is_one_line_not_a_traceback(capsys):
    argv = ["collect", "--robot", "panda", "--episodes", "1", "--steps", "5", "--override", "payload_kg=abc"]
    assert cli_main(argv) == 1
    err = capsys.readouterr().err
    assert "error:" in err and "payload_kg" in err and "Traceback" not in err


def _feedforward(belief: str) -> InverseFeedForward:
    pd = PD([1.0] * N_J, [0.1] * N_J, slice(0, N_J), slice(N_J, 2 * N_J), None, [0.0] * N_J, [2.0] * N_J)
    return InverseFeedForward(_model(), pd, belief=belief)


def _run(ff: InverseFeedForward, observations, reference) -> np.ndarray:
    return np.array([ff.act(o, reference) for o in observations])


@pytest.mark.parametrize("belief", ["robot", "reference"])
def test_inverse_feedforward_takes_a_column_observation_and_refuses_a_wrong_size_one(belief):
    """An observation with d_o entries in any orientation is the (d_o,) vector; one of another
    size is a ValueError naming what the model takes, raised before the belief or the chain moves
    (a (d_o, 1) observation used to give a (d_a, d_a) action and break every later call)."""
    ref = _reference(1, value=0.5)
    obs = [np.full(2 * N_J, 0.1 * k) for k in range(3)]
    expected = _run(_feedforward(belief), obs, ref)
    assert expected.shape == (3, N_J)
    ff = _feedforward(belief)
    np.testing.assert_array_equal(_run(ff, [o[:, None] for o in obs], ref), expected)
    ff.reset()
    np.testing.assert_array_equal(_run(ff, [o[None, :] for o in obs], ref), expected)
    ff.reset()
    for bad in (np.zeros(7), np.zeros(3), np.zeros((2 * N_J, 2))):
        with pytest.raises(ValueError, match="takes observations of 4 entries"):
            ff.act(bad, ref)
    np.testing.assert_array_equal(_run(ff, obs, ref), expected)


@pytest.mark.parametrize("belief", ["robot", "reference"])
@pytest.mark.parametrize(("field", "row"), [("q", 0), ("qd", 0), ("qdd", 0), ("q", 1), ("qd", 1)])
def test_inverse_feedforward_refuses_a_non_finite_reference_row(belief, field, row):
    """A NaN in the window it reads is a ProblemError (a ValueError), not a zero command, and
    leaves the belief, the chain and the term as they were."""
    from controllers import ProblemError

    good, obs = _reference(1, value=0.5), [np.full(2 * N_J, 0.1 * k) for k in range(3)]
    expected = _run(_feedforward(belief), obs, good)
    ff = _feedforward(belief)
    bad = _reference(1, value=0.5)
    getattr(bad, field)[row, 0] = np.nan
    with pytest.raises(ProblemError, match=f"reference {field} row {row} must be finite"):
        ff.act(obs[0], bad)
    np.testing.assert_array_equal(_run(ff, obs, good), expected)


@pytest.mark.parametrize(
    ("name", "kind"),
    [("../x", "acrkn"), ("sub/../../x", "acrkn"), ("..", "acrkn"), ("a\\b", "acrkn"), ("sub", "x/../../y")],
)
def test_load_pretrained_takes_plain_names_only(tmp_path, name, kind):
    """``name`` and ``kind`` pick a file of the shipped folder: a path in either is refused, even
    where it leads to a real checkpoint (``"../x"`` used to load ``directory/../x_acrkn.pt``)."""
    shipped = tmp_path / "shipped"
    (shipped / "sub").mkdir(parents=True)
    _model().save(shipped / "toy_acrkn.pt")
    (shipped / "sub_x").mkdir()
    for outside in (tmp_path / "x_acrkn.pt", tmp_path / "y.pt", shipped / ".._acrkn.pt", shipped / "a\\b_acrkn.pt"):
        _model().save(outside)
    with pytest.raises(CheckpointError, match=r"plain names.*the names are toy \(kinds: acrkn\)"):
        load_pretrained(name, kind=kind, directory=shipped)
    assert load_pretrained("toy", directory=shipped).metadata["robot"] == "toy"
