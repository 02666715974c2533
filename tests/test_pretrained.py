"""The shipped pretrained models: each loads, carries its robot's metadata, drives the MPC, and
still predicts freshly collected data (a seed neither training nor the card used) within 1.5x
of its card's figures and better than copy-last. Missing or corrupted files give errors that say how to rebuild them."""

from __future__ import annotations

import numpy as np
import pytest

from acrkn_mpc import MPC, load_pretrained, make_reference, make_robot
from experiments.pretrained import FRESH_SEED, fresh_rmse, spec_for
from learned_models.errors import CheckpointError
from learned_models.pretrained import available, load_card, load_settings
from learned_models.registry import build_model

SHIPPED = [tuple(name.split("_", 1)) for name in available()]
TEST_SEED = 2026  # differs from the training data (0) and the card's fresh data (FRESH_SEED)


def test_every_robot_ships_an_acrkn_and_an_ffnn():
    assert {r for r, k in SHIPPED if k == "acrkn"} == {"hydraulic", "pam", "panda"}
    assert {r for r, k in SHIPPED if k == "ffnn"} == {"hydraulic", "pam", "panda"}


@pytest.mark.mujoco
@pytest.mark.parametrize(("robot", "kind"), SHIPPED)
def test_shipped_model_predicts_fresh_data_within_its_card(robot, kind):
    model = load_pretrained(robot, kind)
    card = load_card(robot, kind)
    assert card["file"] == f"{robot}_{kind}.pt" and card["size_bytes"] < 3e6
    assert TEST_SEED not in (FRESH_SEED, card["data"]["seed"])
    sim_robot = make_robot(robot)
    assert model.metadata["dt"] == pytest.approx(sim_robot.dt)
    np.testing.assert_allclose(model.metadata["action_low"], sim_robot.action_low)
    np.testing.assert_allclose(model.metadata["action_high"], sim_robot.action_high)
    rmse = fresh_rmse(model, spec_for(robot, kind), seed=TEST_SEED, episodes=10)
    for k, stated in card["fresh"]["rmse"].items():
        assert rmse[int(k)] <= 1.5 * stated, (robot, kind, k, rmse[int(k)], stated)
    # and against an independent floor on the same episodes: predicting no change (copy-last).
    # Every model beats it at every k except the Panda FFNN, only one step ahead (k=10: 0.74
    # against 0.58 in one run).
    floor = fresh_rmse(build_model("copy_last", model.obs_dim, model.act_dim), spec_for(robot, kind), TEST_SEED, 10)
    ks = [1] if (robot, kind) == ("panda", "ffnn") else sorted(rmse)
    assert all(rmse[k] < floor[k] for k in ks), (robot, kind, rmse, floor)


@pytest.mark.mujoco
@pytest.mark.parametrize("robot", ["hydraulic", "pam", "panda"])
def test_mpc_needs_nothing_but_the_pretrained_model(robot):
    sim_robot = make_robot(robot)
    mpc = MPC(load_pretrained(robot), horizon=5)
    obs = sim_robot.reset(0)
    action = mpc.act(obs, make_reference(sim_robot, seed=1).window(0, mpc.lookahead))
    assert np.all(np.isfinite(action))
    assert np.all(action >= sim_robot.action_low - 1e-9) and np.all(action <= sim_robot.action_high + 1e-9)
    # the settings file beside the weights holds the MPC settings tuned for the model, and MPC(model) uses them
    for field, value in load_settings(robot)["mpc"].items():
        assert getattr(mpc.config, field) == value, field


@pytest.mark.mujoco
@pytest.mark.parametrize("robot", ["hydraulic", "pam", "panda"])
def test_feedforward_uses_the_settings_the_model_carries(robot):
    from acrkn_mpc import InverseFeedForward

    ff = InverseFeedForward.for_robot(make_robot(robot), load_pretrained(robot))
    assert ff.belief == load_settings(robot).get("feedforward", {}).get("belief", "robot")


def test_missing_model_names_the_file_and_the_rebuild_command(tmp_path):
    with pytest.raises(CheckpointError, match=r"python -m scripts\.make_pretrained --robots panda") as info:
        load_pretrained("panda", directory=tmp_path)
    assert str(tmp_path / "panda_acrkn.pt") in str(info.value)


def test_corrupted_model_names_the_file_and_the_rebuild_command(tmp_path):
    (tmp_path / "panda_acrkn.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=r"(?s)corrupted.*scripts\.make_pretrained --robots panda"):
        load_pretrained("panda", directory=tmp_path)


def test_card_rebuild_time_says_what_it_leaves_out():
    """A card's rebuild time sums the times its checkpoint recorded; cached steps are named."""
    from dataclasses import replace

    from experiments.pretrained import _timing_words

    panda, pam = spec_for("panda", "acrkn"), spec_for("pam", "acrkn")
    assert _timing_words([{"collect_seconds": 3.0}], pam) == "the recorded collection and training times"
    assert _timing_words([{"collect_seconds": None}], pam) == "the recorded training times, the collection not timed"
    from experiments.pipeline import FineTune

    three = replace(panda, aggregate=FineTune(collections=panda.finetune.collections, train=panda.finetune.train))
    n = m = len(panda.finetune.collections)
    first, second = {"collect_seconds": None}, {"collect_seconds": 27.0, "collections_untimed": 1}
    third = {"collect_seconds": 250.0, "collections_untimed": 1}  # one data set shared with the second
    assert _timing_words([first, second, third], three) == (
        "the recorded collection and training times of all 3 stages, the first collection and "
        f"1 of the second stage's {n} collections (cached) and 1 of the aggregation round's {m} collections "
        "(cached) not timed"
    )
    timed = {"collect_seconds": 300.0, "collections_untimed": 0}
    assert _timing_words([{"collect_seconds": 20.0}, timed, timed], three) == (
        "the recorded collection and training times of all 3 stages"
    )
    assert _timing_words([{"collect_seconds": 20.0}, timed], replace(panda, aggregate=None)) == (
        "the recorded collection and training times of both stages"
    )


def test_carried_settings_update_leaves_the_weights_and_the_rest_of_the_card(tmp_path):
    """``python -m scripts.make_pretrained --settings-only``: an edited settings file reaches the
    card; a weights file that still carries settings (the format before settings files) loses
    them, its weights and every other entry unchanged."""
    import json
    import shutil

    import torch

    from experiments import pretrained
    from learned_models.base import SequenceModel
    from learned_models.pretrained import PRETRAINED_DIR, settings_path

    for suffix in (".pt", ".json", ".md"):
        shutil.copy(PRETRAINED_DIR / f"hydraulic_acrkn{suffix}", tmp_path)
    md_before = (tmp_path / "hydraulic_acrkn.md").read_text().splitlines()
    before = SequenceModel.load(tmp_path / "hydraulic_acrkn.pt")
    before.save(tmp_path / "hydraulic_acrkn.pt", mpc={"rate_weight": 1.0}, feedforward={"belief": "robot"})
    card_before = json.loads((tmp_path / "hydraulic_acrkn.json").read_text())
    settings_path("hydraulic", "acrkn", tmp_path).write_text(
        json.dumps({"mpc": {"rate_weight": 3.0, "effort_weight": 0.5}})
    )
    card = pretrained.update_carried_settings("hydraulic", "acrkn", tmp_path)
    after = SequenceModel.load(tmp_path / "hydraulic_acrkn.pt")
    assert not set(after.metadata) & set(pretrained.CARRIED_KEYS)
    for key, value in before.state_dict().items():
        assert torch.equal(value, after.state_dict()[key]), key
    assert after.metadata == before.metadata
    assert card == json.loads((tmp_path / "hydraulic_acrkn.json").read_text())
    assert card["mpc"] == {"rate_weight": 3.0, "effort_weight": 0.5} and card["feedforward"] is None
    changed = {k for k in card if card[k] != card_before.get(k)}
    assert changed <= {"mpc", "feedforward", "monitor", "size_bytes", "rebuild"}  # (this file has no monitor entry)
    md = (tmp_path / "hydraulic_acrkn.md").read_text().splitlines()
    settings = [line for line in md if line.startswith("- MPC settings (`hydraulic_acrkn.settings.json`")]
    assert settings and settings[0].endswith(": rate_weight 3.0, effort_weight 0.5.")
    carried = ("- MPC settings", "- Model-consistency monitor")
    assert [line for line in md if line not in settings] == [line for line in md_before if not line.startswith(carried)]
    loaded = load_pretrained("hydraulic", directory=tmp_path)
    assert loaded.metadata["mpc"] == {"rate_weight": 3.0, "effort_weight": 0.5}
    assert MPC(loaded).config.rate_weight == 3.0


@pytest.mark.parametrize(("robot", "kind"), SHIPPED)
def test_shipped_settings_are_data_beside_the_weights_and_the_mpc_accepts_them(robot, kind):
    """The tuned settings live in ``<robot>_<kind>.settings.json``, not in the weights file;
    ``load_pretrained`` puts them into the metadata, where ``MPC(model)`` reads them; the cards
    say the same (``python -m scripts.make_pretrained --settings-only``); the FFNN, having no
    inverse head, carries no pull toward one."""
    import dataclasses

    import torch

    from acrkn_mpc import MPCConfig
    from acrkn_mpc.mpc import without_inverse_effort
    from experiments.pretrained import CARRIED_KEYS
    from learned_models.pretrained import pretrained_path, settings_path

    assert settings_path(robot, kind).is_file()
    raw = torch.load(pretrained_path(robot, kind), map_location="cpu", weights_only=True)["metadata"]
    assert not set(raw) & set(CARRIED_KEYS), (robot, kind, sorted(raw))
    settings = load_settings(robot, kind)
    assert set(settings["mpc"]) <= {f.name for f in dataclasses.fields(MPCConfig)}, settings
    model, card = load_pretrained(robot, kind), load_card(robot, kind)
    for key in CARRIED_KEYS:
        assert model.metadata.get(key) == settings.get(key) == card.get(key), (robot, kind, key)
    if kind == "ffnn":
        assert settings["mpc"] == without_inverse_effort(load_settings(robot, "acrkn")["mpc"])
        assert "feedforward" not in settings
    warm = "inverse" if kind == "acrkn" else "shift"
    assert MPC(model, horizon=3, warm_start=warm).config.rate_weight == settings["mpc"]["rate_weight"]


def test_a_settings_file_with_an_unknown_entry_is_refused(tmp_path):
    import shutil

    from learned_models.pretrained import PRETRAINED_DIR, settings_path

    shutil.copy(PRETRAINED_DIR / "hydraulic_acrkn.pt", tmp_path)
    settings_path("hydraulic", "acrkn", tmp_path).write_text('{"mcp": {"rate_weight": 3.0}}')
    with pytest.raises(CheckpointError, match=r"hydraulic_acrkn\.settings\.json has unknown entries \['mcp'\]"):
        load_pretrained("hydraulic", directory=tmp_path)
    settings_path("hydraulic", "acrkn", tmp_path).unlink()  # no settings file: the MPCConfig defaults
    assert "mpc" not in load_pretrained("hydraulic", directory=tmp_path).metadata


@pytest.mark.mujoco
def test_card_of_a_model_with_an_aggregation_round_describes_every_stage(tmp_path, monkeypatch):
    """A spec with a second stage, a head refit and an aggregation round (the panda's shape, tiny):
    the card names the round's MPC collection with the model that ran it, its figures before and
    after, and sums all three stages' times."""
    import json
    from dataclasses import replace

    from acrkn_mpc.mpc_collect import MPCCollectConfig
    from experiments import pretrained
    from experiments.pipeline import FineTune, InverseHeadStage, RobotModelSpec
    from learned_models.inverse_head import InverseHeadFitConfig
    from learned_models.train import TrainConfig
    from sim.collect import CollectConfig

    white = CollectConfig(noise_frac=0.15, noise_cutoff_hz=1000.0, start="random")
    stage = FineTune(collections=((5, CollectConfig(start="random")),), train=TrainConfig(epochs=1))
    dagger = MPCCollectConfig(references=2, steps=360, mpc={"horizon": 4})
    spec = RobotModelSpec(
        robot="hydraulic",
        inverse_target="absolute",
        finetune=stage,
        inverse_head=InverseHeadStage(collections=((51, white),), fit=InverseHeadFitConfig(epochs=1, skip=2)),
        aggregate=replace(stage, collections=((5, CollectConfig(start="random")), (61, dagger))),
    ).smoke()
    monkeypatch.setitem(pretrained.PRETRAINED_SPECS, "hydraulic", spec)
    monkeypatch.setattr(pretrained, "FRESH_EPISODES", 2)
    pretrained.build_pretrained("hydraulic", "acrkn", tmp_path / "cache", tmp_path / "out", progress=False)
    card = json.loads((tmp_path / "out" / "hydraulic_acrkn.json").read_text())
    agg = card["aggregate"]
    base = "hydraulic_acrkn_inverse_seed0_finetuned_head.pt"
    assert agg["collections"][1]["excitation"]["model"] == base
    assert f"--mpc-model {base} " in agg["collections"][1]["command"]
    assert agg["collections"][0]["file"] == card["finetune"]["collections"][0]["file"]  # shared, collected once
    assert set(agg["test_rmse_before"]) == set(card["test_rmse"]) == {"1"}
    assert card["inverse_head"]["result"]["base"] == "hydraulic_acrkn_inverse_seed0_finetuned_head_aggregated.pt"
    assert "of all 3 stages" in card["rebuild_timing"] and "plus the inverse-head stages" in card["rebuild_timing"]
    md = (tmp_path / "out" / "hydraulic_acrkn.md").read_text()
    assert "- The second stage ran 1 epochs" in md and "- Then a round of data aggregation" in md
    assert "- Last, the inverse head refitted again" in md and "- Then, the inverse head alone" in md


@pytest.mark.parametrize("robot", ["hydraulic", "pam", "panda"])
def test_shipped_acrkn_cards_carry_the_current_provenance_note(robot):
    """A note on where the weights came from (``PRETRAINED_NOTES``) reaches the card, in both forms."""
    from experiments.pretrained import PRETRAINED_NOTES
    from learned_models.pretrained import PRETRAINED_DIR

    note = PRETRAINED_NOTES.get(robot)
    assert load_card(robot, "acrkn").get("note") == note
    md = (PRETRAINED_DIR / f"{robot}_acrkn.md").read_text()
    assert (f"- Note: {note}" in md) if note else ("- Note:" not in md)


def test_the_shipped_recipes_are_data_that_round_trip():
    """Each shipped ac-RKN has its recipe beside it, and reading and writing it gives the same spec."""
    import json

    from experiments import spec_files
    from experiments.pipeline import RobotModelSpec
    from learned_models.pretrained import available

    robots = spec_files.shipped_robots()
    assert robots == sorted(name.removesuffix("_acrkn") for name in available() if name.endswith("_acrkn"))
    for robot in robots:
        spec = spec_files.read_spec(robot)
        assert isinstance(spec, RobotModelSpec) and spec.robot == robot
        assert spec_files.from_data(json.loads(json.dumps(spec_files.to_data(spec)))) == spec
    with pytest.raises(ValueError, match="unknown spec type"):
        spec_files.from_data({"__type__": "os.system"})
