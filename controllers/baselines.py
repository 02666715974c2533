"""Baseline controllers: PD, PD + any feed-forward, computed torque (PD + nominal inverse dynamics).

All implement :class:`controllers.protocol.Controller`. Units: the PD law works in joint-torque
units (``pd_kp`` in torque/rad, ``pd_kd`` in torque/(rad/s)); ``torque_to_action`` maps torque
to the robot's command. A feed-forward returns an ACTION (the command space, like
``robot.nominal.inverse_dynamics`` and a learned inverse model). The final action is clipped to
the actuator limits and every clipped component is counted.

Input checks (``ProblemError``, raised before the controller changes any state): an observation
is any array with the observation's number of entries (``(d,)``, ``(d, 1)``, ``(1, d)``, ...),
used raveled; row 0 of the reference window's ``q``, ``qd`` and ``qdd`` must be finite
``(n_joints,)`` rows (:func:`controllers.protocol.checked_reference`), never read as a zero command.
An observation with an entry that is not finite or lies outside the declared observation range
(``observation_low`` / ``observation_high``, a robot's plausible sensor range) is a missing sample,
as with ``valid=False``: the last usable one is held, and one that came with ``valid=True`` is
counted in ``diagnostics["rejected_observations"]``. A feed-forward or actuator map that returns a
non-finite action is a ``ProblemError`` too (a broken model, never a zero command).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from controllers.errors import ProblemError
from controllers.protocol import (
    ComputedTorqueRobot,
    ObservationRange,
    PDRobot,
    ReferenceWindow,
    checked_reference,
    observation_range,
    plausible_observation,
)

TorqueToAction = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _vector(value: Any, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).ravel()
    if not np.isfinite(arr).all():
        raise ProblemError(f"{name}: expected finite values, got {arr}")
    return arr


ROBOT_FIELDS = ("pd_kp", "pd_kd", "position_slice", "velocity_slice", "torque_to_action", "action_low", "action_high")


def require_robot(robot: object, fields: tuple[str, ...], who: str) -> None:
    """A ``TypeError`` naming what is missing when ``robot`` is not a robot (e.g. its name)."""
    missing = [f for f in fields if not hasattr(robot, f)]
    if missing:
        raise TypeError(
            f"{who} needs a robot object (e.g. sim.make_robot('panda')), got {type(robot).__name__} "
            f"{robot!r:.40} without {', '.join(missing)}"
        )


class PD:
    """Joint-space PD on the current reference sample (row 0 of the window).

    ``tau = kp (q_ref - q) + kd (qd_ref - qd)``; ``action = clip(torque_to_action(tau, obs))``.
    An unusable observation (``valid=False``, non-finite, or outside the declared observation
    range) is replaced by the last usable one; before any, the action is zero torque (clipped).
    One that came with ``valid=True`` and was refused is counted (``rejected_observations``).

    An observation of the wrong size (``obs_dim`` entries when given, else enough for both
    slices to select ``n_joints`` entries) or a reference row 0 that is not finite raises
    ``ProblemError`` and leaves the held observation and the counters as they were.

    Args:
        kp, kd: (n_joints,) gains (torque / rad, torque / (rad/s)).
        position_slice, velocity_slice: Where q and qd sit in the observation.
        torque_to_action: ``(tau (n,), obs) -> action (d_a,)``; None = identity.
        action_low, action_high: (d_a,) actuator limits.
        obs_dim: the number of entries of an observation; None: the range's size when one is
            given, else not checked beyond the slices.
        observation_low, observation_high: ``(obs_dim,)`` the plausible observation range in
            observation units (a robot's ``observation_low`` / ``observation_high``); a sample with
            an entry outside it is a sensor fault, treated as missing. None: finiteness only.
    """

    lookahead = 1

    def __init__(
        self,
        kp: Any,
        kd: Any,
        position_slice: slice,
        velocity_slice: slice,
        torque_to_action: TorqueToAction | None,
        action_low: Any,
        action_high: Any,
        obs_dim: int | None = None,
        observation_low: Any = None,
        observation_high: Any = None,
    ) -> None:
        self.kp, self.kd = _vector(kp, "kp"), _vector(kd, "kd")
        if self.kp.shape != self.kd.shape:
            raise ProblemError(f"kp and kd: same shape expected, got {self.kp.shape}, {self.kd.shape}")
        self.position_slice, self.velocity_slice = position_slice, velocity_slice
        if obs_dim is not None and (
            isinstance(obs_dim, bool) or not isinstance(obs_dim, (int, np.integer)) or obs_dim < 1
        ):
            raise ProblemError(f"obs_dim must be an integer >= 1 or None, got {obs_dim!r}")
        self.observation_range: ObservationRange | None = observation_range(
            observation_low, observation_high, obs_dim, f"{type(self).__name__} observation range"
        )
        if obs_dim is None and self.observation_range is not None:
            obs_dim = self.observation_range[0].size
        if obs_dim is not None:
            for name, sl in (("position_slice", position_slice), ("velocity_slice", velocity_slice)):
                selected = np.arange(obs_dim)[sl].size
                if selected != self.kp.size:
                    raise ProblemError(
                        f"{name} {sl} selects {selected} of obs_dim={obs_dim} entries; kp has {self.kp.size} joints"
                    )
        self.obs_dim = None if obs_dim is None else int(obs_dim)
        self.torque_to_action = torque_to_action or (lambda tau, obs: tau)
        self.action_low = np.asarray(action_low, dtype=np.float64)
        self.action_high = np.asarray(action_high, dtype=np.float64)
        if (self.action_low > self.action_high).any():
            raise ProblemError(f"action_low <= action_high expected, got {action_low}, {action_high}")
        self.diagnostics: dict[str, Any] = {}
        self.reset()

    @classmethod
    def for_robot(cls, robot: PDRobot) -> PD:
        """Build from a robot's stated gains, slices, actuator map and limits (duck-typed)."""
        require_robot(robot, ROBOT_FIELDS, f"{cls.__name__}.for_robot")
        return cls(
            robot.pd_kp,
            robot.pd_kd,
            robot.position_slice,
            robot.velocity_slice,
            robot.torque_to_action,
            robot.action_low,
            robot.action_high,
            obs_dim=getattr(robot, "obs_dim", None),  # (optional in PDRobot: a robot that has it is checked)
            observation_low=getattr(robot, "observation_low", None),  # (optional, as obs_dim)
            observation_high=getattr(robot, "observation_high", None),
        )

    def reset(self) -> None:
        self._last_obs: np.ndarray | None = None
        self.clip_count = 0
        self.held_count = 0
        self.rejected_count = 0
        self.diagnostics = {
            "solve_time_s": 0.0,
            "clipped": 0,
            "clip_count": 0,
            "held": False,
            "rejected_observations": 0,
        }

    def checked_observation(self, obs: Any) -> np.ndarray:
        """``obs`` as a float64 ``(d,)`` vector (any array with ``d`` entries, raveled).

        Raises:
            ProblemError: ``obs`` has another number of entries than ``obs_dim`` (when set), or
                too few for the slices to select ``n_joints`` positions and velocities.
        """
        try:
            arr = np.asarray(obs, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ProblemError(f"observation: expected an array of numbers, got {obs!r:.60}") from exc
        if self.obs_dim is not None and arr.size != self.obs_dim:
            raise ProblemError(
                f"{type(self).__name__} takes observations of {self.obs_dim} entries, got shape {arr.shape}"
            )
        flat = arr.reshape(-1)
        n = self.kp.size
        if flat[self.position_slice].size != n or flat[self.velocity_slice].size != n:
            raise ProblemError(
                f"observation of shape {arr.shape}: position_slice {self.position_slice} and velocity_slice "
                f"{self.velocity_slice} must select {n} entries each"
            )
        return flat

    def observe(self, obs: np.ndarray, valid: bool) -> np.ndarray | None:
        """The observation to act on: ``obs`` (raveled, see :meth:`checked_observation`) if
        usable (``valid``, finite and inside the observation range), else the last usable one (or
        None); a refused one that came with ``valid=True`` counts in ``rejected_observations``."""
        obs = self.checked_observation(obs)
        if valid and plausible_observation(obs, self.observation_range):
            self._last_obs = obs.copy()
            self.diagnostics["held"] = False
        else:
            self.held_count += 1
            self.rejected_count += bool(valid)
            self.diagnostics["held"] = True
        self.diagnostics["rejected_observations"] = self.rejected_count
        return self._last_obs

    def torque(self, obs: np.ndarray, reference: ReferenceWindow) -> np.ndarray:
        """PD torque (n_joints,) for a usable observation."""
        q, qd = obs[self.position_slice], obs[self.velocity_slice]
        return self.kp * (reference.q[0] - q) + self.kd * (reference.qd[0] - qd)

    def finish(self, action: np.ndarray, t0: float) -> np.ndarray:
        """Clip to the actuator limits, count, record timing.

        Raises:
            ProblemError: the action (feed-forward + feedback, through the actuator map) has
                another shape than the limits or a non-finite entry: a broken feed-forward or
                actuator map, reported instead of being sent as a zero command.
        """
        action = np.asarray(action, dtype=np.float64)
        if self.action_low.ndim and action.shape != self.action_low.shape:  # (scalar limits: any shape)
            raise ProblemError(f"the action must have the limits' shape {self.action_low.shape}, got {action.shape}")
        if not np.isfinite(action).all():
            raise ProblemError(f"the action (feed-forward + PD through the actuator map) must be finite, got {action}")
        clipped = np.clip(action, self.action_low, self.action_high)
        n = int(np.count_nonzero(clipped != action))
        self.clip_count += n
        self.diagnostics.update(
            solve_time_s=time.perf_counter() - t0,
            clipped=n,
            clip_count=self.clip_count,
            held_count=self.held_count,
        )
        return clipped

    def act(self, obs: np.ndarray, reference: ReferenceWindow, valid: bool = True) -> np.ndarray:
        t0 = time.perf_counter()
        checked_reference(reference, 1, self.kp.size, type(self).__name__)
        o = self.observe(obs, valid)
        if o is None:
            return self.finish(np.zeros_like(self.action_low), t0)
        return self.finish(self.torque_to_action(self.torque(o, reference), o), t0)


class FeedForwardPD:
    """PD plus a feed-forward action from any inverse-dynamics callable.

    ``action = clip(ff + torque_to_action(tau_pd))`` (summed in action space), or, when
    ``action_to_torque`` is given, ``clip(torque_to_action(action_to_torque(ff) + tau_pd))``
    (summed in torque space; right for nonlinear actuator maps).

    Args:
        pd: The feedback part (its slices, gains, limits and actuator map are used).
        feedforward: ``(obs, reference_window) -> action (d_a,)``; receives the held
            observation when the current one is invalid.
        action_to_torque: Optional ``(action, obs) -> tau``.
    """

    def __init__(
        self,
        pd: PD,
        feedforward: Callable[[np.ndarray, ReferenceWindow], np.ndarray],
        action_to_torque: TorqueToAction | None = None,
    ) -> None:
        self.pd, self.feedforward, self.action_to_torque = pd, feedforward, action_to_torque
        self.lookahead = pd.lookahead

    @property
    def diagnostics(self) -> dict[str, Any]:
        return self.pd.diagnostics

    @property
    def observation_range(self) -> ObservationRange | None:
        """The feedback part's declared observation range (:class:`PD`)."""
        return self.pd.observation_range

    def reset(self) -> None:
        self.pd.reset()

    def act(self, obs: np.ndarray, reference: ReferenceWindow, valid: bool = True) -> np.ndarray:
        t0 = time.perf_counter()
        pd = self.pd
        checked_reference(reference, 1, pd.kp.size, type(self).__name__)
        o = pd.observe(obs, valid)
        if o is None:
            return pd.finish(np.zeros_like(pd.action_low), t0)
        ff = np.asarray(self.feedforward(o, reference), dtype=np.float64)
        tau = pd.torque(o, reference)
        if self.action_to_torque is not None:
            action = pd.torque_to_action(self.action_to_torque(ff, o) + tau, o)
        else:
            action = ff + pd.torque_to_action(tau, o)
        return pd.finish(action, t0)


class ComputedTorque(FeedForwardPD):
    """PD + the nominal model's inverse dynamics at the reference (row 0 of the window).

    Args:
        pd: The feedback part.
        inverse_dynamics: ``(q_ref, qd_ref, qdd_ref) -> action``.
        action_to_torque: Optional, see :class:`FeedForwardPD`.
    """

    def __init__(
        self,
        pd: PD,
        inverse_dynamics: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
        action_to_torque: TorqueToAction | None = None,
    ) -> None:
        def feedforward(obs: np.ndarray, ref: ReferenceWindow) -> np.ndarray:
            return inverse_dynamics(ref.q[0], ref.qd[0], ref.qdd[0])

        super().__init__(pd, feedforward, action_to_torque)

    @classmethod
    def for_robot(cls, robot: ComputedTorqueRobot) -> ComputedTorque:
        """PD.for_robot + ``robot.nominal.inverse_dynamics`` (+ ``robot.action_to_torque``)."""
        require_robot(robot, (*ROBOT_FIELDS, "nominal"), f"{cls.__name__}.for_robot")
        return cls(
            PD.for_robot(robot),
            robot.nominal.inverse_dynamics,
            getattr(robot, "action_to_torque", None),
        )
