"""``acrkn_mpc.mpc_collect``: data aggregation with the first stage's MPC in the loop, as a
fine-tuning collection of the pipeline and as ``acrkn-mpc collect --mpc-model``."""

from __future__ import annotations

import shlex

import numpy as np
import pytest

from acrkn_mpc.mpc_collect import MPCCollectConfig, file_sha256, mpc_collect_command, mpc_collection_name
from acrkn_mpc.pipeline import FineTune, RobotModelSpec, collect_and_train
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
