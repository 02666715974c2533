"""``InverseFeedForward``: PD + the ac-RKN inverse head's action for the reference's next sample,
the "inverse model as a feed-forward term" (Shaj et al. 2020, section 5)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from acrkn_mpc.belief import BeliefTracker, checked_observation
from acrkn_mpc.inverse_chain import ReferenceInverseChain
from acrkn_mpc.mpc import model_observation_range
from controllers import (
    PD,
    FeedForwardPD,
    ObservationRange,
    check_plausible_reference,
    checked_reference,
    plausible_observation,
    reference_outputs,
)
from learned_models.acrkn import ACRKN
from learned_models.base import SequenceModel
from sim.protocol import Robot

BELIEFS = ("robot", "reference")


class InverseFeedForward:
    """PD feedback plus the inverse head's feed-forward for the reference's next sample.

    The belief follows the robot: each step filters the observation and then predicts with the
    action actually applied (action feedback), so the inverse head always sees the posterior.

    The head predicts the *change* of the action (the paper's loss is on action differences):
    ``model.action(belief_t, o_ref_{t+1}, a_{t-1}) = a_{t-1} + delta_t`` with ``a_{t-1}`` the
    applied action. Used as it is, the feed-forward would contain last step's PD term, and the
    PD part would be summed up every step (an integral controller with the PD gains, which
    oscillates). The feed-forward is therefore the head's own chain plus a leak of the feedback
    into it, ``a_ff_t = a_ff_{t-1} + delta_t + leak (a_{t-1} - a_ff_{t-1})``: ``leak = 0`` (the
    pure chain) sums up the head's errors, ``leak = 1`` is the integrating form.

    With ``belief="reference"`` the belief follows the *reference* instead: each step filters
    the reference's current sample as if it were the observation and predicts with the
    feed-forward action alone, so the term is a function of the reference only (like computed
    torque's ``tau(q_ref, qd_ref, qdd_ref)``) and no feedback runs through the model; a
    difference head is then chained on its own output (no leak). Which belief suits a robot is
    measured per robot (docs/notebook/); a shipped model carries its choice (metadata
    ``"feedforward"``, read by :meth:`for_robot`).

    With the reference-driven belief the term can be smoothed without lag
    (``smoothing_window=w``, odd): the chain runs ``w // 2`` steps ahead of the control step on
    the reference's coming samples (the controller's ``lookahead`` grows to match) and the term
    is the mean of its outputs over the ``w`` steps centred on now (fewer at the start), which
    damps a step-to-step alternation of the head's output.

    :meth:`act` checks its input before the belief, the chain or the term moves: the observation
    is any array with ``d_o`` entries (used raveled; another size is a ``ValueError`` naming what
    the model takes), and the window's first ``lookahead + 1`` rows of ``q``, ``qd``, ``qdd`` must
    be finite ``(n_joints,)`` rows inside :attr:`observation_range` (else
    ``controllers.ProblemError``, a ``ValueError``: the head reads them as observations, and a
    finite but absurd row, 1e300 rad, would overflow the belief or the chain for good). An
    observation with an entry that is not finite or lies outside :attr:`observation_range` (the
    PD's, i.e. the robot's with :meth:`for_robot`; else the model's,
    :func:`acrkn_mpc.mpc.model_observation_range`) is a missing sample for the belief and the PD
    alike (as ``valid=False``), counted in ``diagnostics["rejected_observations"]`` when it came
    with ``valid=True``. A feed-forward that is not finite (a broken head) is a ``ProblemError``
    from the PD, never a zero command.

    Args:
        model: a trained ac-RKN with an inverse head.
        pd: the feedback part (gains, slices, actuator map and limits), e.g. ``PD.for_robot(robot)``.
        leak: share of last step's feedback action that the feed-forward takes over, in [0, 1]
            (``belief="robot"`` with a difference head only); default 0.05.
        belief: "robot" (filter the observations, action feedback = the applied action) or
            "reference" (filter the reference, action feedback = the feed-forward term).
        action_to_torque: optional ``(action, obs) -> tau``: then feed-forward and PD are summed
            in torque space (see ``FeedForwardPD``), which nonlinear actuators need (on the
            muscle arm an action-space sum counts the co-contraction level twice).
        smoothing_window: odd number of the chain's outputs averaged into the term, centred on
            the current step (``belief="reference"`` only); 1 = none.
    """

    def __init__(
        self,
        model: SequenceModel,
        pd: PD,
        leak: float = 0.05,
        action_to_torque: Any = None,
        belief: str = "robot",
        smoothing_window: int = 1,
    ) -> None:
        if not 0.0 <= leak <= 1.0:
            raise ValueError(f"leak must be in [0, 1], got {leak}")
        if belief not in BELIEFS:
            raise ValueError(f"belief must be one of {BELIEFS}, got {belief!r}")
        if int(smoothing_window) != smoothing_window or smoothing_window < 1 or smoothing_window % 2 == 0:
            raise ValueError(f"smoothing_window must be an odd integer >= 1, got {smoothing_window}")
        if smoothing_window > 1 and belief != "reference":
            raise ValueError("smoothing_window > 1 needs belief='reference' (a term of the reference alone)")
        self.leak, self.belief = float(leak), belief
        if not isinstance(model, ACRKN):
            raise TypeError(
                f"InverseFeedForward needs a trained ACRKN with an inverse head, got {type(model).__name__}"
            )
        if not model.config.inverse:
            raise ValueError("InverseFeedForward needs a model with an inverse head (config.inverse=True)")
        ahead = int(smoothing_window) // 2
        self.chain = (
            ReferenceInverseChain(model, pd.action_low, pd.action_high, ahead, 2 * ahead + 1)
            if belief == "reference"
            else None
        )  # the belief is the chain's, or one that follows the robot
        self.tracker = self.chain.tracker if self.chain else BeliefTracker(model, (pd.action_low + pd.action_high) / 2)
        # an absolute head's output is the feed-forward itself; a difference head's is chained
        self._chained = getattr(model.config, "inverse_target", "difference") == "difference"
        self._low, self._high = pd.action_low, pd.action_high
        self._ff: np.ndarray | None = None  # the last feed-forward term (None: none yet)
        self._inner = FeedForwardPD(pd, self._feedforward, action_to_torque)
        self._n_joints = pd.kp.size
        self.lookahead = max(1, pd.lookahead, ahead + 1)
        declared = pd.observation_range
        self.observation_range: ObservationRange = declared if declared is not None else model_observation_range(model)
        self.rejected_count = 0

    @classmethod
    def for_robot(cls, robot: Robot, model: SequenceModel, **overrides: Any) -> InverseFeedForward:
        """With the robot's stated PD gains (``PD.for_robot``), summed in torque space where the
        robot has an actuator map (as ``ComputedTorque.for_robot``), and the settings the model
        carries (metadata ``"feedforward"``, e.g. ``{"belief": "reference"}``), updated by
        ``overrides`` (``belief=``, ``leak=``, ``smoothing_window=``)."""
        metadata = getattr(model, "metadata", {})  # (a non-model is refused by the constructor)
        trained_on, name = metadata.get("robot"), getattr(robot, "name", None)
        if trained_on and name and trained_on != name:
            raise ValueError(f"the model was trained on {trained_on!r}, not on {name!r}")
        settings = dict(metadata.get("feedforward") or {}) | overrides
        unknown = set(settings) - {"belief", "leak", "smoothing_window"}
        if unknown:
            raise ValueError(f"unknown feed-forward settings {sorted(unknown)} (the model's metadata or overrides)")
        return cls(model, PD.for_robot(robot), action_to_torque=getattr(robot, "action_to_torque", None), **settings)

    @property
    def diagnostics(self) -> dict[str, Any]:
        return self._inner.diagnostics

    def reset(self) -> None:
        self.tracker.reset()
        if self.chain is not None:
            self.chain.reset()
        self._inner.reset()
        self._ff = None
        self.rejected_count = 0

    def _reference_term(self, reference: Any) -> np.ndarray:
        """The chain's centred mean around now (:class:`ReferenceInverseChain`)."""
        if self.chain is None:
            raise RuntimeError("the reference term needs belief='reference'")
        outputs = self.chain.advance(reference)
        return outputs[0] if len(outputs) == 1 else np.mean(outputs, axis=0)

    @torch.no_grad()
    def _feedforward(self, obs: np.ndarray, reference: Any) -> np.ndarray:
        if self.belief == "reference":
            if self._ff is None:
                raise RuntimeError("the reference-driven term is computed in act() before the PD runs")
            return self._ff  # computed in act(), from the reference alone
        b = self.tracker.belief
        desired = reference_outputs(
            np.asarray(reference.q[1:2]), np.asarray(reference.qd[1:2]), self.tracker.model.obs_dim
        )
        last = self.tracker.last_action
        a = self.tracker.model.action(b, torch.from_numpy(desired), torch.from_numpy(last[None]))[0].numpy()
        if self._ff is not None and self._chained:
            a = a - (1.0 - self.leak) * (last - self._ff)  # remove most of last step's feedback part
        self._ff = np.clip(a, self._low, self._high)
        return self._ff

    def act(self, obs: np.ndarray, reference: Any, valid: bool = True) -> np.ndarray:
        """The action ``(d_a,)`` for ``obs`` (``d_o`` entries) and the window (``lookahead + 1`` rows)."""
        t0 = time.perf_counter()
        obs = checked_observation(obs, self.tracker.model)  # both checks before any state moves
        reader = "the inverse chain" if self.chain is not None else "InverseFeedForward"
        rows = checked_reference(reference, self.lookahead + 1, self._n_joints, reader)
        check_plausible_reference(rows, self.observation_range, reader)  # (the head reads them as observations)
        usable = bool(valid) and plausible_observation(obs, self.observation_range)
        self.rejected_count += bool(valid) and not usable
        valid = usable  # (a refused sample is a missing one for the belief and the PD)
        if self.belief == "robot":
            self.tracker.update(obs, valid)
            action = self._inner.act(obs, reference, valid)
            self.tracker.applied(action)  # the action sent drives the belief's next prediction
        else:  # the reference's samples stand in for the observations; the term runs on its own
            self._ff = self._reference_term(reference)
            action = self._inner.act(obs, reference, valid)
        self.diagnostics["solve_time_s"] = time.perf_counter() - t0  # the filter included
        self.diagnostics["rejected_observations"] = self.rejected_count
        return action
