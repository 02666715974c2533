"""Plots (matplotlib, Agg) and video (MuJoCo renderer when a GL backend exists)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np


def plot_result(result: Any, path: Path) -> Path:
    """Reference vs actual per joint, tracking error per joint and commands, one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    q = result.obs[:, result.position_slice]
    n = len(q)
    q_ref = result.reference.q[:n]
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    for j in range(q.shape[1]):
        (line,) = axes[0].plot(result.t, q[:, j], label=f"q{j + 1}")
        axes[0].plot(result.t, q_ref[:, j], "--", color=line.get_color(), lw=0.8)
        axes[1].plot(result.t, q[:, j] - q_ref[:, j], color=line.get_color())
    if len(result.actions):
        axes[2].plot(result.t[: len(result.actions)], result.actions, lw=0.8)
    axes[0].set_ylabel("q (rad); dashed: reference")
    axes[0].legend(ncol=min(q.shape[1], 7), fontsize=7)
    axes[1].set_ylabel("tracking error (rad)")
    axes[2].set_ylabel("command")
    axes[2].set_xlabel("t (s)")
    m = result.metrics
    axes[0].set_title(
        f"{result.robot}: RMSE {m['rmse']:.4f} rad, max {m['max_error']:.4f} rad"
        + ("" if result.error is None else " (diverged)")
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_comparison(results: dict[str, Any], path: Path, title: str = "") -> Path:
    """Several controllers on one reference: per joint the reference (black, dashed) against each
    controller's joint angle, and below the max joint error over time (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = next(iter(results.values()))
    n_joints = first.reference.q.shape[1]
    fig, axes = plt.subplots(n_joints + 1, 1, figsize=(10, 1.6 * n_joints + 3), sharex=True)
    for name, res in results.items():
        q = res.obs[:, res.position_slice]
        err = np.abs(q - res.reference.q[: len(q)]).max(axis=1)
        for j in range(n_joints):
            axes[j].plot(res.t, q[:, j], lw=1, label=name)
        axes[-1].semilogy(res.t, np.maximum(err, 1e-6), lw=1, label=f"{name} (RMSE {res.metrics['rmse']:.4f} rad)")
    ref = first.reference
    t_ref = np.arange(len(first.t)) * first.dt
    for j in range(n_joints):
        axes[j].plot(t_ref, ref.q[: len(t_ref), j], "k--", lw=0.9, label="reference")
        axes[j].set_ylabel(f"q{j + 1} (rad)")
    axes[0].legend(ncol=len(results) + 1, fontsize=7, loc="upper right")
    axes[-1].set_ylabel("max joint error (rad)")
    axes[-1].set_xlabel("t (s)")
    axes[-1].legend(fontsize=7, loc="upper right")
    axes[0].set_title(title or f"{first.robot}: reference against actual joints")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def save_video(result: Any, path: Path, fps: int = 30, width: int = 480, height: int = 360) -> bool:
    """Render recorded states to an animated GIF. Returns False when rendering is impossible.

    Set ``MUJOCO_GL=egl`` (or ``osmesa``) before importing mujoco on a headless machine.
    """
    if result.model is None or result.sim_states is None or not len(result.sim_states):
        print("save_video: the run recorded no simulator states; skipping", file=sys.stderr)
        return False
    import mujoco

    try:
        renderer = mujoco.Renderer(result.model, height=height, width=width)
    except Exception as exc:  # noqa: BLE001 - any GL failure means "no video here"
        print(
            f"save_video: no OpenGL backend available ({exc}); skipping the video "
            "(try MUJOCO_GL=egl or MUJOCO_GL=osmesa)",
            file=sys.stderr,
        )
        return False
    from PIL import Image

    m, d = result.model, mujoco.MjData(result.model)
    stride = max(int(round(1.0 / (fps * result.dt))), 1)
    frames = []
    for x in result.sim_states[::stride]:
        d.qpos[:] = x[: m.nq]
        mujoco.mj_forward(m, d)
        renderer.update_scene(d, camera="side")
        frames.append(Image.fromarray(np.asarray(renderer.render())))
    renderer.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0)
    return True
