"""The one cost function every solver minimises, and its Gauss-Newton quadratisation.

All functions are batched over leading axes and use float64 numpy arrays.
"""

from __future__ import annotations

import numpy as np

from controllers.errors import ProblemError
from controllers.problem import Bounds, QuadraticCost


def output_violation(bounds: Bounds, ys: np.ndarray) -> np.ndarray:
    """Soft-bound violation ``max(0, y - high, low - y)`` of the bounded outputs.

    Args:
        bounds: The bounds.
        ys: (..., T, ny) outputs.

    Returns:
        (..., T, ns) violations (output units), ns = ``bounds.soft_index.size``.
    """
    idx = bounds.soft_index
    if not idx.size:
        return np.zeros((*ys.shape[:-1], 0))
    low, high = bounds.output_range()
    yb = ys[..., idx]
    over = yb - high[idx]
    under = low[idx] - yb
    return np.maximum(0.0, np.maximum(over, under))


def evaluate_cost(cost: QuadraticCost, bounds: Bounds, ys: np.ndarray, us: np.ndarray) -> np.ndarray:
    """Total cost of plans; NaN/inf plans get ``inf``.

    Args:
        cost: The tracking cost.
        bounds: Bounds (for the soft output penalty).
        ys: (B, T, ny) outputs ``y_1 .. y_T``.
        us: (B, T, nu) actions ``u_0 .. u_{T-1}``.

    Returns:
        (B,) costs.
    """
    ey = ys - cost.y_ref
    eu = us - cost.u_ref
    du = np.diff(us, axis=-2, prepend=np.broadcast_to(cost.u_prev, us[..., :1, :].shape))
    total = (
        np.einsum("btj,tj->b", ey * ey, cost.y_weight)
        + np.einsum("btj,j->b", eu * eu, cost.u_weight)
        + np.einsum("btj,j->b", du * du, cost.du_weight)
    )
    if bounds.soft_index.size:
        v = output_violation(bounds, ys)
        total = total + (bounds.slack_linear * v + bounds.slack_quadratic * v * v).sum(axis=(-2, -1))
    return np.where(np.isfinite(total), total, np.inf)


def output_gradient_hessian(cost: QuadraticCost, bounds: Bounds, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradient and diagonal Hessian of the output terms w.r.t. ``y`` (Gauss-Newton).

    The soft penalty ``rho1 v + rho2 v^2`` is piecewise quadratic; its curvature is counted only
    where the bound is violated (the generalised Gauss-Newton choice).

    Args:
        cost: The tracking cost.
        bounds: The bounds.
        ys: (T, ny) nominal outputs.

    Returns:
        ``(g, h)``, both (T, ny): dJ/dy and the diagonal of d2J/dy2.
    """
    g = 2.0 * cost.y_weight * (ys - cost.y_ref)
    h = 2.0 * cost.y_weight.copy()
    idx = bounds.soft_index
    if idx.size:
        low, high = bounds.output_range()
        yb = ys[:, idx]
        over = yb - high[idx]
        under = low[idx] - yb
        active = (over > 0) | (under > 0)
        sign = np.where(over > 0, 1.0, -1.0)
        v = np.maximum(0.0, np.maximum(over, under))
        g[:, idx] += active * sign * (bounds.slack_linear + 2.0 * bounds.slack_quadratic * v)
        h[:, idx] += active * 2.0 * bounds.slack_quadratic
    return g, h


def project_actions(bounds: Bounds, us: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
    """Make action sequences feasible: actuator box, then the rate bounds step by step.

    Args:
        bounds: The bounds.
        us: (..., T, nu) action sequences (may be infeasible).
        u_prev: (nu,) previously applied action.

    Returns:
        (..., T, nu) feasible copy (NaN entries are replaced by the clipped previous action).
    """
    us = np.array(us, dtype=np.float64)
    if bounds.rate_max is None:
        us = np.where(np.isnan(us), 0.0, us)
        return np.clip(us, bounds.action_low, bounds.action_high)
    prev = np.broadcast_to(u_prev, us[..., 0, :].shape)
    for k in range(us.shape[-2]):
        lo, hi = bounds.first_window(prev)
        uk = np.where(np.isnan(us[..., k, :]), prev, us[..., k, :])
        us[..., k, :] = np.clip(uk, lo, hi)
        prev = us[..., k, :]
    return us


def check_problem(x0: np.ndarray, cost: QuadraticCost, bounds: Bounds, nx: int, ny: int, T: int) -> np.ndarray:
    """Validate one solve's data against the solver's dimensions.

    Returns:
        (nx,) float64 copy of ``x0``.

    Raises:
        ProblemError: With what was expected and what came.
    """
    x0 = np.asarray(x0, dtype=np.float64).reshape(-1)
    if x0.shape != (nx,):
        raise ProblemError(f"x0: expected shape ({nx},), got {x0.shape}")
    if not np.isfinite(x0).all():
        raise ProblemError(f"x0: expected finite values, got {x0}")
    if cost.horizon != T or cost.output_dim != ny or cost.action_dim != bounds.action_dim:
        raise ProblemError(
            f"cost: expected horizon {T}, ny {ny}, nu {bounds.action_dim}; got "
            f"{cost.horizon}, {cost.output_dim}, {cost.action_dim}"
        )
    bounds.check_output_dim(ny)
    return x0


def initial_guess(cost: QuadraticCost, bounds: Bounds, warm_start: np.ndarray | None) -> np.ndarray:
    """Feasible (T, nu) starting actions: ``warm_start`` (or ``cost.u_ref``), projected.

    Raises:
        ProblemError: ``warm_start`` has the wrong shape or contains NaN.
    """
    if warm_start is None:
        return project_actions(bounds, cost.u_ref, cost.u_prev)
    guess = np.asarray(warm_start, dtype=np.float64)
    shape = (cost.horizon, cost.action_dim)
    if guess.shape != shape:
        raise ProblemError(f"warm_start: expected shape {shape}, got {guess.shape}")
    if np.isnan(guess).any():
        raise ProblemError("warm_start: expected no NaN values")
    return project_actions(bounds, guess, cost.u_prev)
