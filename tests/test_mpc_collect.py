"""``acrkn_mpc.mpc_collect``: data aggregation with the first stage's MPC in the loop, as a
fine-tuning collection of the pipeline and as ``acrkn-mpc collect --mpc-model``."""

from __future__ import annotations

import shlex

import numpy as np
import pytest

from acrkn_mpc.mpc_collect import MPCCollectConfig, file_sha256, mpc_collect_command, mpc_collection_name
from experiments.pipeline import FineTune, RobotModelSpec, collect_and_train
from learned_models.base import SequenceModel
from learned_models.data import load_episodes
from learned_models.train import TrainConfig
from sim import make_robot

pytestmark = pytest.mark.mujoco

DAGGER = MPCCollectConfig(references=3, steps=300, noise_frac=0.02, mpc={"horizon": 5})


def test_mpc_collection_is_made_with_the_first_stage_and_the_card_command_rebuilds_it(tmp_path):
    spec = RobotModelSpec(
        robot="hydraulic", finetune=FineTune(collections=((4, DAGGER),), train=TrainConfig(epochs=1))
    ).smoke()
    ((seed, config),) = spec.finetune.collections
    assert (config.references, config.steps, config.mpc) == (2, 360, {"horizon": 5})  # smoke shrinks it
    tm = collect_and_train(spec, tmp_path, progress=False)
    first = tmp_path / "hydraulic_acrkn_inverse_seed0.pt"
    name = mpc_collection_name("hydraulic", "acrkn_inverse", 4, 120, config)
    assert name == "hydraulic_mpc-acrkn_inverse_seed4_2x360_ep120_noise0.02_10hz_speed0.2-0.45_horizon5.npz"
    assert SequenceModel.load(tm.checkpoint).metadata["finetune_data"] == [name]
    data = load_episodes(tmp_path / name)
    meta = data.metadata["collection"]
    assert meta["controller"] == "mpc" and meta["model_sha256"] == file_sha256(first)
    assert len(data.obs) == 6 and all(len(o) == 120 for o in data.obs)  # 2 runs of 360 steps, cut in 3
    robot = make_robot("hydraulic")
    act = np.concatenate(data.act)
    assert np.all(act >= robot.action_low) and np.all(act <= robot.action_high)
    assert np.all(np.isfinite(np.concatenate(data.obs)))

    # the card's command, through the CLI with one worker (the pipeline used two), writes the same data
    from acrkn_mpc.cli import main

    cmd = mpc_collect_command("hydraulic", str(first), seed, 120, config)
    assert cmd.split()[:2] == ["acrkn-mpc", "collect"]
    out = tmp_path / "cli.npz"
    assert main(shlex.split(cmd)[1:] + ["--out", str(out), "--no-progress"]) == 0
    again = load_episodes(out)
    for a, b in zip(again.obs + again.act, data.obs + data.act, strict=True):
        np.testing.assert_array_equal(a, b)

    # a collection made with another first stage is not silently reused
    model = SequenceModel.load(first)
    model.save(first, note="changed")  # the same weights, another file: the data no longer matches it
    tm.checkpoint.unlink()
    with pytest.raises(ValueError, match="collected with another model"):
        collect_and_train(spec, tmp_path, progress=False)


def test_mpc_collection_rejects_bad_sizes(tmp_path):
    from acrkn_mpc.mpc_collect import collect_mpc_episodes

    with pytest.raises(ValueError, match="episode_steps"):
        collect_mpc_episodes(tmp_path / "none.pt", "hydraulic", 0, 500, tmp_path / "x.npz", MPCCollectConfig(steps=400))
    with pytest.raises(ValueError, match="unknown MPCConfig fields.*'horizn'"):
        collect_mpc_episodes(
            tmp_path / "none.pt", "hydraulic", 0, 100, tmp_path / "x.npz", MPCCollectConfig(mpc={"horizn": 5})
        )
    assert hash(MPCCollectConfig(mpc={"horizon": 5})) == hash(MPCCollectConfig(mpc={"horizon": 5.0}))


def test_mpc_collection_works_for_a_model_without_an_inverse_head(tmp_path):
    """The FFNN baseline's fine-tuning stage collects with its own MPC (warm start: shifted plan)."""
    spec = RobotModelSpec(
        robot="hydraulic", model="ffnn", finetune=FineTune(collections=((4, DAGGER),), train=TrainConfig(epochs=1))
    ).smoke()
    tm = collect_and_train(spec, tmp_path, progress=False)
    (name,) = SequenceModel.load(tm.checkpoint).metadata["finetune_data"]
    assert name.startswith("hydraulic_mpc-ffnn_seed4_")
    data = load_episodes(tmp_path / name)
    assert data.metadata["collection"]["model_sha256"] == file_sha256(tmp_path / "hydraulic_ffnn_seed0.pt")
    assert len(data.obs) == 6


def test_aggregation_round_collects_with_the_refitted_model_trains_on_and_refits_the_head(tmp_path):
    """``RobotModelSpec.aggregate``: after the head stage, that model's own MPC collects, the
    forward model trains on, and the head is refitted again; every step cached and checked."""
    from dataclasses import replace

    import torch

    from experiments.pipeline import InverseHeadStage, collection_name
    from learned_models.inverse_head import InverseHeadFitConfig
    from sim.collect import CollectConfig

    white = CollectConfig(noise_frac=0.15, noise_cutoff_hz=1000.0, start="random")
    head = InverseHeadStage(collections=((51, white),), fit=InverseHeadFitConfig(epochs=2, imputation=0.5, skip=2))
    spec = RobotModelSpec(
        robot="hydraulic",
        inverse_target="absolute",
        inverse_head=head,
        aggregate=FineTune(collections=((6, DAGGER),), train=TrainConfig(epochs=1, lr=1e-3)),
    ).smoke()
    tm = collect_and_train(spec, tmp_path, progress=False)
    base = tmp_path / "hydraulic_acrkn_inverse_seed0_head.pt"
    assert tm.checkpoint.name == "hydraulic_acrkn_inverse_seed0_head_aggregated_head.pt"
    ((seed, config),) = spec.aggregate.collections
    name = mpc_collection_name("hydraulic", "acrkn_inverse", seed, 120, config)
    collected = load_episodes(tmp_path / name).metadata["collection"]
    assert collected["model"] == base.name and collected["model_sha256"] == file_sha256(base)
    aggregated = SequenceModel.load(tmp_path / "hydraulic_acrkn_inverse_seed0_head_aggregated.pt")
    record = aggregated.metadata["aggregate"]
    assert record["base"] == base.name and record["data"] == [name]
    assert set(record["test_rmse_before"]) == set(aggregated.metadata["test_rmse"]) == {"1"}
    assert record["train"]["epochs_run"] == 1 and record["train"]["collect_seconds"] > 0
    assert "inverse_head" not in aggregated.metadata  # its head trained on with the rest
    before = SequenceModel.load(base).state_dict()
    changed = [k for k, v in aggregated.state_dict().items() if not torch.equal(v, before[k])]
    assert any(k.startswith("encoder") for k in changed), "the forward model did not train"
    final = SequenceModel.load(tm.checkpoint)
    assert final.metadata["inverse_head"]["base"] == "hydraulic_acrkn_inverse_seed0_head_aggregated.pt"
    assert final.metadata["inverse_head"]["data"] == [collection_name("hydraulic", 51, 6, 120, white)]
    again = collect_and_train(spec, tmp_path, progress=False)
    assert again.checkpoint == tm.checkpoint and again.train is None
    other = replace(spec, aggregate=replace(spec.aggregate, collections=((7, DAGGER),)))
    (tmp_path / "hydraulic_acrkn_inverse_seed0_head_aggregated_head.pt").unlink()
    with pytest.raises(ValueError, match="delete it to retrain"):
        collect_and_train(other, tmp_path, progress=False)
