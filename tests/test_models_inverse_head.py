"""``learned_models.inverse_head``: refitting an ac-RKN's inverse head with the forward model
frozen; and the pipeline stage that does it (``experiments.pipeline.InverseHeadStage``)."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest
import torch
from test_models_training import oscillator_windows

from learned_models.data import Episodes
from learned_models.errors import ShapeError
from learned_models.inverse_head import (
    HEAD_MODULES,
    InverseHeadFitConfig,
    fit_inverse_head,
    head_loss,
    head_samples,
)
from learned_models.registry import ModelSizes, build_model

SMALL = ModelSizes(lod=6, num_basis=3, encoder_hidden=(16,), decoder_hidden=(16,), control_hidden=(16, 16))


def oscillator(n: int, T: int, seed: int) -> Episodes:
    """The damped oscillator of ``test_models_training`` (white actions; the action is a function
    of (o_t, o_{t+1}), so an inverse head can recover it) as episodes."""
    obs, act = oscillator_windows(n, T, seed)
    return Episodes(list(obs), list(act))


def _model(target: str = "absolute", seed: int = 0):
    torch.manual_seed(seed)
    model = build_model("acrkn_inverse", 2, 1, SMALL, inverse_target=target)
    data = oscillator(16, 30, 99)
    model.normalizer.fit(np.stack(data.obs), np.stack(data.act))
    return model.eval()


def _fused_head_rmse(model, data: Episodes, skip: int, target: str) -> float:
    """The inverse head's RMSE (normalised actions) from the model's fused sequence pass over
    ``data``, every observation kept, from step ``skip`` on: computed without ``head_samples``
    or ``head_loss``."""
    model = copy.deepcopy(model).double()
    obs = torch.from_numpy(np.stack(data.obs)).double()
    act = torch.from_numpy(np.stack(data.act)).double()
    with torch.no_grad():
        out = model(obs, act)
    nz = model.normalizer
    if target == "absolute":
        residual = nz.norm("act", out.pred_action[:, skip:-1]) - nz.norm("act", act[:, skip:-1])
    else:
        residual = out.pred_action_diff[:, skip:-1] - nz.norm("act_diff", act[:, skip:-1] - act[:, skip - 1 : -2])
    return float(torch.sqrt(torch.mean(residual**2)))


@pytest.mark.parametrize("target", ["absolute", "difference"])
def test_head_loss_on_the_samples_is_the_inverse_term_of_the_fused_pass(target):
    """With no dropped observations and skip 1, the samples from the single-step filter give the
    same loss as the inverse term of the training loss computed from the fused sequence pass."""
    model = _model(target).double()
    data = oscillator(5, 25, 3)
    samples = head_samples(model, data, imputation=0.0, skip=1, seed=0)
    assert len(samples) == 5 * (25 - 2)
    assert head_loss(model, samples) == pytest.approx(_fused_head_rmse(model, data, 1, target), rel=1e-10)


def test_fit_changes_only_the_head_and_recovers_the_action():
    model = _model()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    train, val = oscillator(48, 30, 7), oscillator(12, 30, 8)
    cfg = InverseHeadFitConfig(epochs=60, batch_size=64, lr=3e-3, imputation=0.0, skip=2)
    res = fit_inverse_head(model, train, val, cfg)
    after = model.state_dict()
    for key, value in before.items():
        head = key.split(".")[0] in HEAD_MODULES
        assert torch.equal(value, after[key]) != head, key  # the head moved, nothing else did
    # the reported loss is the fitted head's on the validation data, by the fused sequence pass
    assert res.val_loss == pytest.approx(_fused_head_rmse(model, val, 2, "absolute"), rel=1e-6)
    assert res.train_samples == 48 * 27 and res.val_samples == 12 * 27
    # the action is a function of the transition: the refitted head gets most of it
    # (normalised units: 1 = predicting the mean action)
    assert res.val_loss < 0.35 < res.val_loss_before, (res.val_loss, res.val_loss_before)


def test_fit_is_reproducible_and_seeded():
    runs = []
    for seed in (0, 0, 1):
        model = _model()
        fit_inverse_head(model, oscillator(8, 20, 1), oscillator(4, 20, 2), InverseHeadFitConfig(epochs=2, seed=seed))
        runs.append(model.action_decoder[0].weight.detach().clone())
    assert torch.equal(runs[0], runs[1]) and not torch.equal(runs[0], runs[2])


def test_bad_inputs_are_clear_errors():
    data = oscillator(2, 10, 0)
    with pytest.raises(ShapeError, match="inverse head"):
        head_samples(build_model("acrkn", 2, 1, SMALL), data, 0.5, 2, 0)
    with pytest.raises(ShapeError, match="at least skip"):
        head_samples(_model(), oscillator(2, 4, 0), 0.5, 5, 0)
    with pytest.raises(ValueError, match="imputation"):
        head_samples(_model(), data, 1.0, 2, 0)


def test_imputation_drops_observations_from_the_beliefs():
    model, data = _model(), oscillator(6, 30, 5)
    full = head_samples(model, data, 0.0, 2, 0)
    dropped = head_samples(model, data, 0.75, 2, 0)
    # the memory of a dropped step is the model's prediction, not the observation, so the
    # head's target input differs on about 75 % of the samples
    differs = (full.target - dropped.target).abs().amax(-1) > 1e-9
    assert 0.6 < float(differs.double().mean()) < 0.9
    torch.testing.assert_close(full.label, dropped.label)


@pytest.mark.mujoco
def test_pipeline_stage_refits_the_head_of_the_trained_model_and_is_cached(tmp_path):
    from experiments.pipeline import InverseHeadStage, RobotModelSpec, collect_and_train, collection_name
    from learned_models.base import SequenceModel
    from sim.collect import CollectConfig

    white = CollectConfig(noise_frac=0.15, noise_cutoff_hz=1000.0, start="random")
    stage = InverseHeadStage(collections=((51, white),), fit=InverseHeadFitConfig(epochs=3, imputation=0.5, skip=2))
    spec = RobotModelSpec(robot="hydraulic", inverse_target="absolute", inverse_head=stage).smoke()
    tm = collect_and_train(spec, tmp_path, progress=False)
    assert tm.checkpoint.name == "hydraulic_acrkn_inverse_seed0_head.pt"
    base = SequenceModel.load(tmp_path / "hydraulic_acrkn_inverse_seed0.pt")
    final = SequenceModel.load(tm.checkpoint)
    for key, value in base.state_dict().items():
        assert torch.equal(value, final.state_dict()[key]) != (key.split(".")[0] in HEAD_MODULES), key
    meta = final.metadata["inverse_head"]
    assert meta["base"] == "hydraulic_acrkn_inverse_seed0.pt"
    assert meta["data"] == [collection_name("hydraulic", 51, 6, 120, white)]
    assert meta["samples"]["train"] > 0 and meta["collect_seconds"] > 0
    assert final.metadata["test_rmse"] == base.metadata["test_rmse"]  # the forward model's figures
    again = collect_and_train(spec, tmp_path, progress=False)
    assert again.checkpoint == tm.checkpoint and again.train is None
    other = replace(spec, inverse_head=replace(stage, collections=((52, white),)))
    with pytest.raises(ValueError, match="delete it to refit"):
        collect_and_train(other, tmp_path, progress=False)


def test_the_ffnn_baseline_spec_has_no_inverse_head_stage():
    from experiments.pretrained import spec_for

    assert spec_for("panda").inverse_head is not None
    assert spec_for("panda", "ffnn").inverse_head is None
