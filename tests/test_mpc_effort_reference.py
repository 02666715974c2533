"""``MPCConfig.effort_reference="inverse"``: the effort term pulls the plan toward the inverse
head's feed-forward along the reference (``acrkn_mpc.inverse_chain.ReferenceInverseChain``)."""

from __future__ import annotations

import copy
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from acrkn_mpc import MPC, MPCConfig
from acrkn_mpc.oracle import OracleMPC
from learned_models.registry import ModelSizes, build_model
from sim import make_robot

SIZES = ModelSizes(lod=8, num_basis=4, encoder_hidden=(24,), decoder_hidden=(24,), control_hidden=(24, 24))
N_J = 2  # joints; observation [q, qd]
H = 6
LOW, HIGH = np.array([-1.0, -0.5]), np.array([1.0, 1.5])  # asymmetric: the chain starts mid-range


def _model(name: str = "acrkn_inverse", seed: int = 0):
    torch.manual_seed(seed)
    model = build_model(name, 2 * N_J, N_J, SIZES)
    g = np.random.default_rng(seed)
    obs = np.cumsum(g.normal(size=(16, 30, 2 * N_J)) * 0.05, 1).astype(np.float32)
    model.normalizer.fit(obs, g.uniform(-1, 1, size=(16, 30, N_J)).astype(np.float32))
    with torch.no_grad():  # away from the structured initialisation
        model.transition.basis.add_(torch.randn_like(model.transition.basis) * 0.05)
        if model.config.inverse:
            model.action_decoder[-1].bias.add_(0.3)  # actions well inside the limits, not all zero
    model.metadata.update(dt=0.01, action_low=LOW.tolist(), action_high=HIGH.tolist())
    return model.eval()


def _trajectory(steps: int):
    """A reference ``q, qd`` over ``steps + H + 1`` samples (each joint its own sine)."""
    t = 0.05 * np.arange(steps + H + 1)[:, None]
    w = 1.0 + np.arange(N_J)
    return 0.3 * np.sin(w * t), 0.3 * w * np.cos(w * t)


def _window(q, qd, k):
    return SimpleNamespace(q=q[k : k + H + 1], qd=qd[k : k + H + 1], qdd=np.zeros_like(q[k : k + H + 1]))


def _recorded_costs(mpc: MPC) -> list:
    costs, solve = [], mpc.solver.solve

    def recording(x0, cost, warm_start=None):
        costs.append(cost)
        return solve(x0, cost, warm_start=warm_start)

    mpc.solver.solve = recording
    return costs


def _chain_by_hand(model, q, qd, n: int) -> np.ndarray:
    """The reference-driven chain with the model's torch API: filter reference sample j (after
    predicting with the chain's previous action, mid-range before the first), ask the head for
    sample j + 1, clip to the limits."""
    m = copy.deepcopy(model).double()
    obs = torch.from_numpy(np.concatenate([q, qd], axis=1))
    lo, hi = torch.from_numpy(LOW), torch.from_numpy(HIGH)
    b, last, out = m.initial_belief(1, torch.float64), ((lo + hi) / 2)[None], []
    with torch.no_grad():
        for j in range(n):
            if j > 0:
                b = m.predict(b, last)
            b = m.filter(b, obs[j : j + 1])
            last = torch.minimum(torch.maximum(m.action(b, obs[j + 1 : j + 2], last), lo), hi)
            out.append(last[0].numpy())
    return np.stack(out)


@pytest.mark.parametrize("solver", ["ilqr", "qp"])
def test_the_effort_reference_is_the_reference_driven_inverse_chain(solver):
    """At control step s the cost's u_ref rows are the chain's outputs for steps s .. s+H-1,
    computed here independently with the model's own predict / filter / action."""
    model, steps = _model(), 4
    q, qd = _trajectory(steps)
    mpc = MPC(model, config=MPCConfig(horizon=H, solver=solver, effort_reference="inverse", effort_weight=1.0))
    costs = _recorded_costs(mpc)
    for k in range(steps):
        mpc.act(np.concatenate([q[k], qd[k]]), _window(q, qd, k))
    expected = _chain_by_hand(model, q, qd, steps + H - 1)
    assert np.abs(expected).max() > 0.1  # a test on non-trivial actions
    assert len(costs) == steps  # one solve a step, each checked below
    for k, cost in enumerate(costs):
        np.testing.assert_allclose(cost.u_ref, expected[k : k + H], rtol=0, atol=1e-10)
    mpc.reset()  # a reset starts the chain over
    costs.clear()
    mpc.act(np.concatenate([q[0], qd[0]]), _window(q, qd, 0))
    np.testing.assert_allclose(costs[0].u_ref, expected[:H], rtol=0, atol=1e-10)


@pytest.mark.parametrize("solver", ["ilqr", "qp"])
def test_a_dominant_effort_term_makes_the_plan_the_feed_forward(solver):
    """With the tracking weights near zero and a large effort weight the plan is the chain's
    actions (the solver really minimises toward u_ref); with u_ref = 0 it is near zero."""
    model, steps = _model(), 3
    q, qd = _trajectory(steps)
    common = dict(horizon=H, solver=solver, position_weight=1e-6, velocity_weight=1e-6, rate_weight=1e-6)
    expected = _chain_by_hand(model, q, qd, steps + H - 1)
    for reference, target in (("inverse", expected), ("zero", np.zeros_like(expected))):
        mpc = MPC(model, config=MPCConfig(**common, effort_weight=1e3, effort_reference=reference))
        for k in range(steps):
            mpc.act(np.concatenate([q[k], qd[k]]), _window(q, qd, k))
            np.testing.assert_allclose(mpc.receding.previous.actions, target[k : k + H], atol=1e-3)


@pytest.mark.parametrize("rows", [1, 2, H])
def test_a_window_shorter_than_the_horizon_is_padded_for_the_chain_as_for_the_outputs(rows):
    """A short window (the end of a reference) is padded with its last row, as documented for the
    MPC; the inverse chain raised its own ValueError on it, after the belief had moved."""
    model, steps = _model(), 3
    q, qd = _trajectory(steps)
    config = MPCConfig(horizon=H, effort_reference="inverse", effort_weight=1.0)
    short, padded = MPC(model, config=config), MPC(model, config=config)
    costs_short, costs_padded = _recorded_costs(short), _recorded_costs(padded)
    for k in range(steps):
        w = _window(q, qd, k)
        cut = SimpleNamespace(q=w.q[:rows], qd=w.qd[:rows], qdd=w.qdd[:rows])
        by_hand = SimpleNamespace(
            **{f: np.concatenate([a, np.repeat(a[-1:], H + 1 - rows, 0)]) for f, a in vars(cut).items()}
        )
        obs = np.concatenate([q[k], qd[k]])
        np.testing.assert_array_equal(short.act(obs, cut), padded.act(obs, by_hand))
    for a, b in zip(costs_short, costs_padded, strict=True):
        np.testing.assert_array_equal(a.u_ref, b.u_ref)


def test_the_chain_pads_a_short_window_and_refuses_a_broken_one_before_it_moves():
    from acrkn_mpc.inverse_chain import ReferenceInverseChain

    model = _model()
    q, qd = _trajectory(2)
    chain, twin = (ReferenceInverseChain(model, LOW, HIGH, ahead=2, keep=3) for _ in range(2))
    assert chain.rows_needed == 4
    one_row = SimpleNamespace(q=q[:1], qd=qd[:1])
    by_hand = SimpleNamespace(q=np.repeat(q[:1], 4, 0), qd=np.repeat(qd[:1], 4, 0))
    np.testing.assert_array_equal(chain.advance(one_row), twin.advance(by_hand))
    for broken in (SimpleNamespace(q=q[:0], qd=qd[:0]), SimpleNamespace(q=q[:3], qd=qd[:2]), SimpleNamespace(q=q[:3])):
        with pytest.raises(ValueError, match="inverse chain needs"):
            chain.advance(broken)
    np.testing.assert_array_equal(chain.advance(_window(q, qd, 1)), twin.advance(_window(q, qd, 1)))


def test_effort_reference_checks():
    with pytest.raises(ValueError, match="effort_reference must be one of"):
        MPCConfig(effort_reference="ff")
    with pytest.raises(ValueError, match="effort_reference='inverse' needs a model with an inverse head"):
        MPC(_model("acrkn"), config=MPCConfig(warm_start="shift", effort_reference="inverse"))
    with pytest.raises(ValueError, match="no inverse head"):
        OracleMPC(make_robot("hydraulic"), config=MPCConfig(effort_reference="inverse"))


def test_planners_without_a_head_keep_every_setting_but_the_pull_toward_it():
    from acrkn_mpc.mpc import without_inverse_effort

    pulled = {"rate_weight": 100.0, "effort_reference": "inverse", "effort_weight": 30.0}
    assert without_inverse_effort(pulled) == {"rate_weight": 100.0}
    plain = {"rate_weight": 1.0, "effort_weight": 3.0}
    assert without_inverse_effort(plain) == plain
    assert MPCConfig(**without_inverse_effort(pulled)).effort_weight == MPCConfig().effort_weight


@pytest.mark.mujoco
def test_shipped_pam_mpc_pulled_toward_the_head_beats_computed_torque():
    """The pam model carries effort_reference="inverse": on the first 400 steps of reference 2 its
    iLQR MPC tracks with 0.23x computed torque's error; with the default effort term (toward
    zero, weight 0.01) 0.90x, as the co-contraction then follows the first plan."""
    from dataclasses import replace

    from acrkn_mpc import ComputedTorque, load_pretrained, make_reference, run_closed_loop

    robot, model = make_robot("pam"), load_pretrained("pam")
    ref = make_reference(robot, n_waypoints=3, seed=2)
    mpc = MPC(model, horizon=15)
    assert (mpc.config.effort_reference, mpc.config.effort_weight) == ("inverse", 30.0)
    ct = run_closed_loop(robot, ComputedTorque.for_robot(robot), ref, n_steps=400).metrics["rmse"]
    pulled = run_closed_loop(robot, mpc, ref, n_steps=400).metrics
    plain = MPC(model, config=replace(mpc.config, effort_reference="zero", effort_weight=MPCConfig().effort_weight))
    zero = run_closed_loop(robot, plain, ref, n_steps=400).metrics["rmse"]
    assert pulled["finite"] and pulled["rmse"] < 0.4 * ct, (pulled["rmse"], ct)
    assert zero > 2 * pulled["rmse"], (zero, pulled["rmse"])
