"""The Controller contract of docs/design.md, as a typing.Protocol."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class ReferenceWindow(Protocol):
    """What a controller reads from the reference: arrays of shape (lookahead + 1, n_joints).

    Row 0 is the reference at the current step, row 1 the next control step, ...; the end is
    padded by repeating the final sample. Units: rad, rad/s, rad/s^2 (or the robot's joint units).
    """

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray


@runtime_checkable
class Controller(Protocol):
    """A feedback controller the closed-loop runner can drive.

    Attributes:
        lookahead: How many future reference samples ``act`` wants (>= 1).
        diagnostics: Details of the last ``act``; ``"solve_time_s"`` is read by the runner.
    """

    lookahead: int
    diagnostics: dict[str, Any]

    def reset(self) -> None:
        """Forget all internal state (call before an episode)."""
        ...

    def act(self, obs: np.ndarray, reference: ReferenceWindow, valid: bool = True) -> np.ndarray:
        """Action (d_a,) for observation ``obs`` (d_o,); ``valid=False`` = the sensor dropped it."""
        ...
