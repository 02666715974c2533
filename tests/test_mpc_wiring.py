"""The ac-RKN -> Dynamics adapter and the MPC / inverse feed-forward controllers on it."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from acrkn_mpc import MPC, PD, InverseFeedForward, MPCConfig
from acrkn_mpc.dynamics import ACRKNDynamics
from controllers import ProblemError, finite_difference_linearize
from learned_models.registry import ModelSizes, build_model

SIZES = ModelSizes(lod=8, num_basis=4, encoder_hidden=(24,), decoder_hidden=(24,), control_hidden=(24, 24))
N_J = 2  # joints; observation [q, qd]


def _model(name: str = "acrkn_inverse", seed: int = 0):
    torch.manual_seed(seed)
    model = build_model(name, 2 * N_J, N_J, SIZES)
    g = np.random.default_rng(seed)
    obs = np.cumsum(g.normal(size=(16, 30, 2 * N_J)) * 0.05, 1).astype(np.float32)
    act = g.uniform(-1, 1, size=(16, 30, N_J)).astype(np.float32)
    model.normalizer.fit(obs, act)
    with torch.no_grad():  # away from the structured initialisation
        model.transition.basis.add_(torch.randn_like(model.transition.basis) * 0.05)
    model.metadata.update(dt=0.01, action_low=[-1.0] * N_J, action_high=[1.0] * N_J)
    return model.eval()


@pytest.mark.parametrize("name", ["acrkn", "acrkn_linear", "acrkn_locally_linear", "acrkn_inverse_no_feedback"])
def test_adapter_jacobians_match_central_finite_differences(name):
    dyn = ACRKNDynamics(_model(name), output_index=[0, 1, 3])
    g = np.random.default_rng(1)
    T = 6
    xs = g.normal(size=(T + 1, dyn.state_dim)) * 0.5
    us = g.uniform(-1, 1, size=(T, dyn.action_dim))
    lin = dyn.linearize(xs, us)
    fd = finite_difference_linearize(dyn.step, dyn.output, xs, us, 1e-6)
    auto = dyn.autograd_linearize(xs, us)
    for key in ("A", "B", "C", "f", "y"):
        np.testing.assert_allclose(getattr(lin, key), getattr(fd, key), atol=1e-7, rtol=1e-6, err_msg=key)
        np.testing.assert_allclose(getattr(lin, key), getattr(auto, key), atol=1e-12, rtol=1e-10, err_msg=key)
    if name == "acrkn_inverse_no_feedback":  # no control model: the action cannot move the state
        assert np.all(lin.B == 0)


def test_accumulator_structure_is_what_the_adapter_declares_and_the_solver_uses_it_exactly():
    """The adapter declares its memory states accumulators (A's columns [0; I]); iLQR's
    structured backward pass then gives the plan of the dense one."""
    from controllers import ILQR, Bounds, ILQRConfig, TrackingCost

    dyn = ACRKNDynamics(_model("acrkn"))
    n = dyn.state_dim - dyn.structure.accumulator_dim
    g = np.random.default_rng(3)
    T = 8
    xs = g.normal(size=(T + 1, dyn.state_dim)) * 0.5
    us = g.uniform(-1, 1, size=(T, dyn.action_dim))
    A = dyn.linearize(xs, us).A
    a = dyn.structure.accumulator_dim
    assert a == 2 * N_J
    assert np.array_equal(A[:, :n, n:], np.zeros((T, n, a)))
    assert np.array_equal(A[:, n:, n:], np.broadcast_to(np.eye(a), (T, 2 * N_J, 2 * N_J)))
    assert np.abs(A[:, n:, :n]).max() > 0  # the memory does depend on the latent state
    cost = TrackingCost(np.full(2 * N_J, 100.0), np.full(N_J, 1e-2), np.full(N_J, 1e-1), np.full(2 * N_J, 100.0))
    c = cost.build(g.normal(size=(T, 2 * N_J)) * 0.3, u_prev=np.zeros(N_J))
    bounds = Bounds(np.full(N_J, -0.5), np.full(N_J, 0.5), rate_max=np.full(N_J, 0.3))
    x0 = xs[0]
    structured = ILQR(dyn, T, bounds, ILQRConfig(max_iterations=5)).solve(x0, c)
    dense = ILQR(dyn, T, bounds, ILQRConfig(max_iterations=5))
    dense._n_mixed = dyn.state_dim  # treat every column as dense
    plain = dense.solve(x0, c)
    np.testing.assert_allclose(structured.actions, plain.actions, rtol=0, atol=1e-10)
    assert structured.cost == pytest.approx(plain.cost, rel=1e-12)
    assert structured.iterations == plain.iterations


@pytest.mark.parametrize("T", [1, 6, 9])  # the Hessian's 4-step chunks: none full, one and a part, two and a part
def test_condensed_qp_uses_the_declared_structure_and_gives_the_plain_condensing(T):
    """The adapter declares its outputs states (``y = mem[output_index]``) and its memory
    accumulators; the condensed QP's gather and structured recursion then give the affine
    model's responses, its chunked Hessian the upper triangle of ``2 G'WG + E``, and its QP data
    those of the layout that is told nothing."""
    from controllers import OSQPMPC, Bounds, TrackingCost
    from controllers.qp_layout import CondensedLayout, effort_hessian

    dyn = ACRKNDynamics(_model("acrkn"), output_index=[0, 1, 3])
    np.testing.assert_array_equal(dyn.structure.output_state_index, 2 * SIZES.lod + np.array([0, 1, 3]))
    g = np.random.default_rng(4)
    xs = g.normal(size=(T + 1, dyn.state_dim)) * 0.5
    us = g.uniform(-1, 1, size=(T, dyn.action_dim))
    lin = dyn.linearize(xs, us)
    bounds = Bounds(
        np.full(N_J, -0.5),
        np.full(N_J, 0.5),
        rate_max=np.full(N_J, 0.3),
        output_low=[-1, -1, -1],
        output_high=[1, 1, 1],
    )
    cost = TrackingCost(np.array([100.0, 30.0, 1.0]), np.full(N_J, 1e-2), np.full(N_J, 1e-1)).build(
        g.normal(size=(T, 3)) * 0.3, u_prev=np.zeros(N_J)
    )
    layout = OSQPMPC(dyn, T, bounds).layout
    assert isinstance(layout, CondensedLayout)
    assert layout.n_mixed == 2 * SIZES.lod and layout.output_index is not None
    plain = CondensedLayout(T, dyn.state_dim, N_J, 3, bounds)  # nothing declared
    G, y0 = layout.condense(lin, xs[0])

    def outputs(u: np.ndarray) -> np.ndarray:  # the affine model's y_1..y_T, step by step
        x, ys = xs[0], []
        for k in range(T):
            x = lin.A[k] @ x + lin.B[k] @ u[k] + lin.c[k]
            ys.append(lin.C[k] @ x + lin.d[k])
        return np.array(ys)

    y_free = outputs(np.zeros((T, N_J)))
    np.testing.assert_allclose(y0, y_free, rtol=1e-12, atol=1e-12)
    for i in range(T * N_J):  # column i of G: the response to a unit action i
        unit = np.zeros(T * N_J)
        unit[i] = 1.0
        np.testing.assert_allclose(G[:, :, i], outputs(unit.reshape(T, N_J)) - y_free, rtol=1e-10, atol=1e-12)
    for k in range(T):  # lower block triangular: y_k does not see u_{k+1..}
        assert not G[k, :, (k + 1) * N_J :].any()
    G2 = G.reshape(T * 3, -1)
    full = 2 * G2.T @ (cost.y_weight.reshape(-1, 1) * G2) + effort_hessian(cost)
    iu, ju = np.triu_indices(T * N_J)
    np.testing.assert_allclose(layout._hessian_upper(G, cost)[iu, ju], full[iu, ju], rtol=1e-12, atol=1e-12)
    for got, want in zip(layout.values(lin, cost, xs[0]), plain.values(lin, cost, xs[0]), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-12)


def test_output_selection_rejects_indices_outside_the_state():
    from controllers import ProblemError
    from controllers.dynamics import output_selection

    dyn = ACRKNDynamics(_model("acrkn"))
    dyn.structure = replace(dyn.structure, output_state_index=(0, 1, 2, dyn.state_dim))
    with pytest.raises(ProblemError, match="output_state_index"):
        output_selection(dyn)
    for bad in (np.array([0, 1]), np.array([-1, 0, 1, 2]), np.array([0.0, 1.0, 2.0, 3.0]), np.ones(4, dtype=bool)):
        dyn.structure = replace(dyn.structure, output_state_index=bad)
        with pytest.raises(ProblemError, match="output_state_index"):
            output_selection(dyn)


def test_condensed_qp_refuses_a_linearisation_whose_C_is_not_the_declared_selection():
    from controllers import OSQPMPC, Bounds, ProblemError

    dyn = ACRKNDynamics(_model("acrkn"))
    g = np.random.default_rng(5)
    xs, us = g.normal(size=(5, dyn.state_dim)) * 0.5, g.uniform(-1, 1, size=(4, dyn.action_dim))
    lin = dyn.linearize(xs, us)
    layout = OSQPMPC(dyn, 4, Bounds(np.full(N_J, -1.0), np.full(N_J, 1.0))).layout
    layout.condense(lin, xs[0])  # the adapter's own C: accepted
    scaled = replace(lin, C=2.0 * lin.C)  # e.g. a subclass that rescales its outputs but keeps the index
    with pytest.raises(ProblemError, match="output_state_index"):
        layout.condense(scaled, xs[0])


def test_adapter_step_is_the_models_predict():
    model = _model("acrkn")
    dyn = ACRKNDynamics(model)
    obs = torch.randn(3, 2 * N_J, dtype=torch.float64) * 0.1
    act = torch.rand(3, N_J, dtype=torch.float64) * 2 - 1
    m64 = dyn.model
    post = m64.filter(m64.initial_belief(3, torch.float64), obs)
    prior = m64.predict(post, act)
    x = torch.cat([post.latent.mean, post.mem], -1)
    x_next = dyn.torch_dynamics.step_torch(x, act)
    torch.testing.assert_close(x_next, torch.cat([prior.latent.mean, prior.mem], -1))
    torch.testing.assert_close(dyn.torch_dynamics.output_torch(x_next), prior.mem)
    np.testing.assert_allclose(dyn.step(x.numpy(), act.numpy()), x_next.numpy(), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(dyn.output(x_next.numpy()), prior.mem.numpy())


def _reference(H: int, value: float = 0.3):
    q = np.full((H + 1, N_J), value)
    return SimpleNamespace(q=q, qd=np.zeros_like(q), qdd=np.zeros_like(q))


@pytest.mark.parametrize("solver", ["ilqr", "qp"])
def test_mpc_actions_are_finite_and_bounded_also_on_nan_observations(solver):
    mpc = MPC(_model(), horizon=8, solver=solver)
    obs = np.zeros(2 * N_J)
    for k in range(6):
        o = obs if k % 2 == 0 else np.full_like(obs, np.nan)  # every other observation is NaN
        a = mpc.act(o, _reference(8, 2.0), valid=True)
        assert a.shape == (N_J,) and np.isfinite(a).all()
        assert np.all(a >= -1.0) and np.all(a <= 1.0)
        assert mpc.diagnostics["status"] in ("max_iterations", "converged")  # a plan, the NaN steps too
    assert mpc.diagnostics["missing_observations"] == 3


def test_mpc_over_budget_returns_a_valid_action_with_a_status():
    from acrkn_mpc.mpc import MPCConfig

    mpc = MPC(_model(), config=MPCConfig(horizon=8, max_iterations=50, time_budget_s=1e-9))
    a = mpc.act(np.zeros(2 * N_J), _reference(8, 2.0), valid=True)
    # no time for an iteration: the warm start (the inverse-head rollout, inside the bounds) is sent
    assert (mpc.diagnostics["status"], mpc.diagnostics["iterations"]) == ("time_budget", 0)
    plan = mpc.receding.previous.actions.copy()
    assert np.isfinite(plan).all() and np.all(np.abs(plan) <= 1.0)
    np.testing.assert_array_equal(a, plan[0])
    a = mpc.act(np.full(2 * N_J, 0.01), _reference(8, 2.0), valid=True)
    assert (mpc.diagnostics["status"], mpc.diagnostics["iterations"]) == ("time_budget", 0)
    np.testing.assert_array_equal(a, plan[1])  # then the previous plan shifted by one step


@pytest.mark.parametrize("solver", ["ilqr", "qp"])
def test_mpc_rate_limit_bounds_every_action_change_and_binds(solver):
    """With ``rate_limit`` no applied action moves more than that share of the half range per
    step (the first against the neutral start), and a far reference makes the bound active."""
    from acrkn_mpc.mpc import MPCConfig

    model = _model()
    model.metadata.update(action_low=[-2.0] * N_J, action_high=[2.0] * N_J)  # half range 2
    free = MPC(model, config=MPCConfig(horizon=8, solver=solver))
    limited = MPC(model, config=MPCConfig(horizon=8, solver=solver, rate_limit=0.05))
    moves = {}
    for name, mpc in (("free", free), ("limited", limited)):
        obs, prev, steps = np.zeros(2 * N_J), np.zeros(N_J), []
        for _ in range(8):
            a = mpc.act(obs, _reference(8, 2.0), valid=True)
            steps.append(np.abs(a - prev).max())
            prev, obs = a, obs + 0.01
        moves[name] = np.array(steps)
    assert moves["free"].max() > 0.5, "the reference does not ask for fast changes: the test shows nothing"
    assert moves["limited"].max() <= 0.05 * 2.0 + 1e-9
    assert moves["limited"].max() >= 0.05 * 2.0 - 1e-6  # the bound binds
    with pytest.raises(ValueError, match="rate_limit"):
        MPCConfig(rate_limit=0.0)


@pytest.mark.parametrize("solver", ["ilqr", "qp"])
def test_output_limits_hold_the_plan_back_and_report_the_violation(solver):
    """With ``output_limit_weight`` the joint limits of the model's metadata (0.02 rad here) are
    soft bounds of the plan: a reference at 2 rad pulls the unbounded plan far past them, the
    bounded one less, and ``diagnostics["output_violation"]`` says by how much."""
    from acrkn_mpc.mpc import MPCConfig, output_limits

    model = _model()
    model.metadata.update(joint_low=[-0.02] * N_J, joint_high=[0.02] * N_J, velocity_limit=[50.0] * N_J)
    free = MPC(model, config=MPCConfig(horizon=8, solver=solver))
    bounded = MPC(model, config=MPCConfig(horizon=8, solver=solver, output_limit_weight=1e8))
    peaks, violations = {}, {}
    for name, mpc in (("free", free), ("bounded", bounded)):
        for _ in range(4):
            mpc.act(np.zeros(2 * N_J), _reference(8, 2.0), valid=True)
        peaks[name] = float(np.abs(mpc.diagnostics["predicted_outputs"][:, :N_J]).max())
        violations[name] = mpc.diagnostics["output_violation"]
    assert violations["free"] == 0.0  # (no bounds, nothing to violate)
    assert peaks["free"] > 0.1, "the reference does not pull the plan past the limits: the test shows nothing"
    assert peaks["bounded"] < 0.7 * peaks["free"]  # (the actuator bounds cannot stop it at once: iLQR 0.42, QP 0.56)
    assert violations["bounded"] == pytest.approx(peaks["bounded"] - 0.02, rel=1e-6, abs=1e-9)
    low, high = output_limits(model)
    np.testing.assert_array_equal(high, [0.02] * N_J + [50.0] * N_J)
    del model.metadata["joint_low"]
    with pytest.raises(ValueError, match="joint limits"):
        MPC(model, config=MPCConfig(horizon=8, output_limit_weight=1.0))
    with pytest.raises(ValueError, match="output_limit_weight"):
        MPCConfig(output_limit_weight=-1.0)


def test_mpc_rate_limit_takes_one_share_per_action():
    """``rate_limit=(0.02, 0.08)``: each action within its own share of its half range (2), both
    bounds binding; a share count that does not match the actions is an error."""
    from acrkn_mpc.mpc import MPCConfig

    model = _model()
    model.metadata.update(action_low=[-2.0] * N_J, action_high=[2.0] * N_J)
    mpc = MPC(model, config=MPCConfig(horizon=8, rate_limit=[0.02, 0.08]))
    assert mpc.config.rate_limit == (0.02, 0.08)  # (a JSON list kept as a tuple)
    obs, prev, moves = np.zeros(2 * N_J), np.zeros(N_J), []
    for _ in range(8):
        a = mpc.act(obs, _reference(8, 2.0), valid=True)
        moves.append(np.abs(a - prev))
        prev, obs = a, obs + 0.01
    largest = np.max(moves, axis=0)
    np.testing.assert_allclose(largest, [0.04, 0.16], atol=1e-6)
    assert (largest <= np.array([0.04, 0.16]) + 1e-9).all()
    with pytest.raises(ValueError, match="3 shares for 2 actions"):
        MPC(model, config=MPCConfig(horizon=8, rate_limit=(0.1, 0.1, 0.1)))
    with pytest.raises(ValueError, match="rate_limit"):
        MPCConfig(rate_limit=(0.1, float("nan")))


def test_mpc_input_checks():
    with pytest.raises(ValueError, match="inverse head"):
        MPC(_model("acrkn"), horizon=5, warm_start="inverse")
    with pytest.raises(ValueError, match="solver"):
        MPC(_model(), horizon=5, solver="magic")
    with pytest.raises(ValueError, match="qp_max_iterations"):
        MPCConfig(qp_max_iterations=0)
    model = _model()
    model.metadata.pop("action_low")
    with pytest.raises(ValueError, match="action_low"):
        MPC(model, horizon=5)


def test_mpc_uses_the_settings_a_model_carries_unless_given_a_config():
    from acrkn_mpc.mpc import MPCConfig

    model = _model()
    model.metadata["mpc"] = {"rate_weight": 7.0, "position_weight": 3.0}
    mpc = MPC(model, horizon=5)
    assert (mpc.config.rate_weight, mpc.config.position_weight, mpc.config.horizon) == (7.0, 3.0, 5)
    # the cost really carries it: rate weight / (half range 1)^2
    np.testing.assert_allclose(mpc.weights.rate_weight, 7.0)
    assert MPC(model, config=MPCConfig(horizon=5)).config.rate_weight == MPCConfig().rate_weight
    model.metadata["mpc"] = {"rate_wieght": 7.0}
    with pytest.raises(ValueError, match="rate_wieght"):
        MPC(model, horizon=5)


def test_inverse_feedforward_adds_the_inverse_heads_action_to_pd():
    model = _model()
    pd = PD(np.ones(N_J), np.zeros(N_J), slice(0, N_J), slice(N_J, 2 * N_J), None, -np.ones(N_J) * 5, np.ones(N_J) * 5)
    ff = InverseFeedForward(model, pd)
    ref = _reference(1, 0.1)
    obs = np.zeros(2 * N_J)
    a = ff.act(obs, ref)
    # by hand: filter the observation, ask the inverse head for the reference's next sample
    m = ff.tracker.model
    b = m.filter(m.initial_belief(1, torch.float64), torch.zeros(1, 2 * N_J, dtype=torch.float64))
    desired = torch.tensor([[0.1] * N_J + [0.0] * N_J], dtype=torch.float64)
    a_ff = m.action(b, desired, torch.zeros(1, N_J, dtype=torch.float64))[0].numpy()
    np.testing.assert_allclose(a, np.clip(a_ff + 0.1, -5, 5), rtol=1e-10)
    assert np.isfinite(ff.act(np.full(2 * N_J, np.nan), ref, valid=False)).all()


@pytest.mark.parametrize("name", ["acrkn", "acrkn_linear", "acrkn_locally_linear", "acrkn_inverse_no_feedback"])
def test_numpy_rollout_step_equals_the_torch_step(name):
    dyn = ACRKNDynamics(_model(name), output_index=[1, 2])
    g = np.random.default_rng(2)
    x = g.normal(size=(5, dyn.state_dim))
    u = g.uniform(-1, 1, size=(5, dyn.action_dim))
    with torch.no_grad():
        ref = dyn.torch_dynamics.step_torch(torch.from_numpy(x), torch.from_numpy(u)).numpy()
        y_ref = dyn.torch_dynamics.output_torch(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(dyn.step(x, u), ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(dyn.output(x), y_ref, rtol=0, atol=0)


@pytest.mark.parametrize("name", ["acrkn", "acrkn_linear", "acrkn_locally_linear", "acrkn_inverse_no_feedback"])
def test_batched_rollout_equals_stepping(name):
    """The solvers' open-loop rollout (control model and decoder batched over the horizon) gives
    the step-by-step states, and ``controllers.rollout`` uses it."""
    from controllers import rollout

    dyn = ACRKNDynamics(_model(name))
    g = np.random.default_rng(4)
    x0 = g.normal(size=(3, dyn.state_dim))
    us = g.uniform(-1, 1, size=(3, 7, dyn.action_dim))
    xs = [x0]
    for k in range(us.shape[1]):
        xs.append(dyn.step(xs[-1], us[:, k]))
    stepped = np.stack(xs, axis=1)
    np.testing.assert_allclose(dyn.rollout(x0, us), stepped, rtol=1e-12, atol=1e-12)
    via, ys = rollout(dyn, x0[0], us[:1])
    np.testing.assert_allclose(via[0], stepped[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ys[0], dyn.output(stepped[0, 1:]), rtol=1e-12, atol=1e-12)


def test_mpc_plans_on_an_ffnn_model_too():
    torch.manual_seed(0)
    model = build_model("ffnn", 2 * N_J, N_J, SIZES)
    g = np.random.default_rng(0)
    model.normalizer.fit(
        g.normal(size=(8, 10, 2 * N_J)).astype(np.float32), g.uniform(-1, 1, (8, 10, N_J)).astype(np.float32)
    )
    model.metadata.update(dt=0.01, action_low=[-1.0] * N_J, action_high=[1.0] * N_J)
    mpc = MPC(model, horizon=6, warm_start="shift")
    for k in range(3):
        a = mpc.act(np.zeros(2 * N_J) if k != 1 else np.full(2 * N_J, np.nan), _reference(6, 0.5))
        assert np.isfinite(a).all() and np.all(np.abs(a) <= 1.0)
    assert mpc.diagnostics["missing_observations"] == 1
    assert MPC(model, horizon=6).config.warm_start == "shift"  # (the default guess needs a head it lacks)
    with pytest.raises(ValueError, match="inverse head"):
        MPC(model, horizon=6, warm_start="inverse")


@pytest.mark.parametrize(("sizes", "relu_last"), [((16, 9), False), ((12, 20, 8), True), ((5,), False)])
@pytest.mark.parametrize(("d_in", "d_out"), [(10, 3), (3, 10)])  # from the output side / the input side
def test_mlp_jacobian_matches_central_differences(sizes, relu_last, d_in, d_out):
    """``mlp_forward_and_jacobian_t`` on MLPs of one to three hidden layers, with and without a
    ReLU after the last layer, both accumulation orders, against central differences (a ReLU
    MLP is piecewise linear, so they are exact away from the kinks)."""
    from learned_models.acrkn_jacobians import mlp_forward_and_jacobian_t

    g = np.random.default_rng(len(sizes) + d_in)
    widths = [d_in, *sizes, d_out]
    layers = [
        (g.normal(size=(a, b)), g.normal(size=b) * 0.5, i < len(widths) - 2 or relu_last)
        for i, (a, b) in enumerate(zip(widths[:-1], widths[1:], strict=True))
    ]

    def forward(x):
        for W, b, relu in layers:
            x = x @ W + b
            x = np.maximum(x, 0.0) if relu else x
        return x

    x = g.normal(size=(4, d_in))
    out, JT = mlp_forward_and_jacobian_t(layers, x)
    assert JT.shape == (4, d_in, d_out)
    np.testing.assert_allclose(out, forward(x), rtol=1e-12, atol=1e-12)
    eps = 1e-6
    for i in range(d_in):
        e = np.zeros(d_in)
        e[i] = eps
        fd = (forward(x + e) - forward(x - e)) / (2 * eps)
        np.testing.assert_allclose(JT[:, i, :], fd, rtol=1e-6, atol=1e-7)
    assert np.abs(JT).max() > 0.1


def test_the_mpcs_qp_is_capped_at_qp_max_iterations():
    """The real-time QP runs OSQP with ``MPCConfig.qp_max_iterations`` (200), not ``QPConfig``'s
    1000 for converged solves; the step still returns bounded actions when the cap binds."""
    from controllers import QPConfig

    assert MPC(_model(), horizon=5, solver="qp").solver.config.max_iter == 200 < QPConfig().max_iter
    mpc = MPC(_model(), config=MPCConfig(horizon=5, solver="qp", qp_max_iterations=1))
    assert mpc.solver.config.max_iter == 1
    a = mpc.act(np.zeros(2 * N_J), _reference(5, 2.0))
    assert np.isfinite(a).all() and np.all(np.abs(a) <= 1.0)
    assert mpc.diagnostics["status"] in ("max_iterations", "converged")  # the capped QP's plan was used


def test_mpc_follow_filters_the_observation_predicts_with_the_sent_action_and_plans_nothing():
    """On a step another controller acts (a supervisor's fallback) ``follow`` takes the
    observation and the action sent into the belief without planning, and the next plan starts
    from the inverse-head rollout, not from the shifted stale plan."""
    from acrkn_mpc.belief import BeliefTracker

    model = _model()
    mpc = MPC(model, horizon=6)
    g = np.random.default_rng(0)
    obs = [g.normal(size=2 * N_J) * 0.1 for _ in range(4)]
    sent = np.array([0.7, -0.4])
    rollouts, solves = [], []
    inverse_rollout, solve = mpc.tracker.inverse_rollout, mpc.solver.solve
    mpc.tracker.inverse_rollout = lambda *a: rollouts.append(1) or inverse_rollout(*a)
    mpc.solver.solve = lambda *a, **k: solves.append(1) or solve(*a, **k)
    applied = [mpc.act(obs[0], _reference(6, 0.3)), mpc.act(obs[1], _reference(6, 0.3))]
    assert len(rollouts) == 1 and len(solves) == 2  # the first step only; then the shifted plan
    mpc.follow(obs[2], _reference(6, 0.3), True, sent)
    assert len(solves) == 2 and mpc.diagnostics["status"] == "followed"
    assert np.array_equal(mpc.tracker.last_action, sent) and mpc.receding.previous is None
    mpc.act(obs[3], _reference(6, 0.3))
    assert len(rollouts) == 2 and len(solves) == 3
    replay = BeliefTracker(model, (mpc.low + mpc.high) / 2)  # the belief had ``sent`` been applied
    for o, a in zip(obs, (*applied, sent, None), strict=True):
        replay.update(o)
        if a is not None:
            replay.applied(a)
    np.testing.assert_allclose(mpc.tracker.state(), replay.state(), rtol=0, atol=1e-12)
    for bad in (np.array([np.nan, 0.0]), np.zeros(3)):
        with pytest.raises(ValueError, match="finite action of shape"):
            mpc.follow(obs[0], _reference(6, 0.3), True, bad)


def test_mpc_follow_keeps_the_inverse_effort_chain_in_step_with_the_reference():
    """With ``effort_reference="inverse"`` the chain runs one step per control step, followed
    steps included: after act, follow, act it is where three acts leave it."""
    config = MPCConfig(horizon=6, effort_reference="inverse", effort_weight=30.0)
    followed, acted = MPC(_model(), config=config), MPC(_model(), config=config)
    obs, ref = np.zeros(2 * N_J), _reference(6, 0.3)
    followed.act(obs, ref)
    followed.follow(obs, ref, True, np.zeros(N_J))
    followed.act(obs, ref)
    for _ in range(3):
        acted.act(obs, ref)
    chain_f, chain_a = followed.effort_reference, acted.effort_reference
    assert chain_f._step == chain_a._step == 3
    np.testing.assert_allclose(np.stack(chain_f.outputs), np.stack(chain_a.outputs), rtol=0, atol=1e-12)


def test_an_mpc_holds_one_planning_copy_shared_by_its_parts():
    """Dynamics, belief filter and the inverse-effort chain share one float64 copy and one weight
    extraction; a planning copy that someone turned back into float32 training mode is copied anew."""
    from learned_models.base import planning_copy

    model = _model()
    mpc = MPC(model, config=MPCConfig(horizon=4, effort_reference="inverse", effort_weight=1.0))
    frozen = mpc.dynamics.model
    assert frozen is not model and next(frozen.parameters()).dtype == torch.float64 and not frozen.training
    assert mpc.tracker.model is frozen and mpc.effort_reference.tracker.model is frozen
    assert mpc.tracker.filter.step is mpc.dynamics.numpy_step
    assert mpc.effort_reference.tracker.filter.step is mpc.dynamics.numpy_step
    assert planning_copy(frozen) is frozen
    thawed = frozen.float().train()
    again = planning_copy(thawed)
    assert again is not thawed and next(again.parameters()).dtype == torch.float64 and not again.training


@pytest.mark.parametrize("warm_start", ["inverse", "shift", "none"])
def test_the_loop_guesses_as_its_warm_start_says(warm_start):
    """inverse: the head's rollout first and after a jump, else the shifted plan; shift: the last
    action held first, then the shifted plan (a jump changes nothing); none: the last action held."""
    from controllers import shift_plan

    mpc = MPC(_model(), horizon=4, warm_start=warm_start)
    guesses, solve = [], mpc.solver.solve
    mpc.solver.solve = lambda x0, cost, warm_start=None: (
        guesses.append(warm_start.copy()) or solve(x0, cost, warm_start)
    )
    rollouts, inverse = [], mpc.tracker.inverse_rollout
    mpc.tracker.inverse_rollout = lambda *a: rollouts.append(1) or inverse(*a)
    obs = np.zeros(2 * N_J)
    plans = []
    for value in (0.3, 0.3, 0.9):  # the last reference jumps by 0.6 > jump_threshold
        held = mpc.tracker.last_action.copy()
        mpc.act(obs, _reference(4, value))
        plans.append((held, mpc.receding.previous.actions.copy()))
    if warm_start == "inverse":
        assert len(rollouts) == 2  # the first step and the jump
        np.testing.assert_array_equal(guesses[1], shift_plan(plans[0][1]))
    else:
        assert not rollouts
        np.testing.assert_array_equal(guesses[0], np.broadcast_to(plans[0][0], (4, N_J)))
        for k in (1, 2):
            want = shift_plan(plans[k - 1][1]) if warm_start == "shift" else np.broadcast_to(plans[k][0], (4, N_J))
            np.testing.assert_array_equal(guesses[k], want)


def test_the_fallback_controller_acts_once_per_failed_step():
    """A failing solve with no plan to shift asks the fallback controller once per control step."""
    calls = []

    class Fallback:
        lookahead, diagnostics = 1, {}

        def reset(self):
            calls.append("reset")

        def act(self, obs, reference, valid=True):
            calls.append("act")
            return np.full(N_J, 0.25)

    mpc = MPC(_model(), horizon=4, fallback=Fallback())
    assert calls == ["reset"]  # the MPC's reset resets its fallback too
    mpc.solver.solve = lambda *a, **k: (_ for _ in ()).throw(ProblemError("broken"))
    for _ in range(3):
        mpc.receding.previous = None  # no shifted plan: the fallback acts
        np.testing.assert_array_equal(mpc.act(np.zeros(2 * N_J), _reference(4)), np.full(N_J, 0.25))
        assert mpc.diagnostics["status"] == "failed_fallback"
    assert calls == ["reset", "act", "act", "act"]


def test_a_bounded_transition_reaches_every_numeric_mirror():
    """The numpy planning step, its analytic Jacobians and the numpy filter read the bounded
    basis (``masked_basis``), not the raw parameters: all equal the torch model's."""
    from experiments.stabilise import bounded_copy
    from learned_models.acrkn_filter_numpy import NumpyFilter

    free = _model("acrkn_inverse")
    with torch.no_grad():
        free.transition.basis.normal_(0.0, 0.5)  # spectral norms well above the bound
    model = bounded_copy(free, 0.9).double().eval()
    dyn, free_dyn = ACRKNDynamics(model, output_index=[0, 1]), ACRKNDynamics(free, output_index=[0, 1])
    g = np.random.default_rng(4)
    x, u = g.normal(size=(4, dyn.state_dim)), g.uniform(-1, 1, size=(4, dyn.action_dim))
    with torch.no_grad():
        ref = dyn.torch_dynamics.step_torch(torch.from_numpy(x), torch.from_numpy(u)).numpy()
    np.testing.assert_allclose(dyn.step(x, u), ref, rtol=1e-12, atol=1e-12)
    assert not np.allclose(dyn.step(x, u), free_dyn.step(x, u))  # the bound changed the step
    xs, us = g.normal(size=(5, dyn.state_dim)) * 0.5, g.uniform(-1, 1, size=(4, dyn.action_dim))
    lin, auto = dyn.linearize(xs, us), dyn.autograd_linearize(xs, us)
    np.testing.assert_allclose(lin.A, auto.A, atol=1e-12, rtol=1e-10)
    filt = NumpyFilter(model)
    obs, act = g.normal(size=(2 * N_J,)), g.uniform(-1, 1, size=(N_J,))
    belief = filt.predict(filt.filter(filt.initial(), obs), act)
    with torch.no_grad():
        b = model.filter(model.initial_belief(1, torch.float64), torch.from_numpy(obs)[None])
        b = model.predict(b, torch.from_numpy(act)[None])
    got = NumpyFilter.to_torch(belief)
    for a, e in zip((*got.latent, got.mem), (*b.latent, b.mem), strict=True):
        np.testing.assert_allclose(a.reshape(-1).numpy(), e.reshape(-1).numpy(), rtol=1e-10, atol=1e-12)


def test_a_model_without_inverse_head_plans_from_the_shifted_plan_unless_asked_otherwise():
    model = _model("acrkn")  # (the default family of `acrkn-mpc train`)
    assert not model.config.inverse
    mpc = MPC(model, horizon=4)
    assert mpc.config.warm_start == "shift"
    window = SimpleNamespace(q=np.zeros((5, N_J)), qd=np.zeros((5, N_J)), qdd=np.zeros((5, N_J)))
    assert np.isfinite(mpc.act(np.zeros(2 * N_J), window)).all()
    with pytest.raises(ValueError, match="inverse head"):
        MPC(model, horizon=4, warm_start="inverse")
    with pytest.raises(ValueError, match="inverse head"):
        MPC(model, config=MPCConfig(horizon=4))  # a config that asks for it (the default field) is kept
    assert MPC(_model("acrkn_inverse"), horizon=4).config.warm_start == "inverse"
