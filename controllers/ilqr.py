"""Box-constrained iLQR (control-limited DDP, Tassa et al. 2014) with Gauss-Newton costs.

The rate cost and rate bounds couple ``u_k`` to ``u_{k-1}``, so the backward pass runs on the
augmented state ``z_k = [x_k ; u_{k-1}]`` (nz = nx + nu) with ``z_{k+1} = [f(x_k, u_k) ; u_k]``.
Per iteration: one batched linearisation over the horizon, one backward pass (box QP on
``Q_uu`` by projected Newton, Levenberg-Marquardt regularisation ``Q_uu + mu I``), one forward
pass that rolls out all line-search step sizes as one batch.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers import ilqr_kernels
from controllers.boxqp import BoxQPResult, box_qp, cho_solve, cholesky
from controllers.dynamics import Dynamics, accumulator_dim, rollout
from controllers.objective import (
    check_problem,
    evaluate_cost,
    initial_guess,
    output_gradient_hessian,
    output_violation,
)
from controllers.problem import (
    Bounds,
    LinearizedDynamics,
    MPCSolution,
    QuadraticCost,
    SolveStatus,
)


@dataclass(frozen=True)
class ILQRConfig:
    """Settings of :class:`ILQR`.

    Attributes:
        max_iterations: Outer iterations per solve.
        cost_tolerance: Converged when the expected or achieved decrease is below
            ``cost_tolerance * max(1, |J|)``.
        time_budget_s: Wall-time budget per solve (s); None = unlimited. The solver stops
            before an iteration that would overrun (estimated from the previous one) and
            returns the best plan so far with status "time_budget".
        mu_init, mu_min, mu_max, mu_factor: Levenberg-Marquardt regularisation of ``Q_uu``.
        line_search: Step sizes tried, all in one batched rollout.
        compiled: run the backward pass as the compiled kernel of
            :mod:`controllers.ilqr_kernels` (the same numbers to rounding); None = where numba
            is available, False = the numpy sweep (the reference).
    """

    max_iterations: int = 50
    cost_tolerance: float = 1e-9
    time_budget_s: float | None = None
    mu_init: float = 1e-6
    mu_min: float = 1e-9
    mu_max: float = 1e10
    mu_factor: float = 10.0
    line_search: tuple[float, ...] = (1.0, 0.5, 0.25, 0.1, 0.03, 0.01)
    compiled: bool | None = None


@dataclass(frozen=True)
class _Policy:
    k: np.ndarray  # (T, nu) feed-forward steps
    K: np.ndarray  # (T, nu, nz) feedback gains on dz = [dx ; du_prev]
    expected: tuple[float, float]  # linear and quadratic parts of the expected change


# stage-cost derivatives of :meth:`ILQR._quadratize`: lx, lxx, lu, lp, luu, lpp
_Terms = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
# the forward pass's (x_nom, u_nom, u_prev, policy, step sizes)
_PolicyArgs = tuple[np.ndarray, np.ndarray, np.ndarray, _Policy, np.ndarray]


class ILQR:
    """Box-DDP solver on a :class:`~controllers.dynamics.Dynamics`.

    Args:
        dynamics: The model.
        horizon: T, number of actions planned.
        bounds: Actuator / rate / soft output bounds.
        config: The settings.
    """

    def __init__(self, dynamics: Dynamics, horizon: int, bounds: Bounds, config: ILQRConfig | None = None) -> None:
        self.dynamics, self.horizon, self.bounds = dynamics, horizon, bounds
        self.config = config or ILQRConfig()
        self._n_mixed = dynamics.state_dim - accumulator_dim(dynamics)  # columns of A that are not [0; I]
        bounds.check_output_dim(dynamics.output_dim)
        compiled = self.config.compiled
        if compiled and not ilqr_kernels.compiled_available():
            raise ValueError("ILQRConfig(compiled=True) needs numba (see controllers.ilqr_kernels)")
        self.compiled = ilqr_kernels.compiled_available() if compiled is None else bool(compiled)

    def reset(self) -> None:
        """Nothing to forget: a solve depends only on its arguments."""

    def solve(self, x0: np.ndarray, cost: QuadraticCost, warm_start: np.ndarray | None = None) -> MPCSolution:
        """Minimise the cost from ``x0``.

        Args:
            x0: (nx,) initial state.
            cost: The cost of this solve (horizon T).
            warm_start: (T, nu) initial action guess, default ``cost.u_ref``; made feasible.

        Returns:
            The :class:`MPCSolution` (info: ``regularization``, ``line_search_step``,
            ``reason``, and the time split ``linearize_s``, ``backward_s``, ``forward_s``).

        Raises:
            ProblemError: Malformed or non-finite ``x0`` / cost.
        """
        t0 = time.perf_counter()
        dyn, T = self.dynamics, self.horizon
        x0 = check_problem(x0, cost, self.bounds, dyn.state_dim, dyn.output_dim, T)
        us = initial_guess(cost, self.bounds, warm_start)
        xs, ys = rollout(dyn, x0, us[None])
        J = float(evaluate_cost(cost, self.bounds, ys, us[None])[0])
        xs, ys = xs[0], ys[0]
        if not np.isfinite(J):
            return self._result(xs, ys, us, J, SolveStatus.FAILED, 0, t0, {"reason": "rollout"})
        return self._iterate(x0, cost, xs, us, ys, J, t0)

    # ------------------------------------------------------------------ internals

    def _iterate(
        self, x0: np.ndarray, cost: QuadraticCost, xs: np.ndarray, us: np.ndarray, ys: np.ndarray, J: float, t0: float
    ) -> MPCSolution:
        """The DDP iterations from the finite rollout ``(xs, us, ys)`` of cost ``J``."""
        dyn, cfg = self.dynamics, self.config
        mu, status, it, last_dt, alpha = cfg.mu_init, SolveStatus.MAX_ITERATIONS, 0, 0.0, 0.0
        info_reason = ""
        timing = {"linearize_s": 0.0, "backward_s": 0.0, "forward_s": 0.0}

        while it < cfg.max_iterations:
            t_it = time.perf_counter()
            if cfg.time_budget_s is not None and t_it - t0 + last_dt > cfg.time_budget_s:
                status = SolveStatus.TIME_BUDGET
                break
            it += 1
            lin = dyn.linearize(xs, us)
            t_lin = time.perf_counter()
            timing["linearize_s"] += t_lin - t_it
            if not all(np.isfinite(a).all() for a in (lin.A, lin.B, lin.C)):
                status, info_reason = SolveStatus.FAILED, "non-finite linearisation"
                break
            policy, mu = self._backward_with_regularization(lin, cost, xs, us, ys, mu)
            t_back = time.perf_counter()
            timing["backward_s"] += t_back - t_lin
            if policy is None:
                info_reason = "regularization_exhausted"
                break
            exp_lin, exp_quad = policy.expected
            if -(exp_lin + exp_quad) < cfg.cost_tolerance * max(1.0, abs(J)):
                status = SolveStatus.CONVERGED
                break
            cand = self._forward(x0, cost, xs, us, policy, J)
            timing["forward_s"] += time.perf_counter() - t_back
            if cand is None:
                mu = min(cfg.mu_max, max(mu * cfg.mu_factor, cfg.mu_min))
            else:
                new_J, xs, us, ys, alpha = cand
                decrease, J = J - new_J, new_J
                mu = max(cfg.mu_min, mu / cfg.mu_factor)
                if decrease < cfg.cost_tolerance * max(1.0, abs(J)):
                    status = SolveStatus.CONVERGED
                    break
            if mu >= cfg.mu_max:
                status = SolveStatus.CONVERGED  # no descent left at any regularisation
                break
            last_dt = time.perf_counter() - t_it
        info = {"regularization": mu, "line_search_step": alpha, "reason": info_reason, **timing}
        return self._result(xs, ys, us, J, status, it, t0, info)

    def _result(
        self,
        xs: np.ndarray,
        ys: np.ndarray,
        us: np.ndarray,
        J: float,
        status: SolveStatus,
        it: int,
        t0: float,
        info: dict[str, Any],
    ) -> MPCSolution:
        viol = output_violation(self.bounds, ys) if self.bounds.soft_index.size else np.zeros(1)
        return MPCSolution(
            actions=us,
            states=xs,
            outputs=ys,
            cost=float(J),
            status=status,
            iterations=it,
            solve_time_s=time.perf_counter() - t0,
            output_violation=float(viol.max(initial=0.0)) if np.isfinite(viol).all() else np.inf,
            info=info,
        )

    def _rollout(
        self, x0: np.ndarray, us: np.ndarray, policy_args: _PolicyArgs
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Batched rollout of the feedback policy (applied and clamped): states, outputs, actions."""
        nb, T, nu = us.shape
        nx = self.dynamics.state_dim
        x_nom, u_nom, u_prev, policy, alphas = policy_args
        # z_k = [x_k ; u_{k-1}] in one buffer, and u_k = c_k + K_k z_k with the nominal part
        # folded into c_k = u_nom_k + alpha k_k - K_k z_nom_k (two numpy calls a step)
        zs = np.empty((nb, T + 1, nx + nu))
        zs[:, 0, :nx], zs[:, 0, nx:] = x0, u_prev
        z_nom = np.concatenate([x_nom[:T], np.vstack([u_prev[None], u_nom[:-1]])], axis=1)  # (T, nz)
        c = (u_nom - np.einsum("tuz,tz->tu", policy.K, z_nom))[:, None] + alphas[None, :, None] * policy.k[:, None]
        K_t = policy.K.transpose(0, 2, 1)
        for k in range(T):
            z = zs[:, k]
            u = self._clip_window(c[k] + z @ K_t[k], z[:, nx:])
            zs[:, k + 1, nx:] = u
            zs[:, k + 1, :nx] = self.dynamics.step(z[:, :nx], u)
        xs = zs[:, :, :nx]
        return xs, self.dynamics.output(xs[:, 1:]), zs[:, 1:, nx:]

    def _clip_window(self, u: np.ndarray, prev: np.ndarray) -> np.ndarray:
        b = self.bounds  # (np.minimum / np.maximum: cheaper than np.clip at these sizes)
        if b.rate_max is None:
            return np.minimum(np.maximum(u, b.action_low), b.action_high)
        lo = np.minimum(np.maximum(prev - b.rate_max, b.action_low), b.action_high)
        hi = np.minimum(np.maximum(prev + b.rate_max, b.action_low), b.action_high)
        return np.minimum(np.maximum(u, lo), hi)

    def _forward(
        self, x0: np.ndarray, cost: QuadraticCost, xs: np.ndarray, us: np.ndarray, policy: _Policy, J: float
    ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, float] | None:
        """Try all step sizes at once; return the best improving candidate or None."""
        alphas = np.asarray(self.config.line_search, dtype=np.float64)
        dummy = np.broadcast_to(us, (alphas.size, *us.shape))
        cx, cy, cu = self._rollout(x0, dummy, (xs, us, cost.u_prev, policy, alphas))
        costs = evaluate_cost(cost, self.bounds, cy, cu)
        best = int(np.argmin(costs))
        if not np.isfinite(costs[best]) or costs[best] >= J:
            return None
        return float(costs[best]), cx[best], cu[best], cy[best], float(alphas[best])

    def _backward_with_regularization(
        self,
        lin: LinearizedDynamics,
        cost: QuadraticCost,
        xs: np.ndarray,
        us: np.ndarray,
        ys: np.ndarray,
        mu: float,
    ) -> tuple[_Policy | None, float]:
        cfg = self.config
        terms = self._quadratize(lin, cost, us, ys)
        while mu < cfg.mu_max:
            policy = self._backward(lin, terms, us, cost.u_prev, mu)
            if policy is not None:
                return policy, mu
            mu = max(mu * cfg.mu_factor, cfg.mu_min)
        return None, mu

    def _quadratize(self, lin: LinearizedDynamics, cost: QuadraticCost, us: np.ndarray, ys: np.ndarray) -> _Terms:
        """Stage-cost derivatives, vectorised over the horizon."""
        gy, hy = output_gradient_hessian(cost, self.bounds, ys)  # (T, ny) each
        lx = np.einsum("tyx,ty->tx", lin.C, gy)  # (T, nx): output term of x_{k+1}
        lxx = np.matmul(lin.C.transpose(0, 2, 1), hy[:, :, None] * lin.C)  # (T, nx, nx)
        prev = np.vstack([cost.u_prev[None], us[:-1]])
        du = us - prev
        R2, S2 = 2 * cost.u_weight, 2 * cost.du_weight
        lu = R2 * (us - cost.u_ref) + S2 * du  # (T, nu)
        lp = -S2 * du  # (T, nu) w.r.t. u_{k-1}
        return lx, lxx, lu, lp, np.diag(R2 + S2), np.diag(S2)

    def _backward(
        self, lin: LinearizedDynamics, terms: _Terms, us: np.ndarray, u_prev: np.ndarray, mu: float
    ) -> _Policy | None:
        """Box-constrained Riccati sweep on z = [x ; u_prev]; None if Q_uu is not PD.

        With ``A = [W, [0; I]]`` (W = the ``n`` mixed columns, the rest accumulators) and
        ``z_{k+1} = [A dx + B du ; du]``, the sweep needs ``F' [Vxx | Vxp | Vx]`` and
        ``F' Vxx F`` for ``F = [W, B]``: two products a step. ``V`` is kept as one array
        ``[Vzz | Vz]`` so that each product also carries the gradient, and the value update is
        one product as well: ``[Vzz | Vz] = [Qzz | Qz] + [K ; Quz]' [[Quu K + Quz, Quu k + Qu] ;
        [K, k]]``. ``V`` is not symmetrised after the update: the products keep it symmetric
        to rounding, and ``Quu``, the only block factorised, is symmetrised.
        """
        T, nx = lin.A.shape[0], lin.A.shape[1]
        nu = us.shape[1]
        nz, n = nx + nu, self._n_mixed
        lx, lxx, lu, lp, luu, lpp = terms
        F_all = np.concatenate([lin.A[:, :, :n], lin.B], axis=2)  # (T, nx, n + nu)
        l_ext = np.zeros((T, nx, nz + 1))  # stage terms of x_{k+1} in [Qzz | Qz] layout
        l_ext[:, :, :nx], l_ext[:, :, nz] = lxx, lx
        if self.compiled:
            lo, hi, edge = self._du_windows(us, u_prev)
            ok, ks, Ks, e_lin, e_quad = ilqr_kernels.backward_pass(
                F_all, l_ext, np.ascontiguousarray(lu), np.ascontiguousarray(lp), luu, lpp, lo, hi, edge, mu, n
            )
            return _Policy(ks, Ks, (e_lin, e_quad)) if ok else None
        V = np.zeros((nz, nz + 1))  # [Vzz | Vz]
        V[:nx] = l_ext[T - 1]  # terminal output term of x_T
        ks, Ks = np.zeros((T, nu)), np.zeros((T, nu, nz))
        e_lin = e_quad = 0.0
        lo_all, hi_all, rate_edge = self._du_windows(us, u_prev)
        Q = np.zeros((nz, nz + 1))  # [Qzz | Qz]; Qzz[:nx, nx:] stays 0
        Q[nx:, nx:nz] = lpp
        Quz = np.zeros((nu, nz))
        Quz[:, nx:] = -lpp  # d2 l / du dp of the rate term
        left, right = np.zeros((2 * nu, nz)), np.zeros((2 * nu, nz + 1))  # [K ; Quz], [[N, g] ; [K, k]]
        reg = mu * np.eye(nu)
        for k in range(T - 1, -1, -1):
            Qu, Quu = self._stage_q(Q, Quz, F_all[k], V, lu[k], luu, lp[k], n, nx, nz)
            if k > 0:
                Q[:nx] += l_ext[k - 1]
            H = Quu + reg
            K = Ks[k]
            kk = self._stage_step(H, Qu, Quz, lo_all[k], hi_all[k], K, rate_edge[k], nx)
            if kk is None:
                return None
            ks[k] = kk
            Quu_k = Quu @ kk
            e_lin += kk @ Qu
            e_quad += 0.5 * kk @ Quu_k
            left[:nu], left[nu:] = K, Quz
            right[:nu, :nz] = Quu @ K + Quz
            right[:nu, nz] = Quu_k + Qu
            right[nu:, :nz], right[nu:, nz] = K, kk
            V = Q + left.T @ right
        return _Policy(ks, Ks, (e_lin, e_quad))

    def _du_windows(self, us: np.ndarray, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per step, the bounds (T, nu) on ``du`` around ``us`` and which window edges the rate
        bound sets, (T, 2, nu) (lower, upper)."""
        prev = np.vstack([u_prev[None], us[:-1]])
        lo_all, hi_all = self.bounds.first_window(prev)
        b = self.bounds
        rate_edge = np.stack((lo_all > b.action_low, hi_all < b.action_high), axis=1)  # window edge set by rate
        return lo_all - us, hi_all - us, rate_edge

    @staticmethod
    def _stage_q(
        Q: np.ndarray,
        Quz: np.ndarray,
        F: np.ndarray,
        V: np.ndarray,
        lu_k: np.ndarray,
        luu: np.ndarray,
        lp_k: np.ndarray,
        n: int,
        nx: int,
        nz: int,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One stage's ``[Qzz | Qz]`` (into ``Q``, without the stage's own output term) and
        ``Quz`` (into ``Quz``) from the next stage's ``V``; returns ``(Qu, Quu)``."""
        E = F.T @ V[:nx]  # (n + nu, nz + 1) = [W ; B]' [Vxx | Vxp | Vx]
        FVF = E[:, :nx] @ F  # [[W'Vxx W, W'Vxx B], [B'Vxx W, B'Vxx B]]
        EW, EB = E[:n], E[n:]
        Qu = lu_k + EB[:, nz] + V[nx:, nz]
        BVp = EB[:, nx:nz]
        Quu = luu + FVF[n:, n:] + BVp + BVp.T + V[nx:, nx:nz]
        Quu = 0.5 * (Quu + Quu.T)
        Quz[:, :n] = FVF[n:, :n] + EW[:, nx:nz].T  # (B'Vxx + Vxp') W
        Quz[:, n:nx] = EB[:, n:nx] + V[n:nx, nx:nz].T
        Q[:n, :n] = FVF[:n, :n]
        Q[:n, n:nx] = EW[:, n:nx]
        Q[n:nx, :n] = EW[:, n:nx].T
        Q[n:nx, n:nx] = V[n:nx, n:nx]
        Q[:n, nz] = EW[:, nz]
        Q[n:nx, nz] = V[n:nx, nz]
        Q[nx:, nz] = lp_k
        return Qu, Quu

    def _stage_step(
        self,
        H: np.ndarray,
        Qu: np.ndarray,
        Quz: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        K: np.ndarray,
        rate_edge: np.ndarray,
        nx: int,
    ) -> np.ndarray | None:
        """One stage's step ``k`` (and its gains, written into ``K``): the unconstrained step
        when it is inside ``[lower, upper]``, else the box QP's; None if ``H`` is not PD."""
        kk, x_free = self._unconstrained_step(H, Qu, Quz, lower, upper, K)
        if kk is not None:
            return kk
        # a bound is active (or H is not PD): the box QP
        res = box_qp(H, Qu, lower, upper, unconstrained=x_free)
        if not res.ok:
            return None
        if res.free.all():
            K[:] = -res.solve_free(Quz)
        else:
            self._clamped_gains(K, res, H, Quz, rate_edge, nx)
        return res.x

    @staticmethod
    def _unconstrained_step(
        H: np.ndarray, g: np.ndarray, Quz: np.ndarray, lower: np.ndarray, upper: np.ndarray, K: np.ndarray
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The common case in one factorisation: if ``H`` is positive definite and the
        unconstrained step ``x = -H^-1 g`` lies inside ``[lower, upper]`` (then it is the box QP's
        exact minimiser), write the gains ``-H^-1 Quz`` into ``K`` and return ``(x, x)``. If a
        bound is active return ``(None, x)`` (``x`` is where ``box_qp`` starts); if ``H`` is not
        positive definite ``(None, None)``."""
        factor = cholesky(H)
        if factor is None:
            return None, None
        x = -cho_solve(factor, g)  # (the gains' solve waits until the step is known to be inside)
        if np.count_nonzero(~((x >= lower) & (x <= upper))):  # (NaN counts as outside, as in box_qp)
            return None, x
        K[:] = -cho_solve(factor, Quz)
        return x, x

    @staticmethod
    def _clamped_gains(
        K: np.ndarray, res: BoxQPResult, H: np.ndarray, Quz: np.ndarray, rate_edge: np.ndarray, nx: int
    ) -> None:
        """Feedback with clamped components: an action held at an actuator bound does not move
        (gain 0); one held at a rate bound follows the previous action (``du_j = dp_j``); the
        free components respond optimally to both."""
        x, at_lo_edge, at_hi_edge = res.x.tolist(), rate_edge[0].tolist(), rate_edge[1].tolist()
        free = res.free_index
        follow = [  # (plain loops: at nu = 7 these masks cost more as numpy calls)
            j for j, f in enumerate(res.free.tolist()) if not f and (at_lo_edge[j] if x[j] <= 0.0 else at_hi_edge[j])
        ]
        K[:] = 0.0
        if follow:
            K[follow, [nx + j for j in follow]] = 1.0
        if free:
            rhs = Quz[free] + H[free] @ K if follow else Quz[free]
            K[free] = -res.solve_free(rhs)
