"""Projected-Newton solver of small box-constrained QPs (Tassa, Mansard, Todorov, ICRA 2014).

``min_x 0.5 x' H x + g' x  s.t.  lower <= x <= upper``, as needed by the box-DDP backward pass
for the ``Q_uu`` subproblem.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BoxQPResult:
    """Solution of one box QP.

    Attributes:
        x: (n,) minimiser.
        free: (n,) bool, the components not clamped at a bound.
        H_free: (nf, nf) the Hessian restricted to the free set (positive definite).
        ok: False if the Hessian of the free set was not positive definite.
    """

    x: np.ndarray
    free: np.ndarray
    H_free: np.ndarray
    ok: bool


def box_qp(
    H: np.ndarray,
    g: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    max_iter: int = 50,
    grad_tol: float = 1e-10,
    armijo: float = 0.1,
    step_decrease: float = 0.6,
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

    Returns:
        The :class:`BoxQPResult` (``ok`` False if ``H`` is not positive definite).
    """
    n = g.size
    try:
        np.linalg.cholesky(H)
    except np.linalg.LinAlgError:
        return BoxQPResult(np.zeros(n), np.ones(n, dtype=bool), H, False)
    x = -np.linalg.solve(H, g)
    if (x >= lower).all() and (x <= upper).all():
        return BoxQPResult(x, np.ones(n, dtype=bool), H, True)
    x = np.minimum(np.maximum(x, lower), upper)
    value = x @ g + 0.5 * x @ H @ x
    for _ in range(max_iter):
        grad = g + H @ x
        free = ~(((x <= lower) & (grad > 0)) | ((x >= upper) & (grad < 0)))
        if not free.any() or np.linalg.norm(grad[free]) < grad_tol:
            break
        # Newton step on the free set with the clamped components held.
        Hf = H[free]
        search = np.zeros(n)
        search[free] = -np.linalg.solve(Hf[:, free], grad[free])
        slope = search @ grad
        if slope >= 0.0:
            break
        step = 1.0
        while step > 1e-12:
            cand = np.minimum(np.maximum(x + step * search, lower), upper)
            cand_value = cand @ g + 0.5 * cand @ H @ cand
            if cand_value - value <= armijo * step * slope:
                break
            step *= step_decrease
        else:
            break
        improvement, x, value = value - cand_value, cand, cand_value
        if improvement < 1e-14 * max(1.0, abs(value)):
            break
    grad = g + H @ x
    free = ~(((x <= lower) & (grad > 0)) | ((x >= upper) & (grad < 0)))
    return BoxQPResult(x, free, H[free][:, free], True)
