"""The Gymnasium wrapper."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim
from sim.gym_env import RobotEnv

pytestmark = pytest.mark.mujoco


@pytest.mark.parametrize("name", sorted(sim.ROBOTS))
def test_env_passes_the_gymnasium_checker(name):
    env = RobotEnv(name, max_steps=50)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # unbounded observation space, by design
        check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    total = 0.0
    for _ in range(50):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        total += reward
        assert not terminated
    assert truncated and np.isfinite(total) and obs.shape == env.observation_space.shape


def test_registered_ids():
    env = gym.make("acrkn_sim/Pam-v0")
    obs, _ = env.reset(seed=1)
    assert obs.shape == (16,)
    env.close()
