"""``acrkn-mpc demo`` on a shipped model: the table, plot and summary it promises, its flags and
its errors (short runs: the full demo is the README's first command)."""

from __future__ import annotations

import json

import pytest

from acrkn_mpc.cli import main
from acrkn_mpc.demo import DEMO_CONTROLLERS, DemoConfig, format_table, run_demo

pytestmark = pytest.mark.mujoco


def test_demo_runs_every_controller_and_writes_plot_and_summary(tmp_path):
    summary = run_demo(DemoConfig(robot="hydraulic", n_steps=60, out=tmp_path, video=False), log=lambda _: None)
    assert list(summary["rows"]) == list(DEMO_CONTROLLERS)
    assert summary["steps"] == 60 and summary["horizon"] == 15
    for row in summary["rows"].values():
        assert row["diverged"] is None and 0 <= row["rmse"] <= row["max_error"]
    assert (tmp_path / "tracking.png").stat().st_size > 10_000
    assert json.loads((tmp_path / "summary.json").read_text())["rows"]["mpc"]["label"].startswith("ac-RKN MPC")
    table = format_table(summary)
    assert table.count("\n") == len(DEMO_CONTROLLERS) + 1 and "PD + rigid-body feed-forward" in table


def test_default_demo_is_the_panda(tmp_path):
    summary = run_demo(DemoConfig(controllers=("mpc",), n_steps=30, out=tmp_path, video=False), log=lambda _: None)
    assert (summary["robot"], summary["horizon"], summary["solver"]) == ("panda", 15, "ilqr")
    assert summary["rows"]["mpc"]["diverged"] is None and summary["rows"]["mpc"]["rmse"] < 0.05


def test_demo_command_line_flags(tmp_path, capsys):
    argv = ["demo", "--robot", "pam", "--controllers", "pd", "mpc", "--solver", "qp", "--horizon", "5"]
    assert main([*argv, "--seed", "3", "--steps", "20", "--out", str(tmp_path), "--no-video"]) == 0
    out = capsys.readouterr().out
    assert "ac-RKN MPC (qp, horizon 5)" in out and "| PD |" in out
    assert "no video (--no-video)" in out  # not "no GL backend": the flag asked for none
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert (summary["robot"], summary["seed"], summary["solver"], list(summary["rows"])) == (
        "pam",
        3,
        "qp",
        ["pd", "mpc"],
    )


def test_demo_refuses_a_model_of_another_robot(tmp_path, capsys):
    from learned_models.pretrained import pretrained_path

    model = pretrained_path("hydraulic")
    assert main(["demo", "--robot", "pam", "--model", str(model), "--steps", "5", "--out", str(tmp_path)]) == 1
    assert "trained on 'hydraulic'" in capsys.readouterr().err


def test_evaluate_refuses_data_of_another_robot(tmp_path, capsys):
    from learned_models.pretrained import pretrained_path

    data = tmp_path / "pam.npz"
    assert main(["collect", "--robot", "pam", "--episodes", "2", "--steps", "30", "--out", str(data)]) == 0
    with pytest.raises(SystemExit, match="the model was trained on 'hydraulic', the data .* recorded on 'pam'"):
        main(["evaluate", str(pretrained_path("hydraulic")), "--data", str(data), "--window", "10", "--ks", "1"])


def test_bench_command_reports_every_solver_and_horizon(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "--robot", "hydraulic", "--horizons", "3", "6", "--steps", "5", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [(r["solver"], r["horizon"]) for r in rows] == [("ilqr", 3), ("ilqr", 6), ("qp", 3), ("qp", 6)]
    assert all(0 < r["p50_ms"] <= r["p99_ms"] for r in rows)
    assert all(r["linearize_p50_ms"] > 0 for r in rows if r["solver"] == "ilqr")
    assert "| ilqr | 6 |" in capsys.readouterr().out


def test_demo_runs_the_mpc_with_a_computed_torque_fallback_on_request(tmp_path):
    """``--controllers mpc_ct_fallback`` (not a default row): the MPC under a Supervisor; while
    the joint error stays under its enter_error it is the MPC, step for step."""
    from acrkn_mpc.demo import EXTRA_CONTROLLERS, SUPERVISOR

    assert "mpc_ct_fallback" in EXTRA_CONTROLLERS and "mpc_ct_fallback" not in DEMO_CONTROLLERS
    both = ("mpc", "mpc_ct_fallback")
    config = DemoConfig(robot="hydraulic", controllers=both, n_steps=40, out=tmp_path, video=False)
    rows = run_demo(config, log=lambda _: None)["rows"]
    assert rows["mpc_ct_fallback"]["label"] == "ac-RKN MPC, computed-torque fallback (ilqr, horizon 15)"
    assert rows["mpc"]["max_error"] < SUPERVISOR.enter_error
    assert rows["mpc_ct_fallback"]["rmse"] == rows["mpc"]["rmse"]


def test_demo_on_a_model_without_inverse_head_skips_the_inverse_row_and_runs_the_mpc(tmp_path):
    from learned_models.base import SequenceModel
    from learned_models.pretrained import load_pretrained
    from learned_models.registry import ModelSizes, build_model

    shipped = load_pretrained("hydraulic")
    model = build_model("acrkn", shipped.obs_dim, shipped.act_dim, ModelSizes(lod=8, num_basis=3))
    model.normalizer.load_state_dict(shipped.normalizer.state_dict())
    model.metadata.update({k: shipped.metadata[k] for k in ("robot", "dt", "action_low", "action_high")})
    path = tmp_path / "plain.pt"
    model.save(path)
    assert not SequenceModel.load(path).config.inverse
    lines: list[str] = []
    config = DemoConfig(robot="hydraulic", n_steps=20, out=tmp_path, video=False, model=path)
    summary = run_demo(config, log=lines.append)
    assert list(summary["rows"]) == ["pd", "pd_rbd_ff", "mpc"]
    assert any("skipped (the model has no inverse head" in line for line in lines)
    assert summary["rows"]["mpc"]["diverged"] is None
