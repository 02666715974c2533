"""The compiled (numba) ac-RKN step against the numpy reference it replaces in the solvers.

The numpy step itself is checked against the torch model elsewhere (test_mpc_wiring); here the
compiled kernels must give the numpy numbers to 1e-9 on the shipped models' sizes, on steps,
rollouts and whole closed-loop MPC steps, and be used exactly where they apply.
"""

from __future__ import annotations

import numpy as np
import pytest

from acrkn_mpc import MPC, load_pretrained
from learned_models import acrkn_kernels
from learned_models.acrkn_numpy import NumpyACRKNStep
from learned_models.base import planning_copy
from learned_models.registry import ModelSizes, build_model

pytestmark = pytest.mark.skipif(not acrkn_kernels.compiled_available(), reason="numba switched off or missing")


@pytest.fixture(scope="module")
def panda():
    return planning_copy(load_pretrained("panda"))


def _steps(model):
    return NumpyACRKNStep(model), NumpyACRKNStep(model, compiled=False)


def test_the_compiled_step_and_rollout_equal_the_numpy_reference(panda):
    compiled, reference = _steps(panda)
    assert compiled.compiled and not reference.compiled
    g = np.random.default_rng(0)
    nx = compiled.n + panda.obs_dim
    x = g.normal(size=(6, nx))
    u = g.uniform(-80, 80, size=(6, panda.act_dim))
    np.testing.assert_allclose(compiled(x, u), reference(x, u), rtol=1e-9, atol=1e-9)
    us = g.uniform(-80, 80, size=(6, 15, panda.act_dim))
    a, b = compiled.rollout(x, us), reference.rollout(x, us)
    assert a.shape == b.shape == (6, 16, nx)
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
    # non-contiguous inputs (a solver's slices) give the same numbers
    x_wide = np.zeros((6, 2 * nx))
    x_wide[:, ::2] = x
    np.testing.assert_allclose(compiled(x_wide[:, ::2], u), reference(x, u), rtol=1e-9, atol=1e-9)


def test_the_compiled_step_applies_to_action_only_control_models_only():
    sizes = ModelSizes(lod=4, encoder_hidden=(8,), decoder_hidden=(8,), control_hidden=(8,), num_basis=3)
    for name, expected in (("acrkn", True), ("acrkn_linear", False), ("acrkn_locally_linear", False)):
        model = build_model(name, 4, 2, sizes).double().eval()
        assert NumpyACRKNStep(model).compiled is expected, name
        if not expected:
            with pytest.raises(ValueError, match="compiled=True"):
                NumpyACRKNStep(model, compiled=True)


def test_an_mpc_on_the_compiled_step_acts_as_one_on_the_numpy_step(panda):
    """Whole control steps (filter, inverse chain, line search): the same commands to 1e-9."""
    from acrkn_mpc import make_reference, make_robot, run_closed_loop

    robot = make_robot("panda")
    ref = make_reference(robot, n_waypoints=2, seed=3)
    mpcs = [MPC(panda, horizon=8), MPC(panda, horizon=8)]
    mpcs[1].dynamics.numpy_step.compiled = False
    assert mpcs[0].dynamics.numpy_step.compiled
    runs = [run_closed_loop(robot, m, ref, seed=0, n_steps=40, record_states=False) for m in mpcs]
    np.testing.assert_allclose(runs[0].actions, runs[1].actions, rtol=1e-9, atol=1e-9)
