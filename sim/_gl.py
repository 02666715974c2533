"""Offscreen rendering default: on a Linux machine with no display but with EGL, MuJoCo renders
through EGL (so ``save_video`` works headless). MuJoCo reads ``MUJOCO_GL`` once, when it is first
imported, so ``sim/__init__`` imports this module first; an explicit ``MUJOCO_GL`` wins."""

from __future__ import annotations

import ctypes.util
import os
import sys


def headless_gl_default() -> None:
    if "mujoco" in sys.modules or "MUJOCO_GL" in os.environ or os.environ.get("DISPLAY"):
        return
    if sys.platform.startswith("linux") and ctypes.util.find_library("EGL"):
        os.environ["MUJOCO_GL"] = "egl"


headless_gl_default()
