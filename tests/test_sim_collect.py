"""Data collection: the episode file format, determinism across workers, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim import collect_episodes, make_robot

pytestmark = pytest.mark.mujoco


@pytest.fixture(scope="module")
def panda_file(tmp_path_factory):
    out = tmp_path_factory.mktemp("data")
    return collect_episodes("panda", 3, 150, seed=11, out_path=out, progress=False)


def test_episode_file_loads_with_plain_numpy(panda_file):
    with np.load(panda_file, allow_pickle=False) as data:
        keys = set(data.files)
        obs, act, offsets = data["obs"], data["action"], data["episode_offsets"]
        meta = json.loads(str(data["metadata"]))
        qacc, torque = data["qacc"], data["torque"]
    assert {"obs", "action", "episode_offsets", "metadata", "qacc", "torque"} <= keys
    assert obs.shape == (450, 14) and obs.dtype == np.float32
    assert act.shape == (450, 7) and act.dtype == np.float32
    assert qacc.shape == torque.shape == (450, 7)
    assert offsets.dtype == np.int64 and offsets.tolist() == [0, 150, 300, 450]
    robot = make_robot("panda")
    assert meta["format"] == "acrkn-episodes" and meta["version"] == 1
    assert meta["robot"] == "panda" and meta["dt"] == robot.dt and meta["seed"] == 11
    assert meta["obs_names"] == list(robot.obs_names)
    assert meta["action_names"] == list(robot.action_names)
    assert np.allclose(meta["action_low"], robot.action_low)
    assert np.allclose(meta["action_high"], robot.action_high)
    assert meta["parameters"]["stiffness_scale"] == 1.0
    assert np.all(act >= robot.action_low - 1e-4) and np.all(act <= robot.action_high + 1e-4)
    assert np.all(np.isfinite(obs)) and np.std(act, axis=0).min() > 0.1


def test_rows_follow_the_format(panda_file):
    """obs[t+1] is the plant's response to action[t]; qacc is the mean acceleration."""
    with np.load(panda_file) as data:
        obs, act, qacc = data["obs"][:150], data["action"][:150], data["qacc"][:150]
    robot = make_robot("panda")
    dt = robot.dt
    assert np.allclose(qacc[:-1], (obs[1:, 7:] - obs[:-1, 7:]) / dt, atol=1e-2 / dt * 1e-3)
    assert not np.allclose(obs[0], obs[1])
    assert np.abs(act[:, :4]).max() > 5.0  # the commands do excite the arm


def test_workers_do_not_change_the_data(tmp_path):
    one = collect_episodes("pam", 2, 60, seed=4, out_path=tmp_path / "a.npz", progress=False)
    two = collect_episodes("pam", 2, 60, seed=4, out_path=tmp_path / "b.npz", progress=False, workers=2)
    other = collect_episodes("pam", 2, 60, seed=5, out_path=tmp_path / "c.npz", progress=False)
    with np.load(one) as a, np.load(two) as b, np.load(other) as c:
        assert np.array_equal(a["obs"], b["obs"]) and np.array_equal(a["action"], b["action"])
        assert not np.array_equal(a["obs"], c["obs"])


def test_random_start_episodes_begin_at_rest_across_the_joint_range():
    from sim.collect import CollectConfig, collect_episode

    robot = make_robot("panda")
    low, high = np.asarray(robot.joint_low), np.asarray(robot.joint_high)
    pad = 0.15 * (high - low)
    starts = []
    for i in range(10):
        out = collect_episode(robot, 2, np.random.SeedSequence([3, i]), CollectConfig(start="random"))
        q0, qd0 = out["obs"][0, : robot.n_joints], out["obs"][0, robot.n_joints :]
        assert np.all(q0 >= low + pad - 1e-6) and np.all(q0 <= high - pad + 1e-6)
        np.testing.assert_allclose(qd0, 0.0, atol=1e-6)
        starts.append(q0)
    starts = np.array(starts)
    # home-started episodes stay within the reset noise of home; these spread over the range
    home = collect_episode(robot, 2, np.random.SeedSequence([3, 0]), CollectConfig())["obs"][0, : robot.n_joints]
    assert np.abs(home - robot.home).max() < 0.2
    assert (np.ptp(starts, axis=0) > 0.25 * (high - low)).all()  # uniform over 70 % of each range
    with pytest.raises(ValueError, match="start must be"):
        CollectConfig(start="anywhere")


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("speed", (0.5, 0.2), "speed must satisfy"),
        ("speed", (0.2, 1.5), "speed must satisfy"),
        ("speed", "fast", "speed must be a"),
        ("segment_s", (0.0, 1.0), "segment_s must satisfy"),
        ("noise_frac", -0.1, "noise_frac"),
        ("noise_cutoff_hz", float("nan"), "noise_cutoff_hz"),
        ("open_loop_share", 1.5, "open_loop_share"),
    ],
)
def test_an_excitation_no_collection_can_run_is_refused_where_it_is_made(field, value, match):
    from sim.collect import CollectConfig

    with pytest.raises(ValueError, match=match):
        CollectConfig(**{field: value})


def test_overrides_reach_the_metadata(tmp_path):
    path = collect_episodes(
        "hydraulic", 1, 40, seed=0, out_path=tmp_path, progress=False, overrides={"payload_kg": 5.0}
    )
    with np.load(path) as data:
        meta = json.loads(str(data["metadata"]))
    assert path.name == "hydraulic_seed0.npz"
    assert meta["parameters"]["payload_kg"] == 5.0 and meta["overrides"] == {"payload_kg": 5.0}


def test_cli_collect(tmp_path, capsys):
    from acrkn_mpc import cli

    rc = cli.main(
        [
            "collect",
            "--robot",
            "pam",
            "--episodes",
            "2",
            "--steps",
            "30",
            "--seed",
            "1",
            "--out",
            str(tmp_path),
            "--no-progress",
        ]
    )
    assert rc == 0
    path = tmp_path / "pam_seed1.npz"
    assert str(path) in capsys.readouterr().out
    with np.load(path) as data:
        assert data["obs"].shape == (60, 8) and data["action"].shape == (60, 8)
