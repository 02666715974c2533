"""The normalised innovation statistic (NIS) of the filter and the consistency monitor on it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from acrkn_mpc.monitor import CALIBRATION_BURN_IN, ConsistencyMonitor, calibrate_nis_threshold, nis_along
from learned_models.acrkn_filter_numpy import NumpyFilter
from learned_models.data import Episodes
from learned_models.registry import ModelSizes, build_model

N_J = 2


def _model(seed: int = 0):
    torch.manual_seed(seed)
    sizes = ModelSizes(lod=8, num_basis=4, encoder_hidden=(24,), decoder_hidden=(24,), control_hidden=(24, 24))
    model = build_model("acrkn", 2 * N_J, N_J, sizes)
    g = np.random.default_rng(seed)
    obs = np.cumsum(g.normal(size=(16, 30, 2 * N_J)) * 0.05, 1).astype(np.float32)
    act = g.uniform(-1, 1, size=(16, 30, N_J)).astype(np.float32)
    model.normalizer.fit(obs, act)
    return model.double().eval()


def test_nis_is_the_squared_innovation_over_its_variance_from_the_torch_model():
    model = _model()
    filt = NumpyFilter(model)
    g = np.random.default_rng(1)
    prior = filt.predict(filt.initial(), g.uniform(-1, 1, N_J))
    prior = prior._replace(cov=prior.cov * g.uniform(0.5, 2.0, prior.cov.shape))
    obs = g.normal(size=2 * N_J)
    post, nis = filt.filter_with_nis(prior, obs)
    with torch.no_grad():  # the model's own encoder, independently of the numpy copy
        w, r = model.encode(model.normalizer.norm("obs", torch.from_numpy(obs[None])))
    e = w[0].numpy() - prior.mean[: filt.m]
    expected = float(np.mean(e**2 / (prior.cov[0] + r[0].numpy())))
    assert nis == pytest.approx(expected, rel=1e-10)
    same = filt.filter(prior, obs)
    assert np.array_equal(same.mean, post.mean) and np.array_equal(same.cov, post.cov)
    assert filt.filter_with_nis(prior, obs, valid=False) == (prior, None)
    assert filt.filter_with_nis(prior, np.full(2 * N_J, np.nan))[1] is None


def test_monitor_smooths_keeps_its_average_through_missing_steps_and_flags_above_threshold():
    mon = ConsistencyMonitor(threshold=1.0, smoothing_steps=4)
    assert mon.report() == {"nis": None, "nis_mean": None, "nis_threshold": 1.0, "model_mismatch": False}
    mon.update(0.5)
    assert mon.nis_mean == 0.5 and not mon.mismatch
    mon.update(None)
    assert mon.nis is None and mon.nis_mean == 0.5
    mon.update(2.5)  # 0.5 + (2.5 - 0.5) / 4
    assert mon.nis_mean == pytest.approx(1.0) and not mon.mismatch
    mon.update(2.5)
    assert mon.nis_mean == pytest.approx(1.375) and mon.mismatch and mon.report()["model_mismatch"]
    mon.update(float("nan"))
    assert mon.nis is None and mon.nis_mean == pytest.approx(1.375)
    mon.reset()
    assert mon.nis_mean is None and not mon.mismatch
    assert not ConsistencyMonitor(threshold=None).mismatch
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="threshold"):
            ConsistencyMonitor(threshold=bad)
    with pytest.raises(ValueError, match="smoothing_steps"):
        ConsistencyMonitor(smoothing_steps=0)


def test_calibration_takes_the_quantile_of_the_smoothed_nis_and_corrupted_data_rise_above_it():
    model = _model()
    g = np.random.default_rng(2)
    obs = np.cumsum(g.normal(size=(6, 80, 2 * N_J)) * 0.05, 1)
    act = g.uniform(-1, 1, size=(6, 80, N_J))
    episodes = Episodes(list(obs), list(act))
    cal = calibrate_nis_threshold(model, episodes, quantile=0.9, factor=1.0)
    assert cal["steps"] == 6 * (80 - CALIBRATION_BURN_IN)
    assert cal["nis_threshold"] == pytest.approx(cal["nis_quantile"]) and cal["nis_median"] <= cal["nis_quantile"]
    filt = NumpyFilter(model)
    raw = nis_along(filt, obs[0], act[0])
    assert np.isnan(raw[0]) and np.isfinite(raw[1:]).all()
    jumped = obs[0].copy()
    jumped[40:] += 3.0  # the plant no longer does what the model predicts
    assert np.nanmean(nis_along(filt, jumped, act[0])[40:45]) > np.nanmean(raw[40:45])
    assert calibrate_nis_threshold(model, episodes, factor=2.0)["nis_threshold"] == pytest.approx(
        2.0 * calibrate_nis_threshold(model, episodes)["nis_quantile"]
    )
    with pytest.raises(ValueError, match="quantile"):
        calibrate_nis_threshold(model, episodes, quantile=1.0)
    with pytest.raises(ValueError, match="no steps"):
        calibrate_nis_threshold(model, Episodes([obs[0][:10]], [act[0][:10]]))


@pytest.mark.mujoco
def test_the_mpc_reports_the_statistic_and_flags_when_the_robot_stops_doing_what_the_model_predicts():
    from acrkn_mpc import MPC, load_pretrained
    from learned_models.pretrained import load_settings
    from sim import make_reference, make_robot

    model = load_pretrained("hydraulic")
    threshold = load_settings("hydraulic")["monitor"]["nis_threshold"]
    robot = make_robot("hydraulic")
    ref = make_reference(robot, n_waypoints=2, seed=3)
    mpc = MPC(model, horizon=5)
    obs = robot.reset(q0=ref.q[0])
    assert mpc.diagnostics == {}
    for k in range(120):  # tracking as the model predicts: no flag
        obs = robot.step(mpc.act(obs, ref.window(k, mpc.lookahead)))
        d = mpc.diagnostics
        assert d["nis_threshold"] == threshold and (k == 0) == (d["nis"] is None)
    assert 0 < d["nis_mean"] < threshold and not d["model_mismatch"]
    q = robot.position_slice
    flagged = []
    for k in range(120, 160):  # the sensor now reads the joints 0.3 rad off (a plant the model does not know)
        shifted = obs.copy()
        shifted[q] += 0.3
        obs = robot.step(mpc.act(shifted, ref.window(k, mpc.lookahead)))
        flagged.append(mpc.diagnostics["model_mismatch"])
    assert any(flagged) and flagged[-1]
    quiet = MPC(model, horizon=5, nis_threshold=1e9)
    quiet.act(robot.reset(q0=ref.q[0]), ref.window(0, quiet.lookahead))
    assert quiet.diagnostics["nis_threshold"] == 1e9


@pytest.mark.mujoco
def test_calibrate_monitor_script_dry_run_prints_the_entry_and_writes_nothing(tmp_path, capsys):
    from learned_models.pretrained import settings_path
    from scripts import calibrate_monitor

    before = settings_path("hydraulic", "acrkn").read_text()
    assert calibrate_monitor.main(["--robots", "hydraulic", "--cache", str(tmp_path), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("hydraulic: {") and '"nis_threshold"' in out
    assert settings_path("hydraulic", "acrkn").read_text() == before
    entry = calibrate_monitor.calibrate("hydraulic", tmp_path, 0.999, 1.5)  # the collection is cached now
    assert entry["nis_threshold"] > 0 and "0.999 quantile" in entry["calibration"]
    with pytest.raises(SystemExit):
        calibrate_monitor.main(["--robots", "hydraulic", "--factor", "0.5", "--dry-run"])
