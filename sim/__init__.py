"""MuJoCo robots, references, data collection and the closed-loop runner.

``sim`` imports only numpy, mujoco, ruckig, matplotlib, tqdm and gymnasium; it never imports
``learned_models``, ``controllers`` or ``acrkn_mpc``.
"""

import sim._gl  # noqa: F401  (first: sets the headless MUJOCO_GL default before mujoco is imported)
from sim.collect import CollectConfig, collect_episodes
from sim.episodes import read_episodes, write_episodes
from sim.errors import ActionError, OverrideError, SimError, SimulationError, UnknownRobotError
from sim.nominal import NominalModel
from sim.protocol import NominalDynamics, OracleRobot, Robot
from sim.reference import Reference, ReferenceWindow, make_reference, reference_from_waypoints
from sim.registry import ROBOTS, known_robots, make_robot, register_robot, robot_config
from sim.robots.base import MujocoRobot, RobotSpec
from sim.robots.user import Effects, UserRobot, robot_from_mjcf
from sim.runner import ClosedLoopResult, run_closed_loop

__all__ = [
    "ROBOTS",
    "ActionError",
    "ClosedLoopResult",
    "CollectConfig",
    "Effects",
    "MujocoRobot",
    "NominalDynamics",
    "NominalModel",
    "OracleRobot",
    "OverrideError",
    "Reference",
    "ReferenceWindow",
    "Robot",
    "RobotSpec",
    "SimError",
    "SimulationError",
    "UnknownRobotError",
    "UserRobot",
    "collect_episodes",
    "known_robots",
    "make_reference",
    "make_robot",
    "read_episodes",
    "reference_from_waypoints",
    "register_robot",
    "robot_config",
    "robot_from_mjcf",
    "run_closed_loop",
    "write_episodes",
]
