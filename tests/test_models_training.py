"""Data, training and evaluation of the learned models."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from learned_models.data import Episodes, load_episodes, load_pam, make_windows, split_episodes
from learned_models.errors import DataError
from learned_models.evaluate import k_step_rmse, plot_predictions
from learned_models.registry import MODEL_NAMES, ModelSizes, build_model
from learned_models.train import TrainConfig, evaluate_loss, imputation_mask, train_model

SMALL = ModelSizes(lod=8, num_basis=3, encoder_hidden=(32,), decoder_hidden=(32,), control_hidden=(32,))


def oscillator_windows(n: int, T: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A damped, action-driven oscillator observed as (position, velocity): (n, T, 2), (n, T, 1)."""
    rng = np.random.default_rng(seed)
    dt, k, c = 0.1, 4.0, 0.4
    obs = np.zeros((n, T, 2), np.float32)
    act = rng.normal(size=(n, T, 1)).astype(np.float32)
    x = rng.normal(size=(n, 2))
    for t in range(T):
        obs[:, t] = x
        acc = -k * x[:, 0] - c * x[:, 1] + 2.0 * act[:, t, 0]
        x = np.stack([x[:, 0] + dt * x[:, 1], x[:, 1] + dt * acc], 1)
    return obs, act


def test_acrkn_overfits_a_tiny_data_set():
    torch.manual_seed(0)
    train = oscillator_windows(8, 15, seed=1)
    model = build_model("acrkn", 2, 1, SMALL)
    cfg = TrainConfig(epochs=60, batch_size=8, lr=1e-2, imputation=0.0, patience=1000, progress=False, max_minutes=2)
    model.normalizer.fit(*train)
    before = evaluate_loss(model, *(torch.as_tensor(x) for x in train), torch.ones(8, 15, dtype=torch.bool))
    result = train_model(model, train, train, cfg)
    assert result.best_val < 0.15 * before, (before, result.best_val)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_every_model_trains_a_few_steps(name):
    torch.manual_seed(0)
    train, val = oscillator_windows(16, 15, 2), oscillator_windows(4, 15, 3)
    model = build_model(name, 2, 1, SMALL)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    result = train_model(model, train, val, TrainConfig(epochs=2, batch_size=8, progress=False))
    assert np.isfinite(result.best_val)
    if name != "copy_last":
        assert any(not torch.equal(before[k], v) for k, v in model.state_dict().items() if "normalizer" not in k)


def test_best_checkpoint_is_really_the_best_and_runs_reproduce():
    train, val = oscillator_windows(32, 15, 4), oscillator_windows(8, 15, 5)
    cfg = TrainConfig(epochs=6, batch_size=8, lr=2e-2, imputation=0.5, progress=False, seed=3)
    results = []
    for _ in range(2):
        torch.manual_seed(7)
        model = build_model("acrkn", 2, 1, SMALL)
        results.append((train_model(model, train, val, cfg), model))
    (res, model), (res2, model2) = results
    vals = [h[2] for h in res.history]
    assert res.best_val == min(vals) and res.best_epoch == int(np.argmin(vals))
    # the model handed back holds the best epoch's weights: its validation loss is the best one
    v_valid = imputation_mask((8, 15), 0.5, 5, torch.Generator().manual_seed(10_000 + 3))
    assert evaluate_loss(model, *(torch.as_tensor(x) for x in val), v_valid) == pytest.approx(res.best_val, rel=1e-6)
    assert res.history == res2.history  # same seed, same run
    assert all(
        torch.equal(a, b) for a, b in zip(model.state_dict().values(), model2.state_dict().values(), strict=True)
    )


def test_imputation_mask_keeps_the_first_steps_and_drops_the_fraction():
    mask = imputation_mask((2000, 40), 0.75, 5, torch.Generator().manual_seed(0))
    assert mask[:, :5].all()
    assert abs((~mask[:, 5:]).float().mean().item() - 0.75) < 0.01


def test_k_step_rmse_on_a_hand_checkable_case():
    # o_t = v t (a ramp): copy-last is wrong by exactly k * v after k steps.
    T, v = 30, np.array([0.1, -0.3], np.float32)
    obs = (np.arange(T, dtype=np.float32)[None, :, None] * v).repeat(3, 0)
    act = np.zeros((3, T, 1), np.float32)
    res = k_step_rmse(build_model("copy_last", 2, 1), obs, act, ks=(1, 4, 10))
    for k in (1, 4, 10):
        assert res.rmse[k] == pytest.approx(k * np.sqrt(np.mean(v**2)), rel=1e-5)
        assert res.pairs[k] == 3 * (T - k - 5 + 1)
        assert res.mae[k] == pytest.approx(k * np.mean(np.abs(v)), rel=1e-5)


def test_episode_file_round_trip_split_and_windows(tmp_path):
    rng = np.random.default_rng(0)
    lengths = rng.integers(50, 90, size=20)
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    N = int(offsets[-1])
    obs = np.arange(N, dtype=np.float32)[:, None].repeat(3, 1)  # row index = global time
    meta = {"format": "acrkn-episodes", "version": 1, "robot": "test", "dt": 0.01}
    path = tmp_path / "episodes.npz"
    np.savez_compressed(
        path, obs=obs, action=np.zeros((N, 2), np.float32), episode_offsets=offsets, metadata=np.array(json.dumps(meta))
    )
    ep = load_episodes(path)
    assert len(ep) == 20 and ep.obs_dim == 3 and ep.act_dim == 2 and ep.metadata["robot"] == "test"
    split = split_episodes(ep, seed=0)
    starts = [{int(o[0, 0]) for o in part.obs} for part in (split.train, split.val, split.test)]
    assert not (starts[0] & starts[1]) and not (starts[0] & starts[2]) and not (starts[1] & starts[2])
    assert sum(len(s) for s in starts) == 20
    assert split_episodes(ep, seed=0).test.obs[0][0, 0] == split.test.obs[0][0, 0]  # fixed by the seed
    w_obs, _ = make_windows(split.train, 40)
    assert w_obs.shape[1:] == (40, 3)
    assert np.all(np.diff(w_obs[..., 0], axis=1) == 1)  # no window crosses an episode boundary


def test_bad_episode_files_are_clear_errors(tmp_path):
    with pytest.raises(DataError, match="not found"):
        load_episodes(tmp_path / "nope.npz")
    np.savez(tmp_path / "bad.npz", obs=np.zeros((5, 2)))
    with pytest.raises(DataError, match="lacks"):
        load_episodes(tmp_path / "bad.npz")
    with pytest.raises(DataError, match="same T"):
        Episodes([np.zeros((5, 2))], [np.zeros((4, 1))])


def test_prediction_plot_is_written(tmp_path):
    obs, act = oscillator_windows(3, 20, 0)
    model = build_model("acrkn", 2, 1, SMALL)
    model.normalizer.fit(obs, act)
    path = plot_predictions(model, obs, act, tmp_path / "pred.png", context=5)
    assert path.stat().st_size > 10_000


@pytest.mark.data
def test_pam_loader_and_evaluator_reproduce_the_published_copy_last_figures(pam_path):
    ep = load_pam(pam_path, action_input="pressure")
    assert len(ep) == 2769 and ep.obs_dim == 4 and ep.act_dim == 8
    raw = load_pam(pam_path, action_input="action_cumsum", drop_last=False)
    assert sum(len(o) for o in raw.obs) == 296_837
    assert all(len(a) == len(b) + 1 for a, b in zip(raw.obs, ep.obs, strict=True))
    # the authors' windowing (evaluation.md): starts 0, 40, ... kept while start + 40 < length - 1
    ow, aw = [], []
    for o, a in zip(raw.obs, raw.act, strict=True):
        for s in range(0, len(o), 40):
            if s + 40 < len(o) - 1:
                ow.append(o[s : s + 40])
                aw.append(a[s : s + 40])
    res = k_step_rmse(build_model("copy_last", 4, 8), np.stack(ow), np.stack(aw), ks=(1, 3, 5, 7, 10))
    published = {1: 0.0203, 3: 0.0607, 5: 0.1003, 7: 0.1390, 10: 0.1957}
    for k, v in published.items():
        assert round(res.rmse[k], 4) == v


@pytest.mark.parametrize("name", ["ffnn_inverse", "lstm_inverse", "acrkn_inverse"])
def test_inverse_models_recover_the_action_of_a_known_system(name):
    # The oscillator's action is a function of (o_t, o_{t+1}) (velocity change), so an inverse
    # model can learn it; an untrained one cannot.
    torch.manual_seed(0)
    train, val = oscillator_windows(64, 20, 7), oscillator_windows(16, 20, 8)
    model = build_model(name, 2, 1, SMALL)
    cfg = TrainConfig(epochs=40, batch_size=16, lr=1e-2, imputation=0.0, patience=1000, progress=False, max_minutes=2)
    train_model(model, train, val, cfg)
    out = model(*(torch.as_tensor(x) for x in val))
    err = (out.pred_action[:, 1:-1] - torch.as_tensor(val[1])[:, 1:-1]).detach().numpy()
    assert np.sqrt(np.mean(err**2)) < 0.25 * val[1].std(), np.sqrt(np.mean(err**2))


def test_rollout_loss_is_the_open_loop_error_of_the_step_api():
    from learned_models.train import _valid_for, rollout_loss, training_loss

    torch.manual_seed(0)
    obs_np, act_np = oscillator_windows(3, 20, seed=8)
    model = build_model("acrkn", 2, 1, SMALL).double()
    model.normalizer.fit(obs_np, act_np)
    model.eval()
    obs, act = torch.as_tensor(obs_np).double(), torch.as_tensor(act_np).double()
    H = 6
    cfg = TrainConfig(rollout_steps=H, imputation=0.0, keep_first=5)
    valid = _valid_for(model, (3, 20), cfg, torch.Generator().manual_seed(0))
    assert valid[:, :-H].all() and not valid[:, -H:].any()
    with torch.no_grad():
        got = rollout_loss(model, model(obs, act, valid), obs, H)
        # The same predictions from the single-step API: filter 14 steps, then predict blind.
        belief = model.initial_belief(3, torch.float64)
        preds = []
        for t in range(19):
            if t < 20 - H:
                belief = model.filter(belief, obs[:, t])
            belief = model.predict(belief, act[:, t])
            if t >= 20 - H - 1:
                preds.append(belief.mem)
        pred = torch.stack(preds, 1)
        std = model.normalizer.obs_std
        expected = torch.sqrt(torch.mean(((pred - obs[:, 20 - H :]) / std) ** 2))
        assert float(got) == pytest.approx(float(expected), rel=1e-9)
        out = model(obs, act, valid)
        plain = TrainConfig(imputation=0.0)
        assert float(training_loss(model, out, obs, act, cfg, variance=False)) == pytest.approx(
            float(training_loss(model, out, obs, act, plain, variance=False)) + float(expected), rel=1e-9
        )
    with pytest.raises(ValueError, match="no context"):
        _valid_for(model, (3, 20), TrainConfig(rollout_steps=15, keep_first=5), torch.Generator())
    with pytest.raises(ValueError, match="rollout"):
        TrainConfig(rollout_steps=-1)


def test_a_loss_that_overflows_stops_training_with_a_clear_error():
    from learned_models.errors import TrainingDiverged

    torch.manual_seed(0)
    train = oscillator_windows(8, 15, seed=1)
    model = build_model("acrkn", 2, 1, SMALL)
    with torch.no_grad():
        model.transition.basis.fill_(30.0)  # an exploding transition: a 6-step rollout overflows
    cfg = TrainConfig(epochs=2, batch_size=8, imputation=0.0, rollout_steps=6, keep_first=5, progress=False)
    with pytest.raises(TrainingDiverged, match="bounded transition"):
        train_model(model, train, train, cfg)
    obs, act = oscillator_windows(8, 15, seed=1)
    obs[3, 7] = np.nan  # a NaN row in the data: no longer a "successful" run with a NaN model
    with pytest.raises(TrainingDiverged, match="NaN or inf in the training windows"):
        train_model(build_model("acrkn", 2, 1, SMALL), (obs, act), (obs, act), replace(cfg, rollout_steps=0))
