"""Tuning an MPC's cost by Bayesian optimisation (Optuna) on validation references.

``tune_mpc(model, robot, seeds)`` runs closed loops of ``MPC(model, config=...)`` on the
references ``make_reference(robot, n_waypoints=3, seed=s)`` for each trial's settings and
minimises :func:`objective`: the mean joint RMSE plus, per reference, how far its max error goes
beyond ``lost_above`` (a lost reference costs what it loses by), plus a chatter term on the
command change. The study lives in ``storage`` (an SQLite URL, e.g. ``"sqlite:///tune.db"``), so
an interrupted tuning resumes where it stopped. The result's ``settings`` are ``MPCConfig``
fields, what a ``<stem>.settings.json`` carries under ``"mpc"``.

Tune on references that the evaluation does not use. Optuna is an optional dependency
(``pip install -e ".[tune]"``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from acrkn_mpc.mpc import MPC, model_mpc_config
from sim import make_reference, run_closed_loop
from sim.metrics import LOST_ABOVE

#: the searched ranges, (low, high, log scale) per ``MPCConfig`` field; ``horizon`` is an integer
SPACE: dict[str, tuple[float, float, bool]] = {
    "horizon": (8, 25, False),
    "position_weight": (1e2, 1e6, True),
    "velocity_weight": (1e-2, 1e3, True),
    "rate_weight": (1e-3, 1e3, True),
    "effort_weight": (1e-4, 1e2, True),
}


@dataclass(frozen=True)
class TuneResult:
    """What a tuning found.

    Attributes:
        settings: the best trial's ``MPCConfig`` fields (searched ones only).
        value: its objective.
        trials: how many trials the study holds (resumed ones included).
        per_reference: the best trial's ``(seed, rmse, max_error)`` rows.
        baseline: the objective of the settings the model carries (trial 0 of a new study).
    """

    settings: dict[str, Any]
    value: float
    trials: int
    per_reference: list[tuple[int, float, float]]
    baseline: float | None


def objective(metrics: list[dict[str, Any]], lost_above: float = LOST_ABOVE, chatter_weight: float = 0.01) -> float:
    """``mean(rmse + max(0, max_error - lost_above)) + chatter_weight * mean(action_rate_rms)``
    over the references' metrics (rad; the chatter is a share of the half range per step). A run
    that diverged or ended early counts as infinite."""
    costs = []
    for m in metrics:
        if not m.get("finite", True) or m.get("error"):
            return math.inf
        excess = max(0.0, float(m["max_error"]) - lost_above)
        chatter = float(m.get("action_rate_rms", 0.0))
        costs.append(float(m["rmse"]) + excess + chatter_weight * (chatter if math.isfinite(chatter) else 0.0))
    return float(np.mean(costs))


def tune_mpc(
    model: Any,
    robot: Any,
    seeds: list[int],
    trials: int = 30,
    storage: str | None = None,
    study_name: str = "mpc",
    n_steps: int | None = None,
    space: dict[str, tuple[float, float, bool]] | None = None,
    lost_above: float = LOST_ABOVE,
    chatter_weight: float = 0.01,
    seed: int = 0,
    progress: bool = True,
) -> TuneResult:
    """Tune the cost of ``MPC(model)`` on ``robot``'s references ``seeds`` for ``trials`` more
    trials (TPE sampler, seeded). A new study's first trial is the settings the model carries.

    Raises:
        ImportError: optuna is not installed.
        ValueError: no seeds, ``trials < 1``, or a searched field that ``MPCConfig`` lacks.
    """
    import optuna

    if not seeds:
        raise ValueError("tune_mpc needs at least one validation reference seed")
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ValueError(f"trials must be an integer >= 1, got {trials!r}")
    space = dict(SPACE if space is None else space)
    base = model_mpc_config(model)
    unknown = set(space) - set(base.__dataclass_fields__)
    if unknown:
        raise ValueError(f"searched fields {sorted(unknown)} are not MPCConfig fields")
    references = [make_reference(robot, n_waypoints=3, seed=s) for s in seeds]

    def run(settings: dict[str, Any]) -> list[dict[str, Any]]:
        config = replace(base, **settings)
        return [
            run_closed_loop(robot, MPC(model, config=config), ref, seed=s, n_steps=n_steps, record_states=False).metrics
            for s, ref in zip(seeds, references, strict=True)
        ]

    def trial_fn(trial: Any) -> float:
        settings: dict[str, Any] = {}
        for name, (low, high, log) in space.items():
            if name == "horizon":
                settings[name] = trial.suggest_int(name, int(low), int(high))
            else:
                settings[name] = trial.suggest_float(name, low, high, log=log)
        metrics = run(settings)
        trial.set_user_attr(
            "per_reference", [(s, m["rmse"], m["max_error"]) for s, m in zip(seeds, metrics, strict=True)]
        )
        return objective(metrics, lost_above, chatter_weight)

    if not progress:
        optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=seed)
    study = optuna.create_study(study_name=study_name, storage=storage, sampler=sampler, load_if_exists=True)
    if not study.trials:  # start from what the model carries, so the result is never worse than it
        carried = {k: getattr(base, k) for k in space}
        clipped = {k: min(max(v, space[k][0]), space[k][1]) for k, v in carried.items()}
        study.enqueue_trial(clipped)
    study.optimize(trial_fn, n_trials=trials, show_progress_bar=progress)
    best = study.best_trial
    settings = {k: (int(v) if k == "horizon" else float(v)) for k, v in best.params.items()}
    baseline = study.trials[0].value if study.trials and study.trials[0].value is not None else None
    rows = [tuple(r) for r in best.user_attrs.get("per_reference", [])]
    return TuneResult(settings, float(best.value), len(study.trials), rows, baseline)  # type: ignore[arg-type]
