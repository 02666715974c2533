"""A tracking-error supervisor: hand control to a fallback controller while the primary one
(e.g. a learned-model MPC) has lost the reference, and back once the robot is on it again.

A learned model is only right near its training data. Where the MPC drives the robot away from
it, the model's predictions, and with them the plans, get worse, and the loop can run away
(docs/notebook/2026-12-supervisor.md). The supervisor watches the joint position error
``max_j |q_j - q_ref_j|`` of every usable observation: above ``enter_error`` the fallback's
action is sent; after ``leave_steps`` steps in a row below ``leave_error`` the primary takes
over again. The mode is decided on the step's observation before anyone acts. The fallback acts at
every step, so that its own state (a PD's held observation, an inverse model's belief) stays
current; on the fallback's steps the primary only follows (``primary.follow(obs, reference,
valid, action)``: its state estimate takes in the observation and the action really sent, and it
plans nothing), so those steps cost the fallback's time and a filter update. A missing
observation keeps the current mode.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers.protocol import ReferenceWindow


@dataclass(frozen=True)
class SupervisorConfig:
    """Switching thresholds of :class:`Supervisor` (joint units, e.g. rad).

    Attributes:
        enter_error: hand over to the fallback when the largest joint position error exceeds
            this.
        leave_error: hand back when the error has stayed below this ...
        leave_steps: ... for this many control steps in a row.
    """

    enter_error: float = 0.03
    leave_error: float = 0.02
    leave_steps: int = 40

    def __post_init__(self) -> None:
        if not 0.0 < self.leave_error <= self.enter_error:
            raise ValueError(
                f"0 < leave_error <= enter_error expected, got leave {self.leave_error}, enter {self.enter_error}"
            )
        if self.leave_steps < 1:
            raise ValueError(f"leave_steps must be >= 1, got {self.leave_steps}")


class Supervisor:
    """A :class:`~controllers.protocol.Controller` that switches between two others.

    Args:
        primary: the controller in charge normally; besides ``act`` it must have
            ``follow(obs, reference, valid, action)``, called instead of ``act`` on the steps the
            fallback's action is sent (``acrkn_mpc.MPC`` has it: its belief is filtered and
            predicted with that action, and it plans from a fresh warm start when it takes over
            again).
        fallback: any controller (e.g. ``ComputedTorque.for_robot(robot)``).
        config: the switching thresholds.
        position_slice: where the joint positions sit in the observation (a robot's
            ``position_slice``); default: its first ``n_joints`` entries. They are compared with
            row 0 of the reference window.
    """

    def __init__(
        self, primary: Any, fallback: Any, config: SupervisorConfig | None = None, position_slice: slice | None = None
    ) -> None:
        if not callable(getattr(primary, "follow", None)):
            raise TypeError(
                f"the primary controller ({type(primary).__name__}) needs follow(obs, reference, valid, action)"
            )
        self.primary, self.fallback = primary, fallback
        self.config = config or SupervisorConfig()
        self.position_slice = position_slice
        self.lookahead = max(int(getattr(primary, "lookahead", 1)), int(getattr(fallback, "lookahead", 1)))
        self.reset()

    def reset(self) -> None:
        self.primary.reset()
        self.fallback.reset()
        self.in_fallback = False
        self.switches = 0
        self.fallback_steps = 0
        self._calm = 0
        self.diagnostics: dict[str, Any] = {}

    def act(self, obs: np.ndarray, reference: ReferenceWindow, valid: bool = True) -> np.ndarray:
        t0 = time.perf_counter()
        q_ref = np.asarray(reference.q, dtype=np.float64)[0]
        where = slice(0, q_ref.size) if self.position_slice is None else self.position_slice
        q = np.asarray(obs, dtype=np.float64)[where]
        if valid and np.isfinite(q).all():
            self._update_mode(float(np.max(np.abs(q - q_ref))))
        backup = np.asarray(self.fallback.act(obs, reference, valid), dtype=np.float64)
        if self.in_fallback:
            self.fallback_steps += 1
            self.primary.follow(obs, reference, valid, backup)
            action = backup
        else:
            action = np.asarray(self.primary.act(obs, reference, valid), dtype=np.float64)
        self.diagnostics = dict(getattr(self.primary, "diagnostics", {})) | {
            "solve_time_s": time.perf_counter() - t0,
            "supervisor_mode": "fallback" if self.in_fallback else "primary",
            "supervisor_switches": self.switches,
            "supervisor_fallback_steps": self.fallback_steps,
        }
        return action

    def _update_mode(self, error: float) -> None:
        c = self.config
        if not self.in_fallback:
            if error > c.enter_error:
                self.in_fallback, self._calm = True, 0
                self.switches += 1
            return
        self._calm = self._calm + 1 if error < c.leave_error else 0
        if self._calm >= c.leave_steps:
            self.in_fallback = False
