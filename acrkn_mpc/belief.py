"""Keeps an ac-RKN's belief in step with the real robot inside a control loop.

At control step t: ``update(obs_t, valid)`` predicts the prior of step t from the posterior of
step t-1 with the action that was applied (:meth:`applied`), then filters ``o_t`` in. A missing
or non-finite observation leaves the prior (the model predicts through it, as the RKN allows).

A sensor blackout (observations missing for many steps in a row) is bounded: the belief of a
missing step is clipped into :class:`BeliefBounds`, so it stays finite however long the
blackout lasts, and after :data:`RESTART_AFTER` missing steps in a row the belief is stale: the
next usable observation restarts it from the initial belief, as on the very first step.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from numpy.typing import ArrayLike

from acrkn_mpc.monitor import ConsistencyMonitor
from controllers import ObservationRange, observation_range, plausible_observation
from learned_models.acrkn import ACRKN, Belief
from learned_models.acrkn_filter_numpy import NumpyBelief, NumpyFilter
from learned_models.acrkn_numpy import NumpyACRKNStep
from learned_models.base import planning_copy

if TYPE_CHECKING:  # (the adapter module imports this one's users)
    from acrkn_mpc.dynamics import FFNNDynamics


# Missing observations in a row after which the belief is stale and the next usable observation
# restarts it: a few steps beyond the MPC's horizon (15), the longest the plans trust an open-loop
# prediction, and longer than the gaps of the training data (observations hidden at random, so a
# gap of 20 is rare). 0.1 s on the Panda, 0.2 s on pam and the hydraulic arm.
RESTART_AFTER = 20

# How many of the model's own standard deviations a predicted belief may stray (BeliefBounds).
BOUND_SIGMAS = 10.0


class _Tracked:
    """What both trackers report to :class:`controllers.RecedingHorizonMPC` as its estimator.

    With the report go the :class:`~acrkn_mpc.monitor.ConsistencyMonitor`'s ``nis``,
    ``nis_mean``, ``nis_threshold`` and ``model_mismatch`` (None / False where the model's filter
    has no innovation statistic, the FFNN's).

    ``missing_count`` counts every missing observation since :meth:`reset`, ``consecutive_missing``
    those in a row up to now (0 on a step with a usable observation); the estimate is
    :attr:`stale` from ``restart_after`` of them in a row until the next usable one.
    """

    observed: bool
    missing_count: int
    rejected_count: int
    consecutive_missing: int
    restarted: bool
    monitor: ConsistencyMonitor  # the model-consistency statistic (never flags without a NIS)
    restart_after: int = RESTART_AFTER

    @property
    def ready(self) -> bool:
        """Whether there is a state to plan from (a usable observation came in)."""
        return self.observed

    @property
    def stale(self) -> bool:
        """Whether the estimate has gone ``restart_after`` or more steps without an observation
        (the plan then rests on the model's open-loop prediction alone)."""
        return self.consecutive_missing >= self.restart_after

    def _count(self, usable: bool) -> None:
        self.missing_count += not usable
        self.consecutive_missing = 0 if usable else self.consecutive_missing + 1
        self.observed |= usable

    def report(self) -> dict[str, Any]:
        """What the controller adds to its diagnostics each step: ``missing_observations`` (all
        since the reset), ``consecutive_missing`` (in a row up to this step), ``belief_stale``
        (:attr:`stale`), ``belief_restarted`` (this step's observation restarted the
        estimate after a stale stretch) and ``rejected_observations`` (since the reset: those
        that came with ``valid=True`` and were refused, not finite or implausible)."""
        return {
            "missing_observations": self.missing_count,
            "consecutive_missing": self.consecutive_missing,
            "belief_stale": self.stale,
            "belief_restarted": self.restarted,
            "rejected_observations": self.rejected_count,
            **self.monitor.report(),
        }


class BeliefBounds:
    """The box a belief predicted through a missing observation is clipped into, from the
    model's own scales (``k = BOUND_SIGMAS``). The learned transition is unstable far from its
    data, so without it a long blackout's prediction overflows (inf, then NaN, which the next
    observation does not repair).

    - variances ``s_u, s_l <= initial_cov``: however long without observations, a belief is no
      more uncertain than the initial belief every training sequence starts from (the model's
      update is trained to take an observation in from there); ``|s_s| <= sqrt(s_u s_l)`` keeps
      each 2x2 block a covariance;
    - latent mean ``|z| <= k sqrt(initial_cov)``: k standard deviations of that initial belief;
    - memory ``mem`` within ``obs_mean +- k obs_std`` (observation units, rad and rad/s): k
      standard deviations of the training observations.

    Only beliefs of missing steps are clipped; with an observation the belief is the model's.
    """

    def __init__(self, filt: NumpyFilter, sigmas: float = BOUND_SIGMAS) -> None:
        self.cov = filt.initial_cov
        self.latent = sigmas * float(np.sqrt(filt.initial_cov))
        self.mem_low = filt.obs_mean - sigmas * filt.obs_std
        self.mem_high = filt.obs_mean + sigmas * filt.obs_std

    def __call__(self, belief: NumpyBelief) -> NumpyBelief:
        """``belief`` clipped into the box (a new belief; finite when ``belief`` has no NaN)."""
        su, sl = np.minimum(belief.cov[:2], self.cov)
        lim = np.sqrt(np.maximum(su * sl, 0.0))
        cov = np.stack([su, sl, np.clip(belief.cov[2], -lim, lim)])
        mean = np.clip(belief.mean, -self.latent, self.latent)
        return NumpyBelief(mean, cov, np.clip(belief.mem, self.mem_low, self.mem_high))


class BeliefTracker(_Tracked):
    """The filtering side of a learned-model controller (float64, eval mode, no gradients).

    The per-step filter runs in numpy (:class:`~learned_models.acrkn_filter_numpy.NumpyFilter`,
    the same numbers as the model's ``predict`` / ``filter``); :attr:`belief` gives the model's own
    :class:`~learned_models.acrkn.Belief` for its heads. As a state estimator of
    :class:`controllers.RecedingHorizonMPC` it is ``ready`` once an observation was usable.

    Through missing observations the belief is the model's prediction clipped into
    :class:`BeliefBounds` (finite for a blackout of any length); a usable observation after
    ``restart_after`` or more missing ones in a row is filtered into the initial belief instead
    of the prediction (what the first step does), so the stale prediction is dropped. With
    observations the numbers are the model's ``predict`` / ``filter``.

    Args:
        model: a trained :class:`~learned_models.acrkn.ACRKN` (its planning copy is used).
        initial_action: ``(d_a,)`` the action assumed before the first step (e.g. mid-range).
        step: the numpy mean step of that planning copy, when the caller already has it.
        restart_after: missing observations in a row after which the belief is stale and the
            next usable observation restarts it (>= 1; default :data:`RESTART_AFTER`).
        observation_low, observation_high: ``(d_o,)`` the plausible observation range
            (observation units); an observation with an entry outside it is a missing sample
            (:attr:`rejected` on that step when it came with ``valid=True``). None: finiteness only.
        nis_threshold: the smoothed normalised innovation statistic above which the report says
            ``model_mismatch`` (:class:`~acrkn_mpc.monitor.ConsistencyMonitor`; None: never).
            The statistic is computed on every step whose prior is a prediction (not the first
            step nor a restart) and reported whether or not a threshold is set.
    """

    def __init__(
        self,
        model: ACRKN,
        initial_action: ArrayLike,
        step: NumpyACRKNStep | None = None,
        restart_after: int = RESTART_AFTER,
        observation_low: ArrayLike | None = None,
        observation_high: ArrayLike | None = None,
        nis_threshold: float | None = None,
    ) -> None:
        if isinstance(restart_after, bool) or not isinstance(restart_after, (int, np.integer)) or restart_after < 1:
            raise ValueError(f"restart_after must be an integer >= 1 (missing steps in a row), got {restart_after!r}")
        self.model = planning_copy(model)
        self.filter = NumpyFilter(self.model, step)
        self.bounds = BeliefBounds(self.filter)
        self.restart_after = int(restart_after)
        self.initial_action = np.asarray(initial_action, dtype=np.float64)
        self.observation_range: ObservationRange | None = observation_range(
            observation_low, observation_high, self.model.obs_dim, "BeliefTracker observation range"
        )
        self.rejected = False  # the last update's observation came as valid and was refused
        self.monitor = ConsistencyMonitor(nis_threshold)
        self.reset()

    def reset(self) -> None:
        self.monitor.reset()
        self._belief: NumpyBelief = self.filter.initial()
        self.last_action = self.initial_action.copy()
        self._started = False
        self.observed = False  # True once a usable observation was filtered in
        self.missing_count = 0
        self.rejected_count = 0  # observations that came with valid=True and were refused
        self.consecutive_missing = 0
        self.restarted = False  # this step's observation restarted a stale belief

    @property
    def belief(self) -> Belief:
        """The current belief as the model's :class:`~learned_models.acrkn.Belief` (batch 1)."""
        return self.filter.to_torch(self._belief)

    def update(self, obs: np.ndarray, valid: bool = True) -> None:
        """Filter the newest observation ``(d_o,)`` (the posterior is then :attr:`belief` /
        :meth:`state`; nothing is converted to torch here, on the control loop's path). One that is
        not finite or lies outside :attr:`observation_range` is missing (predicted through)."""
        obs = checked_observation(obs, self.model)
        usable = bool(valid) and plausible_observation(obs, self.observation_range)
        self.rejected = bool(valid) and not usable
        self.rejected_count += self.rejected
        self.restarted = usable and self.stale
        predicted = self._started and not self.restarted  # (else the prior is the initial belief)
        if self.restarted:
            self._belief = self.filter.initial()
        elif self._started:
            self._belief = self.filter.predict(self._belief, self.last_action)
        self._belief, nis = self.filter.filter_with_nis(self._belief, obs, usable)
        self.monitor.update(nis if predicted else None)
        if not usable:
            self._belief = self.bounds(self._belief)
        self._count(usable)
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
    expects (an observation of another robot is the usual cause; one that is not an array of
    numbers, e.g. a dict, is a ``ValueError`` too, never numpy's ``TypeError``)."""
    try:
        obs = np.asarray(obs, dtype=np.float64)
    except (TypeError, ValueError) as exc:  # (a dict, an object, ragged rows, strings)
        raise ValueError(f"an observation must be an array of {model.obs_dim} numbers, got {obs!r:.60}") from exc
    if obs.size != model.obs_dim:
        robot = getattr(model, "metadata", {}).get("robot")
        trained = f" (trained on {robot!r})" if robot else ""
        raise ValueError(f"the model{trained} takes observations of {model.obs_dim} entries, got shape {obs.shape}")
    return obs.reshape(-1)


class ObservationTracker(_Tracked):
    """The state estimate of a Markov model (FFNN): the last observation, or the model's own
    prediction from the previous state and action when the observation is missing, clipped to
    ``obs_mean +- BOUND_SIGMAS obs_std`` of its training data (as the ac-RKN's memory,
    :class:`BeliefBounds`), so that a blackout of any length keeps it finite. A usable
    observation always replaces it (``restarted`` only reports the end of a stale stretch).

    Args:
        dynamics: the model as a ``Dynamics`` whose state is the observation (``FFNNDynamics``).
        initial_action: ``(d_a,)`` the action assumed before the first step.
        observation_low, observation_high: the plausible observation range, as in
            :class:`BeliefTracker`.
    """

    def __init__(
        self,
        dynamics: FFNNDynamics,
        initial_action: ArrayLike,
        observation_low: ArrayLike | None = None,
        observation_high: ArrayLike | None = None,
    ) -> None:
        self.dynamics = dynamics
        self.initial_action = np.asarray(initial_action, dtype=np.float64)
        self.observation_range: ObservationRange | None = observation_range(
            observation_low, observation_high, dynamics.model.obs_dim, "ObservationTracker observation range"
        )
        self.rejected = False  # the last update's observation came as valid and was refused
        self.monitor = ConsistencyMonitor()  # (the FFNN has no innovation statistic)
        norm = dynamics.model.normalizer
        mean, std = (t.detach().double().numpy() for t in (norm.obs_mean, norm.obs_std))
        self._low, self._high = mean - BOUND_SIGMAS * std, mean + BOUND_SIGMAS * std
        self.reset()

    def reset(self) -> None:
        self.x: np.ndarray | None = None
        self.last_action = self.initial_action.copy()
        self.observed = False  # True once a usable observation came in
        self.missing_count = 0
        self.rejected_count = 0  # observations that came with valid=True and were refused
        self.consecutive_missing = 0
        self.restarted = False

    def update(self, obs: np.ndarray, valid: bool = True) -> np.ndarray:
        obs = checked_observation(obs, self.dynamics.model)
        usable = bool(valid) and plausible_observation(obs, self.observation_range)
        self.rejected = bool(valid) and not usable
        self.rejected_count += self.rejected
        self.restarted = usable and self.stale
        self._count(usable)
        if usable:
            self.x = obs.copy()
        elif self.x is not None:
            self.x = np.clip(self.dynamics.step(self.x[None], self.last_action[None])[0], self._low, self._high)
        else:
            self.x = np.zeros(self.dynamics.state_dim)
        return self.x

    def state(self) -> np.ndarray:
        if self.x is None:
            raise RuntimeError("no state before the first update()")
        return self.x

    def applied(self, action: np.ndarray) -> None:
        self.last_action = np.asarray(action, dtype=np.float64).copy()
