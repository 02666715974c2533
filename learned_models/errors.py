"""Errors of the learned-models layer. Each subclasses a built-in so callers can catch it."""


class ModelError(Exception):
    """Base class of every error raised by ``learned_models``."""


class ShapeError(ModelError, ValueError):
    """A tensor had the wrong shape or held non-finite values where finite ones are needed."""


class DataError(ModelError, ValueError):
    """A data set file is missing, malformed or unusable."""


class CheckpointError(ModelError, RuntimeError):
    """A checkpoint is missing, corrupted or of an unknown format version."""


class TrainingDiverged(ModelError, ArithmeticError):
    """A training loss became NaN or infinite (the weights would be ruined by its step)."""
