"""The CasADi export of the ac-RKN planning step, and the real-time solvers against IPOPT on it.

The export is an independent re-implementation of the step from the weights (numpy constants,
CasADi expressions); it is compared with the torch adapter ``ACRKNDynamics.step``. The
optimality cases are fixed small random-weight models with actuator bounds active at the
optimum; all three solvers start from the same guess (zeros). The problems are non-convex, and
IPOPT does not always converge on ReLU kinks (e.g. the non-linear control model with partly
active bounds), so each case asserts IPOPT's convergence before comparing.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from acrkn_mpc.casadi_export import acrkn_output_function, acrkn_step_function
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
    with torch.no_grad():
        ref = dyn.step(torch.from_numpy(x), torch.from_numpy(u)).numpy()
        y_ref = dyn.output(torch.from_numpy(ref)).numpy()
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
