"""QP-MPC: sequential quadratic programming in real-time-iteration form on OSQP.

Each :meth:`OSQPMPC.solve` rolls the action guess out (the receding-horizon loop passes the
shifted previous plan), linearises the dynamics along it, fills the fixed-pattern QP
(``update(q, l, u, Ax[, Px])``, the OSQP workspace is set up once), warm-starts OSQP from the
guess and the step size it estimated on the previous solve, solves, and takes the best of a few
step sizes towards the QP solution (one batched nonlinear rollout; step 0 is the guess itself).
With ``sqp_iterations > 1`` it iterates this to convergence (full SQP, Gauss-Newton Hessian).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import osqp
import scipy.sparse as sp

from controllers.dynamics import Dynamics, accumulator_dim, output_selection, rollout
from controllers.objective import check_problem, evaluate_cost, initial_guess, output_violation, project_actions
from controllers.problem import Bounds, LinearizedDynamics, MPCSolution, QuadraticCost, SolveStatus
from controllers.qp_layout import CondensedLayout, SparseLayout

_Candidate = tuple[np.ndarray, np.ndarray, np.ndarray, float]  # a rolled-out plan: xs, us, ys, cost
_TL = osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED
_TIME_LIMIT = "time_limit_reached"
_UNUSABLE = (
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_DUAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_NON_CVX,
    osqp.SolverStatus.OSQP_UNSOLVED,
)


def _finite(lin: LinearizedDynamics) -> bool:
    return all(np.isfinite(a).all() for a in (lin.A, lin.B, lin.c, lin.C, lin.d))


@dataclass(frozen=True)
class QPConfig:
    """Settings of :class:`OSQPMPC`.

    Attributes:
        form: "condensed" (states eliminated) or "sparse" (multiple shooting); see
            docs/controllers.md for the measurement behind the default.
        sqp_iterations: QP solves per call (1 = real-time iteration).
        step_tolerance: SQP converged when ``max |u_new - u_old|`` is below this (action units).
        line_search: Step sizes towards the QP solution, tried in one batched rollout.
        warm_start: Warm-start OSQP at the guess (zero duals) with the rho of its last solve.
        eps_abs, eps_rel, max_iter, polish, adaptive_rho, check_termination: OSQP settings
            (OSQP checks convergence every ``check_termination`` iterations).
        time_budget_s: Wall-time budget per call (s), None = unlimited; also OSQP's time limit.
    """

    form: Literal["condensed", "sparse"] = "condensed"
    sqp_iterations: int = 1
    step_tolerance: float = 1e-6
    line_search: tuple[float, ...] = (1.0, 0.5, 0.25, 0.0)
    warm_start: bool = True
    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    max_iter: int = 1000
    polish: bool = False
    adaptive_rho: bool = True
    check_termination: int = 25
    time_budget_s: float | None = None


class OSQPMPC:
    """SQP / RTI MPC on OSQP.

    Args:
        dynamics: The model.
        horizon: T.
        bounds: Hard actuator / rate bounds, soft output bounds (same as :class:`ILQR`).
        config: The settings.
    """

    def __init__(self, dynamics: Dynamics, horizon: int, bounds: Bounds, config: QPConfig | None = None) -> None:
        self.dynamics, self.horizon, self.bounds = dynamics, horizon, bounds
        self.config = config or QPConfig()
        bounds.check_output_dim(dynamics.output_dim)
        dims = (horizon, dynamics.state_dim, dynamics.action_dim, dynamics.output_dim)
        if self.config.form == "condensed":
            structure = (accumulator_dim(dynamics), output_selection(dynamics))
            self.layout: CondensedLayout | SparseLayout = CondensedLayout(*dims, bounds, *structure)
        else:
            self.layout = SparseLayout(*dims, bounds)
        self._solver: osqp.OSQP | None = None
        self._weights: tuple | None = None
        self.reset()

    def reset(self) -> None:
        """Forget OSQP's warm-start point and step size: the next solve sets OSQP up afresh, as
        the first one does (OSQP's workspace keeps its last iterate and its adapted rho, and with
        ``warm_starting`` starts from them, so a kept workspace made the first plan after a reset
        differ from a new controller's)."""
        self._primal: np.ndarray | None = None
        self._dual: np.ndarray | None = None
        self._rho: float | None = None
        self._solver = None
        self._weights = None

    def solve(self, x0: np.ndarray, cost: QuadraticCost, warm_start: np.ndarray | None = None) -> MPCSolution:
        """Solve from an action guess (rolled out for the linearisation point).

        Args:
            x0: (nx,) initial state.
            cost: The cost (horizon T).
            warm_start: (T, nu) action guess, default ``cost.u_ref``; made feasible.

        Returns:
            :class:`MPCSolution`; info: ``osqp_iterations`` (total), ``osqp_status``,
            ``qp_form``, and the time split ``linearize_s``, ``qp_build_s``, ``osqp_s``,
            ``rollout_s``.
        """
        t0 = time.perf_counter()
        x0 = check_problem(x0, cost, self.bounds, *self._dims())
        us = initial_guess(cost, self.bounds, warm_start)
        xs, ys = rollout(self.dynamics, x0, us[None])
        self._primal = self.layout.primal_guess(us, xs[0], ys[0])
        self._dual = np.zeros(self.layout.m)
        return self._sqp(x0, cost, xs[0], us, t0)

    # ------------------------------------------------------------------ internals

    def _dims(self) -> tuple[int, int, int]:
        return self.dynamics.state_dim, self.dynamics.output_dim, self.horizon

    def _sqp(self, x0: np.ndarray, cost: QuadraticCost, xs: np.ndarray, us: np.ndarray, t0: float) -> MPCSolution:
        cfg = self.config
        timing = {"linearize_s": 0.0, "qp_build_s": 0.0, "osqp_s": 0.0, "rollout_s": 0.0}
        us, best, status, osqp_iters, osqp_status, it = self._iterate(x0, cost, xs, us, t0, timing)
        if best is None:  # no QP step taken (budget, failed QP): the linearisation point
            best = self._line_search(x0, cost, us, None)
            if status is SolveStatus.MAX_ITERATIONS:  # e.g. OSQP hit its time limit at once
                status = SolveStatus.TIME_BUDGET if osqp_status == _TIME_LIMIT else status
        if best is None:  # the dynamics gave no finite rollout at all
            status = SolveStatus.FAILED
            cx, cy = rollout(self.dynamics, x0, us[None])
            best = (cx[0], us, cy[0], np.inf)
        xs, us, ys, J = best
        return MPCSolution(
            actions=us,
            states=xs,
            outputs=ys,
            cost=float(J),
            status=status,
            iterations=it,
            solve_time_s=time.perf_counter() - t0,
            output_violation=float(output_violation(self.bounds, ys).max(initial=0.0))
            if np.isfinite(ys).all()
            else np.inf,
            info={
                "osqp_iterations": osqp_iters,
                "osqp_status": osqp_status,
                "qp_form": cfg.form,
                **timing,
            },
        )

    def _iterate(
        self,
        x0: np.ndarray,
        cost: QuadraticCost,
        xs: np.ndarray,
        us: np.ndarray,
        t0: float,
        timing: dict[str, float],
    ) -> tuple[np.ndarray, _Candidate | None, SolveStatus, int, str, int]:
        """The SQP iterations from the guess ``(xs, us)``: the last accepted actions, the last
        line search's best candidate (None if it found none or no QP step was tried), the status,
        OSQP's total iterations, OSQP's last status and the SQP iterations done."""
        cfg = self.config
        status, osqp_iters, osqp_status, it = SolveStatus.MAX_ITERATIONS, 0, "", 0
        best = None
        for it in range(1, cfg.sqp_iterations + 1):
            if self._over_budget(t0):
                status, it = SolveStatus.TIME_BUDGET, it - 1
                break
            t = time.perf_counter()
            lin = self.dynamics.linearize(xs, us)
            timing["linearize_s"] += time.perf_counter() - t
            if not _finite(lin):
                status, osqp_status = SolveStatus.FAILED, "non-finite linearisation"
                break
            try:
                u_qp, n_it, osqp_status = self._solve_qp(lin, cost, x0, t0, timing)
            except (ValueError, osqp.OSQPException) as err:  # e.g. a non-convex KKT factorisation
                self._solver, u_qp, n_it, osqp_status = None, None, 0, f"osqp error: {err}"
            osqp_iters += n_it
            if u_qp is None:
                if osqp_status != _TIME_LIMIT:
                    status = SolveStatus.FAILED
                break
            t = time.perf_counter()
            best = self._line_search(x0, cost, us, u_qp)
            timing["rollout_s"] += time.perf_counter() - t
            if best is None:
                break
            step = float(np.abs(best[1] - us).max())
            xs, us = best[0], best[1]
            if osqp_status == _TIME_LIMIT:
                status = SolveStatus.TIME_BUDGET
                break
            if step < cfg.step_tolerance:
                status = SolveStatus.CONVERGED
                break
        return us, best, status, osqp_iters, osqp_status, it

    def _over_budget(self, t0: float) -> bool:
        budget = self.config.time_budget_s
        return budget is not None and time.perf_counter() - t0 >= budget

    def _line_search(
        self, x0: np.ndarray, cost: QuadraticCost, us: np.ndarray, u_qp: np.ndarray | None
    ) -> _Candidate | None:
        """Best of ``us + a (u_qp - us)`` over the step sizes; None if none is finite."""
        if u_qp is None:
            cands = us[None]
        else:
            alphas = np.asarray(self.config.line_search)[:, None, None]
            cands = project_actions(self.bounds, us + alphas * (u_qp - us), cost.u_prev)
        cx, cy = rollout(self.dynamics, x0, cands)
        costs = evaluate_cost(cost, self.bounds, cy, cands)
        i = int(np.argmin(costs))
        if not np.isfinite(costs[i]):
            return None
        return cx[i], cands[i], cy[i], float(costs[i])

    def _solve_qp(
        self, lin: LinearizedDynamics, cost: QuadraticCost, x0: np.ndarray, t0: float, timing: dict[str, float]
    ) -> tuple[np.ndarray | None, int, str]:
        """Fill, warm-start and solve the QP; return (T, nu) actions or None, iterations, status."""
        t = time.perf_counter()
        L = self.layout
        weights = (cost.y_weight.tobytes(), cost.u_weight.tobytes(), cost.du_weight.tobytes())
        if isinstance(L, CondensedLayout):
            Px, Ax, q, lo, hi = L.values(lin, cost, x0)
            P = L.P_pattern.copy()
            P.data = Px
        else:
            Ax, q, lo, hi = L.values(lin, cost, x0)
            Px, P = None, None
            if weights != self._weights:
                P = L.P_matrix(cost)
        solver = self._solver
        if solver is None or (P is not None and isinstance(L, SparseLayout)):
            # first call, or the sparse form's constant P changed with the weights
            A = L.A_pattern.copy()
            A.data = Ax
            solver = self._setup(P, q, A, lo, hi)
        else:
            solver.update(q=q, l=lo, u=hi, Ax=Ax, **({} if Px is None else {"Px": Px}))
        self._weights = weights
        if self.config.time_budget_s is not None:
            remaining = self.config.time_budget_s - (time.perf_counter() - t0)
            solver.update_settings(time_limit=max(remaining, 1e-6))
        if self.config.warm_start and self._primal is not None:
            solver.warm_start(x=self._primal, y=self._dual)
            if self._rho is not None:  # start from the step size OSQP estimated last time
                # (costs a second KKT factorisation, but without it the QP can lose a reference
                # outright; docs/controllers.md)
                solver._solver.update_rho(self._rho)
        timing["qp_build_s"] += time.perf_counter() - t
        t = time.perf_counter()
        res = solver.solve(raise_error=False)
        timing["osqp_s"] += time.perf_counter() - t
        x = None if res.x is None else np.asarray(res.x)
        status = res.info.status_val
        if x is None or not np.isfinite(x).all() or status in _UNUSABLE:
            return None, int(res.info.iter), res.info.status
        self._primal, self._dual = x.copy(), np.asarray(res.y).copy()
        self._rho = float(res.info.rho_estimate)
        return L.actions(x).copy(), int(res.info.iter), _TIME_LIMIT if status == _TL else res.info.status

    def _setup(
        self, P: sp.csc_matrix | None, q: np.ndarray, A: sp.csc_matrix, lo: np.ndarray, hi: np.ndarray
    ) -> osqp.OSQP:
        """A new OSQP workspace for this pattern (kept as ``self._solver``)."""
        cfg = self.config
        self._solver = solver = osqp.OSQP()
        solver.setup(
            P,
            q,
            A,
            lo,
            hi,
            eps_abs=cfg.eps_abs,
            eps_rel=cfg.eps_rel,
            max_iter=cfg.max_iter,
            polishing=cfg.polish,
            adaptive_rho=cfg.adaptive_rho,
            check_termination=cfg.check_termination,
            warm_starting=cfg.warm_start,
            verbose=False,
        )
        return solver
