"""The ``Dynamics`` protocol the solvers call, its declared structure, and two implementations.

A ``Dynamics`` works on float64 numpy arrays throughout:

- ``step(x (B, nx), u (B, nu)) -> (B, nx)``, the transition ``x' = f(x, u)``;
- ``output(x (..., nx)) -> (..., ny)``, the output map ``y = h(x)``;
- ``rollout(x0 (B, nx), us (B, T, nu)) -> (B, T+1, nx)``, the states ``x_0 .. x_T``;
- ``linearize(xs (T+1, nx), us (T, nu)) -> LinearizedDynamics``;
- ``structure``: a :class:`DynamicsStructure`, what the iLQR backward pass and the QP's
  condensing may exploit (trailing accumulator states, outputs that select states).

:class:`DynamicsBase` gives ``rollout`` by stepping, ``linearize`` by central finite
differences and an empty structure, so a new model needs only ``step`` and ``output``.
:class:`TorchDynamics` wraps torch functions (Jacobians by ``torch.func``); :class:`NumpyDynamics`
wraps numpy functions (e.g. a simulator's step, with its own Jacobians where it has them).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np
import torch
from torch.func import jacfwd, jacrev, vmap

from controllers.errors import ProblemError
from controllers.problem import LinearizedDynamics

TensorFn = Callable[..., torch.Tensor]
ArrayFn = Callable[..., np.ndarray]


@dataclass(frozen=True)
class DynamicsStructure:
    """Structure a ``Dynamics`` declares, as data (never probed).

    Attributes:
        accumulator_dim: ``a``: the last ``a`` states are accumulators,
            ``x'[-a:] = x[-a:] + g(x[:-a], u)``, so the last ``a`` columns of every ``A`` are
            ``[0 ; I]`` (the iLQR backward pass and the condensing skip those products).
        output_state_index: ``(ny,)`` state indices when the output map selects states,
            ``y = x[output_state_index]`` (the condensing gathers rows instead of multiplying by
            ``C``); None when the output map is anything else.
    """

    accumulator_dim: int = 0
    output_state_index: tuple[int, ...] | None = field(default=None)

    def checked(self, state_dim: int, output_dim: int) -> DynamicsStructure:
        """This structure, validated against the dimensions (a :class:`ProblemError` if not)."""
        a = self.accumulator_dim
        if isinstance(a, bool) or not isinstance(a, (int, np.integer)) or not 0 <= a < state_dim:
            raise ProblemError(f"accumulator_dim must be an integer in [0, state_dim={state_dim}), got {a!r}")
        index = self.output_state_index
        if index is not None:
            arr = np.asarray(index)
            if arr.size and not np.issubdtype(arr.dtype, np.integer):  # a float or bool would cast quietly
                raise ProblemError(f"output_state_index must be integers, got dtype {arr.dtype}")
            if arr.shape != (output_dim,) or arr.min(initial=0) < 0 or arr.max(initial=0) >= state_dim:
                raise ProblemError(
                    f"output_state_index must be {output_dim} indices in [0, {state_dim}), got {arr.tolist()}"
                )
        return self

    def selection(self) -> np.ndarray | None:
        """``output_state_index`` as an index array (None when the outputs are no selection)."""
        return None if self.output_state_index is None else np.asarray(self.output_state_index, dtype=np.intp)


@runtime_checkable
class Dynamics(Protocol):
    """Discrete-time dynamics ``x' = f(x, u)``, ``y = h(x)`` on float64 numpy arrays (see the
    module docstring for the shapes)."""

    state_dim: int
    action_dim: int
    output_dim: int
    structure: DynamicsStructure

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray: ...

    def output(self, x: np.ndarray) -> np.ndarray: ...

    def rollout(self, x0: np.ndarray, us: np.ndarray) -> np.ndarray: ...

    def linearize(self, xs: np.ndarray, us: np.ndarray) -> LinearizedDynamics: ...


def accumulator_dim(dyn: Dynamics) -> int:
    """The number of trailing accumulator states ``dyn`` declares, validated."""
    return int(dyn.structure.checked(dyn.state_dim, dyn.output_dim).accumulator_dim)


def output_selection(dyn: Dynamics) -> np.ndarray | None:
    """The state indices ``dyn`` declares its outputs to be (None if the outputs are no selection)."""
    return dyn.structure.checked(dyn.state_dim, dyn.output_dim).selection()


def rollout(dyn: Dynamics, x0: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Open-loop rollout of a batch of action sequences.

    Args:
        dyn: The dynamics.
        x0: (nx,) or (B, nx) initial state(s).
        us: (B, T, nu) action sequences.

    Returns:
        ``(xs, ys)``: (B, T+1, nx) states ``x_0 .. x_T`` and (B, T, ny) outputs ``y_1 .. y_T``.
    """
    xs = dyn.rollout(np.broadcast_to(np.asarray(x0, dtype=np.float64), (us.shape[0], dyn.state_dim)), us)
    return xs, dyn.output(xs[:, 1:])


class DynamicsBase:
    """Defaults for a :class:`Dynamics`: ``rollout`` by stepping, ``linearize`` by central finite
    differences (step ``fd_eps``), no declared structure. Subclasses set ``state_dim``,
    ``action_dim``, ``output_dim`` and implement ``step`` and ``output``."""

    state_dim: int
    action_dim: int
    output_dim: int
    structure: DynamicsStructure = DynamicsStructure()
    fd_eps: float = 1e-6

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def output(self, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def rollout(self, x0: np.ndarray, us: np.ndarray) -> np.ndarray:
        """States ``(B, T+1, nx)`` from ``x0 (B, nx)`` under ``us (B, T, nu)``, step by step."""
        nb, T, _ = us.shape
        xs = np.empty((nb, T + 1, self.state_dim))
        xs[:, 0] = x0
        for k in range(T):
            xs[:, k + 1] = self.step(xs[:, k], us[:, k])
        return xs

    def linearize(self, xs: np.ndarray, us: np.ndarray) -> LinearizedDynamics:
        """Central finite differences along ``xs (T+1, nx)``, ``us (T, nu)``."""
        return finite_difference_linearize(self.step, self.output, xs, us, self.fd_eps)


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


class TorchDynamics(DynamicsBase):
    """Dynamics from torch-functional ``step_fn`` / ``output_fn``, Jacobians by ``torch.func``.

    The functions must be batch-aware and vmap-compatible (no in-place ops on inputs, no
    ``.item()``): ``step_fn(x (B, nx), u (B, nu)) -> (B, nx)``, ``output_fn(x (B, nx)) -> (B, ny)``
    on float64 tensors. :meth:`step` / :meth:`output` are the numpy side the solvers call;
    :meth:`step_torch` / :meth:`output_torch` the differentiable side. The linearisation along a
    whole horizon is one ``vmap``-ed ``jacrev``/``jacfwd`` call per map.

    Args:
        step_fn: The transition function (float64).
        output_fn: The output map, or None for ``y = x``.
        state_dim: nx.
        action_dim: nu.
        output_dim: ny (default nx when ``output_fn`` is None).
        jacobian: "rev", "fwd" or "auto" (reverse mode when outputs <= inputs).
        structure: what the solvers may exploit (default: nothing declared).
    """

    def __init__(
        self,
        step_fn: TensorFn,
        output_fn: TensorFn | None,
        state_dim: int,
        action_dim: int,
        output_dim: int | None = None,
        jacobian: Literal["rev", "fwd", "auto"] = "auto",
        structure: DynamicsStructure | None = None,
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
        self.structure = (structure or DynamicsStructure()).checked(state_dim, output_dim)
        self._step_fn, self._output_fn = step_fn, output_fn

        def f(x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            y = step_fn(x[None], u[None])[0]
            return y, y

        def h(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            y = output_fn(x[None])[0]
            return y, y

        def pick(n_out: int, n_in: int) -> Callable:
            if jacobian == "fwd" or (jacobian == "auto" and n_out > n_in):
                return jacfwd
            return jacrev

        jf = pick(state_dim, state_dim + action_dim)
        jh = pick(output_dim, state_dim)
        self._jac_f = vmap(jf(f, argnums=(0, 1), has_aux=True))
        self._jac_h = vmap(jh(h, has_aux=True))

    def step_torch(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """x (B, nx), u (B, nu) tensors -> (B, nx) (differentiable)."""
        return self._step_fn(x, u)

    def output_torch(self, x: torch.Tensor) -> torch.Tensor:
        """x (B, nx) tensor -> (B, ny) (differentiable)."""
        return self._output_fn(x)

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """numpy x (B, nx), u (B, nu) -> (B, nx) float64."""
        with torch.no_grad():
            X = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float64))
            out = self._step_fn(X, torch.from_numpy(np.ascontiguousarray(u, dtype=np.float64)))
        return out.numpy()

    def output(self, x: np.ndarray) -> np.ndarray:
        """numpy x (..., nx) -> (..., ny) float64 (leading axes flattened for the call)."""
        lead = x.shape[:-1]
        flat = torch.from_numpy(np.ascontiguousarray(x.reshape(-1, x.shape[-1]), dtype=np.float64))
        with torch.no_grad():
            y = self._output_fn(flat).numpy()
        return y.reshape(*lead, y.shape[-1])

    def linearize(self, xs: np.ndarray, us: np.ndarray) -> LinearizedDynamics:
        """Jacobians along ``xs`` (T+1, nx), ``us`` (T, nu), one batched call per map."""
        X = torch.from_numpy(np.ascontiguousarray(xs, dtype=np.float64))
        U = torch.from_numpy(np.ascontiguousarray(us, dtype=np.float64))
        (A, B), f = self._jac_f(X[:-1], U)  # (T, nx, nx), (T, nx, nu), (T, nx)
        C, y = self._jac_h(X[1:])  # (T, ny, nx), (T, ny)
        return LinearizedDynamics.from_jacobians(xs, us, A.numpy(), B.numpy(), f.numpy(), C.numpy(), y.numpy())


class NumpyDynamics(DynamicsBase):
    """Numpy-stepped dynamics (e.g. a simulator) as a :class:`Dynamics`.

    Args:
        step_fn: numpy x (B, nx), u (B, nu) -> (B, nx).
        output_fn: numpy x (B, nx) -> (B, ny), or None for ``y = x``.
        state_dim, action_dim, output_dim: nx, nu, ny (ny defaults to nx).
        jacobian_fn: optional ``(xs (T, nx), us (T, nu)) -> (A (T, nx, nx), B (T, nx, nu))``,
            e.g. MuJoCo's ``mjd_transitionFD``; default: batched central finite differences.
        output_jacobian_fn: optional ``xs (T, nx) -> C (T, ny, nx)``.
        fd_eps: Finite-difference step when a Jacobian function is missing.
        structure: what the solvers may exploit (default: nothing declared).
    """

    def __init__(
        self,
        step_fn: ArrayFn,
        output_fn: ArrayFn | None,
        state_dim: int,
        action_dim: int,
        output_dim: int | None = None,
        jacobian_fn: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None,
        output_jacobian_fn: Callable[[np.ndarray], np.ndarray] | None = None,
        fd_eps: float = 1e-6,
        structure: DynamicsStructure | None = None,
    ) -> None:
        self.state_dim, self.action_dim = state_dim, action_dim
        self.output_dim = state_dim if output_dim is None else output_dim
        self.structure = (structure or DynamicsStructure()).checked(self.state_dim, self.output_dim)
        self._step = step_fn
        self._out = output_fn if output_fn is not None else (lambda x: x)
        self._jac, self._jac_out, self.fd_eps = jacobian_fn, output_jacobian_fn, fd_eps

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.asarray(self._step(x, u), dtype=np.float64)

    def output(self, x: np.ndarray) -> np.ndarray:
        """x (..., nx) -> (..., ny) (leading axes flattened for the call)."""
        lead = x.shape[:-1]
        y = np.asarray(self._out(x.reshape(-1, x.shape[-1])), dtype=np.float64)
        return y.reshape(*lead, y.shape[-1])

    def linearize(self, xs: np.ndarray, us: np.ndarray) -> LinearizedDynamics:
        """Supplied Jacobians where given, central finite differences otherwise."""
        fd = None
        if self._jac is None or self._jac_out is None:
            fd = finite_difference_linearize(self.step, self.output, xs, us, self.fd_eps)
        if self._jac is not None:
            A, B = self._jac(xs[:-1], us)
            f = self.step(xs[:-1], us)
        else:
            assert fd is not None
            A, B, f = fd.A, fd.B, fd.f
        if self._jac_out is not None:
            C, y = self._jac_out(xs[1:]), self.output(xs[1:])
        else:
            assert fd is not None
            C, y = fd.C, fd.y
        return LinearizedDynamics.from_jacobians(xs, us, A, B, f, C, y)
