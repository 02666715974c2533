"""Projected-Newton solver of small box-constrained QPs (Tassa, Mansard, Todorov, ICRA 2014).

``min_x 0.5 x' H x + g' x  s.t.  lower <= x <= upper``, as needed by the box-DDP backward pass
for the ``Q_uu`` subproblem. The problems are tiny (n = number of actuators), so the linear
algebra goes straight to LAPACK (``dpotrf`` / ``dpotrs``): at these sizes ``numpy.linalg.solve``
spends most of its time in its wrapper, not in the factorisation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack


@dataclass(frozen=True)
class BoxQPResult:
    """Solution of one box QP.

    Attributes:
        x: (n,) minimiser.
        free: (n,) bool, the components not clamped at a bound.
        H_free: (nf, nf) the Hessian restricted to the free set (positive definite).
        ok: False if the Hessian of the free set was not positive definite.
        free_index: the indices of ``free``, ascending.
        factor: :func:`cholesky`'s factor of ``H_free`` when the solver already has it (its
            last Newton system was on the final free set), else None (made on demand).
    """

    x: np.ndarray
    free: np.ndarray
    H_free: np.ndarray
    ok: bool
    free_index: list[int]
    factor: np.ndarray | None = None

    def solve_free(self, rhs: np.ndarray) -> np.ndarray:
        """``H_free^-1 rhs`` for a (nf,) or (nf, m) right-hand side."""
        factor = self.factor if self.factor is not None else cholesky(self.H_free)
        if factor is None:
            raise np.linalg.LinAlgError("H_free is not positive definite")
        return cho_solve(factor, rhs)


def cholesky(H: np.ndarray) -> np.ndarray | None:
    """Lower Cholesky factor of a symmetric matrix (upper triangle left as garbage, as
    ``cho_solve`` ignores it), or None if it is not positive definite."""
    factor, info = lapack.dpotrf(H, lower=1, clean=0)
    return factor if info == 0 else None


def cho_solve(factor: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve ``H x = rhs`` from :func:`cholesky`'s factor of ``H``."""
    sol, info = lapack.dpotrs(factor, rhs, lower=1)
    if info != 0:
        raise ValueError(f"dpotrs: argument {-info} is invalid")
    return sol


def _free_index(x: np.ndarray, grad: np.ndarray, lower: list[float], upper: list[float]) -> list[int]:
    """Indices of the components not held at a bound by a gradient that pushes outward. A
    plain loop: at these sizes it is faster than the same test as numpy masks."""
    return [
        i
        for i, (xi, gi, lo, hi) in enumerate(zip(x.tolist(), grad.tolist(), lower, upper, strict=True))
        if not ((gi > 0.0 and xi <= lo) or (gi < 0.0 and xi >= hi))
    ]


def _as_list(bound: np.ndarray | list[float] | float, n: int) -> list[float]:
    """A bound (array, list or scalar) as n floats (the common (n,) array without the overhead
    of broadcast_to)."""
    if type(bound) is np.ndarray and bound.shape == (n,):
        return bound.tolist()
    return np.broadcast_to(np.asarray(bound, dtype=np.float64), (n,)).tolist()


def box_qp(
    H: np.ndarray,
    g: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    max_iter: int = 50,
    grad_tol: float = 1e-10,
    armijo: float = 0.1,
    step_decrease: float = 0.6,
    unconstrained: np.ndarray | None = None,
) -> BoxQPResult:
    """Solve a box QP by projected Newton steps on the free subspace.

    Starts from the projection of the unconstrained minimiser (exact when no bound is active).

    Args:
        H: (n, n) symmetric positive-definite Hessian.
        g: (n,) gradient.
        lower, upper: (n,) bounds with ``lower <= 0 <= upper`` (may be +-inf).
        max_iter: Newton iterations.
        grad_tol: Stop when the free gradient norm is below this.
        armijo: Sufficient-decrease fraction of the projected line search.
        step_decrease: Backtracking factor.
        unconstrained: ``-H^-1 g`` if the caller has already computed it, from a successful
            factorisation: ``H`` is then taken to be positive definite without a check (``ok``
            stays True) and is not factorised again.

    Returns:
        The :class:`BoxQPResult` (``ok`` False if ``H`` is not positive definite).
    """
    n = g.size
    if unconstrained is None:
        factor = cholesky(H)
        if factor is None:
            return BoxQPResult(np.zeros(n), np.ones(n, dtype=bool), H, False, list(range(n)))
        x = -cho_solve(factor, g)
    else:
        x = np.asarray(unconstrained, dtype=np.float64)
    x_box = np.minimum(np.maximum(x, lower), upper)
    if not np.count_nonzero(x_box != x):  # (count_nonzero: cheaper than .all())
        x = x.copy() if np.may_share_memory(x, unconstrained) else x  # the result must not alias the caller's
        return BoxQPResult(x, np.ones(n, dtype=bool), H, True, list(range(n)))
    return _projected_newton(H, g, lower, upper, x_box, max_iter, grad_tol, armijo, step_decrease)


def _projected_newton(
    H: np.ndarray,
    g: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    x: np.ndarray,
    max_iter: int,
    grad_tol: float,
    armijo: float,
    step_decrease: float,
) -> BoxQPResult:
    """:func:`box_qp`'s Newton iterations from the feasible point ``x`` (a bound is active)."""
    n = g.size
    lo, hi = _as_list(lower, n), _as_list(upper, n)
    Hx = H @ x
    grad = g + Hx
    value = x @ (g + 0.5 * Hx)
    factor, factor_idx, H_factored = None, None, None  # the last Newton system: factor, free set, matrix
    idx = _free_index(x, grad, lo, hi)
    for _ in range(max_iter):
        grad_free = grad.take(idx)
        if not idx or grad_free @ grad_free < grad_tol * grad_tol:
            break
        # Newton step on the free set with the clamped components held.
        H_idx = H.take(idx, 0).take(idx, 1)
        factor, factor_idx, H_factored = cholesky(H_idx), idx, H_idx
        if factor is None:  # cannot happen for a PD H; stop at the current feasible point
            break
        step_free = cho_solve(factor, grad_free)
        slope = -(grad_free @ step_free)
        if slope >= 0.0:
            break
        search = np.zeros(n)
        search[idx] = -step_free
        found = _projected_line_search(H, g, lower, upper, x, search, value, slope, armijo, step_decrease)
        if found is None:
            break
        cand, Hc, cand_value = found
        improvement, x, value, grad = value - cand_value, cand, cand_value, g + Hc
        idx = _free_index(x, grad, lo, hi)  # (also the result's free set if the loop ends here)
        if improvement < 1e-14 * max(1.0, abs(value)):
            break
    free = np.zeros(n, dtype=bool)
    free[idx] = True
    if factor_idx == idx and H_factored is not None:  # the last Newton system was on the final free set
        return BoxQPResult(x, free, H_factored, True, idx, factor)
    return BoxQPResult(x, free, H.take(idx, 0).take(idx, 1), True, idx, None)


def _projected_line_search(
    H: np.ndarray,
    g: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    x: np.ndarray,
    search: np.ndarray,
    value: float,
    slope: float,
    armijo: float,
    step_decrease: float,
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """Backtracking along the projected ``x + step * search`` until the Armijo condition holds:
    ``(candidate, H @ candidate, its value)``, or None when the step falls below 1e-12."""
    step = 1.0
    while step > 1e-12:
        cand = np.minimum(np.maximum(x + step * search, lower), upper)
        Hc = H @ cand
        cand_value = cand @ (g + 0.5 * Hc)
        if cand_value - value <= armijo * step * slope:
            return cand, Hc, cand_value
        step *= step_decrease
    return None
