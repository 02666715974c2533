"""The receding-horizon loop: one controller built from a state estimator, a cost, a solver and
a fallback (:class:`RecedingHorizonMPC`), the fallback policy of a step (:class:`RecedingHorizon`)
and the shift of a plan."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from types import SimpleNamespace
from typing import Any, Protocol

import numpy as np

from controllers.errors import ControllerError, ProblemError
from controllers.problem import Bounds, MPCSolution, QuadraticCost, SolveStatus, TrackingCost
from controllers.protocol import (
    Controller,
    ObservationRange,
    ReferenceWindow,
    check_plausible_reference,
    checked_reference,
)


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
    ``info["reason"]``. The action sent is always finite and inside ``bounds``.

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

    def step(
        self, solve: Callable[[], MPCSolution], u_prev: np.ndarray | None = None
    ) -> tuple[np.ndarray, MPCSolution | None]:
        """Run ``solve`` and pick the action to send.

        Args:
            solve: ``() -> MPCSolution`` for the current step (e.g. ``lambda: solver.solve(x0, cost, guess)``).
            u_prev: the action applied last; with a rate bound the action sent is kept inside its
                rate window too, whichever source it came from (plan, shifted plan, fallback).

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
            return self._guard(sol.first_action, u_prev), sol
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
            return self._guard(shifted.first_action, u_prev), shifted
        action = self._guard(np.asarray(self.fallback(), dtype=np.float64), u_prev)
        return action, _fallback_solution(action, elapsed, reason)

    def _usable(self, actions: np.ndarray) -> bool:
        b = self.bounds
        return bool(np.isfinite(actions).all() and (actions >= b.action_low).all() and (actions <= b.action_high).all())

    def _guard(self, action: np.ndarray, u_prev: np.ndarray | None = None) -> np.ndarray:
        action = np.where(np.isfinite(action), action, 0.0)
        if u_prev is not None and self.bounds.rate_max is not None:
            low, high = self.bounds.first_window(u_prev)
            return np.clip(action, low, high)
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


def reference_outputs(q: np.ndarray, qd: np.ndarray, output_dim: int) -> np.ndarray:
    """The outputs ``(L, ny)`` a reference ``q, qd (L, n)`` asks for: ``[q, qd]`` when the outputs
    are positions and velocities (``ny = 2n``), ``q`` when positions only (``ny = n``).

    Raises:
        ProblemError: ``output_dim`` is neither (e.g. a model of another robot).
    """
    n = q.shape[-1]
    if output_dim == 2 * n:
        return np.concatenate([q, qd], axis=-1)
    if output_dim == n:
        return np.asarray(q)
    raise ProblemError(f"a model with {output_dim} observations does not match a {n}-joint reference")


def horizon_reference(reference: ReferenceWindow, output_dim: int, horizon: int) -> np.ndarray:
    """The output reference ``(H, ny)`` for ``y_1 .. y_H`` from a reference window (rows 1..H,
    padded by repeating the last row)."""
    ref = reference_outputs(np.asarray(reference.q), np.asarray(reference.qd), output_dim)
    pad = np.repeat(ref[-1:], max(0, horizon + 1 - len(ref)), 0)
    return np.concatenate([ref, pad])[1 : horizon + 1]


class StateEstimator(Protocol):
    """Where a :class:`RecedingHorizonMPC` gets its initial state (a filter, or the true state).

    ``update`` takes each observation in, ``state`` is the planning state ``x0 (nx,)`` once
    ``ready``, ``applied`` records the action sent (it becomes ``last_action``, the rate term's
    ``u_prev``), ``report`` is merged into the controller's diagnostics.
    """

    last_action: np.ndarray

    @property
    def ready(self) -> bool: ...

    def reset(self) -> None: ...

    def update(self, obs: np.ndarray, valid: bool) -> None: ...

    def state(self) -> np.ndarray: ...

    def applied(self, action: np.ndarray) -> None: ...

    def report(self) -> dict[str, Any]: ...


class Solver(Protocol):
    """What the loop calls: one solve from ``x0`` warm-started at an action guess (ILQR, OSQPMPC)."""

    def reset(self) -> None: ...

    def solve(self, x0: np.ndarray, cost: QuadraticCost, warm_start: np.ndarray | None = None) -> MPCSolution: ...


class EffortReference(Protocol):
    """The effort term's ``u_ref (H, nu)`` along the reference, advanced once per control step.

    ``advance`` gets the window's rows :class:`RecedingHorizonMPC` checked (finite ``q``, ``qd``,
    ``qdd`` of ``1 .. horizon + 1`` rows each, the same count for all three): a shorter window
    than it reads is to be padded with its last row, as the loop pads the output reference, so
    that nothing fails after the estimator took the observation in.
    """

    def reset(self) -> None: ...

    def advance(self, reference: ReferenceWindow) -> np.ndarray: ...


@dataclass(frozen=True)
class WarmStart:
    """How a step's action guess is made.

    Attributes:
        cold: ``y_ref (H, ny) -> (H, nu)``: the guess with no plan to shift (first step, after a
            fallback controller acted, and every step when ``shift`` is False).
        shift: warm-start from the previous plan shifted by one step when there is one.
        cold_on_jump: a cold guess also after a reference jump.
    """

    cold: Callable[[np.ndarray], np.ndarray]
    shift: bool = True
    cold_on_jump: bool = False


class RecedingHorizonMPC:
    """The receding-horizon controller (a ``Controller``): estimator, cost, solver, fallback.

    Each :meth:`act`: take the observation into the estimator; before the estimator is ready,
    hold its last action (status ``"no_observation"``); else build the tracking cost on the
    reference window, guess the actions (:class:`WarmStart`), solve, and send the first action
    through :class:`RecedingHorizon` (the shifted previous plan, then the fallback when a solve
    fails). The action is always finite and inside the bounds; :attr:`diagnostics` says what
    happened (``solve_time_s``, ``status``, ``iterations``, ``cost``, ``predicted_outputs``,
    ``timing``, ``reference_jump`` and the estimator's report).

    Args:
        estimator: the initial state of each plan.
        solver: the optimiser (``solve(x0, cost, warm_start)``).
        weights: the tracking-cost weights (built on each step's reference).
        bounds: the hard action (and rate) bounds, the final guard.
        output_dim: ny, the outputs the reference is read into.
        horizon: H, planned steps (the reference window has ``H + 1`` rows).
        warm_start: the guess policy.
        fallback: a controller acting when a solve fails with no plan to shift (None: hold
            the estimator's last action).
        effort_reference: optional ``u_ref`` source for the effort term.
        jump_threshold: a reference step larger than this (output units) counts as a jump.
        reference_range: the plausible observation range ``(low, high)`` (``2 n_joints`` or
            ``n_joints`` entries, :func:`controllers.check_plausible_reference`): a reference row
            outside it is a ``ProblemError`` before anything moves (a learned model fed an absurd
            finite row overflows; e.g. the inverse effort reference's chain); None: finiteness only.
    """

    def __init__(
        self,
        estimator: StateEstimator,
        solver: Solver,
        weights: TrackingCost,
        bounds: Bounds,
        output_dim: int,
        horizon: int,
        warm_start: WarmStart,
        fallback: Controller | None = None,
        effort_reference: EffortReference | None = None,
        jump_threshold: float = np.inf,
        reference_range: ObservationRange | None = None,
    ) -> None:
        self.estimator, self.solver, self.weights, self.bounds = estimator, solver, weights, bounds
        self.reference_range = reference_range
        self.output_dim, self.horizon, self.lookahead = int(output_dim), int(horizon), int(horizon)
        self.warm_start, self.fallback, self.effort_reference = warm_start, fallback, effort_reference
        self.jump_threshold = float(jump_threshold)
        self.receding = RecedingHorizon(bounds, self._fallback_action)
        self.diagnostics: dict[str, Any] = {}
        self.reset()

    def reset(self) -> None:
        """Forget the plan, the belief, the last action and the fallback's state."""
        self.estimator.reset()
        self.solver.reset()
        self.receding.reset()
        for part in (self.effort_reference, self.fallback):
            if part is not None:
                part.reset()
        self._last_ref: np.ndarray | None = None
        self._obs: np.ndarray | None = None
        self._ref: ReferenceWindow | None = None
        self._valid = True
        self._fallback_cache: np.ndarray | None = None
        self.diagnostics = {}

    def act(self, obs: np.ndarray, reference: ReferenceWindow, valid: bool = True) -> np.ndarray:
        """The action ``(nu,)`` for the observation ``(d_o,)`` and a reference window with
        ``q, qd, qdd`` of shape ``(horizon + 1, n_joints)`` (a shorter one is padded with its last
        row); a NaN / inf in the rows read, or a row outside :attr:`reference_range`, is a
        ``ProblemError``, raised before any state moves."""
        t0 = time.perf_counter()
        y_ref, jump, window = self._take_in(obs, reference, valid)
        u_ref = None if self.effort_reference is None else self.effort_reference.advance(window)
        est = self.estimator
        if not est.ready:  # nothing to plan from yet: hold what the estimator assumes
            self._report(None, t0, False, status="no_observation")
            return est.last_action.copy()
        x0 = est.state()
        guess = self._guess(y_ref, jump)
        cost = self.weights.build(y_ref, u_prev=est.last_action, u_ref=u_ref)
        action, sol = self.receding.step(lambda: self.solver.solve(x0, cost, warm_start=guess), est.last_action)
        est.applied(action)
        self._report(sol, t0, jump)
        return action

    def follow(self, obs: np.ndarray, reference: ReferenceWindow, valid: bool, action: np.ndarray) -> None:
        """A control step on which another controller acts (a :class:`~controllers.Supervisor`'s
        fallback), in place of :meth:`act`: the observation goes into the estimator, ``action``
        (the one sent) becomes the last action, nothing is planned, and the next :meth:`act`
        starts from a cold guess instead of a stale plan."""
        t0 = time.perf_counter()
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != self.bounds.action_low.shape or not np.isfinite(action).all():
            raise ProblemError(f"follow needs a finite action of shape {self.bounds.action_low.shape}, got {action}")
        _, _, window = self._take_in(obs, reference, valid)
        if self.effort_reference is not None:  # it runs along the reference one step per control step
            self.effort_reference.advance(window)
        self.estimator.applied(action)
        self.receding.previous = None
        self._report(None, t0, False, status="followed")

    def _take_in(
        self, obs: np.ndarray, reference: ReferenceWindow, valid: bool
    ) -> tuple[np.ndarray, bool, SimpleNamespace]:
        """Give the observation to the estimator; the horizon's output reference, whether it
        jumped since the last step, and the checked rows of the window (``q``, ``qd``, ``qdd``,
        what the effort reference reads).

        Raises:
            ProblemError: the window's ``q``, ``qd`` or ``qdd`` is not ``(rows, n_joints)`` or has
                NaN / inf in the rows the horizon reads (:func:`controllers.checked_reference`), a
                row outside :attr:`reference_range`, or columns that do not match the outputs;
                all checked before the estimator or anything else moves.
        """
        who = type(self).__name__
        rows = checked_reference(reference, self._rows_read(reference), None, who)
        check_plausible_reference(rows, self.reference_range, who)
        window = SimpleNamespace(**rows)
        H = self.horizon
        y_ref = horizon_reference(window, self.output_dim, H)  # (the rows checked)
        self._obs, self._ref, self._valid = obs, reference, valid
        self._fallback_cache = None
        self.estimator.update(obs, valid)
        last = self._last_ref
        jump = last is not None and float(np.max(np.abs(y_ref[0] - last))) > self.jump_threshold
        self._last_ref = y_ref[1] if H > 1 else y_ref[0]
        return y_ref, jump, window

    def _rows_read(self, reference: ReferenceWindow) -> int:
        """The window rows the horizon reads: ``horizon + 1``, or all of a shorter window (padded
        with its last row); 1 where ``q`` has no rows to count (``checked_reference`` says why)."""
        q: Any = getattr(reference, "q", None)
        try:
            shape = np.shape(q)
        except (TypeError, ValueError):  # (e.g. ragged rows)
            return 1
        return max(1, min(self.horizon + 1, shape[0])) if shape else 1

    def _guess(self, y_ref: np.ndarray, jump: bool) -> np.ndarray:
        ws, previous = self.warm_start, self.receding.previous  # (already shifted after a fallback)
        if ws.shift and previous is not None and not (jump and ws.cold_on_jump):
            return shift_plan(previous.actions)
        return ws.cold(y_ref)

    def _fallback_action(self) -> np.ndarray:
        """The fallback controller's action for this step (computed once), or the last action."""
        if self.fallback is None or self._obs is None or self._ref is None:  # (set together by _take_in)
            return self.estimator.last_action.copy()
        if self._fallback_cache is None:
            self._fallback_cache = np.asarray(self.fallback.act(self._obs, self._ref, self._valid), dtype=np.float64)
        return self._fallback_cache

    def held_fallback(self, y_ref: np.ndarray) -> np.ndarray:
        """A cold guess: the fallback's action for this step (finite, clipped) over the horizon."""
        fb = self._fallback_action()
        first = np.clip(np.where(np.isfinite(fb), fb, 0.0), self.bounds.action_low, self.bounds.action_high)
        return np.broadcast_to(first, (self.horizon, first.size)).copy()

    def held_action(self, y_ref: np.ndarray) -> np.ndarray:
        """A cold guess: the last action over the horizon."""
        last = self.estimator.last_action
        return np.broadcast_to(last, (self.horizon, last.size)).copy()

    def _report(self, sol: MPCSolution | None, t0: float, jump: bool, status: str | None = None) -> None:
        self.diagnostics = {
            "solve_time_s": time.perf_counter() - t0,
            "status": status if sol is None else sol.status.value,
            "iterations": None if sol is None else sol.iterations,
            "cost": None if sol is None else float(sol.cost),
            "predicted_outputs": None if sol is None else sol.outputs,
            # the plan's largest predicted soft output-bound violation (output units; 0 without bounds)
            "output_violation": None if sol is None else float(sol.output_violation),
            # the solver's own time split, e.g. linearize_s / backward_s / forward_s for iLQR
            "timing": {} if sol is None else {k: v for k, v in sol.info.items() if k.endswith("_s")},
            "reference_jump": jump,
            **self.estimator.report(),
        }
