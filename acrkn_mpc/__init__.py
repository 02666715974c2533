"""acrkn-mpc: model predictive control on learned action-conditional Recurrent Kalman Networks.

This package is the one place that joins the layers ``learned_models``, ``controllers`` and
``sim`` (see ``docs/architecture.md``). Public API::

    from acrkn_mpc import MPC, InverseFeedForward, PD, ComputedTorque, Supervisor, load_pretrained
    from acrkn_mpc import make_robot, make_reference, run_closed_loop

The names are resolved on first use (PEP 562 ``__getattr__``): ``import acrkn_mpc`` and the
command line's parser import neither torch nor mujoco.
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from acrkn_mpc.dynamics import ACRKNDynamics
    from acrkn_mpc.feedforward import InverseFeedForward
    from acrkn_mpc.mpc import MPC, MPCConfig
    from controllers import PD, ComputedTorque, FeedForwardPD, MPCSolution, Supervisor, SupervisorConfig
    from learned_models.acrkn import ACRKN, ACRKNConfig
    from learned_models.pretrained import load_pretrained
    from sim import Effects, make_reference, make_robot, register_robot, robot_from_mjcf, run_closed_loop

# public name -> the module that defines it
_EXPORTS = {
    "ACRKN": "learned_models.acrkn",
    "ACRKNConfig": "learned_models.acrkn",
    "ACRKNDynamics": "acrkn_mpc.dynamics",
    "MPC": "acrkn_mpc.mpc",
    "MPCConfig": "acrkn_mpc.mpc",
    "MPCSolution": "controllers",
    "InverseFeedForward": "acrkn_mpc.feedforward",
    "PD": "controllers",
    "ComputedTorque": "controllers",
    "FeedForwardPD": "controllers",
    "Supervisor": "controllers",
    "SupervisorConfig": "controllers",
    "load_pretrained": "learned_models.pretrained",
    "make_robot": "sim",
    "make_reference": "sim",
    "run_closed_loop": "sim",
    "robot_from_mjcf": "sim",
    "Effects": "sim",
    "register_robot": "sim",
}

__all__ = [  # the keys of _EXPORTS (tests/test_cli.py checks)
    "ACRKN",
    "ACRKNConfig",
    "ACRKNDynamics",
    "MPC",
    "MPCConfig",
    "MPCSolution",
    "InverseFeedForward",
    "PD",
    "ComputedTorque",
    "FeedForwardPD",
    "Supervisor",
    "SupervisorConfig",
    "load_pretrained",
    "make_robot",
    "make_reference",
    "run_closed_loop",
    "robot_from_mjcf",
    "Effects",
    "register_robot",
]


def _version() -> str:
    """The installed distribution's version, else the one in the ``pyproject.toml`` beside the package."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("acrkn-mpc")
    except PackageNotFoundError:
        pass
    import re
    from pathlib import Path

    pyproject = Path(__file__).resolve().parent.parent / "pyproject.toml"
    try:
        match = re.search(r'^version\s*=\s*"([^"]+)"', pyproject.read_text(), re.MULTILINE)
    except OSError:
        match = None
    return match.group(1) if match else "0+unknown"


def __getattr__(name: str) -> Any:
    if name == "__version__":
        value: Any = _version()
    elif name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
    elif importlib.util.find_spec(f"{__name__}.{name}") is not None:  # a submodule, e.g. acrkn_mpc.mpc
        value = importlib.import_module(f"{__name__}.{name}")
    else:
        raise AttributeError(f"module 'acrkn_mpc' has no attribute {name!r}")
    globals()[name] = value  # resolved once
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__, "__version__"})
