"""Small helpers that write MJCF text from numbers."""

from __future__ import annotations

from collections.abc import Iterable
from typing import cast

import numpy as np


def fmt(values: Iterable[float] | float) -> str:
    """Space-separated numbers with full precision."""
    if np.isscalar(values) or not isinstance(values, Iterable):
        return repr(float(cast(float, values)))
    return " ".join(repr(float(v)) for v in values)


def quat_from_rpy(rpy: Iterable[float]) -> np.ndarray:
    """Quaternion (w, x, y, z) of URDF fixed-axis roll-pitch-yaw, R = Rz(y) Ry(p) Rx(r)."""
    r, p, y = (0.5 * float(v) for v in rpy)
    qx = np.array([np.cos(r), np.sin(r), 0.0, 0.0])
    qy = np.array([np.cos(p), 0.0, np.sin(p), 0.0])
    qz = np.array([np.cos(y), 0.0, 0.0, np.sin(y)])
    return _qmul(_qmul(qz, qy), qx)


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def inertial(
    mass: float,
    com: Iterable[float],
    ixx: float,
    iyy: float,
    izz: float,
    ixy: float = 0.0,
    ixz: float = 0.0,
    iyz: float = 0.0,
) -> str:
    """An ``<inertial>`` element with a full inertia tensor (kg m^2) about the COM."""
    return f'<inertial pos="{fmt(com)}" mass="{fmt(mass)}" fullinertia="{fmt([ixx, iyy, izz, ixy, ixz, iyz])}"/>'


def point_mass(name: str, mass: float, pos: Iterable[float], radius: float = 0.03) -> str:
    """A body holding a solid sphere of ``mass`` kg (a payload), or '' when mass is 0."""
    if mass <= 0.0:
        return ""
    i = 0.4 * mass * radius**2
    return (
        f'<body name="{name}" pos="{fmt(pos)}">'
        f'<inertial pos="0 0 0" mass="{fmt(mass)}" diaginertia="{fmt([i, i, i])}"/>'
        f'<geom type="sphere" size="{radius}" rgba="0.9 0.6 0.1 1" mass="0"/></body>'
    )


def header(name: str, timestep: float, integrator: str = "implicitfast", view: float = 1.5) -> str:
    """Opening of an MJCF model: options, no contacts, light, floor and a camera ``view`` m away."""
    return (
        f'<mujoco model="{name}"><compiler angle="radian" autolimits="true">'
        '<lengthrange mode="muscle" uselimit="true"/></compiler>'
        f'<option timestep="{timestep}" integrator="{integrator}" gravity="0 0 -9.81">'
        '<flag contact="disable"/></option>'
        '<visual><global offwidth="640" offheight="480"/></visual>'
        '<default><geom contype="0" conaffinity="0" rgba="0.8 0.8 0.85 1"/></default>'
        '<worldbody><light pos="0 -2 3" dir="0 1 -1"/>'
        '<geom type="plane" size="2 2 0.01" rgba="0.3 0.3 0.3 1"/>'
        f'<camera name="side" pos="{view} {-view} {0.4 + 0.5 * view}" '
        'xyaxes="1 1 0 -0.3 0.3 1"/>'
    )
