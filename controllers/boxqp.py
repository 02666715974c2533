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
    x0: np.ndarray | None = None,
    max_iter: int = 100,
    grad_tol: float = 1e-10,
    armijo: float = 0.1,
    step_decrease: float = 0.6,
) -> BoxQPResult:
    """Solve a box QP by projected Newton steps on the free subspace.

    Args:
        H: (n, n) symmetric Hessian.
        g: (n,) gradient.
        lower, upper: (n,) bounds with ``lower <= upper`` (may be +-inf).
        x0: (n,) warm start, projected into the box; default zeros (projected).
        max_iter: Newton iterations.
        grad_tol: Stop when the free gradient norm is below this.
        armijo: Sufficient-decrease fraction of the projected line search.
        step_decrease: Backtracking factor.

    Returns:
        The :class:`BoxQPResult`.
    """
    n = g.size
    try:
        L = np.linalg.cholesky(H)
    except np.linalg.LinAlgError:
        return BoxQPResult(np.zeros(n), np.ones(n, dtype=bool), H, False)
    # Fast path: the unconstrained minimiser is inside the box.
    x_unc = -np.linalg.solve(H, g)
    del L
    if (x_unc >= lower).all() and (x_unc <= upper).all():
        return BoxQPResult(x_unc, np.ones(n, dtype=bool), H, True)
    x = np.clip(np.zeros(n) if x0 is None else x0, lower, upper)
    value = x @ g + 0.5 * x @ H @ x
    free = np.ones(n, dtype=bool)
    H_free = H
    for _ in range(max_iter):
        grad = g + H @ x
        clamped = ((x <= lower) & (grad > 0)) | ((x >= upper) & (grad < 0))
        free = ~clamped
        if not free.any():
            return BoxQPResult(x, free, np.zeros((0, 0)), True)
        H_free = H[np.ix_(free, free)]
        try:
            np.linalg.cholesky(H_free)
        except np.linalg.LinAlgError:
            return BoxQPResult(x, free, H_free, False)
        if np.linalg.norm(grad[free]) < grad_tol:
            break
        # Newton step on the free set, clamped components held where they are.
        search = np.zeros(n)
        rhs = g[free] + H[np.ix_(free, clamped)] @ x[clamped]
        search[free] = -np.linalg.solve(H_free, rhs) - x[free]
        slope = search @ grad
        if slope >= -1e-300:
            break
        step, accepted = 1.0, False
        while step > 1e-20:
            cand = np.clip(x + step * search, lower, upper)
            cand_value = cand @ g + 0.5 * cand @ H @ cand
            if cand_value - value <= armijo * step * slope:
                accepted = True
                break
            step *= step_decrease
        if not accepted:
            break
        improvement = value - cand_value
        x, value = cand, cand_value
        if improvement < 1e-14 * max(1.0, abs(value)):
            break
    grad = g + H @ x
    free = ~(((x <= lower) & (grad > 0)) | ((x >= upper) & (grad < 0)))
    return BoxQPResult(x, free, H[np.ix_(free, free)], True)
