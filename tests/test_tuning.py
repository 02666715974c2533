"""Tuning the MPC's cost with Optuna: the objective, a study that resumes from SQLite, and a first
trial that is the model's own settings (so the result is never worse than them)."""

from __future__ import annotations

import math

import pytest

from acrkn_mpc.tuning import objective

optuna = pytest.importorskip("optuna")


def test_the_objective_charges_a_lost_reference_what_it_loses_by():
    tracked = {"rmse": 0.01, "max_error": 0.03, "action_rate_rms": 0.1, "finite": True, "error": None}
    lost = {"rmse": 0.02, "max_error": 0.35, "action_rate_rms": 0.1, "finite": True, "error": None}
    assert objective([tracked]) == pytest.approx(0.01 + 0.01 * 0.1)
    assert objective([tracked, lost]) == pytest.approx((0.011 + 0.02 + 0.30 + 0.001) / 2)
    assert objective([{**tracked, "finite": False}]) == math.inf


@pytest.mark.mujoco
def test_a_study_resumes_from_sqlite_and_starts_from_the_carried_settings(tmp_path):
    from acrkn_mpc import load_pretrained, make_robot
    from acrkn_mpc.mpc import model_mpc_config
    from acrkn_mpc.tuning import tune_mpc

    model, robot = load_pretrained("hydraulic"), make_robot("hydraulic")
    storage = f"sqlite:///{tmp_path / 'tune.db'}"
    space = {"rate_weight": (1e-2, 1e2, True), "horizon": (5, 10, False)}
    first = tune_mpc(model, robot, [11], trials=2, storage=storage, n_steps=40, space=space, progress=False)
    assert first.trials == 2 and set(first.settings) == {"rate_weight", "horizon"}
    study = optuna.load_study(study_name="mpc", storage=storage)
    carried = model_mpc_config(model)
    assert study.trials[0].params == {"rate_weight": carried.rate_weight, "horizon": min(carried.horizon, 10)}
    assert first.baseline == study.trials[0].value and first.value <= first.baseline
    again = tune_mpc(model, robot, [11], trials=1, storage=storage, n_steps=40, space=space, progress=False)
    assert again.trials == 3 and again.value <= first.value
    assert [row[0] for row in again.per_reference] == [11]
    with pytest.raises(ValueError, match="not MPCConfig fields"):
        tune_mpc(model, robot, [11], trials=1, space={"gain": (1.0, 2.0, False)}, progress=False)
