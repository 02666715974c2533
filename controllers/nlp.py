"""Reference NLP solver: the same problem as iLQR / QP-MPC, solved by CasADi + IPOPT.

Multiple shooting over ``x_1 .. x_T`` with the dynamics as equality constraints, the hard
action and rate bounds as variable bounds / linear constraints, and the soft output bounds with
explicit slacks ``s >= 0`` (``low - s <= y <= high + s``) costing ``rho1 s + rho2 s^2`` (this is
exactly the penalty the other solvers use). Slow; meant to measure how close the real-time
solvers get to the optimum.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from controllers.errors import ProblemError
from controllers.objective import check_problem, evaluate_cost, initial_guess, output_violation, project_actions
from controllers.problem import Bounds, MPCSolution, QuadraticCost, SolveStatus


@dataclass(frozen=True)
class NLPConfig:
    """IPOPT settings of :class:`CasadiNLP`.

    Attributes:
        tol: IPOPT ``tol``.
        max_iter: IPOPT ``max_iter``.
        print_level: IPOPT ``print_level`` (0 = silent).
    """

    tol: float = 1e-10
    max_iter: int = 1000
    print_level: int = 0


class CasadiNLP:
    """IPOPT on the MPC problem with CasADi dynamics.

    Args:
        step: ``casadi.Function`` (x (nx,), u (nu,)) -> x' (nx,).
        output: ``casadi.Function`` x (nx,) -> y (ny,).
        horizon: T.
        bounds: The same :class:`Bounds` as the other solvers.
        config: IPOPT settings.
    """

    def __init__(
        self,
        step: ca.Function,
        output: ca.Function,
        horizon: int,
        bounds: Bounds,
        config: NLPConfig | None = None,
    ) -> None:
        self.nx, self.nu = step.size1_in(0), step.size1_in(1)
        self.ny = output.size1_out(0)
        if bounds.action_dim != self.nu:
            raise ProblemError(f"bounds: expected {self.nu} actions, got {bounds.action_dim}")
        bounds.check_output_dim(self.ny)
        self.horizon, self.bounds = horizon, bounds
        self.config = config or NLPConfig()
        self._step, self._output = step, output
        self._build()

    def _build(self) -> None:
        T, nx, nu, ny = self.horizon, self.nx, self.nu, self.ny
        idx = self.bounds.soft_index
        ns = idx.size
        U, X, S = ca.SX.sym("U", nu, T), ca.SX.sym("X", nx, T), ca.SX.sym("S", ns, T)
        x0, uprev = ca.SX.sym("x0", nx), ca.SX.sym("uprev", nu)
        yref, yw = ca.SX.sym("yref", ny, T), ca.SX.sym("yw", ny, T)
        uref, uw, duw = ca.SX.sym("uref", nu, T), ca.SX.sym("uw", nu), ca.SX.sym("duw", nu)
        xprev = ca.horzcat(x0, X[:, : T - 1])
        defects = X - self._step.map(T)(xprev, U)
        Y = self._output.map(T)(X)  # (ny, T)
        dU = U - ca.horzcat(uprev, U[:, : T - 1])
        ey, eu = Y - yref, U - uref
        J = ca.sum1(ca.sum2(yw * ey**2)) + ca.sum1(ca.sum2(ca.repmat(uw, 1, T) * eu**2))
        J += ca.sum1(ca.sum2(ca.repmat(duw, 1, T) * dU**2))
        g = [ca.vec(defects)]
        if ns:
            b = self.bounds
            J += ca.sum1(ca.sum2(b.slack_linear * S + b.slack_quadratic * S**2))
            g += [ca.vec(Y[idx.tolist(), :] + S), ca.vec(Y[idx.tolist(), :] - S)]
        if self.bounds.rate_max is not None and T > 1:
            g += [ca.vec(dU[:, 1:])]
        w = ca.vertcat(ca.vec(U), ca.vec(X), ca.vec(S))
        p = ca.vertcat(x0, uprev, ca.vec(yref), ca.vec(yw), ca.vec(uref), uw, duw)
        opts: dict[str, Any] = {
            "ipopt.tol": self.config.tol,
            "ipopt.max_iter": self.config.max_iter,
            "ipopt.print_level": self.config.print_level,
            "ipopt.bound_relax_factor": 0.0,
            "ipopt.sb": "yes",
            "print_time": False,
        }
        nlp = {"x": w, "f": J, "g": ca.vertcat(*g), "p": p}
        self._solver = ca.nlpsol("mpc_nlp", "ipopt", nlp, opts)
        self._ns = ns

    def _constraint_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        T, nx, b, ns = self.horizon, self.nx, self.bounds, self._ns
        lo, hi = [np.zeros(T * nx)], [np.zeros(T * nx)]
        if ns:
            idx = b.soft_index
            low, high = b.output_range()
            lo += [np.tile(low[idx], T), np.full(T * ns, -np.inf)]
            hi += [np.full(T * ns, np.inf), np.tile(high[idx], T)]
        if b.rate_max is not None and T > 1:
            lo.append(np.tile(-b.rate_max, T - 1))
            hi.append(np.tile(b.rate_max, T - 1))
        return np.concatenate(lo), np.concatenate(hi)

    def _variable_bounds(self, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        T, nx, b = self.horizon, self.nx, self.bounds
        ulo, uhi = np.tile(b.action_low, (T, 1)), np.tile(b.action_high, (T, 1))
        ulo[0], uhi[0] = b.first_window(u_prev)
        lo = [ulo.ravel(), np.full(T * nx, -np.inf), np.zeros(T * self._ns)]
        hi = [uhi.ravel(), np.full(T * nx, np.inf), np.full(T * self._ns, np.inf)]
        return np.concatenate(lo), np.concatenate(hi)

    def solve(self, x0: np.ndarray, cost: QuadraticCost, warm_start: np.ndarray | None = None) -> MPCSolution:
        """Solve to IPOPT's tolerance.

        Args:
            x0: (nx,) initial state.
            cost: The cost of this solve.
            warm_start: (T, nu) initial action guess (rolled out for the state guess).

        Returns:
            :class:`MPCSolution`; ``cost`` is re-evaluated with the shared cost function,
            ``info["ipopt_objective"]`` is IPOPT's own value, ``info["ipopt_status"]`` its status.
        """
        t0 = time.perf_counter()
        T, nx, nu = self.horizon, self.nx, self.nu
        x0 = check_problem(x0, cost, self.bounds, nx, self.ny, T)
        us0 = initial_guess(cost, self.bounds, warm_start)
        xs0 = self._rollout(x0, us0)
        ys0 = np.array(self._output.map(T)(xs0[1:].T)).T
        s0 = output_violation(self.bounds, ys0) if self._ns else np.zeros((T, 0))
        w0 = np.concatenate([us0.ravel(), xs0[1:].ravel(), s0.ravel()])
        p = np.concatenate(
            [x0, cost.u_prev]
            + [a.ravel() for a in (cost.y_ref, cost.y_weight, cost.u_ref)]  # = vec of (d, T)
            + [cost.u_weight, cost.du_weight]
        )
        lbx, ubx = self._variable_bounds(cost.u_prev)
        lbg, ubg = self._constraint_bounds()
        res = self._solver(x0=w0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        stats = self._solver.stats()
        w = np.array(res["x"]).ravel()
        us = w[: T * nu].reshape(T, nu)  # vec of (nu, T) = time-major
        us = project_actions(self.bounds, us, cost.u_prev)
        xs = self._rollout(x0, us)
        ys = np.array(self._output.map(T)(xs[1:].T)).T
        J = float(evaluate_cost(cost, self.bounds, ys[None], us[None])[0])
        status = SolveStatus.CONVERGED if stats["success"] else SolveStatus.FAILED
        viol = output_violation(self.bounds, ys).max(initial=0.0) if self._ns else 0.0
        return MPCSolution(
            actions=us,
            states=xs,
            outputs=ys,
            cost=J,
            status=status,
            iterations=int(stats["iter_count"]),
            solve_time_s=time.perf_counter() - t0,
            output_violation=float(viol),
            info={"ipopt_objective": float(res["f"]), "ipopt_status": stats["return_status"]},
        )

    def _rollout(self, x0: np.ndarray, us: np.ndarray) -> np.ndarray:
        xs = [x0]
        for u in us:
            xs.append(np.array(self._step(xs[-1], u)).ravel())
        return np.stack(xs)
