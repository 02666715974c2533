"""``InverseFeedForward``: PD + the ac-RKN inverse head's action for the reference's next sample,
the "inverse model as a feed-forward term" (Shaj et al. 2020, section 5)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from acrkn_mpc.belief import BeliefTracker, reference_obs
from controllers import PD, FeedForwardPD
from learned_models.acrkn import ACRKN


class InverseFeedForward:
    """PD feedback plus ``a_ff = model.action(belief_t, [q_ref, qd_ref]_{t+1}, a_{t-1})``.

    The belief follows the robot: each step filters the observation and then predicts with the
    action actually applied (action feedback), so the inverse head always sees the posterior.

    Args:
        model: a trained ac-RKN with an inverse head.
        pd: the feedback part (gains, slices, actuator map and limits), e.g. ``PD.for_robot(robot)``.
    """

    def __init__(self, model: ACRKN, pd: PD) -> None:
        if not model.config.inverse:
            raise ValueError("InverseFeedForward needs a model with an inverse head (config.inverse=True)")
        self.tracker = BeliefTracker(model, (pd.action_low + pd.action_high) / 2)
        self._inner = FeedForwardPD(pd, self._feedforward)
        self.lookahead = max(1, pd.lookahead)

    @classmethod
    def for_robot(cls, robot: Any, model: ACRKN) -> InverseFeedForward:
        """With the robot's stated PD gains (``PD.for_robot``)."""
        return cls(model, PD.for_robot(robot))

    @property
    def diagnostics(self) -> dict[str, Any]:
        return self._inner.diagnostics

    def reset(self) -> None:
        self.tracker.reset()
        self._inner.reset()

    @torch.no_grad()
    def _feedforward(self, obs: np.ndarray, reference: Any) -> np.ndarray:
        b = self.tracker.belief
        desired = reference_obs(np.asarray(reference.q[1:2]), np.asarray(reference.qd[1:2]), self.tracker.model.obs_dim)
        a = self.tracker.model.action(b, torch.from_numpy(desired), torch.from_numpy(self.tracker.last_action[None]))
        return a[0].numpy()

    def act(self, obs: np.ndarray, reference: Any, valid: bool = True) -> np.ndarray:
        self.tracker.update(obs, valid)
        action = self._inner.act(obs, reference, valid)
        self.tracker.applied(action)
        return action
