"""The CasADi export of the ac-RKN planning step, and the real-time solvers against IPOPT on it.

The export is an independent re-implementation of the step from the weights (numpy constants,
CasADi expressions); it is compared with the torch adapter ``ACRKNDynamics.step``. The
optimality cases are fixed small random-weight models with actuator bounds active at the
optimum; all three solvers start from the same guess (zeros). The problems are non-convex, and
IPOPT does not always converge on ReLU kinks (e.g. the non-linear control model with partly
active bounds), so each case asserts IPOPT's convergence before comparing.
"""

from __future__ import annotations

import copy

import casadi as ca
import numpy as np
import pytest
import torch

from acrkn_mpc.dynamics import ACRKNDynamics
from controllers import (
    ILQR,
    OSQPMPC,
    Bounds,
    CasadiNLP,
    ILQRConfig,
    QPConfig,
    TrackingCost,
    evaluate_cost,
    rollout,
)
from learned_models.acrkn_casadi import acrkn_output_function, acrkn_smoothed_step_function, acrkn_step_function
from learned_models.registry import ModelSizes, build_model

N_J = 2  # joints; observation [q, qd], 2 actions
SIZES = ModelSizes(lod=6, num_basis=4, encoder_hidden=(16,), decoder_hidden=(16,), control_hidden=(16, 16))
KINDS = ["acrkn", "acrkn_linear", "acrkn_locally_linear", "acrkn_inverse_no_feedback"]
T = 8
REL_COST_TOL = 1e-6  # relative cost gap of iLQR / SQP to IPOPT (observed <= 1e-9)


def _model(name: str, seed: int = 0, sizes: ModelSizes = SIZES):
    torch.manual_seed(seed)
    model = build_model(name, 2 * N_J, N_J, sizes)
    g = np.random.default_rng(seed)
    obs = np.cumsum(g.normal(size=(16, 30, 2 * N_J)) * 0.05, 1).astype(np.float32)
    act = g.uniform(-1, 1, size=(16, 30, N_J)).astype(np.float32)
    model.normalizer.fit(obs, act)
    with torch.no_grad():  # away from the structured initialisation
        model.transition.basis.add_(torch.randn_like(model.transition.basis) * 0.05)
    return model.eval()


@pytest.mark.parametrize("name", KINDS)
def test_casadi_step_equals_the_adapter_step(name):
    model = _model(name, sizes=ModelSizes(lod=8, num_basis=4, encoder_hidden=(24,), decoder_hidden=(24,)))
    dyn = ACRKNDynamics(model, output_index=[0, 3])
    f, h = acrkn_step_function(model), acrkn_output_function(model, [0, 3])
    g = np.random.default_rng(5)
    B = 16
    x = g.normal(size=(B, dyn.state_dim)) * 2.0
    u = g.uniform(-3, 3, size=(B, N_J))
    with torch.no_grad():  # the torch side of the adapter (the numpy side is checked against it elsewhere)
        ref = dyn.torch_dynamics.step_torch(torch.from_numpy(x), torch.from_numpy(u)).numpy()
        y_ref = dyn.torch_dynamics.output_torch(torch.from_numpy(ref)).numpy()
    got = np.array(f.map(B)(x.T, u.T)).T
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.array(h.map(B)(got.T)).T, y_ref, rtol=0, atol=1e-10)
    assert np.abs(ref - x).max() > 1e-3  # the step does move the state
    if name == "acrkn_inverse_no_feedback":  # no control model: the action has no effect
        np.testing.assert_allclose(np.array(f(x[0], u[0] + 1.0)).ravel(), got[0], atol=1e-12)
    else:
        assert np.abs(np.array(f(x[0], u[0] + 1.0)).ravel() - got[0]).max() > 1e-6


def test_export_is_independent_of_the_models_dtype_and_rejects_other_models():
    model = _model("acrkn")
    f32 = acrkn_step_function(model)  # float32 weights: the export must form I + A_k in float64
    f64 = acrkn_step_function(model.double())
    x, u = np.linspace(-1, 1, 2 * SIZES.lod + 2 * N_J), np.array([0.3, -0.2])
    np.testing.assert_array_equal(np.array(f32(x, u)), np.array(f64(x, u)))
    with pytest.raises(TypeError, match="ACRKN"):
        acrkn_step_function(torch.nn.Linear(2, 2))


def _softplus_copy(model, sharpness: float):
    """The model with every ReLU replaced by torch's own ``Softplus(beta=sharpness)``."""
    copy_ = copy.deepcopy(model)
    nets = [copy_.decoder]
    if copy_.control is not None and copy_.control.kind == "nonlinear":
        nets.append(copy_.control.net)
    replaced = 0
    for net in nets:
        for i, layer in enumerate(net):
            if isinstance(layer, torch.nn.ReLU):
                net[i] = torch.nn.Softplus(beta=sharpness, threshold=60.0)  # exp(-60): linear beyond
                replaced += 1
    return copy_, replaced


@pytest.mark.parametrize("name", ["acrkn", "acrkn_locally_linear"])
def test_smoothed_step_is_the_model_with_torch_softplus_for_relu(name):
    model = _model(name, sizes=ModelSizes(lod=8, num_basis=4, encoder_hidden=(24,), decoder_hidden=(24,)))
    g = np.random.default_rng(7)
    B = 16
    x = g.normal(size=(B, 2 * 8 + 2 * N_J)) * 2.0
    u = g.uniform(-3, 3, size=(B, N_J))
    f_smooth = acrkn_smoothed_step_function(model)
    for s in (0.5, 3.0):
        smooth_model, replaced = _softplus_copy(model, s)
        assert replaced >= (2 if name == "acrkn" else 1)  # the decoder's, and the control MLP's
        m = smooth_model.double()
        with torch.no_grad():  # the torch step (ACRKNDynamics' formulas) on the softplus copy
            z, mem = torch.from_numpy(x[:, :16]), torch.from_numpy(x[:, 16:])
            z_next = m.transition_mean(z, m.normalizer.norm("act", torch.from_numpy(u)))
            ref = torch.cat([z_next, mem + m.normalizer.denorm("obs_diff", m.decoder(z_next))], -1).numpy()
        got = np.array(f_smooth.map(B)(x.T, u.T, s)).T
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-10)


def test_smoothed_step_tends_to_the_model_step_as_the_sharpness_grows():
    model = _model("acrkn")
    f, f_smooth = acrkn_step_function(model), acrkn_smoothed_step_function(model)
    g = np.random.default_rng(8)
    x, u = g.normal(size=(32, 2 * SIZES.lod + 2 * N_J)), g.uniform(-2, 2, size=(32, N_J))
    exact = np.array(f.map(32)(x.T, u.T))
    gaps = [np.abs(np.array(f_smooth.map(32)(x.T, u.T, s)) - exact).max() for s in (1.0, 1e2, 1e4, 1e6)]
    assert gaps[0] > 1e-2  # a soft softplus is a different model
    assert gaps[-1] < 1e-5
    assert all(b < a / 10 for a, b in zip(gaps, gaps[1:], strict=False))  # ~1/s
    # the action enters through ReLU MLPs only (control model, then decoder), so the model's step
    # is piecewise linear in u: no curvature for IPOPT's Hessian. The smoothed step has it.
    u_sym, w = ca.SX.sym("u", N_J), g.normal(size=2 * SIZES.lod + 2 * N_J)
    hess = [
        ca.Function("H", [u_sym], [ca.hessian(ca.dot(w, fn(x[0], u_sym, *extra)), u_sym)[0]])
        for fn, extra in ((f, ()), (f_smooth, (10.0,)))
    ]
    assert np.abs(np.array(hess[0](u[0]))).max() == 0.0
    assert np.abs(np.array(hess[1](u[0]))).max() > 1e-3


# name, seed, actuator bound (symmetric); each has actuator bounds active at IPOPT's optimum
CASES = [("acrkn", 3, 0.6), ("acrkn_linear", 0, 1.0), ("acrkn_locally_linear", 2, 0.6)]


@pytest.mark.parametrize(("name", "seed", "bound"), CASES)
def test_ilqr_and_qp_reach_the_ipopt_optimum_on_a_learned_model(name, seed, bound):
    model = _model(name, seed)
    dyn = ACRKNDynamics(model)
    bounds = Bounds([-bound] * N_J, [bound] * N_J)
    x0 = np.zeros(dyn.state_dim)
    _, ys = rollout(dyn, x0, np.tile([1.0, -1.0], (1, T, 1)))  # where a hard push takes the outputs
    cost = TrackingCost(np.array([100.0, 100.0, 1.0, 1.0]), 0.01, 0.01).build(ys[0], action_dim=N_J)

    ref = CasadiNLP(acrkn_step_function(model), acrkn_output_function(model), T, bounds).solve(x0, cost)
    assert ref.status.value == "converged", ref.info
    assert abs(ref.cost - ref.info["ipopt_objective"]) <= 1e-6 * ref.cost
    active = np.isclose(np.abs(ref.actions), bound, rtol=0, atol=1e-6)
    assert active.any()

    ilqr = ILQR(dyn, T, bounds, ILQRConfig(max_iterations=100)).solve(x0, cost)
    qp_config = QPConfig(
        sqp_iterations=30,
        eps_abs=1e-7,
        eps_rel=1e-7,
        max_iter=4000,
        polish=True,
        step_tolerance=1e-8,
        line_search=(1.0, 0.5, 0.25, 0.1, 0.0),
    )
    qp = OSQPMPC(dyn, T, bounds, qp_config).solve(x0, cost)
    for sol in (ilqr, qp):
        assert sol.status.value == "converged"
        assert abs(sol.cost - ref.cost) <= REL_COST_TOL * ref.cost, (sol.cost, ref.cost)
        np.testing.assert_allclose(sol.actions, ref.actions, atol=1e-3)
        _, ys_sol = rollout(dyn, x0, sol.actions[None])  # the reported cost is the plan's cost
        assert sol.cost == pytest.approx(float(evaluate_cost(cost, bounds, ys_sol, sol.actions[None])[0]), rel=1e-12)
