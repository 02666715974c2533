"""Model-consistency monitoring from the ac-RKN's own filter.

Every filter update of a control loop has a normalised innovation statistic (NIS,
:meth:`~learned_models.acrkn_filter_numpy.NumpyFilter.filter_with_nis`): the squared distance
of the encoded observation from the model's prediction, in units of the model's predicted
variance, averaged over the latent observation. Where the model explains the data it stays
near its level on the training data; where the loop has left the data, or the plant changed, it
rises. :class:`ConsistencyMonitor` smooths it over :data:`NIS_SMOOTHING_STEPS` and flags a
mismatch above a threshold calibrated on the model's own held-out data
(:func:`calibrate_nis_threshold`), which a model carries in its settings file
(``"monitor": {"nis_threshold": ...}``) and a :class:`~controllers.Supervisor` can switch on.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from learned_models.acrkn_filter_numpy import NumpyFilter
from learned_models.base import planning_copy

# Time constant (control steps) of the NIS average: long enough that one outlier sample does
# not flag, short enough to react within a few tens of ms on the Panda (5 ms steps).
NIS_SMOOTHING_STEPS = 20

# Steps of each calibration sequence left out of the statistic (the belief starts from the
# prior and needs a few observations before its innovations mean anything).
CALIBRATION_BURN_IN = 20


class ConsistencyMonitor:
    """The smoothed NIS of a loop and whether it says the model no longer explains the data.

    Args:
        threshold: ``nis_mean`` above this flags ``model_mismatch`` (None: never flags).
        smoothing_steps: the exponential average's time constant (>= 1 step).
    """

    def __init__(self, threshold: float | None = None, smoothing_steps: int = NIS_SMOOTHING_STEPS) -> None:
        if threshold is not None and not (np.isfinite(threshold) and threshold > 0):
            raise ValueError(f"nis threshold must be a finite number > 0 or None, got {threshold!r}")
        if (
            isinstance(smoothing_steps, bool)
            or not isinstance(smoothing_steps, (int, np.integer))
            or smoothing_steps < 1
        ):
            raise ValueError(f"smoothing_steps must be an integer >= 1, got {smoothing_steps!r}")
        self.threshold = None if threshold is None else float(threshold)
        self.alpha = 1.0 / float(smoothing_steps)
        self.reset()

    def reset(self) -> None:
        self.nis: float | None = None  # this step's statistic (None: no usable update)
        self.nis_mean: float | None = None  # the smoothed statistic

    def update(self, nis: float | None) -> None:
        """Take this step's NIS (None on a step without a usable observation, or a restart:
        the average is kept as it was)."""
        self.nis = None if nis is None or not np.isfinite(nis) else float(nis)
        if self.nis is not None:
            self.nis_mean = (
                self.nis if self.nis_mean is None else self.nis_mean + self.alpha * (self.nis - self.nis_mean)
            )

    @property
    def mismatch(self) -> bool:
        """Whether the smoothed NIS is above the threshold."""
        return self.threshold is not None and self.nis_mean is not None and self.nis_mean > self.threshold

    def report(self) -> dict[str, Any]:
        """``nis``, ``nis_mean``, ``nis_threshold`` and ``model_mismatch`` for the diagnostics."""
        return {
            "nis": self.nis,
            "nis_mean": self.nis_mean,
            "nis_threshold": self.threshold,
            "model_mismatch": self.mismatch,
        }


def nis_along(filt: NumpyFilter, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
    """The NIS of every step of one recorded sequence, ``obs (T, d_o)``, ``act (T, d_a)``
    (``act[t]`` acts between ``t`` and ``t + 1``), filtered as a control loop does; ``(T,)``,
    NaN on the first step (its prior is the initial belief)."""
    belief = filt.initial()
    out = np.full(len(obs), np.nan)
    for t in range(len(obs)):
        if t:
            belief = filt.predict(belief, act[t - 1])
        belief, nis = filt.filter_with_nis(belief, obs[t])
        if t and nis is not None:
            out[t] = nis
    return out


def calibrate_nis_threshold(
    model: Any, episodes: Any, quantile: float = 0.999, factor: float = 1.5, smoothing_steps: int = NIS_SMOOTHING_STEPS
) -> dict[str, float]:
    """A mismatch threshold from the smoothed NIS on held-out data of the model's own kind.

    Each episode is filtered from the initial belief with its recorded actions; the smoothed
    NIS after :data:`CALIBRATION_BURN_IN` steps is pooled, and the threshold is ``factor`` x
    its ``quantile`` (so the data the model was made for flag on well under 0.1 % of steps).

    Args:
        model: a trained ac-RKN.
        episodes: a :class:`~learned_models.data.Episodes` (e.g. the test split).
        quantile: in (0, 1).
        factor: >= 1.

    Returns:
        ``{"nis_threshold", "nis_median", "nis_quantile", "quantile", "steps"}``.
    """
    if not 0.0 < quantile < 1.0 or not factor >= 1.0:
        raise ValueError(f"quantile in (0, 1) and factor >= 1 expected, got {quantile}, {factor}")
    filt = NumpyFilter(planning_copy(model))
    pooled = []
    for obs, act in zip(episodes.obs, episodes.act, strict=True):
        monitor = ConsistencyMonitor(smoothing_steps=smoothing_steps)
        smoothed = []
        for value in nis_along(filt, np.asarray(obs, np.float64), np.asarray(act, np.float64)):
            monitor.update(None if np.isnan(value) else value)
            smoothed.append(np.nan if monitor.nis_mean is None else monitor.nis_mean)
        pooled.append(np.asarray(smoothed)[CALIBRATION_BURN_IN:])
    values = np.concatenate(pooled) if pooled else np.zeros(0)
    values = values[np.isfinite(values)]
    if values.size == 0:
        raise ValueError(f"no steps to calibrate on (episodes longer than {CALIBRATION_BURN_IN} steps are needed)")
    q = float(np.quantile(values, quantile))
    return {
        "nis_threshold": factor * q,
        "nis_median": float(np.median(values)),
        "nis_quantile": q,
        "quantile": quantile,
        "steps": int(values.size),
    }
