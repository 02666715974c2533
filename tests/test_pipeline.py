"""``experiments.pipeline``: collect + train, and the second (fine-tuning) stage on data with
stronger excitation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from experiments.pipeline import FineTune, RobotModelSpec, collect_and_train, collect_command, collection_name
from learned_models.base import SequenceModel
from learned_models.data import load_episodes
from learned_models.train import TrainConfig
from sim.collect import CollectConfig

pytestmark = pytest.mark.mujoco

STRONG = CollectConfig(noise_frac=0.3, noise_cutoff_hz=20.0, open_loop_share=0.1)


def test_finetune_stage_starts_from_the_first_stage_and_keeps_its_normaliser(tmp_path):
    spec = RobotModelSpec(
        robot="hydraulic", finetune=FineTune(collections=((5, STRONG),), train=TrainConfig(epochs=1, lr=1e-3))
    ).smoke()
    tm = collect_and_train(spec, tmp_path, progress=False)
    first = SequenceModel.load(tmp_path / "hydraulic_acrkn_inverse_seed0.pt")
    assert tm.checkpoint.name == "hydraulic_acrkn_inverse_seed0_finetuned.pt"
    final = SequenceModel.load(tm.checkpoint)
    changed = [not torch.equal(a, b) for a, b in zip(first.parameters(), final.parameters(), strict=True)]
    assert any(changed), "the second stage did not train"
    for name in ("obs_mean", "obs_std", "act_mean", "act_std"):
        torch.testing.assert_close(getattr(first.normalizer, name), getattr(final.normalizer, name))
    meta = final.metadata
    assert meta["finetune_data"] == [collection_name("hydraulic", 5, 6, 120, STRONG)]
    assert meta["first_stage"]["train"]["epochs_run"] == 1 and meta["dt"] == 0.01
    assert meta["train"]["collections_untimed"] == 0 and meta["train"]["collect_seconds"] > 0
    assert set(meta["test_rmse_first_data"]) == set(meta["test_rmse"]) == {"1"}
    # the extra data really has the stronger excitation: larger action changes than the first data
    extra = load_episodes(tmp_path / meta["finetune_data"][0])
    base = load_episodes(tm.data)
    assert extra.metadata["collection"]["noise_frac"] == 0.3
    spread = lambda e: float(np.std(np.diff(np.concatenate(e.act), axis=0)))  # noqa: E731
    assert spread(extra) > 2 * spread(base)
    again = collect_and_train(spec, tmp_path, progress=False)  # cached: the same checkpoint, no training
    assert again.train is None and again.checkpoint == tm.checkpoint


def test_collect_command_spells_out_a_non_default_excitation():
    assert collect_command("panda", 3, 10, 20) == "acrkn-mpc collect --robot panda --episodes 10 --steps 20 --seed 3"
    cmd = collect_command("panda", 3, 10, 20, STRONG)
    assert cmd.endswith("--noise-frac 0.3 --noise-cutoff-hz 20 --open-loop-share 0.1")
    assert collection_name("panda", 3, 10, 20) == "panda_seed3_10x20.npz"
    assert collection_name("panda", 3, 10, 20, STRONG) == "panda_seed3_10x20_noise0.3_20hz_open0.1.npz"


def test_collect_command_writes_the_data_its_name_describes(tmp_path):
    """The card's command, run through the CLI, collects with exactly the spec's excitation."""
    from dataclasses import asdict

    from acrkn_mpc.cli import main

    config = CollectConfig(speed=(0.1, 0.3), noise_frac=0.2, noise_cutoff_hz=8.0, open_loop_share=0.0)
    name = collection_name("hydraulic", 3, 1, 30, config)
    assert name == "hydraulic_seed3_1x30_noise0.2_8hz_open0_speed0.1-0.3.npz"
    cmd = collect_command("hydraulic", 3, 1, 30, config)
    assert cmd.startswith("acrkn-mpc collect ") and cmd.endswith("--speed 0.1 0.3")
    out = tmp_path / name
    assert main([*cmd.split()[1:], "--out", str(out), "--no-progress"]) == 0
    written = load_episodes(out).metadata["collection"]
    assert written == {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()}
    with pytest.raises(ValueError, match="segment_s"):
        collection_name("hydraulic", 3, 1, 30, CollectConfig(segment_s=(0.2, 0.4)))


def test_random_start_collection_is_named_and_runs_through_the_cli(tmp_path):
    from acrkn_mpc.cli import main

    config = CollectConfig(open_loop_share=0.0, start="random")
    name = collection_name("hydraulic", 4, 2, 20, config)
    assert name == "hydraulic_seed4_2x20_noise0.05_3hz_open0_start-random.npz"
    cmd = collect_command("hydraulic", 4, 2, 20, config)
    assert cmd.endswith("--open-loop-share 0 --start random")
    out = tmp_path / name
    assert main([*cmd.split()[1:], "--out", str(out), "--no-progress"]) == 0
    episodes = load_episodes(out)
    assert episodes.metadata["collection"]["start"] == "random"


def test_a_cached_second_stage_of_other_data_is_not_reused(tmp_path):
    """The fine-tuned checkpoint's name does not say which extra data it saw: its metadata does."""
    train = TrainConfig(epochs=1, lr=1e-3)
    spec = RobotModelSpec(robot="hydraulic", finetune=FineTune(collections=((5, STRONG),), train=train)).smoke()
    collect_and_train(spec, tmp_path, progress=False)
    more = RobotModelSpec(
        robot="hydraulic", finetune=FineTune(collections=((5, STRONG), (6, STRONG)), train=train)
    ).smoke()
    with pytest.raises(ValueError, match="delete it to retrain"):
        collect_and_train(more, tmp_path, progress=False)


def test_a_cached_checkpoint_of_other_data_is_not_reused(tmp_path):
    spec = RobotModelSpec(robot="hydraulic").smoke()
    collect_and_train(spec, tmp_path, progress=False)
    other = RobotModelSpec(robot="hydraulic", collect=STRONG).smoke()  # same checkpoint name, other data
    with pytest.raises(ValueError, match="delete it to retrain"):
        collect_and_train(other, tmp_path, progress=False)


def test_collect_cli_writes_the_excitation_it_was_given(tmp_path):
    from acrkn_mpc.cli import main

    out = tmp_path / "d.npz"
    argv = ["collect", "--robot", "hydraulic", "--episodes", "1", "--steps", "30", "--out", str(out)]
    assert main([*argv, "--noise-frac", "0.2", "--no-progress"]) == 0
    assert load_episodes(out).metadata["collection"]["noise_frac"] == 0.2
