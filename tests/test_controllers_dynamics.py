"""TorchDynamics / NumpyDynamics linearisation against central finite differences (float64)."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
import torch

from controllers import (
    Dynamics,
    DynamicsStructure,
    NumpyDynamics,
    ProblemError,
    TorchDynamics,
    finite_difference_linearize,
    rollout,
)

DT = 0.02


def cartpole_step(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Cart-pole, semi-implicit Euler. x = [p, th, pd, thd] (B, 4), u = force (B, 1)."""
    p, th, pd, thd = x.unbind(-1)
    f = u[..., 0]
    mc, mp, ell, g = 1.0, 0.3, 0.5, 9.81
    s, c = torch.sin(th), torch.cos(th)
    den = mc + mp * s**2
    pdd = (f + mp * s * (ell * thd**2 + g * c)) / den
    thdd = (-f * c - mp * ell * thd**2 * c * s - (mc + mp) * g * s) / (ell * den)
    pd2, thd2 = pd + DT * pdd, thd + DT * thdd
    return torch.stack([p + DT * pd2, th + DT * thd2, pd2, thd2], dim=-1)


def cartpole_output(x: torch.Tensor) -> torch.Tensor:
    """y = [p, sin th, cos th] (B, 3): a nonlinear output map."""
    return torch.stack([x[..., 0], torch.sin(x[..., 1]), torch.cos(x[..., 1])], dim=-1)


def _trajectory(T: int = 12, seed: int = 0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(T + 1, 4)), rng.normal(size=(T, 1))


def _np(fn):
    return lambda *a: fn(*(torch.from_numpy(np.ascontiguousarray(v)) for v in a)).numpy()


def test_torch_jacobians_match_central_differences():
    xs, us = _trajectory()
    calls = []

    def counted_step(x, u):
        calls.append(x.shape)
        return cartpole_step(x, u)

    dyn = TorchDynamics(counted_step, cartpole_output, 4, 1, 3)
    lin = dyn.linearize(xs, us)
    assert len(calls) == 1, "the whole horizon must be linearised in one (vmapped) call"
    ref = finite_difference_linearize(_np(cartpole_step), _np(cartpole_output), xs, us, eps=1e-6)
    # central differences in float64: truncation ~eps^2, rounding ~1e-16/eps -> ~1e-9
    for name in ("A", "B", "C"):
        np.testing.assert_allclose(getattr(lin, name), getattr(ref, name), atol=1e-8, rtol=0)
    np.testing.assert_allclose(lin.f, _np(cartpole_step)(xs[:-1], us), atol=1e-14)
    # affine terms reproduce the nominal values at the linearisation point
    affine = np.einsum("tij,tj->ti", lin.A, xs[:-1]) + np.einsum("tij,tj->ti", lin.B, us)
    np.testing.assert_allclose(affine + lin.c, lin.f, atol=1e-12)
    np.testing.assert_allclose(np.einsum("tij,tj->ti", lin.C, xs[1:]) + lin.d, lin.y, atol=1e-12)


def test_forward_and_reverse_mode_agree():
    xs, us = _trajectory(T=5, seed=1)
    rev = TorchDynamics(cartpole_step, cartpole_output, 4, 1, 3, jacobian="rev").linearize(xs, us)
    fwd = TorchDynamics(cartpole_step, cartpole_output, 4, 1, 3, jacobian="fwd").linearize(xs, us)
    for name in ("A", "B", "C", "c", "d"):
        np.testing.assert_allclose(getattr(rev, name), getattr(fwd, name), atol=1e-13)


def test_numpy_dynamics_finite_differences_and_supplied_jacobians():
    xs, us = _trajectory(T=6, seed=2)
    step, out = _np(cartpole_step), _np(cartpole_output)
    exact = TorchDynamics(cartpole_step, cartpole_output, 4, 1, 3).linearize(xs, us)
    fd = NumpyDynamics(step, out, 4, 1, 3).linearize(xs, us)
    for name in ("A", "B", "C", "c", "d", "f", "y"):
        np.testing.assert_allclose(getattr(fd, name), getattr(exact, name), atol=1e-7, err_msg=name)

    def jac(x, u):  # a "simulator" with its own Jacobians (here: the exact ones)
        lin = TorchDynamics(cartpole_step, cartpole_output, 4, 1, 3).linearize(np.vstack([x, x[-1:]]), u)
        return lin.A, lin.B

    supplied = NumpyDynamics(step, out, 4, 1, 3, jacobian_fn=jac).linearize(xs, us)
    for name in ("A", "B"):
        np.testing.assert_allclose(getattr(supplied, name), getattr(exact, name), atol=1e-14, err_msg=name)
    for name in ("C", "c", "d", "f", "y"):
        np.testing.assert_allclose(getattr(supplied, name), getattr(exact, name), atol=1e-7, err_msg=name)


def test_both_adapters_satisfy_the_numpy_protocol():
    """The solvers call step / output / rollout / linearize on numpy arrays: the torch adapter's
    numpy side equals its torch side, the default rollout equals stepping, and both adapters are
    ``Dynamics`` by the runtime-checkable protocol."""
    xs, us = _trajectory(T=6, seed=3)
    step, out = _np(cartpole_step), _np(cartpole_output)
    torch_dyn = TorchDynamics(cartpole_step, cartpole_output, 4, 1, 3)
    numpy_dyn = NumpyDynamics(step, out, 4, 1, 3)
    for dyn in (torch_dyn, numpy_dyn):
        assert isinstance(dyn, Dynamics)
        np.testing.assert_allclose(dyn.step(xs[:3], us[:3]), step(xs[:3], us[:3]), rtol=0, atol=1e-15)
        ys = dyn.output(xs.reshape(1, -1, 4))  # leading axes are kept
        assert ys.shape == (1, xs.shape[0], 3)
        batch = np.stack([us, -us])  # (2, T, 1)
        states, outputs = rollout(dyn, xs[0], batch)
        stepped = [np.broadcast_to(xs[0], (2, 4))]
        for k in range(us.shape[0]):
            stepped.append(step(stepped[-1], batch[:, k]))
        np.testing.assert_allclose(states, np.stack(stepped, axis=1), rtol=0, atol=1e-14)
        np.testing.assert_allclose(outputs, out(states[:, 1:].reshape(-1, 4)).reshape(2, -1, 3), atol=1e-15)
    grad_in = torch.from_numpy(xs[:2]).requires_grad_(True)
    torch_dyn.step_torch(grad_in, torch.from_numpy(us[:2])).sum().backward()
    assert grad_in.grad is not None and torch.isfinite(grad_in.grad).all()


def test_declared_structure_is_validated():
    """A structure that does not fit the dimensions is a ProblemError, not a silent wrong condensing."""
    step, out = _np(cartpole_step), _np(cartpole_output)
    NumpyDynamics(step, None, 4, 1, structure=DynamicsStructure(1, (0, 1, 2, 3)))  # fits
    bad = [DynamicsStructure(4), DynamicsStructure(-1), DynamicsStructure(0, (0, 1, 4))]
    bad.append(DynamicsStructure(0, (0.0, 1.0, 2.0)))  # floats would cast quietly
    for structure in bad:
        with pytest.raises(ProblemError):
            NumpyDynamics(step, out, 4, 1, 3, structure=structure)


def test_controllers_imports_no_other_layer():
    forbidden = {"learned_models", "sim", "acrkn_mpc"}
    root = Path(__file__).resolve().parents[1] / "controllers"
    for path in root.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert name.split(".")[0] not in forbidden, f"{path.name} imports {name}"
