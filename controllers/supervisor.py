"""A tracking-error supervisor: hand control to a fallback controller while the primary one
(e.g. a learned-model MPC) has lost the reference, and back once the robot is on it again.

A learned model is only right near its training data. Where the MPC drives the robot away from
it, the model's predictions, and with them the plans, get worse, and the loop can run away
(docs/notebook/2026-12-supervisor.md). The supervisor watches the joint position error
``max_j |q_j - q_ref_j|`` of every usable observation: above ``enter_error`` the fallback's
action is sent; after ``leave_steps`` steps in a row below ``leave_error`` the primary takes
over again. Optionally it also hands over when the learned model's own consistency monitor flags
a mismatch (``on_mismatch``). A fallback that tracks worse than the plan it replaced (its mean
error over ``fallback_patience`` steps not below the error at the switch: e.g. computed torque on
a plant its rigid-body model gets wrong) hands back and is then distrusted. The mode is decided
on the step's observation before anyone acts. The fallback acts at
every step, so that its own state (a PD's held observation, an inverse model's belief) stays
current; on the fallback's steps the primary only follows (``primary.follow(obs, reference,
valid, action)``: its state estimate takes in the observation and the action really sent, and it
plans nothing), so those steps cost the fallback's time and a filter update. A missing
observation keeps the current mode (unless most recent ones were missing: then the primary acts,
``max_missing_share``), and so does one that is not plausible (an entry outside the
declared observation range, :func:`controllers.plausible_observation`): a sensor fault must not
switch controllers. Row 0 of the reference window is checked
(:func:`controllers.checked_reference`) before anything moves, and so is that the observation is
an array of numbers (else ``controllers.ProblemError``, a ``ValueError``).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers.errors import ProblemError
from controllers.protocol import (
    ObservationRange,
    ReferenceWindow,
    checked_reference,
    observation_range,
    plausible_observation,
)

# Missing observations in a row, in units of ``missing_window``, that make a blackout rather than
# dropout: at 80 % random dropout a run of 20 missing samples comes every ~100 steps, one of 100
# practically never (0.8^100 = 2e-10).
BLACKOUT_WINDOWS = 5


@dataclass(frozen=True)
class SupervisorConfig:
    """Switching thresholds of :class:`Supervisor` (joint units, e.g. rad).

    Attributes:
        enter_error: hand over to the fallback when the largest joint position error exceeds
            this.
        leave_error: hand back when the error has stayed below this ...
        leave_steps: ... for this many control steps in a row.
        on_mismatch: also hand over when the primary's diagnostics (of its last step) say
            ``model_mismatch`` (the learned model's consistency monitor, ``acrkn_mpc.monitor``),
            before the tracking error has grown; handing back then also waits for the flag to clear.
        fallback_patience: a fallback whose mean error over its first ``fallback_patience``
            steps (and every later stretch as long) is not below the error at the switch tracks
            worse than the plan it replaced: control goes back to the primary, and from then on
            (until :meth:`Supervisor.reset`) the fallback is taken only above ``distrust_factor``
            x that mean error and never on a mismatch flag. None: stay until the error is back.
        distrust_factor: see ``fallback_patience`` (>= 1).
        max_missing_share: while more than this share of the last ``missing_window``
            observations were missing (or implausible), the primary acts (a fallback in charge
            hands back, and none is taken): a feedback fallback acts on a held observation, a
            learned-model MPC predicts through the gap. A blackout (:data:`BLACKOUT_WINDOWS` x
            ``missing_window`` or more missing in a row) is not counted once it has ended: samples
            then come every step and the fallback may take over at once. None: no such rule.
        missing_window: the steps that share is taken over (>= 1).
    """

    enter_error: float = 0.03
    leave_error: float = 0.02
    leave_steps: int = 40
    on_mismatch: bool = False
    fallback_patience: int | None = 50
    distrust_factor: float = 2.0
    max_missing_share: float | None = 0.5
    missing_window: int = 20

    def __post_init__(self) -> None:
        if not (np.isfinite(self.enter_error) and 0.0 < self.leave_error <= self.enter_error):
            raise ValueError(
                "0 < leave_error <= enter_error (finite) expected, "
                f"got leave {self.leave_error}, enter {self.enter_error}"
            )
        if self.max_missing_share is not None and not 0.0 <= self.max_missing_share < 1.0:
            raise ValueError(f"max_missing_share must be in [0, 1) or None, got {self.max_missing_share!r}")
        for name in ("leave_steps", "fallback_patience", "missing_window"):
            value = getattr(self, name)
            if value is None and name == "fallback_patience":
                continue
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if not (np.isfinite(self.distrust_factor) and self.distrust_factor >= 1.0):
            raise ValueError(f"distrust_factor must be finite and >= 1, got {self.distrust_factor!r}")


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
        observation_low, observation_high: the plausible observation range (observation units,
            a robot's ``observation_low`` / ``observation_high``); an observation outside it keeps
            the mode. Default: the fallback's ``observation_range`` (``PD.for_robot`` and
            ``ComputedTorque.for_robot`` take the robot's), else the primary's, else none
            (finiteness only).
    """

    def __init__(
        self,
        primary: Any,
        fallback: Any,
        config: SupervisorConfig | None = None,
        position_slice: slice | None = None,
        observation_low: Any = None,
        observation_high: Any = None,
    ) -> None:
        if not callable(getattr(primary, "follow", None)):
            raise TypeError(
                f"the primary controller ({type(primary).__name__}) needs follow(obs, reference, valid, action)"
            )
        self.primary, self.fallback = primary, fallback
        self.config = config or SupervisorConfig()
        self.position_slice = position_slice
        declared = observation_range(observation_low, observation_high, who="Supervisor observation range")
        for part in (fallback, primary):
            if declared is None:
                declared = getattr(part, "observation_range", None)
        self.observation_range: ObservationRange | None = declared
        self.lookahead = max(int(getattr(primary, "lookahead", 1)), int(getattr(fallback, "lookahead", 1)))
        self.reset()

    def reset(self) -> None:
        self.primary.reset()
        self.fallback.reset()
        self.in_fallback = False
        self.switches = 0
        self.fallback_steps = 0
        self.gave_up = 0  # fallbacks handed back because they tracked worse than at the switch
        self._calm = 0
        self._enter_error = self.config.enter_error  # raised after a fallback gave up
        self._trust_mismatch = self.config.on_mismatch
        self._entry_error = 0.0
        self._stretch: list[float] = []  # the fallback's errors since the switch (or the last check)
        self._recent: deque[bool] = deque(maxlen=self.config.missing_window)  # missing, per step
        self._gap = 0  # missing observations in a row up to now
        self.diagnostics: dict[str, Any] = {}

    def act(self, obs: np.ndarray, reference: ReferenceWindow, valid: bool = True) -> np.ndarray:
        t0 = time.perf_counter()
        q_ref = checked_reference(reference, 1, None, type(self).__name__)["q"][0]
        where = slice(0, q_ref.size) if self.position_slice is None else self.position_slice
        try:
            flat = np.asarray(obs, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError) as exc:  # (a dict, an object, ragged rows: refused before anything moves)
            raise ProblemError(f"observation: expected an array of numbers, got {obs!r:.60}") from exc
        q = flat[where]
        usable = bool(valid) and q.shape == q_ref.shape and plausible_observation(flat, self.observation_range)
        if usable and self._gap >= BLACKOUT_WINDOWS * self.config.missing_window:
            self._recent.clear()  # a blackout just ended: samples come every step again
        self._gap = 0 if usable else self._gap + 1
        self._recent.append(not usable)
        if self._starved():
            self.in_fallback, self._calm = False, 0
        elif usable:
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
            "supervisor_gave_up": self.gave_up,
        }
        return action

    def _starved(self) -> bool:
        """Whether more than ``max_missing_share`` of the last ``missing_window`` observations
        were missing (judged once that many steps have passed)."""
        share, window = self.config.max_missing_share, self.config.missing_window
        return share is not None and len(self._recent) == window and sum(self._recent) > share * window

    def _mismatch(self) -> bool:
        """Whether the primary's last diagnostics flag a model mismatch (False without one)."""
        return bool(getattr(self.primary, "diagnostics", {}).get("model_mismatch", False))

    def _update_mode(self, error: float) -> None:
        c = self.config
        if not self.in_fallback:
            if error > self._enter_error or (self._trust_mismatch and self._mismatch()):
                self.in_fallback, self._calm = True, 0
                self._entry_error, self._stretch = max(error, c.leave_error), []
                self.switches += 1
            return
        self._calm = self._calm + 1 if error < c.leave_error else 0
        if self._calm >= c.leave_steps and not (self._trust_mismatch and self._mismatch()):
            self.in_fallback = False
            return
        if c.fallback_patience is None:
            return
        self._stretch.append(error)
        if len(self._stretch) >= c.fallback_patience:
            mean = float(np.mean(self._stretch))
            self._stretch = []
            if mean >= self._entry_error:  # the fallback does worse than the plan it replaced
                self.in_fallback = False
                self.gave_up += 1
                self._enter_error = max(self._enter_error, c.distrust_factor * mean)
                self._trust_mismatch = False
