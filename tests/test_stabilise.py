"""``experiments.stabilise``: an ac-RKN's transition bounded, then trained over rollouts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from experiments.pipeline import RobotModelSpec, collect_and_train
from experiments.stabilise import StabiliseStage, bounded_copy, stabilise, within_z
from learned_models.acrkn_cell import spectral_norms
from learned_models.base import SequenceModel
from learned_models.data import Episodes
from learned_models.registry import ModelSizes, build_model
from learned_models.train import TrainConfig
from sim.collect import CollectConfig


def test_bounded_copy_changes_only_the_transition_and_only_where_it_is_above_the_bound():
    torch.manual_seed(0)
    model = build_model("acrkn", 3, 2, ModelSizes(lod=6, num_basis=3, encoder_hidden=(16,), decoder_hidden=(16,)))
    with torch.no_grad():
        model.transition.basis.normal_(0.0, 0.5)
    model.metadata["dt"] = 0.01
    obs, act = torch.randn(2, 12, 3), torch.randn(2, 12, 2)
    loose = bounded_copy(model, 1e6)
    assert torch.equal(loose(obs, act).pred_obs, model(obs, act).pred_obs) and loose.metadata["dt"] == 0.01
    tight = bounded_copy(model, 1.0)
    assert spectral_norms(model.transition.masked_basis()).max() > 1.2  # the bound has work to do
    assert spectral_norms(tight.transition.masked_basis()).max() <= 1.0 + 1e-6
    assert not torch.allclose(tight(obs, act).pred_obs, model(obs, act).pred_obs)
    with pytest.raises(TypeError, match="ac-RKN"):
        bounded_copy(build_model("gru", 3, 2), 1.0)


@pytest.mark.mujoco
def test_stage_trains_the_bounded_model_and_records_before_and_after(tmp_path):
    spec = RobotModelSpec(robot="hydraulic").smoke()
    base = collect_and_train(spec, tmp_path, progress=False).checkpoint
    stage = StabiliseStage(
        collections=((5, CollectConfig(start="random")),),
        train=TrainConfig(epochs=1, lr=1e-3, rollout_steps=6, progress=False),
        norm_bound=1.0,
    )
    trained = stabilise(spec, base, stage, tmp_path, progress=False)
    model = SequenceModel.load(trained.checkpoint)
    assert "_stable_b1_h6_e1" in trained.checkpoint.name
    assert trained.checkpoint.name.endswith("_head.pt") == (spec.inverse_head is not None)
    assert model.config.transition_norm_bound == 1.0
    assert spectral_norms(model.transition.masked_basis()).max() <= 1.0 + 1e-6
    record = model.metadata["stabilise"]
    assert record["base"] == base.name and record["train"]["epochs_run"] == 1
    assert set(record["test_rmse_base"]) == set(record["test_rmse_bounded_before_training"]) == {"1"}
    assert record["train_config"]["rollout_steps"] == 6
    original = SequenceModel.load(base)
    changed = [not torch.equal(a, b) for a, b in zip(original.parameters(), model.parameters(), strict=True)]
    assert any(changed)


def test_within_z_drops_exactly_the_episodes_that_leave_the_box():
    obs = [np.zeros((5, 2)), np.array([[0.0, 0.0], [0.0, 7.9]]), np.array([[0.0, -8.1]])]
    episodes = Episodes(obs, [np.zeros((len(o), 1)) for o in obs])
    mean, std = np.zeros(2), np.array([1.0, 1.0])
    kept, dropped = within_z(episodes, mean, std, 8.0)
    assert dropped == 1 and len(kept) == 2 and kept.obs[1] is obs[1]
    kept, dropped = within_z(episodes, mean + 0.5, std * 0.5, 8.0)  # |(7.9 - 0.5) / 0.5| = 14.8
    assert dropped == 2 and len(kept) == 1


@pytest.mark.mujoco
def test_stage_without_bound_or_rollout_loss_records_its_episode_filter(tmp_path):
    spec = RobotModelSpec(robot="hydraulic").smoke()
    base = collect_and_train(spec, tmp_path, progress=False).checkpoint
    stage = StabiliseStage(
        collections=((5, CollectConfig(start="random")),),
        train=TrainConfig(epochs=1, lr=1e-3, rollout_steps=0, progress=False),
        norm_bound=None,
        max_obs_z=1e3,  # (the smoke data's six episodes are all needed for its split; within_z's own test drops)
    )
    model = SequenceModel.load(stabilise(spec, base, stage, tmp_path, progress=False).checkpoint)
    record = model.metadata["stabilise"]
    assert model.config.transition_norm_bound is None and record["max_obs_z"] == 1e3
    assert record["episodes_dropped"] == [0] and record["train_config"]["rollout_steps"] == 0
