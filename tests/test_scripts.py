"""The results scripts run end to end on tiny settings (their --smoke flag), so a results table
can always be regenerated. They run as modules from the repository root (``python -m scripts.NAME``)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _module(script: str) -> list[str]:
    """The command line of a script: ``python -m scripts.NAME``, run from the repository root."""
    return [sys.executable, "-m", f"scripts.{script}"]


def _run(script, args, timeout=600):
    cmd = _module(script) + list(map(str, args))
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-4000:]
    return out.stdout


@pytest.mark.data
def test_pam_prediction_script_smoke(tmp_path, pam_path):
    _run(
        "pam_prediction",
        [
            "--smoke",
            "--data",
            pam_path,
            "--seeds",
            "0",
            "--out",
            tmp_path,
            "--cache",
            tmp_path / "cache",
        ],
    )
    doc = json.loads((tmp_path / "results" / "pam_prediction_smoke.json").read_text())
    assert set(doc["models"]) == {"acrkn", "rkn", "lstm", "gru", "ffnn", "copy_last"}
    assert set(doc["ablation"]) == {"linear", "locally_linear", "nonlinear"}
    assert all(set(m["rmse"]) == {"1", "3", "5", "10"} for m in doc["models"].values())
    assert (tmp_path / "pam_prediction_smoke.png").is_file()


@pytest.mark.mujoco
def test_tracking_script_smoke(tmp_path):
    _run(
        "tracking",
        [
            "--smoke",
            "--robots",
            "hydraulic",
            "--seeds",
            "1",
            "--out",
            tmp_path,
            "--cache",
            tmp_path / "cache",
        ],
    )
    doc = json.loads((tmp_path / "results" / "tracking_smoke.json").read_text())
    rows = doc["robots"]["hydraulic"]
    assert {
        "pd",
        "pd_rbd_ff",
        "pd_acrkn_ff",
        "mpc_ilqr",
        "mpc_qp",
        "mpc_ilqr_no_inverse_warm_start",
        "mpc_ffnn",
        "oracle",
    } <= set(rows)
    assert all(r["all_finite"] for r in rows.values())
    # fresh runs carry the command-change metric; PD on the smooth reference moves its command least
    assert all(0 <= r["action_rate_rms"] <= r["action_rate_max"] for r in rows.values())
    assert rows["pd"]["action_rate_rms"] < rows["mpc_ilqr"]["action_rate_rms"]
    # every fresh run records the commit it ran on (the cache is not keyed by the code)
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
        ).stdout.strip()
    except OSError:
        head = ""
    assert {tuple(r["code"]) for r in rows.values()} <= {(head or "unknown",), (head + "+dirty",)}
    # the hydraulic loop amplifies rounding: its MPC rows also ran with perturbed observations
    for name in ("mpc_ilqr", "mpc_qp", "mpc_ilqr_no_inverse_warm_start", "mpc_ffnn"):
        runs = rows[name]["rmse_realisations"]
        assert len(runs) == 4 and runs[0] == rows[name]["rmse"]
    assert "rmse_realisations" not in rows["pd"] and "rmse_realisations" not in rows["oracle"]
    # lost = the references whose max error is above LOST_ABOVE, from the per-reference figures
    for r in rows.values():
        assert r["lost_seeds"] == [1] * (r["max_error_per_seed"][0] > doc["lost_above"])
    # the page is a function of its JSON: --markdown-only writes it again, byte for byte
    page = tmp_path / "results" / "tracking_smoke.md"
    written = page.read_text()
    page.unlink()
    _run("tracking", ["--smoke", "--markdown-only", "--out", tmp_path])
    assert page.read_text() == written
    # a second fragment from the same cache under another name, for more references: the table stays
    _run(
        "tracking",
        ["--smoke", "--robots", "hydraulic", "--seeds", "1", "2", "--out", tmp_path]
        + ["--cache", tmp_path / "cache", "--controllers", "pd", "--name", "wide", "--perturbed-runs", "0"],
    )
    wide = json.loads((tmp_path / "results" / "wide_smoke.json").read_text())
    assert wide["robots"]["hydraulic"]["pd"]["rmse_per_seed"][0] == rows["pd"]["rmse"]  # the cached run
    pd = wide["robots"]["hydraulic"]["pd"]
    assert pd["lost_seeds"] == [
        s for s, e in zip((1, 2), pd["max_error_per_seed"], strict=True) if e > wide["lost_above"]
    ]
    md = (tmp_path / "results" / "wide_smoke.md").read_text()
    assert md.startswith("## Closed-loop tracking on 2 more references (`wide`)") and "(wide_hydraulic.png)" in md
    assert (tmp_path / "wide_hydraulic_smoke.png").is_file() and (tmp_path / "results" / "tracking_smoke.md").is_file()


def test_perturbed_observations_are_a_seeded_relative_change():
    import importlib

    mod = importlib.import_module("scripts.tracking")

    class Recorder:
        lookahead = 7

        def __init__(self):
            self.seen, self.diagnostics = [], {"solve_time_s": 0.5}

        def reset(self):
            self.seen.clear()

        def act(self, obs, reference, valid=True):
            self.seen.append(obs.copy())
            return np.zeros(1)

    inner = Recorder()
    wrapped = mod.PerturbedObservations(inner, seed=3)
    assert wrapped.lookahead == 7 and wrapped.diagnostics["solve_time_s"] == 0.5
    obs = np.array([1.0, -2.0, 1e3, 0.0])
    for _ in range(5):
        wrapped.act(obs, None)
    seen = np.array(inner.seen)
    change = (seen - obs) / np.where(obs == 0, 1.0, obs)
    assert (np.abs(change[:, :3]) > 0).all() and (np.abs(change) < 1e-11).all()
    assert (seen[:, 3] == 0.0).all()  # relative: an exact zero stays zero
    assert not np.array_equal(seen[0], seen[1])  # a fresh draw every step
    wrapped.reset()
    for _ in range(5):
        wrapped.act(obs, None)
    np.testing.assert_array_equal(np.array(inner.seen), seen)  # reset replays the same draws


def test_make_results_assembles_fragments(tmp_path, monkeypatch):
    import importlib

    mod = importlib.import_module("scripts.make_results")
    (tmp_path / "docs" / "results").mkdir(parents=True)
    (tmp_path / "docs" / "results" / "tracking.md").write_text("## T\n")
    (tmp_path / "docs" / "results" / "pam_prediction.md").write_text("## P\n")
    (tmp_path / "docs" / "results" / "x_smoke.md").write_text("## S\n")
    monkeypatch.setattr(mod, "ROOT", tmp_path)
    mod.main()
    text = (tmp_path / "docs" / "RESULTS.md").read_text()
    assert text.index("## P") < text.index("## T") and "## S" not in text


@pytest.mark.mujoco
def test_sim_prediction_script_smoke(tmp_path):
    common = ["--out", tmp_path, "--cache", tmp_path / "cache", "--data-cache", tmp_path / "data"]
    _run(
        "sim_prediction",
        ["--smoke", "--robots", "hydraulic", "panda", "--seeds", "0", *common],
    )
    doc = json.loads((tmp_path / "results" / "sim_prediction_smoke.json").read_text())
    assert set(doc["robots"]) == {"hydraulic", "panda"}
    for robot in doc["robots"].values():
        assert set(robot["models"]) == {"acrkn", "rkn", "lstm", "gru", "ffnn", "nominal_rbd"}
    inv = json.loads((tmp_path / "results" / "inverse_smoke.json").read_text())["robots"]["panda"]["models"]
    assert set(inv) == {"acrkn_inverse", "acrkn_inverse_no_feedback", "lstm_inverse", "ffnn_inverse", "rbd_inverse"}
    assert all(len(m["rmse_per_joint"]) == 7 for m in inv.values())


@pytest.mark.mujoco
def test_make_pretrained_script_smoke(tmp_path):
    out = tmp_path / "pretrained"
    _run(
        "make_pretrained",
        ["--smoke", "--robots", "hydraulic", "--out", out, "--cache", tmp_path / "c"],
    )
    import torch

    from learned_models.pretrained import load_card, load_pretrained, load_settings

    for kind in ("acrkn", "ffnn"):
        card = load_card("hydraulic", kind, directory=out)
        assert card["data"]["command"].startswith("acrkn-mpc collect --robot hydraulic")
        assert set(card["fresh"]["rmse"]) == set(card["test_rmse"]) and (out / f"hydraulic_{kind}.md").is_file()
        model = load_pretrained("hydraulic", kind, directory=out)
        assert model.metadata["robot"] == "hydraulic"
        # the rebuild keeps the shipped settings as data beside the weights, not in them
        assert load_settings("hydraulic", kind, directory=out) == load_settings("hydraulic", kind)
        assert model.metadata["mpc"] == load_settings("hydraulic", kind)["mpc"] == card["mpc"]
        assert "mpc" not in torch.load(out / f"hydraulic_{kind}.pt", weights_only=True)["metadata"]
        assert card["rebuild"] == "python -m scripts.make_pretrained --robots hydraulic"


@pytest.mark.mujoco
def test_tune_mpc_script_runs_each_variant():
    out = _run(
        "tune_mpc",
        ["--robot", "hydraulic", "--seeds", "11", "12", "--steps", "20", "--horizon", "4"]
        + ["--set", "-", "--set", "rate_weight=10,solver=ilqr", "--feedforward", "--fail-above", "0.004"],
    )
    lines = [line.strip() for line in out.splitlines()]
    assert any(line.startswith("MPC rate_weight=10,solver=ilqr") for line in lines), out
    assert any(line.startswith("PD + inverse head") for line in lines), out
    assert sum(line.startswith(("PD", "computed torque", "MPC")) for line in lines) == 5, out
    row = next(line for line in lines if line.startswith("MPC -"))
    assert "command change rms" in row and "(largest " in row and "max error " in row, row
    # PD lags the first 20 steps of a reference by more than 4 mrad; the list names the seeds
    pd = next(line for line in lines if line.startswith("PD "))
    assert "above 0.004 on 2 of 2 [11, 12]" in pd, pd


def test_tune_mpc_settings_take_json_lists():
    from scripts.tune_mpc import parse_setting

    assert parse_setting("rate_limit=[0.05, 0.4],rate_weight=1000,solver=qp") == {
        "rate_limit": [0.05, 0.4],
        "rate_weight": 1000,
        "solver": "qp",
    }
    assert parse_setting("-") == {}
    with pytest.raises(SystemExit, match="field=value"):
        parse_setting("rate_weight")


def test_tracking_page_says_where_a_k_step_mean_is_a_few_diverged_windows():
    import importlib

    mod = importlib.import_module("scripts.tracking")
    assert mod.k_step_text({"1": 0.004048, "10": 0.02259}) == "k=1 0.00405, k=10 0.0226"
    text = mod.k_step_text({"1": 0.065, "50": 1.43e15}, horizon=15)
    assert text.startswith("k=1 0.065, k=50 1.43e+15 (k=50: a mean over the test windows this large")
    assert text.endswith("; the MPC plans 15 steps ahead)")
    assert "(k=50:" in mod.k_step_text({"50": float("nan")})  # NaN is no figure either
    assert mod.k_step_text(None) == "(not on the card)"


def test_tracking_cache_key_follows_weights_and_mpc_settings():
    """A cached tracking run is reused only for the same weights and, for the MPC rows, the
    same carried MPC settings (a retuned model must not be scored with the old runs)."""
    import importlib

    import torch

    mod = importlib.import_module("scripts.tracking")

    class Model(torch.nn.Linear):
        def __init__(self, mpc):
            super().__init__(2, 2)
            torch.nn.init.zeros_(self.weight)
            torch.nn.init.zeros_(self.bias)
            self.metadata = {"mpc": mpc}

    def tags(mpc, bias=0.0, feedforward=None):
        models = {"acrkn": Model(mpc), "ffnn": Model(mpc)}
        models["acrkn"].metadata["feedforward"] = feedforward
        torch.nn.init.constant_(models["acrkn"].bias, bias)
        return {n: mod.cache_tag(n, models) for n in mod.CONTROLLERS}

    base, retuned, rebuilt = tags({"position_weight": 1e5}), tags({"position_weight": 5e5}), tags(None, 1.0)
    assert base["pd"] == retuned["pd"] == "" and base["pd_rbd_ff"] == ""
    assert base["pd_acrkn_ff"] == retuned["pd_acrkn_ff"] != rebuilt["pd_acrkn_ff"]
    reference_ff = tags({"position_weight": 1e5}, feedforward={"belief": "reference"})
    assert reference_ff["pd_acrkn_ff"] != base["pd_acrkn_ff"] and reference_ff["mpc_ilqr"] == base["mpc_ilqr"]
    for name in ("mpc_ilqr", "mpc_qp", "mpc_ilqr_no_inverse_warm_start", "mpc_ffnn", "oracle"):
        assert base[name] != retuned[name], name
    assert base["mpc_ilqr"] != rebuilt["mpc_ilqr"]
    models = {"acrkn": Model({"position_weight": 1e5}), "ffnn": Model({"position_weight": 1e5})}
    for name in mod.CONTROLLERS:  # a planner's runs are also keyed by its horizon, the others' not
        planner = name.startswith("mpc") or name == "oracle"
        assert (mod.cache_tag(name, models, 15) != mod.cache_tag(name, models, 20)) == planner, name


@pytest.mark.mujoco
def test_profile_mpc_step_prints_the_split():
    args = ["--robot", "hydraulic", "--steps", "30", "--skip", "5", "--horizon", "4"]
    out = _run("profile_mpc_step", [*args])
    assert out.startswith("hydraulic, horizon 4,"), out
    rows = {line.split("|")[1].strip(): line for line in out.splitlines() if line.startswith("| ")}
    assert {"filter", "linearize_s", "backward_s", "forward_s", "qp_build_s", "osqp_s"} <= set(rows), out
    assert float(rows["backward_s"].split("|")[2]) > 0.0  # the iLQR column carries the solver's own timer


@pytest.mark.mujoco
def test_profile_mpc_step_profiles_the_horizon_asked_for(monkeypatch):
    import importlib

    mod = importlib.import_module("scripts.profile_mpc_step")
    built = []

    class Recorded(mod.MPC):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            built.append(self.config.horizon)

    monkeypatch.setattr(mod, "MPC", Recorded)
    mod.profile("hydraulic", "ilqr", seed=1, steps=8, skip=2, horizon=4)
    mod.profile("hydraulic", "ilqr", seed=1, steps=8, skip=2)
    assert built == [4, mod.DEFAULT_HORIZON["hydraulic"]]


@pytest.mark.mujoco
def test_mpc_optimality_resolves_the_recorded_problems(tmp_path):
    out = tmp_path / "opt"
    args = ["--robot", "hydraulic", "--sample-steps", "5", "20", "35", "--iterations", "3", "--ipopt-max-iter", "3"]
    args += ["--smooth-sharpness", "10", "100"]
    _run("mpc_optimality", [*args, "--out", out])
    doc = json.loads(out.with_suffix(".json").read_text())
    assert [p["step"] for p in doc["problems"]] == [5, 20, 35]
    for p in doc["problems"]:
        # the applied plan comes back from the recorded problem, so the re-solves start where the MPC did
        assert p["rti_reproduced"] < 1e-9
        assert set(p["cost"]) == {"ilqr_rti", "qp_rti", "ilqr_3", "ipopt", "ipopt_smooth"}
        assert all(np.isfinite(v) and v >= 0 for v in p["cost"].values())
        # iLQR only accepts decreases, and its first iteration is the RTI plan
        assert p["cost"]["ilqr_3"] <= p["cost"]["ilqr_rti"] * (1 + 1e-9)
        # continuation: the stages in order, stopped after the first that did not converge; the
        # lowest stage cost is the column's
        stages = p["ipopt_smooth_stages"]
        assert [st["sharpness"] for st in stages] == [10.0, 100.0][: len(stages)]
        assert all(st["status"] == "Solve_Succeeded" for st in stages[:-1])
        assert len(stages) == 2 or stages[0]["status"] != "Solve_Succeeded"
        assert p["cost"]["ipopt_smooth"] == min(st["cost"] for st in stages)
        assert sum(bool(st.get("chosen")) for st in stages) == 1
    # the summary is the ratios of the recorded costs
    ratio = [p["cost"]["ilqr_rti"] / p["cost"]["ipopt"] for p in doc["problems"]]
    lowest = [p["cost"]["ilqr_rti"] / min(p["cost"].values()) for p in doc["problems"]]
    assert doc["summary"]["ilqr_rti"]["over_ipopt_max"] == pytest.approx(max(ratio))
    assert doc["summary"]["ilqr_rti"]["over_best_median"] == pytest.approx(np.median(lowest))
    smooth = [p["cost"]["qp_rti"] / p["cost"]["ipopt_smooth"] for p in doc["problems"]]
    assert doc["summary"]["qp_rti"]["over_ipopt_smooth_median"] == pytest.approx(np.median(smooth))
    md = out.with_suffix(".md").read_text()
    assert "| ilqr_rti |" in md and "over ipopt_smooth" in md and "IPOPT by continuation: step 5: s=10 " in md
    # an output other than the shipped fragment says which one it is, and its plot lies beside it
    assert md.startswith("## How close the real-time MPC gets to the optimum, 3 problems (`opt`)")
    assert "](opt.png)" in md and (tmp_path / "opt.png").stat().st_size > 1000


@pytest.mark.mujoco
def test_inverse_head_study_script_smoke(tmp_path):
    out = tmp_path / "ih"
    args = ["--smoke", "--robots", "pam", "--seeds", "11", "--steps", "30", "--cache", tmp_path / "c", "--out", out]
    _run("inverse_head_study", [*args])
    doc = json.loads(out.with_suffix(".json").read_text())
    rows = doc["robots"]["pam"]["rows"]
    assert set(rows) == {
        "pd",
        "computed_torque",
        "joint",
        "refit_first_data",
        "refit_first_data_all_observed",
        "refit_white",
        "refit_white_smooth3",
        "refit_white_smooth5",
    }
    assert all(r["finite"] and np.isfinite(r["rmse"]) and len(r["rmse_per_reference"]) == 1 for r in rows.values())
    fits = doc["robots"]["pam"]["fits"]
    assert fits["refit_first_data_all_observed"]["imputation"] == 0.0
    assert fits["refit_first_data"]["imputation"] == doc["robots"]["pam"]["fit"]["imputation"] > 0
    assert "| refitted on white-noise data (shipped) |" in out.with_suffix(".md").read_text()


@pytest.mark.mujoco
def test_prediction_along_reference_rates_a_segment():
    args = ["--robot", "hydraulic", "--seeds", "1", "--steps", "80", "--k", "5", "--context", "10"]
    out = _run("prediction_along_reference", [*args, "--segments", "1:30-70", "--worst", "2"])
    lines = out.splitlines()
    assert lines[0].startswith("hydraulic: 5-step prediction after 10 filtered steps"), out
    segment = next(line for line in lines if "segment 30-70" in line)
    share = float(segment.split("below it ")[1].split(")")[0])
    assert 0.0 <= share <= 1.0, segment
    assert sum("worst: step" in line for line in lines) == 2, out
    bad = subprocess.run(
        [*_module("prediction_along_reference"), "--robot", "hydraulic", "--segments", "1:70-30"],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert bad.returncode != 0 and "is empty" in bad.stderr, bad.stderr


def test_bench_mpc_script_compares_every_solver_on_the_same_problem(tmp_path):
    out = tmp_path / "bench"
    args = ["--horizons", "3", "--steps", "3", "--warmup", "1", "--samples", "2", "--ipopt-horizons", "3"]
    args += ["--ipopt-max-iter", "5", "--smooth-sharpness", "10", "100", "--converged-iterations", "4"]
    _run("bench_mpc", [*args, "--no-mpc-pytorch", "--out", out])
    doc = json.loads(out.with_suffix(".json").read_text())
    assert {r["solver"] for r in doc["rows"]} == {"ilqr", "qp", "ipopt", "ipopt_smooth"}
    assert all(r["horizon"] == 3 and r["p99_ms"] >= r["p50_ms"] > 0 for r in doc["rows"])
    details = doc["details"]
    last = details[-1]  # the IPOPT runs solve the last sampled problem, and the rows' costs are its
    by = {r["solver"]: r for r in doc["rows"]}
    assert by["ipopt_smooth"]["cost"] == last["ipopt_smooth"] == min(st["cost"] for st in last["ipopt_smooth_stages"])
    assert by["ilqr"]["cost"] == last["ilqr"]
    # iLQR run longer from the same guess only accepts decreases
    assert all(e["ilqr_converged"] <= e["ilqr"] * (1 + 1e-9) for e in details)
    ratio = {k: v for item in doc["ratios"] for k, v in item.items()}
    assert ratio["ilqr_cost_over_ipopt_smooth"] == pytest.approx(last["ilqr"] / last["ipopt_smooth"])
    assert "IPOPT by continuation (`ipopt_smooth`): H=3 sample 1: s=10 " in out.with_suffix(".md").read_text()
    # the machine line names the CPU and the BLAS kernels picked for it (timings and rounding depend on both)
    assert " kernels, torch " in doc["machine"] and "CPU cores" in doc["machine"]
    bundled = list((Path(np.__file__).parent.parent / "numpy.libs").glob("lib*openblas*.so*"))
    if bundled:  # a wheel's numpy: its OpenBLAS says which kernels it picked
        assert "(unknown BLAS core" not in doc["machine"] and ", OpenBLAS " in doc["machine"]


def test_continuation_stops_after_the_first_stage_that_fails_and_keeps_the_lowest_cost():
    import importlib

    mod = importlib.import_module("scripts.bench_mpc")

    class Scripted:  # IpoptMX's solve: a plan and a status per sharpness
        def __init__(self, outcomes):
            self.outcomes, self.calls = outcomes, []

        def solve(self, x0, cost, guess, sharpness):
            self.calls.append((sharpness, float(guess[0, 0])))
            value, status = self.outcomes[sharpness]
            return np.full((2, 1), value), {"status": status, "iterations": 7, "objective": value}

    ok, cap = "Solve_Succeeded", "Maximum_Iterations_Exceeded"
    fake = Scripted({1.0: (5.0, ok), 2.0: (3.0, ok), 3.0: (4.0, cap), 4.0: (1.0, ok)})
    us, stages = mod.solve_by_continuation(fake, None, None, np.zeros((2, 1)), [1.0, 2.0, 3.0, 4.0], lambda u: u.sum())
    # each stage starts from the last one's plan; the failed third is the last; the second is the lowest
    assert fake.calls == [(1.0, 0.0), (2.0, 5.0), (3.0, 3.0)]
    assert [st["sharpness"] for st in stages] == [1.0, 2.0, 3.0]
    assert [bool(st.get("chosen")) for st in stages] == [False, True, False] and us[0, 0] == 3.0
    assert [st["cost"] for st in stages] == [10.0, 6.0, 8.0]
    # a failed stage's plan is kept where it is the lowest (the benchmark problem's case)
    us, stages = mod.solve_by_continuation(
        Scripted({1.0: (2.0, cap)}), None, None, np.zeros((2, 1)), [1.0, 2.0], np.sum
    )
    assert len(stages) == 1 and stages[0]["chosen"] and us[0, 0] == 2.0


def test_demo_results_writes_the_demos_table(tmp_path):
    from scripts import demo_results

    out = tmp_path / "demo"
    assert demo_results.main(["--steps", "20", "--out", str(out)]) == 0
    doc = json.loads(out.with_suffix(".json").read_text())
    assert set(doc["rows"]) == {"pd", "pd_rbd_ff", "pd_acrkn_ff", "mpc"} and doc["steps"] == 20
    md = out.with_suffix(".md").read_text()
    assert "| ac-RKN MPC (ilqr, horizon 15) |" in md and "python -m scripts.demo_results --steps 20" in md


def test_lost_references_records_the_belief_along_the_loop(tmp_path):
    """The recorder's A(z) is the model's transition (its product with z equals the banded step's
    A(z) z), and a plan that predicted exactly what happened has no plan error."""
    from scripts import lost_references as lr

    out = tmp_path / "lost"
    assert lr.main(["--robot", "hydraulic", "--seeds", "1", "--steps", "30", "--out", str(out)]) == 0
    run = json.loads(out.with_suffix(".json").read_text())["runs"][0]
    assert run["steps"] == 30 and len(run["series"]["rho"]) == 30
    assert all(r > 0 for r in run["series"]["rho"]) and out.with_suffix(".png").is_file()
    nis = run["series"]["nis_mean"]
    assert nis[0] is None and all(v > 0 for v in nis[1:])  # (no statistic on the first step)
    assert run["nis_threshold"] > 0 and "mismatch_at" in run and "error_enter_at" in run
    assert "mismatch flag at" in out.with_suffix(".md").read_text()

    from sim.collect import collect_episodes

    data = tmp_path / "d.npz"
    collect_episodes("hydraulic", 3, 40, 0, data, progress=False)
    argv = ["--robot", "hydraulic", "--seeds", "1", "--steps", "260", "--out", str(out), "--data", str(data)]
    assert lr.main(argv) == 0  # (260 steps: a tracked part, steps 100-110, to summarise)
    run = json.loads(out.with_suffix(".json").read_text())["runs"][0]
    assert len(run["series"]["data_distance"]) == 260 and all(d >= 0 for d in run["series"]["data_distance"])
    assert "data_distance" in out.with_suffix(".md").read_text()
    assert run["summary"]["data_distance_p95_early"] >= run["summary"]["data_distance_early"]
    index = lr.DataIndex([data])
    ep = np.load(data)["obs"][:5]
    np.testing.assert_allclose(index.distance(ep), 0.0, atol=1e-9)  # (a training observation is its own neighbour)
    assert np.isnan(index.distance(np.full((1, ep.shape[1]), np.nan)))[0]

    from acrkn_mpc import MPC, load_pretrained

    mpc = MPC(load_pretrained("hydraulic"), horizon=4)
    recorder = lr.Recorder(mpc)
    step = mpc.dynamics.numpy_step
    z = np.random.default_rng(0).normal(size=(1, step.n))
    A = np.tensordot(lr.softmax(z[0] @ recorder._W + recorder._b), recorder._A_k, axes=1)
    banded = np.empty_like(z)
    step._transition(z, banded)
    np.testing.assert_allclose(A @ z[0], banded[0], rtol=1e-12, atol=1e-12)

    obs = np.random.default_rng(1).normal(size=(6, 4))
    rows = [{"plan": obs[t + 1 : t + 3].copy()} for t in range(4)] + [{"plan": None}]
    errors = lr._plan_errors(rows, obs, n_joints=2, horizon=2)
    np.testing.assert_array_equal(errors[:4], 0.0)
    assert np.isnan(errors[4]).all()


def test_compare_runs_finds_a_moved_figure(tmp_path):
    from scripts import compare_runs

    tracking = {
        "scenarios": [{"robot": "pam", "seed": 3}, {"robot": "pam", "seed": 4}],
        "robots": {"pam": {"mpc_qp": {"rmse_per_seed": [0.1, 0.2], "max_error_per_seed": [0.3, 0.4]}}},
    }
    for name, rmse in (("old", [0.1, 0.2]), ("new", [0.1, 0.2 * (1 + 1e-9)])):
        (tmp_path / name / "results").mkdir(parents=True)
        doc = json.loads(json.dumps(tracking))
        doc["robots"]["pam"]["mpc_qp"]["rmse_per_seed"] = rmse
        (tmp_path / name / "results" / "tracking.json").write_text(json.dumps(doc))
    rows = {key: rel for key, _, _, rel in compare_runs.compare(tmp_path / "old", tmp_path / "new")}
    assert rows["tracking pam mpc_qp rmse ref 3"] == 0.0
    assert 0 < rows["tracking pam mpc_qp rmse ref 4"] < 2e-9 and len(rows) == 4
    assert compare_runs.main([str(tmp_path / "old"), str(tmp_path / "new")]) == 1
    assert compare_runs.main([str(tmp_path / "old"), str(tmp_path / "new"), "--tolerance", "1e-6"]) == 0


def test_code_metrics_counts_figures_in_docstrings_and_comments(tmp_path):
    from scripts import code_metrics

    pkg = tmp_path / "controllers"
    pkg.mkdir()
    (pkg / "m.py").write_text(
        '"""A solver; it took 3.2 ms here."""\n\n\ndef f(x):\n'
        '    """Scale by 2."""\n    return 2.5 * x  # 40 % faster\n'
    )
    assert code_metrics.figures(tmp_path) == {"controllers/m.py": 2}  # 3.2 ms and 40 %, not the code's 2.5
    assert code_metrics.longest_functions(tmp_path) == [(3, "controllers/m.py:f")]


def test_tracking_inverse_effort_row_keeps_the_models_settings_and_pulls_toward_the_head():
    from acrkn_mpc import load_pretrained, make_robot
    from acrkn_mpc.mpc import model_mpc_config
    from scripts import tracking

    models = {kind: load_pretrained("hydraulic", kind) for kind in ("acrkn", "ffnn")}
    mpc = tracking.make_controller("mpc_ilqr_inverse_effort", make_robot("hydraulic"), models, 4)
    shipped = model_mpc_config(models["acrkn"])
    assert (mpc.config.effort_reference, mpc.config.effort_weight) == ("inverse", tracking.INVERSE_EFFORT_WEIGHT)
    assert (mpc.config.rate_weight, mpc.config.horizon, mpc.config.solver) == (shipped.rate_weight, 4, "ilqr")
    tag = tracking.cache_tag("mpc_ilqr_inverse_effort", models, 4)
    assert tag != tracking.cache_tag("mpc_ilqr", models, 4) and tag.endswith("_ie30")


def test_tracking_no_trust_region_row_drops_the_pull_toward_the_head_and_shares_the_plain_rows_cache():
    from acrkn_mpc import MPCConfig, load_pretrained, make_robot
    from acrkn_mpc.mpc import model_mpc_config, without_inverse_effort
    from scripts import tracking

    models = {kind: load_pretrained("pam", kind) for kind in ("acrkn", "ffnn")}
    shipped = model_mpc_config(models["acrkn"])
    assert shipped.effort_reference == "inverse"  # pam's settings pull the plan toward the head
    mpc = tracking.make_controller("mpc_qp_no_trust_region", make_robot("pam"), models, 4)
    assert (mpc.config.effort_reference, mpc.config.effort_weight) == ("zero", MPCConfig().effort_weight)
    assert (mpc.config.rate_weight, mpc.config.horizon, mpc.config.solver) == (shipped.rate_weight, 4, "qp")
    tag = tracking.cache_tag("mpc_qp_no_trust_region", models, 4)
    assert tag != tracking.cache_tag("mpc_qp", models, 4)
    models["acrkn"].metadata["mpc"] = without_inverse_effort(models["acrkn"].metadata["mpc"])
    assert tag == tracking.cache_tag("mpc_qp", models, 4)  # the plain row with those settings: one run


def test_tracking_fresh_counts_lost_references_and_the_worst_case(tmp_path):
    def fragment(name, rmse, max_error, lost):
        rows = {"rmse_per_seed": rmse, "max_error_per_seed": max_error, "lost_seeds": lost}
        return {
            "name": name,
            "command": f"python -m scripts.tracking --name {name}",
            "machine": "test machine",
            "lost_above": 0.05,
            "scenarios": [{"robot": "panda", "seed": s} for s in (9, 7, 8)],  # the runs' order, not sorted
            "models": {"panda": {"acrkn": {"checkpoint": f"{name}.pt"}}},
            "robots": {"panda": {"mpc_ilqr": rows, "pd_rbd_ff": {**rows, "lost_seeds": []}}},
        }

    results = tmp_path / "results"
    results.mkdir()
    (results / "old.json").write_text(json.dumps(fragment("old", [0.6, 0.002, 0.004], [3.0, 0.01, 0.02], [9])))
    (results / "new.json").write_text(json.dumps(fragment("new", [0.003, 0.003, 0.003], [0.02, 0.01, 0.04], [])))
    _run("tracking_fresh", ["--sources", "old", "new=_stable", "--results", results])
    doc = json.loads((results / "tracking_fresh.json").read_text())
    old, new = doc["robots"]["panda"]["mpc_ilqr"], doc["robots"]["panda"]["mpc_ilqr_stable"]
    assert old["rmse"] == pytest.approx(0.202) and old["max_error"] == 3.0 and old["lost"] == 1
    assert old["references"] == 3 and old["worst_seed"] == 9 and old["model"] == "old.pt"
    assert new["lost"] == 0 and new["max_error"] == 0.04 and new["worst_seed"] == 8
    md = (results / "tracking_fresh.md").read_text()
    assert (tmp_path / "tracking_fresh.png").stat().st_size > 5000
    assert "| mpc_ilqr | `old.pt` | 3 | 1 (9) | 0.2020 | 1.00 | 3.000 |" in md
    other = {**fragment("other", [0.1] * 3, [0.1] * 3, []), "lost_above": 0.1}
    (results / "other.json").write_text(json.dumps(other))
    out = subprocess.run(
        _module("tracking_fresh") + ["--sources", "old", "other=_x", "--results", str(results)],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert out.returncode == 2 and "lost above 0.1" in out.stderr


def test_tracking_runs_the_acrkn_rows_on_the_checkpoint_it_is_given(tmp_path):
    import argparse
    import importlib
    import shutil

    import torch

    from learned_models.pretrained import load_pretrained, pretrained_path, settings_path

    mod = importlib.import_module("scripts.tracking")
    model = load_pretrained("hydraulic")
    with torch.no_grad():
        next(model.parameters()).add_(0.01)
    path = tmp_path / "hydraulic_acrkn.pt"
    model.save(path)
    shutil.copyfile(settings_path("hydraulic"), tmp_path / settings_path("hydraulic").name)
    args = argparse.Namespace(smoke=False, model={"hydraulic": path})
    models, info = mod.robot_models("hydraulic", args)
    assert mod.model_tag(models["acrkn"]) == mod.model_tag(model) != mod.model_tag(load_pretrained("hydraulic"))
    assert models["acrkn"].metadata["mpc"] == load_pretrained("hydraulic").metadata["mpc"]  # its settings file
    assert (
        info["acrkn"]["checkpoint"] == str(path)
        and pretrained_path("hydraulic", "ffnn").name in info["ffnn"]["checkpoint"]
    )
    out = subprocess.run(
        _module("tracking") + ["--model", "hydraulic=/no/such.pt", "--robots", "hydraulic"],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert out.returncode == 2 and "no such file" in out.stderr


def test_score_checkpoints_scores_every_checkpoint_on_both_splits(tmp_path):
    from learned_models.registry import ModelSizes, build_model

    rng = np.random.default_rng(0)
    offsets = np.arange(0, 20 * 70 + 1, 70)
    obs = np.cumsum(rng.normal(size=(offsets[-1], 2)) * 0.05, 0).astype(np.float32)
    act = rng.normal(size=(offsets[-1], 1)).astype(np.float32)
    meta = {"format": "acrkn-episodes", "version": 1, "robot": "test", "dt": 0.01}
    for name in ("a", "b"):
        np.savez_compressed(
            tmp_path / f"{name}.npz", obs=obs, action=act, episode_offsets=offsets, metadata=np.array(json.dumps(meta))
        )
    model = build_model("copy_last", 2, 1, ModelSizes())
    model.normalizer.fit(obs[None], act[None])
    model.save(tmp_path / "m.pt")
    out = _run(
        "score_checkpoints",
        [
            "--data",
            tmp_path / "a.npz",
            tmp_path / "b.npz",
            "--checkpoints",
            tmp_path / "m.pt",
            "--ks",
            1,
            5,
            "--window",
            20,
        ],
    )
    rows = [line for line in out.splitlines() if "m.pt" in line]
    assert len(rows) == 2 and "test split of a.npz" in rows[0] and "joined test split of the 2 files" in rows[1]
    # copy-last on identical files: the same error on both splits (b's test episodes are a's)
    assert rows[0].split("|")[3:5] == rows[1].split("|")[3:5]


def test_robustness_recovery_is_the_first_stretch_back_under_the_nominal_level():
    from scripts import robustness as rb

    dt = 0.01
    hold = int(round(rb.RECOVERED_HOLD_S / dt))
    error = np.concatenate([np.full(50, 0.004), np.full(30, 0.3), np.full(10, 0.005), [0.2], np.full(200, 0.005)])
    rec = {"error": error.tolist(), "blackout_end": 50}
    t, after = rb.recovery(rec, nominal_max=0.004, dt=dt)  # level max(0.008, 0.01) = 0.01
    assert t == pytest.approx((30 + 10 + 1) * dt)  # the first 10 calm steps are cut by the 0.2 spike
    assert after == pytest.approx(0.005)  # from 1 s after the end (step 150): the spike at 90 is before it
    assert hold == 20
    never, _ = rb.recovery({"error": [0.0] * 10 + [1.0] * 50, "blackout_end": 10}, nominal_max=0.0, dt=dt)
    assert never is None


def test_robustness_faulty_wrapper_hides_and_corrupts_exactly_the_steps_asked():
    from scripts.robustness import ABSURD_VALUE, Faulty

    class Echo:
        lookahead = 2
        diagnostics = {"x": 1}

        def reset(self):
            self.seen = []

        def act(self, obs, reference, valid=True):
            self.seen.append((obs.copy(), valid))
            return np.zeros(1)

    inner = Echo()
    f = Faulty(inner, missing=lambda k: k == 1, absurd=lambda k: k == 2)
    f.reset()
    for _ in range(4):
        f.act(np.ones(3), None, True)
    (o0, v0), (o1, v1), (o2, v2), (o3, v3) = inner.seen
    assert v0 and (o0 == 1).all() and not v1 and np.isnan(o1).all()
    assert v2 and (o2 == ABSURD_VALUE).all() and v3 and (o3 == 1).all()
    assert f.lookahead == 2 and f.diagnostics == {"x": 1}


@pytest.mark.mujoco
def test_robustness_script_writes_the_table_with_recovery_and_no_invalid_command(tmp_path):
    from scripts import robustness as rb

    argv = ["--robots", "hydraulic", "--cases", "blackout_10", "absurd", "--controllers", "pd", "--seeds", "4001"]
    assert rb.main(argv + ["--workers", "1", "--cache", str(tmp_path / "c"), "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "robustness.json").read_text())
    rows = doc["robots"]["hydraulic"]
    assert list(rows) == ["nominal", "blackout_10", "absurd"]  # (nominal added: recovery is measured against it)
    pd = rows["blackout_10"]["pd"]
    assert pd["references"] == 1 and pd["invalid_commands"] == 0 and pd["recovered"] == 1
    assert pd["recovery_s"] is not None and pd["max_error_after"] >= 0
    assert rows["absurd"]["pd"]["max_error"] == pytest.approx(rows["nominal"]["pd"]["max_error"], rel=0.2)
    assert "| blackout_10 |" in (tmp_path / "robustness.md").read_text()
