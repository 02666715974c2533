"""The oracle MPC: the same MPC as :class:`acrkn_mpc.mpc.MPC`, on the true simulator dynamics.

The plan runs on the MuJoCo plant's full oracle state ``x = robot.sim_state() = [qpos, qvel,
act]`` with the plant's own step (``robot.step_sim_state``, a scratch ``MjData``) and its own
Jacobians (``robot.linearize``: ``mjd_transitionFD`` chained over one control period); the
outputs are the observation ``y = C x`` (``robot.state_to_obs`` / ``robot.obs_jacobian``). It
reads the true state every step instead of filtering observations: it is the limit a learned
model can approach (docs/evaluation.md).

The same loop as :class:`~acrkn_mpc.mpc.MPC` (:class:`controllers.RecedingHorizonMPC`), with the
same cost (:func:`~acrkn_mpc.mpc.tracking_cost` of the same :class:`~acrkn_mpc.mpc.MPCConfig`
weights) and solvers; only the state estimator (the plant's true state) and the cold guess (the
fallback controller's action held) differ.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from acrkn_mpc.mpc import MPCConfig, action_bounds, config_with, make_solver, tracking_cost
from controllers import PD, Controller, NumpyDynamics, RecedingHorizonMPC, ReferenceWindow, WarmStart
from sim.protocol import OracleRobot


class SimulatorDynamics(NumpyDynamics):
    """A MuJoCo plant as :class:`controllers.Dynamics` on its oracle state (numpy throughout).

    ``step`` steps each row with ``robot.step_sim_state`` (stateless: a scratch
    ``MjData``; the real plant's data are not touched), ``linearize`` uses ``robot.linearize``
    per horizon step, the output map is the linear ``obs = C x``.

    Args:
        robot: a plant from ``sim.make_robot`` (a :class:`sim.OracleRobot`).
    """

    def __init__(self, robot: OracleRobot) -> None:
        self.robot = robot
        self._C = np.asarray(robot.obs_jacobian(), dtype=np.float64)  # (d_o, nx)
        NumpyDynamics.__init__(
            self,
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


class TrueState:
    """The oracle's state estimator: the plant's true state ``robot.sim_state()``, always ready.

    :meth:`state` snapshots the plant's full state (``robot.get_state()``) and :meth:`applied`
    restores it if planning changed it (reported as ``plant_state_restored``): the planner must
    never move the plant it controls.
    """

    def __init__(self, robot: OracleRobot, initial_action: np.ndarray) -> None:
        self.robot, self.initial_action = robot, np.asarray(initial_action, dtype=np.float64)
        self.ready = True
        self.reset()

    def reset(self) -> None:
        self.last_action = self.initial_action.copy()
        self._snapshot: np.ndarray | None = None
        self.restored = False

    def update(self, obs: np.ndarray, valid: bool) -> None:
        """The observation is not needed (only the fallback controller reads it)."""

    def state(self) -> np.ndarray:
        self._snapshot = self.robot.get_state()
        return np.asarray(self.robot.sim_state(), dtype=np.float64)

    def applied(self, action: np.ndarray) -> None:
        self.restore()
        self.last_action = np.asarray(action, dtype=np.float64).copy()

    def restore(self) -> None:
        """Put the plant back to the snapshot of :meth:`state` if planning changed it (once)."""
        snapshot, self._snapshot = self._snapshot, None
        self.restored = False
        if snapshot is not None and not np.array_equal(self.robot.get_state(), snapshot):
            self.robot.set_state(snapshot)
            self.restored = True

    def report(self) -> dict[str, Any]:
        return {"plant_state_restored": self.restored}


class OracleMPC(RecedingHorizonMPC):
    """MPC on the true simulator (a ``Controller``; ``from acrkn_mpc.oracle import OracleMPC``).

    Each :meth:`act` plans from the true oracle state ``robot.sim_state()`` (the observation is
    only read by the fallback controller), warm-started from the shifted previous plan; the
    first step, and every step with ``warm_start="none"``, start from the fallback controller's
    action held over the horizon. The Jacobians are the simulator's
    (``robot.linearize(smooth=True)``: exact, except that a command map with flat parts, the
    hydraulic valve's deadzone, gets its outer slope, or a plan resting inside it would never
    leave).

    Differences to :class:`~acrkn_mpc.mpc.MPC`: there is no inverse head, so
    ``warm_start="inverse"`` (the config default) means "shift", and ``effort_reference`` must be
    "zero"; ``time_budget_s=None`` means no budget (the oracle measures the achievable tracking,
    not real-time speed).

    Args:
        robot: the plant (``sim.make_robot``), the one the closed loop steps.
        horizon, solver: shortcuts for the :class:`MPCConfig` fields.
        config: full settings (``horizon``/``solver`` override it when given).
        fallback: a controller used for the cold-start guess and when a solve fails without a
            previous plan; default ``controllers.PD.for_robot(robot)``.
    """

    def __init__(
        self,
        robot: OracleRobot,
        horizon: int | None = None,
        solver: str | None = None,
        config: MPCConfig | None = None,
        fallback: Controller | None = None,
    ) -> None:
        self.config = c = config_with(config or MPCConfig(), horizon=horizon or None, solver=solver or None)
        if c.effort_reference != "zero":
            raise ValueError(
                f"the oracle has no inverse head: effort_reference={c.effort_reference!r} needs one "
                "(plan with effort_reference='zero')"
            )
        self.robot = robot
        self.low = np.asarray(robot.action_low, dtype=np.float64).copy()
        self.high = np.asarray(robot.action_high, dtype=np.float64).copy()
        self.dynamics = SimulatorDynamics(robot)
        bounds = action_bounds(c, self.low, self.high)
        self.true_state = TrueState(robot, (self.low + self.high) / 2)
        super().__init__(
            self.true_state,
            make_solver(c, self.dynamics, bounds),
            tracking_cost(c, self.dynamics.output_dim, self.low, self.high),
            bounds,
            self.dynamics.output_dim,
            c.horizon,
            WarmStart(self.held_fallback, shift=c.warm_start != "none"),
            fallback=fallback if fallback is not None else PD.for_robot(robot),
        )

    def act(self, obs: np.ndarray, reference: ReferenceWindow, valid: bool = True) -> np.ndarray:
        """As :meth:`controllers.RecedingHorizonMPC.act`; the plant is restored even when the
        solve raises."""
        try:
            return super().act(obs, reference, valid)
        finally:
            self.true_state.restore()  # (a no-op once the step has applied its action)

    @classmethod
    def for_robot(cls, robot: OracleRobot, **kwargs: Any) -> OracleMPC:
        """The oracle MPC of ``robot`` (keyword arguments as in the constructor)."""
        return cls(robot, **kwargs)
