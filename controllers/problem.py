"""Problem data shared by every solver: linearised dynamics, the tracking cost, bounds, results.

Notation (see docs/controllers.md): horizon ``T``, state ``x`` (nx), action ``u`` (nu), output
``y = h(x)`` (ny). Actions ``u_0 .. u_{T-1}`` drive states ``x_1 .. x_T``; output row ``k`` of
every ``(T, ny)`` array belongs to ``y_{k+1} = h(x_{k+1})``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controllers.errors import ProblemError


def as_array(value: Any, shape: tuple[int, ...], name: str, finite: bool = True) -> np.ndarray:
    """Convert ``value`` to a float64 array of ``shape`` (broadcasting scalars), or raise.

    Args:
        value: Array-like or scalar.
        shape: Expected shape after broadcasting.
        name: Name used in the error message.
        finite: Require all entries finite (``False`` allows +-inf but never NaN).

    Returns:
        A new read-only float64 array of ``shape``.

    Raises:
        ProblemError: Wrong shape, NaN, or (with ``finite``) infinite entries.
    """
    arr = np.asarray(value, dtype=np.float64)
    try:
        arr = np.array(np.broadcast_to(arr, shape), dtype=np.float64)
    except ValueError as err:
        raise ProblemError(f"{name}: expected shape {shape}, got {arr.shape}") from err
    if np.isnan(arr).any() or (finite and not np.isfinite(arr).all()):
        kind = "finite" if finite else "non-NaN"
        raise ProblemError(f"{name}: expected {kind} values, got {arr.ravel()[:8]} ...")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class LinearizedDynamics:
    """Affine model of dynamics and output map along a trajectory.

    ``x_{k+1} ~= A[k] x_k + B[k] u_k + c[k]`` around ``(xs[k], us[k])`` and
    ``y_{k+1} ~= C[k] x_{k+1} + d[k]`` around ``xs[k+1]``.

    Attributes:
        A: (T, nx, nx) state Jacobians df/dx.
        B: (T, nx, nu) action Jacobians df/du.
        c: (T, nx) affine terms ``f(xs[k], us[k]) - A xs[k] - B us[k]``.
        C: (T, ny, nx) output Jacobians dh/dx at ``xs[k+1]``.
        d: (T, ny) affine terms ``h(xs[k+1]) - C xs[k+1]``.
        f: (T, nx) the nominal next states ``f(xs[k], us[k])``.
        y: (T, ny) the nominal outputs ``h(xs[k+1])``.
    """

    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    C: np.ndarray
    d: np.ndarray
    f: np.ndarray
    y: np.ndarray

    @staticmethod
    def from_jacobians(
        xs: np.ndarray,
        us: np.ndarray,
        A: np.ndarray,
        B: np.ndarray,
        f: np.ndarray,
        C: np.ndarray,
        y: np.ndarray,
    ) -> LinearizedDynamics:
        """Build from Jacobians and nominal values along ``xs`` (T+1, nx), ``us`` (T, nu)."""
        c = f - np.einsum("tij,tj->ti", A, xs[:-1]) - np.einsum("tij,tj->ti", B, us)
        d = y - np.einsum("tij,tj->ti", C, xs[1:])
        return LinearizedDynamics(A=A, B=B, c=c, C=C, d=d, f=f, y=y)


@dataclass(frozen=True)
class Bounds:
    """Hard actuator and rate bounds, soft output bounds.

    Attributes:
        action_low: (nu,) hard lower actuator bound (action units).
        action_high: (nu,) hard upper actuator bound.
        rate_max: (nu,) or None: hard bound on ``|u_k - u_{k-1}|`` per control step, the first
            step against the previously applied action. The first window is
            ``[clip(u_prev - rate_max), clip(u_prev + rate_max)]`` (clipped into the actuator
            range) so it is never empty.
        output_low: (ny,) or None: soft lower output bound (e.g. joint limits, rad); -inf = none.
        output_high: (ny,) or None: soft upper output bound; +inf = none.
        slack_linear: weight of the L1 slack penalty (cost units per output unit).
        slack_quadratic: weight of the squared slack penalty (cost units per output unit^2).
    """

    action_low: np.ndarray
    action_high: np.ndarray
    rate_max: np.ndarray | None = None
    output_low: np.ndarray | None = None
    output_high: np.ndarray | None = None
    slack_linear: float = 0.0
    slack_quadratic: float = 1e4

    def __post_init__(self) -> None:
        low = np.asarray(self.action_low, dtype=np.float64).ravel()
        nu = low.size
        low = as_array(low, (nu,), "action_low", finite=False)
        high = as_array(self.action_high, (nu,), "action_high", finite=False)
        if (low > high).any():
            raise ProblemError(f"action_low <= action_high expected, got {low} > {high}")
        object.__setattr__(self, "action_low", low)
        object.__setattr__(self, "action_high", high)
        if self.rate_max is not None:
            rate = as_array(self.rate_max, (nu,), "rate_max", finite=False)
            if (rate <= 0).any():
                raise ProblemError(f"rate_max > 0 expected, got {rate}")
            object.__setattr__(self, "rate_max", rate)
        if (self.output_low is None) != (self.output_high is None):
            raise ProblemError("output_low and output_high must be given together")
        if self.output_low is not None:
            ylo = np.asarray(self.output_low, dtype=np.float64).ravel()
            ylo = as_array(ylo, ylo.shape, "output_low", finite=False)
            yhi = as_array(self.output_high, ylo.shape, "output_high", finite=False)
            if (ylo > yhi).any():
                raise ProblemError(f"output_low <= output_high expected, got {ylo} > {yhi}")
            object.__setattr__(self, "output_low", ylo)
            object.__setattr__(self, "output_high", yhi)
        if self.slack_linear < 0 or self.slack_quadratic <= 0:
            raise ProblemError(
                f"slack_linear >= 0 and slack_quadratic > 0 expected, got {self.slack_linear}, {self.slack_quadratic}"
            )

    @property
    def action_dim(self) -> int:
        return self.action_low.size

    @property
    def soft_index(self) -> np.ndarray:
        """Indices (ns,) of the outputs that have at least one finite soft bound."""
        if self.output_low is None or self.output_high is None:
            return np.zeros(0, dtype=np.int64)
        finite = np.isfinite(self.output_low) | np.isfinite(self.output_high)
        return np.flatnonzero(finite)

    def output_range(self) -> tuple[np.ndarray, np.ndarray]:
        """The soft output bounds ``(output_low, output_high)``, (ny,) each.

        Raises:
            ProblemError: There are none (callers ask only when ``soft_index`` is not empty).
        """
        if self.output_low is None or self.output_high is None:
            raise ProblemError("no soft output bounds (output_low / output_high are None)")
        return self.output_low, self.output_high

    def check_output_dim(self, ny: int) -> None:
        """Raise ProblemError if the soft output bounds do not have ``ny`` entries."""
        if self.output_low is not None and self.output_low.size != ny:
            raise ProblemError(f"output bounds: expected {ny} entries, got {self.output_low.size}")

    def first_window(self, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Admissible range (nu,), (nu,) of an action that follows ``u_prev`` (..., nu)."""
        if self.rate_max is None:
            return (
                np.broadcast_to(self.action_low, np.shape(u_prev)),
                np.broadcast_to(self.action_high, np.shape(u_prev)),
            )
        lo = np.clip(u_prev - self.rate_max, self.action_low, self.action_high)
        hi = np.clip(u_prev + self.rate_max, self.action_low, self.action_high)
        return lo, hi


@dataclass(frozen=True)
class QuadraticCost:
    """The tracking cost of one solve (all weights diagonal, all in float64).

    ``J = sum_k (y_{k+1} - y_ref[k])' diag(y_weight[k]) (y_{k+1} - y_ref[k])
        + sum_k (u_k - u_ref[k])' diag(u_weight) (u_k - u_ref[k])
        + sum_k (u_k - u_{k-1})' diag(du_weight) (u_k - u_{k-1})``, with ``u_{-1} = u_prev``,
    plus the soft output-bound penalty of :class:`Bounds`. Build it with
    :meth:`TrackingCost.build`.

    Attributes:
        y_ref: (T, ny) output reference; row k is the target of ``y_{k+1}``.
        y_weight: (T, ny) output weights; the last row is the terminal weight.
        u_ref: (T, nu) action reference (e.g. a feed-forward).
        u_weight: (nu,) control-effort weights.
        du_weight: (nu,) control-rate weights.
        u_prev: (nu,) the previously applied action.
    """

    y_ref: np.ndarray
    y_weight: np.ndarray
    u_ref: np.ndarray
    u_weight: np.ndarray
    du_weight: np.ndarray
    u_prev: np.ndarray

    def __post_init__(self) -> None:
        y_ref = np.asarray(self.y_ref, dtype=np.float64)
        u_ref = np.asarray(self.u_ref, dtype=np.float64)
        if y_ref.ndim != 2 or u_ref.ndim != 2 or y_ref.shape[0] != u_ref.shape[0]:
            raise ProblemError(f"y_ref (T, ny) and u_ref (T, nu) expected, got {y_ref.shape}, {u_ref.shape}")
        (T, ny), nu = y_ref.shape, u_ref.shape[1]
        for name, shape in (
            ("y_ref", (T, ny)),
            ("y_weight", (T, ny)),
            ("u_ref", (T, nu)),
            ("u_weight", (nu,)),
            ("du_weight", (nu,)),
            ("u_prev", (nu,)),
        ):
            object.__setattr__(self, name, as_array(getattr(self, name), shape, name))
        for name in ("y_weight", "u_weight", "du_weight"):
            if (getattr(self, name) < 0).any():
                raise ProblemError(f"{name}: expected weights >= 0, got {getattr(self, name)}")

    @property
    def horizon(self) -> int:
        return self.y_ref.shape[0]

    @property
    def output_dim(self) -> int:
        return self.y_ref.shape[1]

    @property
    def action_dim(self) -> int:
        return self.u_ref.shape[1]


@dataclass(frozen=True)
class TrackingCost:
    """Weights of the tracking cost (the config of the cost; references come per solve).

    Attributes:
        output_weight: (ny,) weight per output (1 / output unit^2), stages 1 .. T-1.
        effort_weight: (nu,) or scalar weight on ``u_k - u_ref[k]``.
        rate_weight: (nu,) or scalar weight on ``u_k - u_{k-1}``.
        terminal_weight: (ny,) or None (= output_weight): weight of ``y_T``.
    """

    output_weight: Any
    effort_weight: Any = 0.0
    rate_weight: Any = 0.0
    terminal_weight: Any = None

    def build(
        self,
        y_ref: np.ndarray,
        u_ref: np.ndarray | None = None,
        u_prev: np.ndarray | None = None,
        action_dim: int | None = None,
    ) -> QuadraticCost:
        """Assemble the cost of one solve.

        Args:
            y_ref: (T, ny) output references for ``y_1 .. y_T``.
            u_ref: (T, nu) action references, default zeros.
            u_prev: (nu,) previously applied action, default zeros.
            action_dim: nu, needed only when neither u_ref nor u_prev is given.

        Returns:
            The :class:`QuadraticCost`.
        """
        y_ref = np.asarray(y_ref, dtype=np.float64)
        if y_ref.ndim != 2:
            raise ProblemError(f"y_ref: expected (T, ny), got shape {y_ref.shape}")
        T, ny = y_ref.shape
        if u_ref is not None:
            nu = np.shape(u_ref)[-1]
        elif u_prev is not None:
            nu = np.size(u_prev)
        elif action_dim is not None:
            nu = action_dim
        else:
            raise ProblemError("TrackingCost.build: give u_ref, u_prev or action_dim")
        w = as_array(self.output_weight, (ny,), "output_weight")
        wT = w if self.terminal_weight is None else self.terminal_weight
        y_weight = np.vstack([np.broadcast_to(w, (T - 1, ny)), as_array(wT, (1, ny), "terminal")])
        return QuadraticCost(
            y_ref=y_ref,
            y_weight=y_weight,
            u_ref=np.zeros((T, nu)) if u_ref is None else u_ref,
            u_weight=np.broadcast_to(np.asarray(self.effort_weight, dtype=np.float64), (nu,)),
            du_weight=np.broadcast_to(np.asarray(self.rate_weight, dtype=np.float64), (nu,)),
            u_prev=np.zeros(nu) if u_prev is None else u_prev,
        )


class SolveStatus(str, enum.Enum):
    """How a solve ended. ``ok`` statuses carry a usable plan from the solver itself."""

    CONVERGED = "converged"
    MAX_ITERATIONS = "max_iterations"
    TIME_BUDGET = "time_budget"
    FAILED = "failed"
    FALLBACK_SHIFTED_PLAN = "fallback_shifted_plan"
    FAILED_FALLBACK = "failed_fallback"

    @property
    def ok(self) -> bool:
        return self in (SolveStatus.CONVERGED, SolveStatus.MAX_ITERATIONS, SolveStatus.TIME_BUDGET)


@dataclass(frozen=True)
class MPCSolution:
    """Result of one solve. Actions are always finite and inside the actuator bounds.

    Attributes:
        actions: (T, nu) planned actions ``u_0 .. u_{T-1}``.
        states: (T+1, nx) predicted states ``x_0 .. x_T`` (nonlinear rollout of ``actions``).
        outputs: (T, ny) predicted outputs ``y_1 .. y_T``.
        cost: total cost of the plan (tracking + effort + rate + soft-bound penalty).
        status: how the solve ended.
        iterations: outer iterations (iLQR / SQP / IPOPT).
        solve_time_s: wall time of the solve (s).
        output_violation: largest soft output-bound violation over the plan (output units).
        info: solver-specific details (e.g. ``osqp_iterations``, ``regularization``).
    """

    actions: np.ndarray
    states: np.ndarray
    outputs: np.ndarray
    cost: float
    status: SolveStatus
    iterations: int
    solve_time_s: float
    output_violation: float = 0.0
    info: dict = field(default_factory=dict)

    @property
    def first_action(self) -> np.ndarray:
        """(nu,) the action to apply now."""
        return self.actions[0]
