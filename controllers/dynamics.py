"""The Dynamics protocol, a torch implementation with batched Jacobians, and a numpy adapter.

A ``Dynamics`` is anything with ``state_dim``, ``action_dim``, ``output_dim``,
``step(x, u) -> x'`` and ``output(x) -> y`` on batched float64 torch tensors. It may also offer
``linearize(xs, us) -> LinearizedDynamics`` (its own Jacobians, e.g. from a simulator) and
``step_numpy`` / ``output_numpy`` / ``rollout_numpy`` (to skip torch conversions, or to roll
out faster than step by step); :func:`linearize`, :func:`step_numpy` and :func:`rollout` use them
when present. An optional ``accumulator_dim`` (a, default 0) says
that the last ``a`` states are accumulators, ``x'[-a:] = x[-a:] + g(x[:-a], u)``, so that the
last ``a`` columns of every ``A`` are ``[0 ; I]``; :func:`accumulator_dim` reads it and the
iLQR backward pass and the QP's condensing skip the products with those columns. An optional
``output_state_index`` (ny state indices) says that the output map selects states,
``y = x[output_state_index]``; :func:`output_selection` reads it and the condensing gathers
rows instead of multiplying by ``C``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal, Protocol, runtime_checkable

import numpy as np
import torch
from torch.func import jacfwd, jacrev, vmap

from controllers.errors import ProblemError
from controllers.problem import LinearizedDynamics

TensorFn = Callable[..., torch.Tensor]
ArrayFn = Callable[..., np.ndarray]


@runtime_checkable
class Dynamics(Protocol):
    """Discrete-time dynamics ``x' = f(x, u)`` with output map ``y = h(x)``.

    ``step``: x (B, nx), u (B, nu) float64 tensors -> (B, nx). ``output``: x (B, nx) -> (B, ny).
    """

    state_dim: int
    action_dim: int
    output_dim: int

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor: ...

    def output(self, x: torch.Tensor) -> torch.Tensor: ...


def accumulator_dim(dyn: Dynamics) -> int:
    """The number of trailing accumulator states ``dyn`` declares (0 if it declares none)."""
    a = int(getattr(dyn, "accumulator_dim", 0))
    if not 0 <= a < dyn.state_dim:
        raise ProblemError(f"accumulator_dim must be in [0, state_dim={dyn.state_dim}), got {a}")
    return a


def output_selection(dyn: Dynamics) -> np.ndarray | None:
    """The state indices ``dyn`` declares its outputs to be (None if it declares none)."""
    index = getattr(dyn, "output_state_index", None)
    if index is None:
        return None
    index = np.asarray(index)
    if not np.issubdtype(index.dtype, np.integer):  # (a float or bool array would be cast quietly)
        raise ProblemError(f"output_state_index must be integers, got dtype {index.dtype}")
    index = index.astype(np.intp)
    if index.shape != (dyn.output_dim,) or index.min(initial=0) < 0 or index.max(initial=0) >= dyn.state_dim:
        raise ProblemError(
            f"output_state_index must be {dyn.output_dim} indices in [0, {dyn.state_dim}), got {index.tolist()}"
        )
    return index


def step_numpy(dyn: Dynamics, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``dyn.step`` on numpy arrays x (B, nx), u (B, nu) -> (B, nx) float64."""
    if hasattr(dyn, "step_numpy"):
        return dyn.step_numpy(x, u)
    with torch.no_grad():
        out = dyn.step(torch.from_numpy(np.ascontiguousarray(x)), torch.from_numpy(u))
    return out.detach().numpy()


def output_numpy(dyn: Dynamics, x: np.ndarray) -> np.ndarray:
    """``dyn.output`` on numpy x (..., nx) -> (..., ny) float64 (leading axes flattened)."""
    lead = x.shape[:-1]
    flat = np.ascontiguousarray(x.reshape(-1, x.shape[-1]))
    if hasattr(dyn, "output_numpy"):
        y = dyn.output_numpy(flat)
    else:
        with torch.no_grad():
            y = dyn.output(torch.from_numpy(flat)).detach().numpy()
    return y.reshape(*lead, y.shape[-1])


def rollout(dyn: Dynamics, x0: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Open-loop rollout of a batch of action sequences.

    Args:
        dyn: The dynamics.
        x0: (nx,) or (B, nx) initial state(s).
        us: (B, T, nu) action sequences.

    Returns:
        ``(xs, ys)``: (B, T+1, nx) states ``x_0 .. x_T`` and (B, T, ny) outputs ``y_1 .. y_T``.
    """
    nb, T, _ = us.shape
    if hasattr(dyn, "rollout_numpy"):
        xs = dyn.rollout_numpy(np.broadcast_to(x0, (nb, dyn.state_dim)), us)
        return xs, output_numpy(dyn, xs[:, 1:])
    xs = np.empty((nb, T + 1, dyn.state_dim))
    xs[:, 0] = x0
    for k in range(T):
        xs[:, k + 1] = step_numpy(dyn, xs[:, k], us[:, k])
    return xs, output_numpy(dyn, xs[:, 1:])


def linearize(dyn: Dynamics, xs: np.ndarray, us: np.ndarray) -> LinearizedDynamics:
    """Linearise along a trajectory, using ``dyn.linearize`` if it has one.

    Args:
        dyn: The dynamics.
        xs: (T+1, nx) states ``x_0 .. x_T``.
        us: (T, nu) actions.

    Returns:
        The :class:`LinearizedDynamics` (dynamics at ``xs[:-1]``, output map at ``xs[1:]``).
    """
    if hasattr(dyn, "linearize"):
        return dyn.linearize(xs, us)
    return finite_difference_linearize(lambda x, u: step_numpy(dyn, x, u), lambda x: output_numpy(dyn, x), xs, us)


def finite_difference_linearize(
    step_fn: ArrayFn, output_fn: ArrayFn, xs: np.ndarray, us: np.ndarray, eps: float = 1e-6
) -> LinearizedDynamics:
    """Central finite-difference linearisation, all perturbations in one batched call each.

    Args:
        step_fn: numpy (B, nx), (B, nu) -> (B, nx).
        output_fn: numpy (B, nx) -> (B, ny).
        xs: (T+1, nx) states; us: (T, nu) actions.
        eps: Perturbation size (state / action units).

    Returns:
        The :class:`LinearizedDynamics`.
    """
    T, nu = us.shape
    nx = xs.shape[1]
    n = nx + nu
    E = eps * np.eye(n)  # (n, n) perturbations of [x; u]
    xu = np.concatenate([xs[:-1], us], axis=1)  # (T, n)
    pts = np.concatenate([xu[:, None] + E, xu[:, None] - E, xu[:, None]], axis=1)  # (T, 2n+1, n)
    pts = pts.reshape(-1, n)
    fx = step_fn(pts[:, :nx], pts[:, nx:]).reshape(T, 2 * n + 1, nx)
    J = (fx[:, :n] - fx[:, n : 2 * n]).transpose(0, 2, 1) / (2 * eps)  # (T, nx, n)
    Ex = eps * np.eye(nx)
    xn = xs[1:]
    ypts = np.concatenate([xn[:, None] + Ex, xn[:, None] - Ex, xn[:, None]], axis=1)
    yv = output_fn(ypts.reshape(-1, nx)).reshape(T, 2 * nx + 1, -1)
    C = (yv[:, :nx] - yv[:, nx : 2 * nx]).transpose(0, 2, 1) / (2 * eps)  # (T, ny, nx)
    return LinearizedDynamics.from_jacobians(xs, us, J[:, :, :nx], J[:, :, nx:], fx[:, -1], C, yv[:, -1])


class TorchDynamics:
    """Dynamics from torch-functional ``step_fn`` / ``output_fn``, Jacobians by ``torch.func``.

    The functions must be batch-aware and vmap-compatible (no in-place ops on inputs, no
    ``.item()``): ``step_fn(x (B, nx), u (B, nu)) -> (B, nx)``, ``output_fn(x (B, nx)) -> (B, ny)``.
    The linearisation along a whole horizon is one ``vmap``-ed ``jacrev``/``jacfwd`` call for the
    dynamics and one for the output map.

    Args:
        step_fn: The transition function (float64).
        output_fn: The output map, or None for ``y = x``.
        state_dim: nx.
        action_dim: nu.
        output_dim: ny (default nx when ``output_fn`` is None).
        jacobian: "rev", "fwd" or "auto" (reverse mode when outputs <= inputs).
    """

    def __init__(
        self,
        step_fn: TensorFn,
        output_fn: TensorFn | None,
        state_dim: int,
        action_dim: int,
        output_dim: int | None = None,
        jacobian: Literal["rev", "fwd", "auto"] = "auto",
    ) -> None:
        if output_fn is None:
            output_dim = state_dim if output_dim is None else output_dim
            if output_dim != state_dim:
                raise ProblemError(f"output_fn None needs output_dim == {state_dim}")

            def output_fn(x: torch.Tensor) -> torch.Tensor:
                return x

        if output_dim is None:
            raise ProblemError("output_dim is required when output_fn is given")
        self.state_dim, self.action_dim, self.output_dim = state_dim, action_dim, output_dim
        self._step_fn, self._output_fn = step_fn, output_fn

        def f(x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            y = step_fn(x[None], u[None])[0]
            return y, y

        def h(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            y = output_fn(x[None])[0]
            return y, y

        def pick(n_out: int, n_in: int):
            if jacobian == "fwd" or (jacobian == "auto" and n_out > n_in):
                return jacfwd
            return jacrev

        jf = pick(state_dim, state_dim + action_dim)
        jh = pick(output_dim, state_dim)
        self._jac_f = vmap(jf(f, argnums=(0, 1), has_aux=True))
        self._jac_h = vmap(jh(h, has_aux=True))

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """x (B, nx), u (B, nu) -> (B, nx)."""
        return self._step_fn(x, u)

    def output(self, x: torch.Tensor) -> torch.Tensor:
        """x (B, nx) -> (B, ny)."""
        return self._output_fn(x)

    def linearize(self, xs: np.ndarray, us: np.ndarray) -> LinearizedDynamics:
        """Jacobians along ``xs`` (T+1, nx), ``us`` (T, nu), one batched call per map."""
        X = torch.from_numpy(np.ascontiguousarray(xs, dtype=np.float64))
        U = torch.from_numpy(np.ascontiguousarray(us, dtype=np.float64))
        (A, B), f = self._jac_f(X[:-1], U)  # (T, nx, nx), (T, nx, nu), (T, nx)
        C, y = self._jac_h(X[1:])  # (T, ny, nx), (T, ny)
        return LinearizedDynamics.from_jacobians(xs, us, A.numpy(), B.numpy(), f.numpy(), C.numpy(), y.numpy())


class NumpyDynamics:
    """Adapter: numpy-stepped dynamics (e.g. a simulator) as a :class:`Dynamics`.

    Args:
        step_fn: numpy x (B, nx), u (B, nu) -> (B, nx).
        output_fn: numpy x (B, nx) -> (B, ny), or None for ``y = x``.
        state_dim, action_dim, output_dim: nx, nu, ny (ny defaults to nx).
        jacobian_fn: optional ``(xs (T, nx), us (T, nu)) -> (A (T, nx, nx), B (T, nx, nu))``,
            e.g. MuJoCo's ``mjd_transitionFD``; default: batched central finite differences.
        output_jacobian_fn: optional ``xs (T, nx) -> C (T, ny, nx)``.
        fd_eps: Finite-difference step when a Jacobian function is missing.
    """

    def __init__(
        self,
        step_fn: ArrayFn,
        output_fn: ArrayFn | None,
        state_dim: int,
        action_dim: int,
        output_dim: int | None = None,
        jacobian_fn: Callable | None = None,
        output_jacobian_fn: Callable | None = None,
        fd_eps: float = 1e-6,
    ) -> None:
        self.state_dim, self.action_dim = state_dim, action_dim
        self.output_dim = state_dim if output_dim is None else output_dim
        self._step = step_fn
        self._out = output_fn if output_fn is not None else (lambda x: x)
        self._jac, self._jac_out, self._eps = jacobian_fn, output_jacobian_fn, fd_eps

    def step_numpy(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.asarray(self._step(x, u), dtype=np.float64)

    def output_numpy(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self._out(x), dtype=np.float64)

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """x (B, nx), u (B, nu) tensors -> (B, nx) tensor (via numpy, no gradient)."""
        return torch.from_numpy(self.step_numpy(x.detach().numpy(), u.detach().numpy()))

    def output(self, x: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(self.output_numpy(x.detach().numpy()))

    def linearize(self, xs: np.ndarray, us: np.ndarray) -> LinearizedDynamics:
        """Supplied Jacobians where given, central finite differences otherwise."""
        fd = None
        if self._jac is None or self._jac_out is None:
            fd = finite_difference_linearize(self.step_numpy, self.output_numpy, xs, us, self._eps)
        if self._jac is not None:
            A, B = self._jac(xs[:-1], us)
            f = self.step_numpy(xs[:-1], us)
        else:
            A, B, f = fd.A, fd.B, fd.f
        if self._jac_out is not None:
            C, y = self._jac_out(xs[1:]), self.output_numpy(xs[1:])
        else:
            C, y = fd.C, fd.y
        return LinearizedDynamics.from_jacobians(xs, us, A, B, f, C, y)
