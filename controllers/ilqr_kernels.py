"""The box-DDP backward pass of :class:`controllers.ILQR` as one compiled (numba) call.

The same sweep as ``ILQR._backward`` (its docstring has the algebra), with the box QP of
:mod:`controllers.boxqp` (projected Newton, Armijo line search) and the clamped-gain rule
written as loops: at these sizes (a 7-action box QP, some forty small products a stage) the
numpy sweep spends about half its time in call overhead. The two large products of each stage
stay BLAS calls. The numpy sweep is the reference the tests compare against (equal to 1e-9);
``ILQRConfig(compiled=False)`` or ``ACRKN_MPC_COMPILED=0`` runs it.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

try:  # numba is a declared dependency; the numpy sweep runs where it cannot be imported
    from numba import njit

    _NUMBA = os.environ.get("ACRKN_MPC_COMPILED", "1") != "0"
except ImportError:  # pragma: no cover - exercised only on installs without numba
    _NUMBA = False

    def njit(*args: Any, **kwargs: Any) -> Any:  # type: ignore[no-redef]
        def wrap(fn: Any) -> Any:
            return fn

        return wrap if not args or not callable(args[0]) else args[0]


def compiled_available() -> bool:
    """Whether the compiled backward pass is used by default."""
    return _NUMBA


@njit(cache=True)
def _cholesky(H: np.ndarray, L: np.ndarray) -> bool:  # pragma: no cover - compiled
    """Lower factor of ``H`` into ``L``; False if ``H`` is not positive definite."""
    n = H.shape[0]
    for j in range(n):
        s = H[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        d = np.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            t = H[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
        for i in range(j):
            L[i, j] = 0.0
    return True


@njit(cache=True)
def _cho_solve(L: np.ndarray, b: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """``H^-1 b`` for ``b (n, m)`` from the lower factor of ``H``."""
    n, m = b.shape
    x = b.copy()
    for c in range(m):
        for i in range(n):
            s = x[i, c]
            for k in range(i):
                s -= L[i, k] * x[k, c]
            x[i, c] = s / L[i, i]
        for i in range(n - 1, -1, -1):
            s = x[i, c]
            for k in range(i + 1, n):
                s -= L[k, i] * x[k, c]
            x[i, c] = s / L[i, i]
    return x


@njit(cache=True)
def _cho_solve_vec(L: np.ndarray, b: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """``H^-1 b`` for ``b (n,)``."""
    return _cho_solve(L, b.copy().reshape(b.size, 1)).ravel()


@njit(cache=True)
def _free_mask(x: np.ndarray, grad: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:  # pragma: no cover
    n = x.size
    free = np.ones(n, dtype=np.bool_)
    for i in range(n):
        if (grad[i] > 0.0 and x[i] <= lower[i]) or (grad[i] < 0.0 and x[i] >= upper[i]):
            free[i] = False
    return free


@njit(cache=True)
def _box_qp(
    H: np.ndarray, g: np.ndarray, lower: np.ndarray, upper: np.ndarray, x0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """:func:`controllers.boxqp.box_qp` from the unconstrained minimiser ``x0`` (``H`` known to
    be positive definite): ``(x, free)``, ``free`` the final free set."""
    max_iter, grad_tol, armijo, step_decrease = 50, 1e-10, 0.1, 0.6
    n = g.size
    x = np.minimum(np.maximum(x0, lower), upper)
    Hx = H @ x
    grad = g + Hx
    value = x @ (g + 0.5 * Hx)
    free = _free_mask(x, grad, lower, upper)
    for _ in range(max_iter):
        idx = np.flatnonzero(free)
        nf = idx.size
        if nf == 0:
            break
        grad_free = grad[idx]
        if grad_free @ grad_free < grad_tol * grad_tol:
            break
        H_idx = np.empty((nf, nf))
        for a in range(nf):
            for b in range(nf):
                H_idx[a, b] = H[idx[a], idx[b]]
        L = np.zeros((nf, nf))
        if not _cholesky(H_idx, L):
            break
        step_free = _cho_solve_vec(L, grad_free)
        slope = -(grad_free @ step_free)
        if slope >= 0.0:
            break
        search = np.zeros(n)
        for a in range(nf):
            search[idx[a]] = -step_free[a]
        step, found = 1.0, False
        cand, Hc, cand_value = x, Hx, value
        while step > 1e-12:
            cand = np.minimum(np.maximum(x + step * search, lower), upper)
            Hc = H @ cand
            cand_value = cand @ (g + 0.5 * Hc)
            if cand_value - value <= armijo * step * slope:
                found = True
                break
            step *= step_decrease
        if not found:
            break
        improvement = value - cand_value
        x, Hx, value = cand, Hc, cand_value
        grad = g + Hc
        free = _free_mask(x, grad, lower, upper)
        if improvement < 1e-14 * max(1.0, abs(value)):
            break
    return x, free


@njit(cache=True)
def backward_pass(  # pragma: no cover - compiled
    F_all: np.ndarray,
    l_ext: np.ndarray,
    lu: np.ndarray,
    lp: np.ndarray,
    luu: np.ndarray,
    lpp: np.ndarray,
    lo_all: np.ndarray,
    hi_all: np.ndarray,
    rate_edge: np.ndarray,
    mu: float,
    n: int,
) -> tuple[bool, np.ndarray, np.ndarray, float, float]:
    """The box-constrained Riccati sweep of ``ILQR._backward`` on ``z = [x ; u_prev]``.

    Args:
        F_all: ``(T, nx, n + nu)`` the mixed columns of ``A`` and ``B``.
        l_ext: ``(T, nx, nz + 1)`` the stage output terms in ``[Qzz | Qz]`` layout.
        lu, lp: ``(T, nu)`` action and previous-action gradients of the stage cost.
        luu, lpp: ``(nu, nu)`` their Hessians.
        lo_all, hi_all: ``(T, nu)`` the bounds on ``du``; rate_edge ``(T, 2, nu)`` where a
            window edge is set by the rate bound (lower, upper).
        mu: Levenberg-Marquardt regularisation; n: the mixed columns of ``A``.

    Returns:
        ``(ok, ks (T, nu), Ks (T, nu, nz), e_lin, e_quad)``; ``ok`` False when some ``Q_uu +
        mu I`` is not positive definite (the caller raises ``mu``).
    """
    T, nx = F_all.shape[0], F_all.shape[1]
    nu = lu.shape[1]
    nz = nx + nu
    m = n + nu  # the mixed columns of [A, B]
    ks = np.zeros((T, nu))
    Ks = np.zeros((T, nu, nz))
    F_T = np.ascontiguousarray(F_all.transpose(0, 2, 1))  # (T, n + nu, nx), once for the sweep
    V = np.zeros((nz, nz + 1))
    V[:nx] = l_ext[T - 1]
    Q = np.zeros((nz, nz + 1))
    Q[nx:, nx:nz] = lpp
    Quz = np.zeros((nu, nz))
    Quz[:, nx:] = -lpp
    # buffers every stage reuses (no allocation in the loop but the box QP's)
    E = np.empty((m, nz + 1))
    Ex = np.empty((m, nx))
    FVF = np.empty((m, m))
    Qu = np.empty(nu)
    Quu = np.empty((nu, nu))
    H = np.empty((nu, nu))
    L = np.zeros((nu, nu))
    left_T = np.empty((nz, 2 * nu))  # [K ; Quz]'
    right = np.empty((2 * nu, nz + 1))
    update = np.empty((nz, nz + 1))
    e_lin, e_quad = 0.0, 0.0
    for k in range(T - 1, -1, -1):
        F = F_all[k]
        np.dot(F_T[k], V[:nx], E)  # [W ; B]' [Vxx | Vxp | Vx]
        for i in range(m):
            for j in range(nx):
                Ex[i, j] = E[i, j]
        np.dot(Ex, F, FVF)
        for a in range(nu):
            Qu[a] = lu[k, a] + E[n + a, nz] + V[nx + a, nz]
            for b in range(nu):
                Quu[a, b] = luu[a, b] + FVF[n + a, n + b] + E[n + a, nx + b] + E[n + b, nx + a] + V[nx + a, nx + b]
        for a in range(nu):
            for b in range(a, nu):
                sym = 0.5 * (Quu[a, b] + Quu[b, a])
                Quu[a, b] = sym
                Quu[b, a] = sym
        for a in range(nu):
            for j in range(n):
                Quz[a, j] = FVF[n + a, j] + E[j, nx + a]
            for j in range(n, nx):
                Quz[a, j] = E[n + a, j] + V[j, nx + a]
        for i in range(n):
            for j in range(n):
                Q[i, j] = FVF[i, j]
            for j in range(n, nx):
                Q[i, j] = E[i, j]
                Q[j, i] = E[i, j]
            Q[i, nz] = E[i, nz]
        for i in range(n, nx):
            for j in range(n, nx):
                Q[i, j] = V[i, j]
            Q[i, nz] = V[i, nz]
        for a in range(nu):
            Q[nx + a, nz] = lp[k, a]
        if k > 0:
            Q[:nx] += l_ext[k - 1]
        for a in range(nu):
            for b in range(nu):
                H[a, b] = Quu[a, b]
            H[a, a] += mu
        K = Ks[k]
        if not _cholesky(H, L):
            return False, ks, Ks, 0.0, 0.0
        x = -_cho_solve_vec(L, Qu)
        lower, upper = lo_all[k], hi_all[k]
        inside = True
        for j in range(nu):
            if not (x[j] >= lower[j] and x[j] <= upper[j]):
                inside = False
        if inside:
            K[:] = -_cho_solve(L, Quz)
            kk = x
        else:
            kk, free = _box_qp(H, Qu, lower, upper, x)
            K[:] = 0.0
            nfollow = 0
            for j in range(nu):
                edge = rate_edge[k, 0, j] if kk[j] <= 0.0 else rate_edge[k, 1, j]
                if not free[j] and edge:
                    K[j, nx + j] = 1.0
                    nfollow += 1
            idx = np.flatnonzero(free)
            nf = idx.size
            if nf > 0:
                H_f = np.empty((nf, nf))
                rhs = np.empty((nf, nz))
                HK = H @ K if nfollow > 0 else np.zeros((nu, nz))
                for a in range(nf):
                    for b in range(nf):
                        H_f[a, b] = H[idx[a], idx[b]]
                    rhs[a] = Quz[idx[a]] + HK[idx[a]]
                L_f = np.zeros((nf, nf))
                if not _cholesky(H_f, L_f):
                    return False, ks, Ks, 0.0, 0.0
                sol = _cho_solve(L_f, rhs)
                for a in range(nf):
                    K[idx[a]] = -sol[a]
        ks[k] = kk
        Quu_k = Quu @ kk
        e_lin += kk @ Qu
        e_quad += 0.5 * (kk @ Quu_k)
        # V = Q + [K ; Quz]' [[Quu K + Quz, Quu k + Qu] ; [K, k]]
        for j in range(nz):
            for a in range(nu):
                left_T[j, a] = K[a, j]
                left_T[j, nu + a] = Quz[a, j]
        for a in range(nu):
            for j in range(nz):
                acc = Quz[a, j]
                for b in range(nu):
                    acc += Quu[a, b] * K[b, j]
                right[a, j] = acc
                right[nu + a, j] = K[a, j]
            right[a, nz] = Quu_k[a] + Qu[a]
            right[nu + a, nz] = kk[a]
        np.dot(left_T, right, update)
        for i in range(nz):
            for j in range(nz + 1):
                V[i, j] = Q[i, j] + update[i, j]
    return True, ks, Ks, e_lin, e_quad
