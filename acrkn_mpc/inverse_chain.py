"""The inverse head's feed-forward as a function of the reference alone.

``ReferenceInverseChain`` runs a belief that filters the reference's samples as if they were the
observations and predicts with the chain's own actions (no feedback from the robot): chain step
``j`` filters reference sample ``j``, asks the head for the action that takes it to sample
``j + 1`` and predicts with that action. It runs ``ahead`` steps past the control step and keeps
its last ``keep`` outputs. Two users:

- :class:`~acrkn_mpc.feedforward.InverseFeedForward` with ``belief="reference"``: the term for
  now is the centred mean of the outputs ``now - ahead .. now + ahead`` (``keep = 2 ahead + 1``;
  ``ahead = 0``: the output for now alone);
- :class:`~acrkn_mpc.mpc.MPC` with ``effort_reference="inverse"``: the outputs for
  ``now .. now + H - 1`` (``ahead = H - 1``, ``keep = H``) are the effort term's ``u_ref``.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import torch

from acrkn_mpc.belief import BeliefTracker
from controllers import reference_outputs
from learned_models.acrkn import ACRKN
from learned_models.acrkn_numpy import NumpyACRKNStep


class ReferenceInverseChain:
    """The reference-driven inverse-head chain.

    Args:
        model: a trained ac-RKN with an inverse head.
        low, high: ``(d_a,)`` actuator limits the outputs are clipped to (the chain predicts
            with the clipped action, as a controller would send it).
        ahead: steps the chain runs past the current control step (it reads ``ahead + 2`` rows of
            the reference window; a shorter window is padded with its last row, as
            ``controllers.RecedingHorizonMPC`` pads its output reference).
        keep: how many of its latest outputs :meth:`advance` returns (``1 <= keep``).
        step: the numpy mean step of the model's planning copy, when the caller has it.
    """

    def __init__(
        self, model: ACRKN, low: np.ndarray, high: np.ndarray, ahead: int, keep: int, step: NumpyACRKNStep | None = None
    ) -> None:
        if not getattr(model.config, "inverse", False):
            raise ValueError(
                "the reference-driven inverse chain needs a model with an inverse head (config.inverse=True)"
            )
        if int(ahead) != ahead or ahead < 0 or int(keep) != keep or keep < 1:
            raise ValueError(f"ahead must be an integer >= 0 and keep one >= 1, got {ahead}, {keep}")
        self.low, self.high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
        self.ahead = int(ahead)
        self.tracker = BeliefTracker(model, (self.low + self.high) / 2, step)
        self.outputs: deque[np.ndarray] = deque(maxlen=int(keep))
        self.reset()

    @property
    def rows_needed(self) -> int:
        """Reference window rows (``lookahead + 1``) that :meth:`advance` reads (a shorter window
        is padded with its last row)."""
        return self.ahead + 2

    def _rows(self, reference: Any) -> tuple[np.ndarray, np.ndarray]:
        """``q, qd`` of ``reference`` as float64 ``(rows_needed, n)``: its first rows, a shorter
        window padded by repeating its last row (the end of a reference: it holds there).

        Raises:
            ValueError: ``q`` or ``qd`` is not a non-empty ``(rows, n)`` array of numbers, or they
                differ in shape (checked before the chain moves).
        """
        try:
            q, qd = (np.asarray(getattr(reference, f), dtype=np.float64) for f in ("q", "qd"))
        except (AttributeError, TypeError, ValueError) as exc:
            raise ValueError(f"the inverse chain needs a reference window with q and qd arrays: {exc}") from exc
        if q.ndim != 2 or len(q) < 1 or q.shape != qd.shape:
            raise ValueError(
                f"the inverse chain needs q and qd of one shape (rows >= 1, n_joints), got {q.shape} and {qd.shape}"
            )
        n = self.rows_needed
        if len(q) < n:
            q, qd = (np.concatenate([a, np.repeat(a[-1:], n - len(a), 0)]) for a in (q, qd))
        return q[:n], qd[:n]

    def reset(self) -> None:
        self.tracker.reset()
        self.outputs.clear()
        self._step = 0  # control steps done
        self._next = 0  # the next step the chain computes

    @torch.no_grad()
    def advance(self, reference: Any) -> np.ndarray:
        """Run the chain to ``ahead`` steps past this control step (row 0 of ``reference``, a
        window with ``q, qd``; one shorter than :attr:`rows_needed` is padded with its last row)
        and return its latest outputs ``(n, d_a)``, oldest first: up to ``keep`` of them, ending at
        step ``now + ahead`` (fewer at the start). One call per control step."""
        model = self.tracker.model
        q, qd = self._rows(reference)  # (a ValueError here leaves the chain as it was)
        while self._next <= self._step + self.ahead:
            row = self._next - self._step
            self.tracker.update(reference_outputs(q[row : row + 1], qd[row : row + 1], model.obs_dim)[0])
            desired = reference_outputs(q[row + 1 : row + 2], qd[row + 1 : row + 2], model.obs_dim)
            last = self.tracker.last_action
            a = model.action(self.tracker.belief, torch.from_numpy(desired), torch.from_numpy(last[None]))[0].numpy()
            a = np.clip(a, self.low, self.high)
            self.tracker.applied(a)
            self.outputs.append(a)
            self._next += 1
        self._step += 1
        return np.stack(self.outputs)
