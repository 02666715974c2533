"""Keeps an ac-RKN's belief in step with the real robot inside a control loop.

At control step t: ``update(obs_t, valid)`` predicts the prior of step t from the posterior of
step t-1 with the action that was applied (:meth:`applied`), then filters ``o_t`` in. A missing
or non-finite observation leaves the prior (the model predicts through it, as the RKN allows).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from numpy.typing import ArrayLike

from learned_models.acrkn import ACRKN, Belief
from learned_models.acrkn_filter_numpy import NumpyBelief, NumpyFilter
from learned_models.acrkn_numpy import NumpyACRKNStep
from learned_models.base import planning_copy

if TYPE_CHECKING:  # (the adapter module imports this one's users)
    from acrkn_mpc.dynamics import FFNNDynamics


class _Tracked:
    """What both trackers report to :class:`controllers.RecedingHorizonMPC` as its estimator."""

    observed: bool
    missing_count: int

    @property
    def ready(self) -> bool:
        """Whether there is a state to plan from (a usable observation came in)."""
        return self.observed

    def report(self) -> dict[str, Any]:
        """What the controller adds to its diagnostics each step."""
        return {"missing_observations": self.missing_count}


class BeliefTracker(_Tracked):
    """The filtering side of a learned-model controller (float64, eval mode, no gradients).

    The per-step filter runs in numpy (:class:`~learned_models.acrkn_filter_numpy.NumpyFilter`,
    the same numbers as the model's ``predict`` / ``filter``); :attr:`belief` gives the model's own
    :class:`~learned_models.acrkn.Belief` for its heads. As a state estimator of
    :class:`controllers.RecedingHorizonMPC` it is ``ready`` once an observation was usable.

    Args:
        model: a trained :class:`~learned_models.acrkn.ACRKN` (its planning copy is used).
        initial_action: ``(d_a,)`` the action assumed before the first step (e.g. mid-range).
        step: the numpy mean step of that planning copy, when the caller already has it.
    """

    def __init__(self, model: ACRKN, initial_action: ArrayLike, step: NumpyACRKNStep | None = None) -> None:
        self.model = planning_copy(model)
        self.filter = NumpyFilter(self.model, step)
        self.initial_action = np.asarray(initial_action, dtype=np.float64)
        self.reset()

    def reset(self) -> None:
        self._belief: NumpyBelief = self.filter.initial()
        self.last_action = self.initial_action.copy()
        self._started = False
        self.observed = False  # True once a usable observation was filtered in
        self.missing_count = 0

    @property
    def belief(self) -> Belief:
        """The current belief as the model's :class:`~learned_models.acrkn.Belief` (batch 1)."""
        return self.filter.to_torch(self._belief)

    def update(self, obs: np.ndarray, valid: bool = True) -> None:
        """Filter the newest observation ``(d_o,)`` (the posterior is then :attr:`belief` /
        :meth:`state`; nothing is converted to torch here, on the control loop's path)."""
        obs = checked_observation(obs, self.model)
        usable = bool(valid) and bool(np.isfinite(obs).all())
        if self._started:
            self._belief = self.filter.predict(self._belief, self.last_action)
        self.missing_count += not usable
        self.observed |= usable
        self._belief = self.filter.filter(self._belief, obs, usable)
        self._started = True

    def state(self) -> np.ndarray:
        """The planning state ``[z ; mem]`` ``(2m + d_o,)`` of the current belief."""
        return np.concatenate([self._belief.mean, self._belief.mem])

    def applied(self, action: np.ndarray) -> None:
        """Record the action actually sent (it drives the next predict step)."""
        self.last_action = np.asarray(action, dtype=np.float64).copy()

    @torch.no_grad()
    def inverse_rollout(self, desired_obs: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
        """Feed-forward plan from the inverse head along a desired observation sequence.

        Args:
            desired_obs: ``(H, d_o)`` observations wanted at steps t+1 .. t+H.
            low, high: ``(d_a,)`` actuator limits the actions are clipped to.

        Returns:
            ``(H, d_a)`` actions; each is predicted from the belief rolled forward with the
            previous planned actions (no observations over the horizon).
        """
        b, last = self.belief, self.last_action
        out = np.empty((len(desired_obs), self.model.act_dim))
        for k, target in enumerate(np.asarray(desired_obs, dtype=np.float64)):
            a = self.model.action(b, torch.from_numpy(target[None]), torch.from_numpy(last[None]))
            a = np.clip(a[0].numpy(), low, high)
            out[k] = a
            b = self.model.predict(b, torch.from_numpy(a[None]))
            last = a
        return out


def checked_observation(obs: np.ndarray, model) -> np.ndarray:
    """``obs`` as a float64 ``(d_o,)`` vector, or a ``ValueError`` that says what the model
    expects (an observation of another robot is the usual cause)."""
    obs = np.asarray(obs, dtype=np.float64)
    if obs.size != model.obs_dim:
        robot = getattr(model, "metadata", {}).get("robot")
        trained = f" (trained on {robot!r})" if robot else ""
        raise ValueError(f"the model{trained} takes observations of {model.obs_dim} entries, got shape {obs.shape}")
    return obs.reshape(-1)


class ObservationTracker(_Tracked):
    """The state estimate of a Markov model (FFNN): the last observation, or the model's own
    prediction from the previous state and action when the observation is missing.

    Args:
        dynamics: the model as a ``Dynamics`` whose state is the observation (``FFNNDynamics``).
        initial_action: ``(d_a,)`` the action assumed before the first step.
    """

    def __init__(self, dynamics: FFNNDynamics, initial_action: ArrayLike) -> None:
        self.dynamics = dynamics
        self.initial_action = np.asarray(initial_action, dtype=np.float64)
        self.reset()

    def reset(self) -> None:
        self.x: np.ndarray | None = None
        self.last_action = self.initial_action.copy()
        self.observed = False  # True once a usable observation came in
        self.missing_count = 0

    def update(self, obs: np.ndarray, valid: bool = True) -> np.ndarray:
        obs = checked_observation(obs, self.dynamics.model)
        usable = bool(valid) and bool(np.isfinite(obs).all())
        self.missing_count += not usable
        self.observed |= usable
        if usable:
            self.x = obs.copy()
        elif self.x is not None:
            self.x = self.dynamics.step(self.x[None], self.last_action[None])[0]
        else:
            self.x = np.zeros(self.dynamics.state_dim)
        return self.x

    def state(self) -> np.ndarray:
        if self.x is None:
            raise RuntimeError("no state before the first update()")
        return self.x

    def applied(self, action: np.ndarray) -> None:
        self.last_action = np.asarray(action, dtype=np.float64).copy()
