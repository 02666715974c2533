"""A Gymnasium environment per robot: track a random Ruckig reference.

Observation: ``[obs (d_o), q_ref (n), qd_ref (n)]`` (the plant's observation and the reference
at the current step); action: the robot's command in ``[action_low, action_high]``; reward:
``-sum((q - q_ref)^2)`` (rad^2). An episode truncates at the end of the reference or after
``max_steps``; a diverging plant terminates it.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from sim.errors import SimulationError
from sim.reference import Reference, make_reference
from sim.registry import ROBOTS, make_robot


class RobotEnv(gym.Env):
    """Gymnasium wrapper of a simulated robot.

    Args:
        robot: robot name (``sim.ROBOTS``).
        n_waypoints: waypoints of the reference drawn at each reset.
        speed: reference speed fraction.
        max_steps: control steps per episode at most.
        **overrides: physical overrides for ``make_robot``.
    """

    metadata = {"render_modes": []}

    def __init__(
        self, robot: str = "panda", n_waypoints: int = 2, speed: float = 0.3, max_steps: int = 1000, **overrides: Any
    ) -> None:
        self.robot = make_robot(robot, **overrides)
        self.n_waypoints, self.speed, self.max_steps = n_waypoints, speed, max_steps
        n, d_o = self.robot.n_joints, self.robot.obs_dim
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (d_o + 2 * n,), np.float64)
        self.action_space = gym.spaces.Box(
            self.robot.action_low.astype(np.float32), self.robot.action_high.astype(np.float32), dtype=np.float32
        )
        self._ref: Reference | None = None
        self._k = 0
        self._obs = np.zeros(d_o)

    def _reference(self) -> Reference:
        if self._ref is None:
            raise RuntimeError("call reset() before step()")
        return self._ref

    def _observe(self) -> np.ndarray:
        w = self._reference().window(self._k, 0)
        return np.concatenate([self._obs, w.q[0], w.qd[0]])

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        ref_seed = int(self.np_random.integers(2**31))
        ref = self._ref = make_reference(self.robot, self.n_waypoints, seed=ref_seed, speed=self.speed)
        self._obs = self.robot.reset(ref_seed, q0=ref.q[0])
        self._k = 0
        return self._observe(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        try:
            self._obs = self.robot.step(np.asarray(action, dtype=np.float64))
        except SimulationError as exc:
            return self._observe(), -1e3, True, False, {"error": str(exc)}
        self._k += 1
        ref = self._reference()
        err = self._obs[self.robot.position_slice] - ref.q[min(self._k, len(ref) - 1)]
        truncated = self._k >= min(self.max_steps, len(ref) - 1)
        return self._observe(), float(-np.sum(err**2)), False, truncated, {"limit_hits": self.robot.limit_hits}


for _name in ROBOTS:
    _id = f"acrkn_sim/{_name.capitalize()}-v0"
    if _id not in gym.registry:
        gym.register(id=_id, entry_point="sim.gym_env:RobotEnv", kwargs={"robot": _name})
