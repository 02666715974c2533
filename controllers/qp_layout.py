"""Fixed-sparsity QP layouts of the linearised MPC problem for OSQP (sparse and condensed).

OSQP solves ``min 0.5 w'Pw + q'w  s.t.  l <= Aw <= u``. A layout builds the sparsity pattern
of ``P`` (upper triangle) and ``A`` once; each step it only computes the new values in that
fixed pattern order (``Px``, ``Ax``) and the vectors ``q``, ``l``, ``u``. It also knows how to
shift a primal / dual solution by one time step for warm starting.

Sparse form, variables ``w = [u_0..u_{T-1}, x_1..x_T, y_1..y_T, s_1..s_T]``: dynamics and
output map as equality rows, so ``P`` is constant (only ``Ax`` changes).
Condensed form, variables ``w = [u, s]``: states eliminated, ``y = G u + y0`` with ``G``
lower block triangular, so ``P`` is dense in ``u`` and changes every step.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.sparse as sp

from controllers.errors import ProblemError
from controllers.problem import Bounds, LinearizedDynamics, QuadraticCost

INF = np.inf
_HESSIAN_CHUNK = 4  # time steps per product in CondensedLayout._hessian_upper (tuned for speed)


class _Coo:
    """Collects matrix entries in a known order; maps them to CSC data order."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []
        self.size = 0

    def add(self, rows: np.ndarray, cols: np.ndarray, value: float = 1.0) -> slice:
        """Append entries (in C order of the broadcast index arrays) with a constant value."""
        rows, cols = np.broadcast_arrays(rows, cols)
        self.rows.append(rows.ravel())
        self.cols.append(cols.ravel())
        self.vals.append(np.full(rows.size, value))
        start, self.size = self.size, self.size + rows.size
        return slice(start, self.size)

    def build(self, shape: tuple[int, int]) -> tuple[sp.csc_matrix, np.ndarray]:
        """Return the pattern (CSC) and ``perm``: CSC data = coo_values[perm]."""
        rows, cols = np.concatenate(self.rows), np.concatenate(self.cols)
        marks = np.arange(1, rows.size + 1, dtype=np.float64)
        mat = sp.coo_matrix((marks, (rows, cols)), shape=shape).tocsc()
        mat.sort_indices()
        if mat.nnz != rows.size:
            raise AssertionError("duplicate entries in a QP pattern")
        perm = mat.data.astype(np.int64) - 1
        return sp.csc_matrix((np.ones(rows.size), mat.indices, mat.indptr), shape=shape), perm


def _block(r0: int, nr: int, c0: int, nc: int, T: int, r_step: int, c_step: int) -> tuple[np.ndarray, np.ndarray]:
    """Row / column indices of T dense blocks (nr x nc), block k at (r0 + k r_step, c0 + k c_step)."""
    k = np.arange(T)[:, None, None]
    i = np.arange(nr)[None, :, None]
    j = np.arange(nc)[None, None, :]
    return r0 + k * r_step + i + 0 * j, c0 + k * c_step + j + 0 * i


def _diag(r0: int, c0: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    return r0 + np.arange(n), c0 + np.arange(n)


def effort_hessian(cost: QuadraticCost) -> np.ndarray:
    """Dense (T nu, T nu) Hessian of effort + rate terms (``2 R`` and ``2 S`` Laplacian)."""
    key = (cost.horizon, cost.u_weight.tobytes(), cost.du_weight.tobytes())
    if key not in _EFFORT_CACHE:
        if len(_EFFORT_CACHE) > 8:
            _EFFORT_CACHE.clear()
        _EFFORT_CACHE[key] = _effort_hessian(cost)
        _EFFORT_CACHE[key].setflags(write=False)
    return _EFFORT_CACHE[key]


_EFFORT_CACHE: dict[tuple, np.ndarray] = {}


def _effort_hessian(cost: QuadraticCost) -> np.ndarray:
    T = cost.horizon
    lap = 2 * np.eye(T) - np.eye(T, k=1) - np.eye(T, k=-1)
    lap[-1, -1] = 1.0
    return np.kron(np.eye(T), np.diag(2 * cost.u_weight)) + np.kron(lap, np.diag(2 * cost.du_weight))


def effort_gradient(cost: QuadraticCost) -> np.ndarray:
    """(T nu,) linear term of effort + rate at u = 0."""
    g = -2 * cost.u_weight * cost.u_ref
    g[0] -= 2 * cost.du_weight * cost.u_prev
    return g.ravel()


class _Layout:
    """What both forms share: dims, action / rate / slack rows."""

    def __init__(self, T: int, nx: int, nu: int, ny: int, bounds: Bounds) -> None:
        self.T, self.nx, self.nu, self.ny, self.bounds = T, nx, nu, ny, bounds
        self.idx = bounds.soft_index
        self.ns = self.idx.size
        self.has_rate = bounds.rate_max is not None and T > 1

    def _action_rows(self, A: _Coo, r0: int, u0: int) -> int:
        T, nu = self.T, self.nu
        A.add(*_diag(r0, u0, T * nu))
        r = r0 + T * nu
        if self.has_rate:
            A.add(*_diag(r, u0 + nu, (T - 1) * nu))
            A.add(*_diag(r, u0, (T - 1) * nu), value=-1.0)
            r += (T - 1) * nu
        return r

    @property
    def _split(self) -> bool:
        """Soft bounds with an L1 term need ``s = s+ - s-`` with ``s+-, >= 0``; with the purely
        quadratic penalty (default) one free signed slack per output is exact:
        ``low <= y_b - s <= high`` at cost ``rho2 s^2`` gives ``s = y_b - clip(y_b)``."""
        return self.bounds.slack_linear > 0

    @property
    def nslack(self) -> int:
        return (2 if self._split else 1) * self.T * self.ns

    def _slack_rows(self, A: _Coo, r0: int, yrows: Callable[[int], None], s0: int) -> int:
        """Rows ``y_b - s`` (in [low, high]) and, split, ``s+-, >= 0``; ``yrows(r)`` adds y."""
        T, ns = self.T, self.ns
        yrows(r0)
        A.add(*_diag(r0, s0, T * ns), value=-1.0)
        if not self._split:
            return r0 + T * ns
        A.add(*_diag(r0, s0 + T * ns, T * ns), value=1.0)
        A.add(*_diag(r0 + T * ns, s0, 2 * T * ns))
        return r0 + 3 * T * ns

    def _slack_cost(self) -> tuple[np.ndarray, np.ndarray]:
        """Diagonal of P and q over the slack variables."""
        b = self.bounds
        return np.full(self.nslack, 2 * b.slack_quadratic), np.full(self.nslack, b.slack_linear)

    def slack_guess(self, ys: np.ndarray) -> np.ndarray:
        """Slack values (nslack,) that make the soft rows hold for outputs ``ys`` (T, ny)."""
        b = self.bounds
        if not self.ns:
            return np.zeros(0)
        low, high = b.output_range()
        yb = ys[:, self.idx]
        over = np.maximum(0.0, yb - high[self.idx])
        under = np.maximum(0.0, low[self.idx] - yb)
        if self._split:
            return np.concatenate([over.ravel(), under.ravel()])
        return (over - under).ravel()

    def _action_bounds(self, cost: QuadraticCost) -> tuple[np.ndarray, np.ndarray]:
        b, T = self.bounds, self.T
        lo, hi = np.tile(b.action_low, (T, 1)), np.tile(b.action_high, (T, 1))
        lo[0], hi[0] = b.first_window(cost.u_prev)
        out_lo, out_hi = [lo.ravel()], [hi.ravel()]
        if self.has_rate and b.rate_max is not None:  # (has_rate implies a rate bound)
            out_lo.append(np.tile(-b.rate_max, T - 1))
            out_hi.append(np.tile(b.rate_max, T - 1))
        return np.concatenate(out_lo), np.concatenate(out_hi)

    def _slack_bounds(self, y_offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the slack rows given the constant part ``y_offset`` (T, ns) of y_b."""
        T, ns = self.T, self.ns
        low, high = self.bounds.output_range()
        lo = [(low[self.idx] - y_offset).ravel()]
        hi = [(high[self.idx] - y_offset).ravel()]
        if self._split:
            lo.append(np.zeros(2 * T * ns))
            hi.append(np.full(2 * T * ns, INF))
        return np.concatenate(lo), np.concatenate(hi)

    def actions(self, w: np.ndarray) -> np.ndarray:
        return w[: self.T * self.nu].reshape(self.T, self.nu)


class SparseLayout(_Layout):
    """Sparse (multiple-shooting) form; ``P`` constant, ``A`` holds ``-A_k, -B_k, -C_k``."""

    def __init__(self, T: int, nx: int, nu: int, ny: int, bounds: Bounds) -> None:
        super().__init__(T, nx, nu, ny, bounds)
        ns = self.ns
        self.u0, self.x0 = 0, T * nu
        self.y0 = self.x0 + T * nx
        self.s0 = self.y0 + T * ny
        self.n = self.s0 + self.nslack
        A = _Coo()
        A.add(*_diag(0, self.x0, T * nx))  # x_{k+1}
        self._sA = A.add(*_block(nx, nx, self.x0, nx, T - 1, nx, nx)) if T > 1 else None
        self._sB = A.add(*_block(0, nx, self.u0, nu, T, nx, nu))
        r = T * nx
        A.add(*_diag(r, self.y0, T * ny))
        self._sC = A.add(*_block(r, ny, self.x0, nx, T, ny, nx))
        r = self._action_rows(A, r + T * ny, self.u0)
        self._r_soft = r

        def yrows(row0: int) -> None:
            k = np.arange(T)[:, None]
            A.add(row0 + k * ns + np.arange(ns), self.y0 + k * ny + self.idx)

        r = self._slack_rows(A, r, yrows, self.s0) if ns else r
        self.m = r
        self.A_pattern, self._permA = A.build((self.m, self.n))
        self._valsA = np.concatenate(A.vals)

    def P_matrix(self, cost: QuadraticCost) -> sp.csc_matrix:
        T = self.T
        blocks = [
            sp.csc_matrix(effort_hessian(cost)),
            sp.csc_matrix((T * self.nx, T * self.nx)),
            sp.diags(2 * cost.y_weight.ravel()),
            sp.diags(self._slack_cost()[0]),
        ]
        return sp.triu(sp.block_diag(blocks, format="csc"), format="csc")

    def values(
        self, lin: LinearizedDynamics, cost: QuadraticCost, x0: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(Ax, q, l, u)`` for this step; ``P`` comes from :meth:`P_matrix`."""
        vals = self._valsA
        if self._sA is not None:
            vals[self._sA] = -lin.A[1:].ravel()
        vals[self._sB] = -lin.B.ravel()
        vals[self._sC] = -lin.C.ravel()
        Ax = vals[self._permA]
        T, ns = self.T, self.ns
        q = np.concatenate(
            [
                effort_gradient(cost),
                np.zeros(T * self.nx),
                (-2 * cost.y_weight * cost.y_ref).ravel(),
                self._slack_cost()[1],
            ]
        )
        c = lin.c.copy()
        c[0] += lin.A[0] @ x0
        a_lo, a_hi = self._action_bounds(cost)
        lo, hi = [c.ravel(), lin.d.ravel(), a_lo], [c.ravel(), lin.d.ravel(), a_hi]
        if ns:
            s_lo, s_hi = self._slack_bounds(np.zeros((T, ns)))
            lo.append(s_lo)
            hi.append(s_hi)
        return Ax, q, np.concatenate(lo), np.concatenate(hi)

    def primal_guess(self, us: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """Primal point (n,) of a trajectory: us (T, nu), xs (T+1, nx), ys (T, ny)."""
        return np.concatenate([us.ravel(), xs[1:].ravel(), ys.ravel(), self.slack_guess(ys)])


class CondensedLayout(_Layout):
    """Condensed (single-shooting) form; dense ``P`` in u, dense ``G`` rows for soft bounds."""

    def __init__(
        self,
        T: int,
        nx: int,
        nu: int,
        ny: int,
        bounds: Bounds,
        accumulators: int = 0,
        output_index: np.ndarray | None = None,
    ) -> None:
        super().__init__(T, nx, nu, ny, bounds)
        ns, nU = self.ns, T * nu
        # structure that condensing exploits (both declared by the dynamics, see
        # controllers.dynamics): the last ``accumulators`` columns of every A are [0 ; I], and
        # the outputs are the states ``output_index`` (C a selection, y = x[output_index])
        if not 0 <= accumulators < nx:
            raise ValueError(f"accumulators must be in [0, nx={nx}), got {accumulators}")
        self.n_mixed = nx - accumulators
        self.output_index = None if output_index is None else np.asarray(output_index, dtype=np.intp)
        if self.output_index is not None:  # the promise, checked against every linearisation's C
            self._selection = np.zeros((ny, nx))
            self._selection[np.arange(ny), self.output_index] = 1.0
        self.s0, self.n = nU, nU + self.nslack
        iu, ju = np.triu_indices(nU)
        P = _Coo()
        P.add(iu, ju)
        P.add(*_diag(nU, nU, self.nslack))
        self._iu, self._ju = iu, ju
        self.P_pattern, self._permP = P.build((self.n, self.n))
        A = _Coo()
        r = self._action_rows(A, 0, 0)
        self._gidx: list[slice] = []
        if ns:
            # entry (k, j, m, a) of G_b (T, ns, T, nu), m <= k
            k, j, m, a = np.meshgrid(np.arange(T), np.arange(ns), np.arange(T), np.arange(nu), indexing="ij")
            keep = (m <= k).ravel()
            flat = np.flatnonzero(keep)
            rows_rel = (k * ns + j).ravel()[keep]
            cols = (m * nu + a).ravel()[keep]
            self._gflat = flat

            def yrows(row0: int) -> None:
                self._gidx.append(A.add(row0 + rows_rel, cols))

            r = self._slack_rows(A, r, yrows, self.s0)
        self.m = r
        self.A_pattern, self._permA = A.build((self.m, self.n))
        self._valsA = np.concatenate(A.vals)

    def condense(self, lin: LinearizedDynamics, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``G`` (T, ny, T nu) and ``y0`` (T, ny) with ``y = G u + y0`` (outputs y_1..y_T).

        ``M_k = dx_k / du`` (nx, T nu) by the recursion ``M_k = A_k M_{k-1} + [0 .. B_k .. 0]``,
        only over its nonzero columns, and with the accumulator columns of ``A_k`` as the
        addition they are; ``G_k = C_k M_k``, a row gather when the outputs are states."""
        T, nx, nu, n, sel = self.T, self.nx, self.nu, self.n_mixed, self.output_index
        if sel is not None and not np.array_equal(lin.C, np.broadcast_to(self._selection, lin.C.shape)):
            raise ProblemError(
                "the dynamics declare output_state_index, but the linearisation's C is not that selection"
            )
        M, G = np.zeros((nx, T * nu)), np.empty((T, self.ny, T * nu))  # M's columns past step k: 0
        e = x0.copy()
        es = np.empty((T, nx))
        for k in range(T):
            c = k * nu
            if k:
                if n < nx:
                    head = lin.A[k, :, :n] @ M[:n, :c]
                    head[n:] += M[n:, :c]
                    M[:, :c] = head
                else:
                    M[:, :c] = lin.A[k] @ M[:, :c]
            M[:, c : c + nu] = lin.B[k]
            e = lin.A[k] @ e + lin.c[k]
            es[k] = e
            G[k] = M[sel] if sel is not None else lin.C[k] @ M
        y0 = (es[:, sel] if sel is not None else np.einsum("tyx,tx->ty", lin.C, es)) + lin.d
        return G, y0

    def values(
        self, lin: LinearizedDynamics, cost: QuadraticCost, x0: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(Px, Ax, q, l, u)`` for this step."""
        T, ny, ns = self.T, self.ny, self.ns
        G, y0 = self.condense(lin, x0)
        G2 = G.reshape(T * ny, -1)
        w = cost.y_weight.ravel()
        Puu = self._hessian_upper(G, cost)
        p_s, q_s = self._slack_cost()
        Pvals = np.concatenate([Puu[self._iu, self._ju], p_s])
        qu = 2 * G2.T @ (w * (y0 - cost.y_ref).ravel()) + effort_gradient(cost)
        q = np.concatenate([qu, q_s])
        a_lo, a_hi = self._action_bounds(cost)
        lo, hi = [a_lo], [a_hi]
        if ns:
            gb = G[:, self.idx].ravel()[self._gflat]
            for sl in self._gidx:
                self._valsA[sl] = gb
            s_lo, s_hi = self._slack_bounds(y0[:, self.idx])
            lo.append(s_lo)
            hi.append(s_hi)
        return Pvals[self._permP], self._valsA[self._permA], q, np.concatenate(lo), np.concatenate(hi)

    def _hessian_upper(self, G: np.ndarray, cost: QuadraticCost) -> np.ndarray:
        """``P_uu = 2 G' W G + effort / rate`` (T nu, T nu), correct in its upper triangle only,
        which is all OSQP reads (below the diagonal blocks the matrix holds the effort / rate part
        alone).

        ``G`` is lower block triangular (``y_k`` depends on ``u_0..u_k``), so with the horizon
        cut into chunks of ``_HESSIAN_CHUNK`` steps, the columns of chunk ``b`` above the
        diagonal are ``2 G[rows >= b, cols <= b]' W G[rows >= b, cols b]``: one product per
        chunk over the nonzero blocks only (cheaper than the full product; one-step chunks make
        the products too thin)."""
        T, nu, ny, c = self.T, self.nu, self.ny, _HESSIAN_CHUNK
        G2 = G.reshape(T * ny, T * nu)
        WG = (2 * cost.y_weight[:, :, None] * G).reshape(T * ny, T * nu)
        H = effort_hessian(cost).copy()
        for t0 in range(0, T, c):
            t1 = min(T, t0 + c)
            H[: t1 * nu, t0 * nu : t1 * nu] += G2[t0 * ny :, : t1 * nu].T @ WG[t0 * ny :, t0 * nu : t1 * nu]
        return H

    def primal_guess(self, us: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """Primal point (n,) of a trajectory: us (T, nu), xs (T+1, nx), ys (T, ny)."""
        return np.concatenate([us.ravel(), self.slack_guess(ys)])
