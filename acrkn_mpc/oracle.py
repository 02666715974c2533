"""The oracle MPC: the same MPC as :class:`acrkn_mpc.mpc.MPC`, on the true simulator dynamics.

The plan runs on the MuJoCo plant's full oracle state ``x = robot.sim_state() = [qpos, qvel,
act]`` with the plant's own step (``robot.step_sim_state``, a scratch ``MjData``) and its own
Jacobians (``robot.linearize``: ``mjd_transitionFD`` chained over one control period); the
outputs are the observation ``y = C x`` (``robot.state_to_obs`` / ``robot.obs_jacobian``). It
reads the true state every step instead of filtering observations: it is the limit a learned
model can approach (``../shared/docs/evaluation.md``, section 2).

Same cost (:func:`tracking_cost`, the formula of ``MPC._make_cost`` with the same
:class:`~acrkn_mpc.mpc.MPCConfig` weights), same solvers, same receding-horizon fallback.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from acrkn_mpc.mpc import MPCConfig, action_bounds, horizon_reference, solution_diagnostics, tracking_cost
from controllers import (
    ILQR,
    OSQPMPC,
    PD,
    ILQRConfig,
    MPCSolution,
    NumpyDynamics,
    QPConfig,
    RecedingHorizon,
)


class SimulatorDynamics(NumpyDynamics):
    """A MuJoCo plant as :class:`controllers.Dynamics` on its oracle state (numpy throughout).

    ``step_numpy`` steps each row with ``robot.step_sim_state`` (stateless: a scratch
    ``MjData``; the real plant's data are not touched), ``linearize`` uses ``robot.linearize``
    per horizon step, the output map is the linear ``obs = C x``.

    Args:
        robot: a plant from ``sim.make_robot`` (anything with the oracle hooks of docs/design.md).
    """

    def __init__(self, robot: Any) -> None:
        self.robot = robot
        self._C = np.asarray(robot.obs_jacobian(), dtype=np.float64)  # (d_o, nx)
        super().__init__(
            self._step_rows,
            self._outputs,
            int(robot.state_dim),
            int(robot.act_dim),
            int(robot.obs_dim),
            jacobian_fn=self._jacobians,
            output_jacobian_fn=self._output_jacobians,
        )

    def _step_rows(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``(B, nx), (B, nu) -> (B, nx)``; a row with a non-finite state or action gives NaN."""
        x, u = np.atleast_2d(x), np.atleast_2d(u)
        out = np.full(x.shape, np.nan)
        for i in range(x.shape[0]):
            if np.isfinite(x[i]).all() and np.isfinite(u[i]).all():
                out[i] = self.robot.step_sim_state(x[i], u[i])
        return out

    def _outputs(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x, dtype=np.float64) @ self._C.T

    def _jacobians(self, xs: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``A (T, nx, nx)``, ``B (T, nx, nu)`` at ``xs (T, nx)``, ``us (T, nu)``."""
        T, nx, nu = us.shape[0], self.state_dim, self.action_dim
        A, B = np.full((T, nx, nx), np.nan), np.full((T, nx, nu), np.nan)
        for k in range(T):
            if np.isfinite(xs[k]).all() and np.isfinite(us[k]).all():
                A[k], B[k] = self.robot.linearize(xs[k], us[k], smooth=True)
        return A, B

    def _output_jacobians(self, xs: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self._C, (xs.shape[0], *self._C.shape)).copy()


class OracleMPC:
    """MPC on the true simulator (a ``Controller``; ``from acrkn_mpc.oracle import OracleMPC``).

    Each :meth:`act` reads the true oracle state ``robot.sim_state()`` (the observation is not
    used, except by the fallback controller), builds the cost of :func:`tracking_cost` on the
    reference window, solves warm-started from the shifted previous plan (the first step, and
    every step with ``warm_start="none"``, start from the fallback controller's action held
    over the horizon), and sends the first action through :class:`controllers.RecedingHorizon`
    (finite, inside ``robot.action_low/high``). The plant's full state (``robot.get_state()``)
    is checked after planning and restored if anything changed it.

    The Jacobians are the simulator's (``robot.linearize(smooth=True)``: exact, except that a
    command map with flat parts, the hydraulic valve's deadzone, gets its outer slope, or a plan
    resting inside it would never leave).

    Differences to :class:`~acrkn_mpc.mpc.MPC`: there is no inverse head, so
    ``warm_start="inverse"`` (the config default) means "shift", and ``effort_reference`` must
    be "zero" (the default; "inverse" is an error); ``time_budget_s=None`` means
    no budget (the oracle measures the achievable tracking, not real-time speed: one
    simulator linearisation costs milliseconds per horizon step).

    Args:
        robot: the plant (``sim.make_robot``), the one the closed loop steps.
        horizon, solver: shortcuts for the :class:`MPCConfig` fields.
        config: full settings (``horizon``/``solver`` override it when given).
        fallback: a controller used for the cold-start guess and when a solve fails without a
            previous plan; default ``controllers.PD.for_robot(robot)``.
    """

    def __init__(
        self,
        robot: Any,
        horizon: int | None = None,
        solver: str | None = None,
        config: MPCConfig | None = None,
        fallback: Any = None,
    ) -> None:
        base = config or MPCConfig()
        overrides = {k: v for k, v in (("horizon", horizon), ("solver", solver)) if v}
        self.config = MPCConfig(**{**base.__dict__, **overrides})
        if self.config.effort_reference != "zero":
            raise ValueError(
                f"the oracle has no inverse head: effort_reference={self.config.effort_reference!r} needs one "
                "(plan with effort_reference='zero')"
            )
        self.robot = robot
        self.low = np.asarray(robot.action_low, dtype=np.float64).copy()
        self.high = np.asarray(robot.action_high, dtype=np.float64).copy()
        self.dynamics = SimulatorDynamics(robot)
        self.fallback = fallback if fallback is not None else PD.for_robot(robot)
        self.lookahead = self.config.horizon
        self.bounds = action_bounds(self.config, self.low, self.high)
        self.cost = tracking_cost(self.config, self.dynamics.output_dim, self.low, self.high)
        self.solver = self._make_solver()
        self.receding = RecedingHorizon(self.bounds, self._fallback_action, deadline_s=None)
        self.diagnostics: dict[str, Any] = {}
        self.reset()

    @classmethod
    def for_robot(cls, robot: Any, **kwargs: Any) -> OracleMPC:
        """The oracle MPC of ``robot`` (keyword arguments as in the constructor)."""
        return cls(robot, **kwargs)

    def _make_solver(self):
        c = self.config
        if c.solver == "ilqr":
            il = ILQRConfig(max_iterations=c.max_iterations, time_budget_s=c.time_budget_s)
            return ILQR(self.dynamics, c.horizon, self.bounds, il)
        qp = QPConfig(sqp_iterations=c.sqp_iterations, max_iter=c.qp_max_iterations, time_budget_s=c.time_budget_s)
        return OSQPMPC(self.dynamics, c.horizon, self.bounds, qp)

    def reset(self) -> None:
        """Forget the plan, the last action and the fallback's state."""
        self.solver.reset()
        self.receding.reset()
        if hasattr(self.fallback, "reset"):
            self.fallback.reset()
        self._plan: np.ndarray | None = None
        self._last_action = (self.low + self.high) / 2
        self._obs, self._ref, self._valid = None, None, True
        self._fallback_cache: np.ndarray | None = None
        self.diagnostics = {}

    def _fallback_action(self) -> np.ndarray:
        if self._fallback_cache is None:
            if self._obs is None:
                return self._last_action.copy()
            self._fallback_cache = np.asarray(self.fallback.act(self._obs, self._ref, self._valid), dtype=np.float64)
        return self._fallback_cache

    def _guess(self) -> np.ndarray:
        H = self.config.horizon
        if self.config.warm_start != "none" and self._plan is not None:
            return np.concatenate([self._plan[1:], self._plan[-1:]], axis=0)
        fb = self._fallback_action()
        first = np.clip(np.where(np.isfinite(fb), fb, 0.0), self.low, self.high)
        return np.broadcast_to(first, (H, self.low.size)).copy()

    def act(self, obs: np.ndarray, reference: Any, valid: bool = True) -> np.ndarray:
        """The action ``(d_a,)`` for a reference window with ``q, qd`` of shape
        ``(horizon + 1, n_joints)``; ``obs (d_o,)`` only feeds the fallback controller."""
        t0 = time.perf_counter()
        self._obs, self._ref, self._valid = obs, reference, valid
        self._fallback_cache = None
        robot, H = self.robot, self.config.horizon
        snapshot = robot.get_state()
        x0 = np.asarray(robot.sim_state(), dtype=np.float64)
        ref_obs = horizon_reference(reference, self.dynamics.output_dim, H)
        guess = self._guess()
        cost = self.cost.build(ref_obs, u_prev=self._last_action)
        try:
            action, sol = self.receding.step(lambda: self.solver.solve(x0, cost, warm_start=guess))
        finally:
            restored = not np.array_equal(robot.get_state(), snapshot)
            if restored:
                robot.set_state(snapshot)
        if sol is not None and sol.status.ok:
            self._plan = sol.actions
        self._last_action = action
        self._record(sol, t0, restored)
        return action

    def _record(self, sol: MPCSolution | None, t0: float, restored: bool) -> None:
        self.diagnostics = solution_diagnostics(sol, t0) | {"plant_state_restored": restored}
