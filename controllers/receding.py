"""Receding-horizon helpers: shift a plan, and fall back when a solve fails."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from controllers.errors import ControllerError
from controllers.problem import Bounds, MPCSolution, SolveStatus


def shift_plan(actions: np.ndarray) -> np.ndarray:
    """Drop the first action and repeat the last one.

    Args:
        actions: (T, nu) or (T+1, nx) plan (any per-step array).

    Returns:
        Same-shape array ``[a_1, ..., a_{T-1}, a_{T-1}]``.
    """
    actions = np.asarray(actions)
    return np.concatenate([actions[1:], actions[-1:]], axis=0)


class RecedingHorizon:
    """Runs one solve per control step and decides what to send when it fails.

    Order of preference: the solver's plan when its status is ok (converged, max_iterations,
    time_budget: an anytime solver's best plan so far) and the solve met ``deadline_s``; else
    the previous plan shifted by one step ("fallback_shifted_plan"); else the fallback
    controller's action ("failed_fallback"). A :class:`ControllerError` raised by the solve
    (e.g. a NaN state) is caught and treated as a failed solve; its message lands in
    ``info["error"]``. The action sent is always finite and inside ``bounds``.

    Args:
        bounds: Actuator bounds (the final guard).
        fallback: ``() -> (nu,)`` action of the fallback controller (e.g. a PD's act).
        deadline_s: Longest acceptable solve time (s), e.g. the control period; None = any.
    """

    def __init__(
        self,
        bounds: Bounds,
        fallback: Callable[[], np.ndarray],
        deadline_s: float | None = None,
    ) -> None:
        self.bounds, self.fallback, self.deadline_s = bounds, fallback, deadline_s
        self.previous: MPCSolution | None = None

    def reset(self) -> None:
        self.previous = None

    def step(self, solve: Callable[[], MPCSolution]) -> tuple[np.ndarray, MPCSolution | None]:
        """Run ``solve`` and pick the action to send.

        Args:
            solve: ``() -> MPCSolution`` for the current step (e.g. ``lambda: mpc.step(x, c)``).

        Returns:
            ``(action (nu,), solution)``; the solution's status says which source was used.
        """
        t0 = time.perf_counter()
        error, sol = "", None
        try:
            sol = solve()
        except ControllerError as err:
            error = str(err)
        late = self.deadline_s is not None and time.perf_counter() - t0 > self.deadline_s
        if sol is not None and sol.status.ok and not late and self._usable(sol.actions):
            self.previous = sol
            return self._guard(sol.first_action), sol
        reason = error or ("over_deadline" if late else f"status {sol.status.value if sol else ''}")
        elapsed = time.perf_counter() - t0
        if self.previous is not None:
            shifted = replace(
                self.previous,
                actions=shift_plan(self.previous.actions),
                states=shift_plan(self.previous.states),
                outputs=shift_plan(self.previous.outputs),
                status=SolveStatus.FALLBACK_SHIFTED_PLAN,
                solve_time_s=elapsed,
                info={"reason": reason},
            )
            self.previous = shifted
            return self._guard(shifted.first_action), shifted
        action = self._guard(np.asarray(self.fallback(), dtype=np.float64))
        return action, _fallback_solution(action, elapsed, reason)

    def _usable(self, actions: np.ndarray) -> bool:
        b = self.bounds
        return bool(np.isfinite(actions).all() and (actions >= b.action_low).all() and (actions <= b.action_high).all())

    def _guard(self, action: np.ndarray) -> np.ndarray:
        action = np.where(np.isfinite(action), action, 0.0)
        return np.clip(action, self.bounds.action_low, self.bounds.action_high)


def _fallback_solution(action: np.ndarray, elapsed: float, reason: str) -> MPCSolution:
    return MPCSolution(
        actions=action[None],
        states=np.zeros((0, 0)),
        outputs=np.zeros((0, 0)),
        cost=float("inf"),
        status=SolveStatus.FAILED_FALLBACK,
        iterations=0,
        solve_time_s=elapsed,
        info={"reason": reason},
    )
