"""Errors of the controllers layer. Each subclasses a built-in so callers can catch it."""


class ControllerError(Exception):
    """Base class of every error raised by ``controllers``."""


class ProblemError(ControllerError, ValueError):
    """The problem data was malformed: wrong shape, non-finite values, inconsistent bounds."""


class SolverError(ControllerError, RuntimeError):
    """A solver could not produce any usable plan (e.g. the dynamics returned NaN everywhere)."""
