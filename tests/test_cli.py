"""The command line's front door: a cheap parser, ``--version``, a default on every option's help
line, the demo's controller names explained, and the lazy ``acrkn_mpc`` package."""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import re
import subprocess
import sys
from pathlib import Path

import pytest

import acrkn_mpc
from acrkn_mpc.cli import COMMANDS, build_parser, common, main
from acrkn_mpc.cli import collect as cli_collect
from acrkn_mpc.cli import demo as cli_demo

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "mujoco", "numpy", "scipy", "casadi", "osqp", "matplotlib", "learned_models", "controllers", "sim")


def _loaded_after(code: str) -> list[str]:
    """The heavy modules a fresh interpreter holds after running ``code``."""
    probe = f"{code}\nimport sys\nprint(sorted(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, cwd=ROOT)
    return eval(out.stdout.strip().splitlines()[-1])


def test_importing_the_cli_and_building_its_parser_loads_no_heavy_module():
    assert _loaded_after("import acrkn_mpc.cli") == []
    assert _loaded_after("import acrkn_mpc.cli as c; c.build_parser()") == []
    help_run = """
import contextlib, io, acrkn_mpc.cli as c
with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()):
    c.main(["demo", "--help"])
"""
    assert _loaded_after(help_run) == []


def test_version_prints_the_package_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"acrkn-mpc {importlib.metadata.version('acrkn-mpc')}"
    assert acrkn_mpc.__version__ == importlib.metadata.version("acrkn-mpc")


def test_version_falls_back_to_pyproject_when_not_installed(monkeypatch):
    def not_installed(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", not_installed)
    pyproject = (ROOT / "pyproject.toml").read_text()
    expected = re.search(r'^\[project\][^\[]*?^version\s*=\s*"([^"]+)"', pyproject, re.MULTILINE | re.DOTALL)
    assert expected and acrkn_mpc._version() == expected.group(1)


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_every_command_is_listed_and_every_option_help_shows_its_default():
    parsers = _subparsers()
    assert list(parsers) == list(COMMANDS)
    for name, parser in parsers.items():
        options = [a for a in parser._actions if a.option_strings and not isinstance(a, argparse._HelpAction)]
        assert options, name
        for action in options:
            assert action.help, f"{name} {action.option_strings[0]}: no help line"
        text = " ".join(parser.format_help().split())
        assert text.count("(default: ") == len(options), f"acrkn-mpc {name} --help: an option without its default"


def test_demo_help_explains_every_controller_name():
    from acrkn_mpc.demo import DEMO_CONTROLLERS, EXTRA_CONTROLLERS

    text = _subparsers()["demo"].format_help()
    for name in DEMO_CONTROLLERS + EXTRA_CONTROLLERS:
        assert re.search(rf"^  {name} +\S", text, re.MULTILINE), f"demo --help does not explain {name!r}"
    assert set(cli_demo.CONTROLLERS) == set(DEMO_CONTROLLERS + EXTRA_CONTROLLERS)


def test_the_parser_s_names_and_defaults_match_the_library():
    """The parser must not import the library, so it keeps copies; they must agree."""
    from acrkn_mpc.demo import DEFAULT_HORIZON, DEMO_CONTROLLERS, SUPERVISOR, DemoConfig
    from acrkn_mpc.mpc_collect import MPCCollectConfig
    from learned_models.data import PAM_ACTION_INPUTS
    from learned_models.registry import MODEL_NAMES
    from sim.collect import CollectConfig
    from sim.registry import ROBOTS

    assert common.ROBOTS == tuple(sorted(ROBOTS)) == tuple(sorted(DEFAULT_HORIZON))
    assert common.MODEL_NAMES == MODEL_NAMES and common.PAM_ACTION_INPUTS == PAM_ACTION_INPUTS
    assert cli_demo.DEFAULT_CONTROLLERS == DEMO_CONTROLLERS == DemoConfig.controllers
    assert cli_demo.DEFAULT_ROBOT == DemoConfig.robot and set(DEFAULT_HORIZON.values()) == {cli_demo.DEFAULT_HORIZON}
    fallback = cli_demo.CONTROLLERS["mpc_ct_fallback"]
    assert f"{SUPERVISOR.enter_error} rad" in fallback and f"{SUPERVISOR.leave_error} rad" in fallback
    assert f"{SUPERVISOR.leave_steps} steps" in fallback
    for field, value in cli_collect.PD_EXCITATION.items():
        assert getattr(CollectConfig(), field) == value, field
    for field, value in cli_collect.MPC_EXCITATION.items():
        assert getattr(MPCCollectConfig(), field) == value, field


def test_a_usage_error_needs_no_library(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["demo", "--controllers", "lqr"])
    assert exc.value.code == 2 and "invalid choice: 'lqr'" in capsys.readouterr().err


def test_the_package_resolves_every_public_name_lazily():
    assert set(acrkn_mpc.__all__) == set(acrkn_mpc._EXPORTS)
    for name in acrkn_mpc.__all__:
        value = getattr(acrkn_mpc, name)
        assert value is getattr(importlib.import_module(acrkn_mpc._EXPORTS[name]), name)
        assert name in dir(acrkn_mpc)
    from acrkn_mpc import MPC, load_pretrained, make_reference, make_robot, run_closed_loop  # noqa: F401

    with pytest.raises(AttributeError, match="no attribute 'nonexistent'"):
        acrkn_mpc.nonexistent  # noqa: B018


@pytest.mark.mujoco
def test_train_budget_is_epochs_and_patience_not_minutes(tmp_path, capsys):
    from acrkn_mpc.cli import main
    from learned_models.base import SequenceModel
    from sim.collect import collect_episodes

    data = tmp_path / "d.npz"
    collect_episodes("hydraulic", 6, 60, 0, data, progress=False)
    small = ["--lod", "4", "--num-basis", "2", "--encoder", "8", "--decoder", "8", "--control-hidden", "8"]
    out = tmp_path / "m.pt"
    argv = ["train", "--data", str(data), "--window", "20", "--ks", "1", "--epochs", "3", "--patience", "1", *small]
    assert main([*argv, "--out", str(out)]) == 0
    train = SequenceModel.load(out).metadata["train"]
    assert (train["epochs"], train["patience"], train["max_minutes"]) == (3, 1, None)
    assert train["stopped_by"] in ("epochs", "patience") and train["epochs_run"] <= 3
    assert "stopped by" in capsys.readouterr().out


@pytest.mark.mujoco
def test_train_resumes_from_its_state_file_and_runs_under_torchrun(tmp_path, capsys):
    """``--resume`` keeps ``<out>.resume.pt``; a second call with more epochs goes on from it (the
    epochs it holds are not run again). Two ``torchrun`` processes train and rank 0 alone saves."""
    import subprocess
    import sys

    import torch

    from acrkn_mpc.cli import main
    from learned_models.base import SequenceModel
    from sim.collect import collect_episodes

    data = tmp_path / "d.npz"
    collect_episodes("hydraulic", 6, 60, 0, data, progress=False)
    small = ["--lod", "4", "--num-basis", "2", "--encoder", "8", "--decoder", "8", "--control-hidden", "8"]
    out = tmp_path / "m.pt"
    argv = ["train", "--data", str(data), "--window", "20", "--ks", "1", "--patience", "50", *small, "--out", str(out)]
    assert main([*argv, "--epochs", "2", "--resume"]) == 0
    state = torch.load(tmp_path / "m.resume.pt", weights_only=True)
    assert len(state["history"]) == 2
    assert main([*argv, "--epochs", "3", "--resume"]) == 0
    assert [row[0] for row in torch.load(tmp_path / "m.resume.pt", weights_only=True)["history"]] == [0, 1, 2]
    assert SequenceModel.load(out).metadata["train"]["epochs_run"] == 3
    if not torch.cuda.is_available():
        with pytest.raises(SystemExit) as exc:
            main([*argv, "--device", "cuda"])
        assert exc.value.code == 2 and "no CUDA device" in capsys.readouterr().err
    from acrkn_mpc.cli.train import training_device

    assert training_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    parallel = tmp_path / "p.pt"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2"]
    args = ["-m", "acrkn_mpc.cli", "train", "--data", str(data), "--window", "20", "--ks", "1", "--epochs", "2"]
    run = subprocess.run([*cmd, *args, *small, "--out", str(parallel)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.stdout.count("wrote ") == 1 and "2 processes, 64 windows per batch in all" in run.stdout
    assert SequenceModel.load(parallel).metadata["train"]["processes"] == 2
