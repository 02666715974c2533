"""The one registry of robots and ``make_robot``."""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable
from typing import Any

import numpy as np

from sim.errors import OverrideError, UnknownRobotError
from sim.robots.base import MujocoRobot
from sim.robots.hydraulic import HydraulicConfig, make_hydraulic
from sim.robots.pam import PamConfig, make_pam
from sim.robots.panda import PandaConfig, make_panda

#: name -> (config dataclass, builder)
ROBOTS: dict[str, tuple[type, Callable[[Any], MujocoRobot]]] = {
    "panda": (PandaConfig, make_panda),
    "pam": (PamConfig, make_pam),
    "hydraulic": (HydraulicConfig, make_hydraulic),
}

#: robots added by :func:`register_robot`: name -> factory(**overrides) -> robot
USER_ROBOTS: dict[str, Callable[..., Any]] = {}

#: control period range (s) per robot; the physics step is 1 ms for all
DT_RANGE = {"panda": (0.001, 0.010), "pam": (0.001, 0.02), "hydraulic": (0.001, 0.02)}
#: the most physics steps per control step (``dt / timestep``): the default 1 ms physics step
#: gives 1 to 20; more is a physics step no experiment here needs (1e-6 s would be 10,000 MuJoCo
#: steps per control step, a run of hours), so it is refused instead of silently crawling
MAX_SUBSTEPS = 100


def register_robot(name: str, factory: Callable[..., Any], replace: bool = False) -> None:
    """Make your own robot known to :func:`make_robot` (and so to the collectors and tables that
    build robots by name): ``make_robot(name, **overrides)`` then returns ``factory(**overrides)``,
    e.g. ``register_robot("arm", lambda **kw: robot_from_mjcf("arm.xml", name="arm", **kw))``.
    The factory validates its own overrides. With ``collect_episodes(workers > 1)`` the
    registration must happen at import time of a module the workers import, or under ``fork``.

    Raises:
        ValueError: ``name`` is a shipped robot, or already registered (unless ``replace``).
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"a robot name must be a non-empty string, got {name!r}")
    if name in ROBOTS:
        raise ValueError(f"{name!r} is a shipped robot; register yours under another name")
    if name in USER_ROBOTS and not replace:
        raise ValueError(f"robot {name!r} is registered already (replace=True to replace it)")
    if not callable(factory):
        raise ValueError(f"the factory of robot {name!r} must be callable, got {factory!r}")
    USER_ROBOTS[name] = factory


def known_robots() -> list[str]:
    """The shipped robots and those added by :func:`register_robot`."""
    return sorted(ROBOTS) + sorted(USER_ROBOTS)


def robot_config(name: str, **overrides: Any) -> Any:
    """The frozen config of robot ``name`` with ``overrides`` applied (validated)."""
    if name in USER_ROBOTS:
        raise UnknownRobotError(f"robot {name!r} was registered with a factory; it has no config of its own")
    if name not in ROBOTS:
        raise UnknownRobotError(f"unknown robot {name!r}; known robots: {known_robots()}")
    cls = ROBOTS[name][0]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - set(fields))
    if unknown:
        raise OverrideError(f"unknown override(s) {unknown} for robot {name!r}; known overrides: {sorted(fields)}")
    clean = {k: _coerce(k, v, getattr(cls(), k)) for k, v in overrides.items()}
    cfg = cls(**clean)
    _check(name, cfg)
    return cfg


def _coerce(key: str, value: Any, default: Any) -> Any:
    """``value`` as the type of the field's ``default``: a tuple of floats, a string, or a float.

    A number is any real number but a bool: Python's ``int`` / ``float`` and numpy's integer and
    floating scalars (``np.int64(2)``, ``np.float32(0.5)``), as a loop over an array gives them.

    Raises:
        OverrideError: not a number (or a sequence of ``len(default)`` numbers), or NaN / inf.
    """
    if isinstance(default, tuple):
        try:
            out = tuple(float(v) for v in value)
        except (TypeError, ValueError) as exc:
            raise OverrideError(
                f"override {key!r} expects a sequence of {len(default)} numbers, got {value!r}"
            ) from exc
        if len(out) != len(default):
            raise OverrideError(f"override {key!r} expects {len(default)} numbers, got {len(out)}")
        if not all(math.isfinite(v) for v in out):
            raise OverrideError(f"override {key!r} must be finite numbers, got {value!r}")
        return out
    if isinstance(default, str):
        return str(value)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise OverrideError(f"override {key!r} expects a number, got {value!r}")
    if not math.isfinite(value):
        raise OverrideError(f"override {key!r} must be finite, got {value!r}")
    return float(value)


def _check(name: str, cfg: Any) -> None:
    """``OverrideError`` (one line, naming the field) unless every field of ``cfg`` is inside its
    config's ``RANGES`` (per entry), ``dt`` is a multiple of ``timestep`` within ``DT_RANGE``
    with at most ``MAX_SUBSTEPS`` physics steps per control step, and (where the config has them)
    ``joint_low < joint_high`` with ``home`` between them."""
    for key, allowed in type(cfg).RANGES.items():
        value = getattr(cfg, key)
        entries = value if isinstance(value, tuple) else (value,)
        if not all(v in allowed for v in entries):
            where = " in every entry" if isinstance(value, tuple) else ""
            raise OverrideError(f"{name}: {key} must be {allowed}{where}, got {value}")
    n = cfg.dt / cfg.timestep
    low, high = DT_RANGE[name]
    if not (low - 1e-12 <= cfg.dt <= high + 1e-12) or abs(n - round(n)) > 1e-9 or n < 1:
        raise OverrideError(
            f"{name}: dt must be a multiple of the physics step {cfg.timestep} s "
            f"between {low} and {high} s, got {cfg.dt}"
        )
    if round(n) > MAX_SUBSTEPS:
        raise OverrideError(
            f"{name}: timestep {cfg.timestep} s gives {round(n)} physics steps per control step (dt {cfg.dt} s); "
            f"at most {MAX_SUBSTEPS}, i.e. timestep >= dt / {MAX_SUBSTEPS}"
        )
    if hasattr(cfg, "joint_low"):
        lo, hi, home = (np.asarray(getattr(cfg, k)) for k in ("joint_low", "joint_high", "home"))
        if not (lo < hi).all():
            j = int(np.flatnonzero(~(lo < hi))[0])
            raise OverrideError(
                f"{name}: joint_low must be < joint_high in every joint, got joint {j + 1}: {lo[j]} >= {hi[j]}"
            )
        if not ((lo <= home) & (home <= hi)).all():
            j = int(np.flatnonzero(~((lo <= home) & (home <= hi)))[0])
            raise OverrideError(
                f"{name}: home must lie within the joint limits, got joint {j + 1}: {home[j]} "
                f"outside [{lo[j]}, {hi[j]}]"
            )


def make_robot(name: str, **overrides: Any) -> MujocoRobot:
    """Build a simulated robot.

    Args:
        name: one of ``ROBOTS`` ("panda", "pam", "hydraulic"), or a name given to
            :func:`register_robot` (then the factory builds it from ``overrides``).
        **overrides: fields of the robot's config, e.g. ``payload_kg`` (kg at the tool),
            ``friction_scale``, ``stiffness_scale``, ``dt`` (control period, s).

    Raises:
        UnknownRobotError: ``name`` is not registered (the message lists the known ones).
        OverrideError: an unknown override (the message lists the known ones) or a bad value
            (not a number, NaN or inf, outside the config's ``RANGES``, a ``dt`` / ``timestep``
            outside ``DT_RANGE`` or over ``MAX_SUBSTEPS``, crossed joint limits or a home outside
            them, a Panda ``parameters_file`` that is not one); one line naming the field.
    """
    if name in USER_ROBOTS:
        return USER_ROBOTS[name](**overrides)
    cfg = robot_config(name, **overrides)
    try:
        return ROBOTS[name][1](cfg)
    except ValueError as exc:  # (MuJoCo's compiler on a model the checks above let through)
        detail = " ".join(str(exc).split())[:160]
        raise OverrideError(f"{name}: MuJoCo refused the model of overrides {sorted(overrides)}: {detail}") from exc
