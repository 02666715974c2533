"""``MPC``: model predictive control on a trained ac-RKN, as a ``Controller``.

At every control step: filter the real observation into the belief (a missing or NaN one is
predicted through), plan from the posterior state ``x0 = [z+ ; mem]`` with iLQR or the OSQP
QP (RTI), warm-started from the shifted previous plan, or, on the first step and after a
reference jump, from a rollout of the inverse head along the reference; send the first action.
A failed or over-budget solve falls back to the shifted previous plan or the fallback action,
with a status in :attr:`MPC.diagnostics`; the action is always finite and inside the limits.
Until the first usable observation there is nothing to plan from: the MPC holds the action its
belief assumes (mid-range at the start), status ``"no_observation"``. An observation with an entry
outside the plausible observation range (:func:`model_observation_range`) is a missing sample too,
counted in ``diagnostics["rejected_observations"]``.

``MPC`` is a constructor of :class:`controllers.RecedingHorizonMPC` (the loop itself); the oracle
MPC (:mod:`acrkn_mpc.oracle`) is another. The model's step is the control period it was trained
at (``model.metadata["dt"]``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from acrkn_mpc.belief import BeliefTracker, ObservationTracker
from acrkn_mpc.dynamics import ACRKNDynamics, FFNNDynamics
from acrkn_mpc.inverse_chain import ReferenceInverseChain
from controllers import (
    ILQR,
    OSQPMPC,
    Bounds,
    Controller,
    Dynamics,
    ILQRConfig,
    ObservationRange,
    QPConfig,
    RecedingHorizonMPC,
    Solver,
    TrackingCost,
    WarmStart,
    observation_range,
)
from learned_models.acrkn import ACRKN
from learned_models.base import SequenceModel
from learned_models.baselines import FFNN

WARM_STARTS = ("inverse", "shift", "none")
EFFORT_REFERENCES = ("zero", "inverse")


@dataclass(frozen=True)
class MPCConfig:
    """Settings of :class:`MPC`. Weights are per unit of the observation (rad, rad/s) and of
    the action normalised by half its range (so one config suits torques and muscle inputs).

    Attributes:
        horizon: planned steps (each one control period).
        solver: "ilqr" or "qp" (OSQP, real-time iteration).
        warm_start: "inverse" (inverse-head rollout on the first step and after a reference
            jump, else the shifted plan), "shift" (shifted plan; the last action held at first) or
            "none" (the last action held every step).
        position_weight, velocity_weight: output weights (1/rad^2, 1/(rad/s)^2).
        terminal_factor: terminal output weight = factor x stage weight.
        effort_weight, rate_weight: on normalised ``u - u_ref`` and ``u_k - u_{k-1}``.
        effort_reference: what the effort term pulls toward: "zero" (``u_ref = 0``) or
            "inverse", the inverse head's feed-forward along the reference (the reference-driven
            chain of ``InverseFeedForward(belief="reference")``, run ``horizon - 1`` steps
            ahead, :class:`~acrkn_mpc.inverse_chain.ReferenceInverseChain`). Where the tracking
            cost leaves the actions partly free (pam's two muscles per joint: the pressure sum,
            the co-contraction, hardly moves the joint), the plan then keeps the head's choice
            instead of whatever its first plan started from.
        rate_limit: hard bound on ``|u_k - u_{k-1}|`` per control step (the first step against
            the last applied action) as a share of each action's half range, one share for all
            actions or one per action; None = no bound.
            A learned model knows little about fast torque changes its data never had, and a
            plan that uses them can chatter; a tight bound can itself destabilise the loop, so
            the shipped models use a ``rate_weight`` instead (docs/notebook/).
        max_iterations: iLQR iterations per step; 1 is the real-time-iteration scheme (one
            Gauss-Newton step per control step, warm-started from the shifted plan).
        sqp_iterations: QP solves per step (1 = RTI).
        qp_max_iterations: OSQP's iteration cap per QP (``QPConfig.max_iter``, whose default of
            1000 suits converged solves): a capped step goes on from OSQP's last iterate and the
            next step warm-starts from it, which keeps the QP step's tail time near its median.
        time_budget_s: per-step solve budget (s), None = none (missed control periods are
            reported by the runner); an anytime solve stops with its best plan so far.
        output_limit_weight: None = no output limits; else the joint position and velocity
            limits (:func:`output_limits`) are soft bounds of the plan's predicted outputs, each
            unit of violation squared costing this much (in the units of ``position_weight``);
            ``diagnostics["output_violation"]`` reports the plan's largest.
        jump_threshold: a reference step larger than this (rad) counts as a jump.
    """

    horizon: int = 20
    solver: str = "ilqr"
    warm_start: str = "inverse"
    position_weight: float = 1e4
    velocity_weight: float = 1e1
    terminal_factor: float = 5.0
    effort_weight: float = 1e-2
    effort_reference: str = "zero"
    rate_weight: float = 1e-1
    rate_limit: float | tuple[float, ...] | None = None
    max_iterations: int = 1
    sqp_iterations: int = 1
    qp_max_iterations: int = 200
    time_budget_s: float | None = None
    jump_threshold: float = 0.2
    output_limit_weight: float | None = None

    def __post_init__(self) -> None:
        if self.solver not in ("ilqr", "qp"):
            raise ValueError(f"solver must be 'ilqr' or 'qp', got {self.solver!r}")
        if self.warm_start not in WARM_STARTS:
            raise ValueError(f"warm_start must be one of {WARM_STARTS}, got {self.warm_start!r}")
        if self.effort_reference not in EFFORT_REFERENCES:
            raise ValueError(f"effort_reference must be one of {EFFORT_REFERENCES}, got {self.effort_reference!r}")
        for field in ("horizon", "max_iterations", "sqp_iterations", "qp_max_iterations"):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{field} must be an integer >= 1, got {value!r}")
        if self.rate_limit is not None:
            shares = np.atleast_1d(np.asarray(self.rate_limit, dtype=np.float64))
            if shares.ndim != 1 or not shares.size or not (np.isfinite(shares) & (shares > 0)).all():
                raise ValueError(
                    "rate_limit must be a share of the half action range > 0 (one, or one per action) or None, "
                    f"got {self.rate_limit!r}"
                )
            if isinstance(self.rate_limit, list):  # (from JSON settings: frozen and hashable like the rest)
                object.__setattr__(self, "rate_limit", tuple(float(v) for v in self.rate_limit))
        for field in ("position_weight", "velocity_weight", "terminal_factor", "effort_weight", "rate_weight"):
            value = getattr(self, field)
            if not (np.isfinite(value) and value >= 0):  # a negative weight makes the cost unbounded below
                raise ValueError(f"{field} must be finite and >= 0, got {value!r}")
        if self.time_budget_s is not None and not (np.isfinite(self.time_budget_s) and self.time_budget_s > 0):
            raise ValueError(
                f"time_budget_s must be a finite number of seconds > 0, or None; got {self.time_budget_s!r}"
            )
        if not (np.isfinite(self.jump_threshold) and self.jump_threshold > 0):
            raise ValueError(f"jump_threshold must be finite and > 0, got {self.jump_threshold!r}")
        w = self.output_limit_weight
        if w is not None and not (isinstance(w, (int, float)) and np.isfinite(w) and w > 0):
            raise ValueError(f"output_limit_weight must be finite and > 0, or None; got {w!r}")


def without_inverse_effort(settings: dict[str, Any]) -> dict[str, Any]:
    """MPC settings (``MPCConfig`` fields) for a planner without an inverse head (the FFNN
    model, the oracle): where ``effort_reference`` is "inverse", the effort term reverts to the
    defaults (``effort_reference`` and ``effort_weight`` dropped); other settings are kept."""
    if settings.get("effort_reference", "zero") == "zero":
        return dict(settings)
    return {k: v for k, v in settings.items() if k not in ("effort_reference", "effort_weight")}


def action_bounds(
    config: MPCConfig, low: np.ndarray, high: np.ndarray, outputs: ObservationRange | None = None
) -> Bounds:
    """The hard actuator bounds, with ``config.rate_limit`` as a per-step rate bound, and with
    ``config.output_limit_weight`` the soft output bounds ``outputs`` (shared by :class:`MPC`
    and the oracle MPC)."""
    rate = None
    if config.rate_limit is not None:
        half = (np.asarray(high, dtype=np.float64) - np.asarray(low, dtype=np.float64)) / 2
        shares = np.asarray(config.rate_limit, dtype=np.float64)
        if shares.ndim == 1 and shares.shape != half.shape:
            raise ValueError(f"rate_limit has {shares.size} shares for {half.size} actions")
        rate = shares * half
    if config.output_limit_weight is None or outputs is None:
        return Bounds(low, high, rate_max=rate)
    weight = config.output_limit_weight
    return Bounds(low, high, rate_max=rate, output_low=outputs[0], output_high=outputs[1], slack_quadratic=weight)


def output_limits(model: Any, low: ArrayLike | None = None, high: ArrayLike | None = None) -> ObservationRange:
    """The soft output limits ``(low, high)``, ``(d_o,)`` each, of an MPC on ``model``: ``low`` /
    ``high`` when given, else the model's metadata ``joint_low`` / ``joint_high`` on the positions
    and ``+-velocity_limit`` on the velocities (what ``sim`` writes into the episode files).

    Raises:
        ValueError: none given and the metadata has no joint limits, or not ``(d_o,)`` with low < high.
    """
    d_o = int(model.obs_dim)
    if low is None and high is None:
        meta = getattr(model, "metadata", {}) or {}
        if meta.get("joint_low") is None or meta.get("joint_high") is None or meta.get("velocity_limit") is None:
            raise ValueError(
                "output_limit_weight needs the joint limits: the model's metadata has no joint_low / joint_high / "
                "velocity_limit; pass output_low= and output_high= (e.g. from the robot)"
            )
        vel = np.asarray(meta["velocity_limit"], dtype=np.float64)
        low = np.concatenate([np.asarray(meta["joint_low"], dtype=np.float64), -vel])
        high = np.concatenate([np.asarray(meta["joint_high"], dtype=np.float64), vel])
    bounds = observation_range(low, high, d_o, "the MPC's output limits")
    if bounds is None:
        raise ValueError("output_low and output_high must be given together")
    return bounds


def model_mpc_config(model: Any) -> MPCConfig:
    """The :class:`MPCConfig` a model carries: the defaults, overridden by the fields in its
    metadata's ``"mpc"`` entry (filled by ``learned_models.pretrained.load_model`` from the
    ``<stem>.settings.json`` beside a checkpoint); an unknown field is an error, not ignored."""
    fields = dict(getattr(model, "metadata", {}).get("mpc") or {})
    unknown = set(fields) - set(MPCConfig.__dataclass_fields__)
    if unknown:
        raise ValueError(f"the model's metadata 'mpc' has unknown MPCConfig fields {sorted(unknown)}")
    return MPCConfig(**fields)


def tracking_cost(config: MPCConfig, obs_dim: int, action_low: np.ndarray, action_high: np.ndarray) -> TrackingCost:
    """The MPC's tracking-cost weights (shared by :class:`MPC` and the oracle MPC).

    Output weights ``position_weight`` on the first half of the observation (rad) and
    ``velocity_weight`` on the second (all positions when ``obs_dim`` is odd), terminal
    ``terminal_factor`` times that; effort and rate weights divided by the squared half range
    of each action, so they act on the action normalised to [-1, 1].

    Args:
        config: the MPC settings.
        obs_dim: d_o, the outputs are the whole observation.
        action_low, action_high: ``(d_a,)`` actuator limits.
    """
    n_pos = obs_dim // 2 if obs_dim % 2 == 0 else obs_dim
    w = np.full(obs_dim, config.position_weight)
    w[n_pos:] = config.velocity_weight
    scale2 = ((np.asarray(action_high, dtype=np.float64) - np.asarray(action_low, dtype=np.float64)) / 2) ** 2
    return TrackingCost(w, config.effort_weight / scale2, config.rate_weight / scale2, config.terminal_factor * w)


def _limits(
    model: SequenceModel, action_low: ArrayLike | None, action_high: ArrayLike | None
) -> tuple[np.ndarray, np.ndarray]:
    meta = model.metadata
    low = action_low if action_low is not None else meta.get("action_low")
    high = action_high if action_high is not None else meta.get("action_high")
    if low is None or high is None:
        raise ValueError("the model's metadata has no action_low/action_high; pass action_low= and action_high=")
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    if low.shape != (model.act_dim,) or high.shape != (model.act_dim,) or (low > high).any():
        raise ValueError(f"action limits must be ({model.act_dim},) with low <= high, got {low}, {high}")
    return low, high


def make_solver(config: MPCConfig, dynamics: Dynamics, bounds: Bounds) -> Solver:
    """The solver ``config`` names, on ``dynamics`` (shared by :class:`MPC` and the oracle MPC)."""
    c = config
    if c.solver == "ilqr":
        il = ILQRConfig(max_iterations=c.max_iterations, time_budget_s=c.time_budget_s)
        return ILQR(dynamics, c.horizon, bounds, il)
    qp = QPConfig(sqp_iterations=c.sqp_iterations, max_iter=c.qp_max_iterations, time_budget_s=c.time_budget_s)
    return OSQPMPC(dynamics, c.horizon, bounds, qp)


def config_with(base: MPCConfig, **overrides: Any) -> MPCConfig:
    """``base`` with the overrides that are not None."""
    return MPCConfig(**{**base.__dict__, **{k: v for k, v in overrides.items() if v is not None}})


# The plausibility box of a model without a declared range: its training observations' mean
# +- NORMALISER_SIGMAS standard deviations, at least +- MIN_HALF_WIDTH (observation units, rad and
# rad/s). Wide on purpose (a real sample must never be refused; the training data rarely span
# more than a few standard deviations), so that only a sensor fault (1e6 rad) lands outside.
NORMALISER_SIGMAS = 100.0
MIN_HALF_WIDTH = 1.0


def model_observation_range(
    model: Any, low: ArrayLike | None = None, high: ArrayLike | None = None
) -> ObservationRange:
    """The plausible observation range ``(low, high)``, ``(d_o,)`` each, that a controller on
    ``model`` treats an observation outside of as a missing sample.

    In this order: ``low`` and ``high`` when given (e.g. ``robot.observation_low`` /
    ``robot.observation_high``); else the model's metadata ``"observation_low"`` /
    ``"observation_high"`` (what ``sim`` writes into the episode files a model is trained on);
    else the model normaliser's ``obs_mean +- max(NORMALISER_SIGMAS obs_std, MIN_HALF_WIDTH)``.

    Raises:
        ValueError: the range given (or in the metadata) is not ``(d_o,)`` with low < high
            (``controllers.ProblemError``).
    """
    d_o = int(model.obs_dim)
    if low is not None or high is not None:
        bounds = observation_range(low, high, d_o, "the MPC's observation range")
    else:
        meta = getattr(model, "metadata", {}) or {}
        bounds = observation_range(
            meta.get("observation_low"), meta.get("observation_high"), d_o, "the model's metadata observation range"
        )
    if bounds is not None:
        return bounds
    norm = model.normalizer
    mean, std = (t.detach().double().cpu().numpy().reshape(-1) for t in (norm.obs_mean, norm.obs_std))
    half = np.maximum(NORMALISER_SIGMAS * std, MIN_HALF_WIDTH)
    return mean - half, mean + half


def _acrkn_parts(
    model: ACRKN, initial_action: np.ndarray, bounds: ObservationRange, nis_threshold: float | None = None
) -> tuple[ACRKNDynamics, BeliefTracker]:
    dynamics = ACRKNDynamics(model)  # one planning copy and one weight extraction, shared
    low, high = bounds
    tracker = BeliefTracker(
        dynamics.model,
        initial_action,
        dynamics.numpy_step,
        observation_low=low,
        observation_high=high,
        nis_threshold=nis_threshold,
    )
    return dynamics, tracker


def _ffnn_parts(
    model: FFNN, initial_action: np.ndarray, bounds: ObservationRange, nis_threshold: float | None = None
) -> tuple[FFNNDynamics, ObservationTracker]:
    """(``nis_threshold`` is ignored: the FFNN's estimate is the observation, with no innovation.)"""
    dynamics = FFNNDynamics(model)
    low, high = bounds
    return dynamics, ObservationTracker(dynamics, initial_action, observation_low=low, observation_high=high)


# The planning dynamics and the state estimator of each kind of trained model.
PLANNING_MODELS: tuple[tuple[type, Any], ...] = ((ACRKN, _acrkn_parts), (FFNN, _ffnn_parts))


def _parts_of(model: Any) -> Any:
    """The :data:`PLANNING_MODELS` factory ``(model, initial_action, observation_range,
    nis_threshold) -> (dynamics, estimator)`` of
    ``model``'s kind, or a ``TypeError`` that names the kinds the MPC plans on."""
    for kind, parts in PLANNING_MODELS:
        if isinstance(model, kind):
            return parts
    raise TypeError(_not_a_model(model))


def _not_a_model(model: Any) -> str:
    kinds = " or ".join(k.__name__ for k, _ in PLANNING_MODELS)
    return f"MPC plans on a trained {kinds} model (e.g. acrkn_mpc.load_pretrained('panda')), got {type(model).__name__}"


class MPC(RecedingHorizonMPC):
    """MPC on a trained ac-RKN (``from acrkn_mpc import MPC``).

    Input checks of :meth:`act` / :meth:`follow`: an observation that is not ``d_o`` numbers
    (another size, a dict, strings) is a ``ValueError``, raised before the belief moves; one with
    an entry outside :attr:`observation_range` (or not finite) is a missing sample, counted in
    ``diagnostics["rejected_observations"]`` when it came with ``valid=True``; a reference window
    shorter than ``horizon + 1`` rows is padded with its last row (for the inverse effort
    reference too); a reference row outside :attr:`observation_range` (finite but absurd, e.g.
    1e300 rad) is a ``controllers.ProblemError``, raised before any state moves (fed to the
    model, it would overflow the inverse chain for good).

    Args:
        model: a trained :class:`~learned_models.acrkn.ACRKN` (or, as the "MPC on another
            learned model" baseline, a :class:`~learned_models.baselines.FFNN`); its metadata
            supplies the action limits and control period unless given here.
        horizon, solver, warm_start: shortcuts for the :class:`MPCConfig` fields (default: the
            settings the model carries, else ``MPCConfig``'s; the demo plans
            ``acrkn_mpc.demo.DEFAULT_HORIZON`` steps).
        config: full settings (``horizon``/``solver``/``warm_start`` override it when given);
            default: the settings the model carries (:func:`model_mpc_config`), with
            ``warm_start="shift"`` for a model without an inverse head when neither its settings
            nor the arguments name a warm start (asking for "inverse" on such a model is an error).
        action_low, action_high: ``(d_a,)`` actuator limits (default: ``model.metadata``).
        fallback: optional controller used when a solve fails and no previous plan exists.
        observation_low, observation_high: ``(d_o,)`` the plausible observation range
            (observation units, e.g. ``robot.observation_low`` / ``robot.observation_high``); an
            observation with an entry outside it is a missing sample, counted in
            ``diagnostics["rejected_observations"]``. Default: the model's metadata, else a box of
            100 standard deviations of its training observations (:func:`model_observation_range`).
        output_low, output_high: ``(d_o,)`` the soft output limits used with
            ``config.output_limit_weight`` (default: the model's joint and velocity limits,
            :func:`output_limits`).
        nis_threshold: the smoothed innovation statistic above which ``diagnostics`` say
            ``model_mismatch`` (:mod:`acrkn_mpc.monitor`; ``nis`` and ``nis_mean`` are reported
            every step regardless). Default: the model's settings (``"monitor"`` entry), else
            None (never flags).
    """

    def __init__(
        self,
        model: SequenceModel,
        horizon: int | None = None,
        solver: str | None = None,
        warm_start: str | None = None,
        config: MPCConfig | None = None,
        action_low: Any = None,
        action_high: Any = None,
        fallback: Controller | None = None,
        observation_low: Any = None,
        observation_high: Any = None,
        nis_threshold: float | None = None,
        output_low: Any = None,
        output_high: Any = None,
    ) -> None:
        parts = _parts_of(model)  # (a TypeError before its config or metadata is read)
        base = config or model_mpc_config(model)
        has_head = bool(getattr(getattr(model, "config", None), "inverse", False))
        carried = (getattr(model, "metadata", {}).get("mpc") or {}).keys()
        if config is None and warm_start is None and not has_head and "warm_start" not in carried:
            base = config_with(base, warm_start="shift")  # (the default guess needs a head the model lacks)
        self.config = c = config_with(base, horizon=horizon, solver=solver, warm_start=warm_start)
        for field in ("warm_start", "effort_reference"):
            if getattr(c, field) == "inverse" and not getattr(model.config, "inverse", False):
                raise ValueError(f"{field}='inverse' needs a model with an inverse head (config.inverse=True)")
        self.low, self.high = _limits(model, action_low, action_high)
        self.observation_range = model_observation_range(model, observation_low, observation_high)
        if nis_threshold is None:
            nis_threshold = (getattr(model, "metadata", {}).get("monitor") or {}).get("nis_threshold")
        self.dynamics, self.tracker = parts(model, (self.low + self.high) / 2, self.observation_range, nis_threshold)
        limits = None if c.output_limit_weight is None else output_limits(model, output_low, output_high)
        bounds = action_bounds(c, self.low, self.high, limits)
        H = c.horizon  # the chain's last row asks for the window's last row
        chain = None
        if c.effort_reference == "inverse":
            chain = ReferenceInverseChain(self.dynamics.model, self.low, self.high, H - 1, H, self.dynamics.numpy_step)
        if c.warm_start == "inverse":
            warm = WarmStart(self._inverse_guess, shift=True, cold_on_jump=True)
        else:
            warm = WarmStart(self.held_action, shift=c.warm_start == "shift")
        super().__init__(
            self.tracker,
            make_solver(c, self.dynamics, bounds),
            tracking_cost(c, self.dynamics.output_dim, self.low, self.high),
            bounds,
            self.dynamics.output_dim,
            H,
            warm,
            fallback=fallback,
            effort_reference=chain,
            jump_threshold=c.jump_threshold,
            reference_range=self.observation_range,  # (a reference no sensor could report is broken)
        )

    def _inverse_guess(self, y_ref: np.ndarray) -> np.ndarray:
        """The inverse head's rollout along the reference from the current belief."""
        return self.tracker.inverse_rollout(y_ref, self.low, self.high)
