"""Errors of the simulation layer. Each subclasses a built-in so callers can catch it."""


class SimError(Exception):
    """Base class of every error raised by ``sim``."""


class ActionError(SimError, ValueError):
    """An action had the wrong shape or held non-finite values."""


class SimulationError(SimError, RuntimeError):
    """The simulation diverged (non-finite state or MuJoCo instability warning)."""


class UnknownRobotError(SimError, KeyError):
    """``make_robot`` was asked for a robot name that is not registered."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


class OverrideError(SimError, TypeError):
    """``make_robot`` got an override it does not know or a value of the wrong kind."""
