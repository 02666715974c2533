"""Plots (matplotlib, Agg) and video (MuJoCo renderer when a GL backend exists)."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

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


# One colour per controller short name, the same in every plot (the demo's names and the
# tracking table's); a name not listed gets a fixed colour from its name (controller_color).
CONTROLLER_COLORS: dict[str, str] = {
    "pd": "tab:blue",
    "pd_rbd_ff": "tab:orange",
    "pd_acrkn_ff": "tab:green",
    "mpc": "tab:red",
    "mpc_ilqr": "tab:red",
    "mpc_qp": "tab:brown",
    "mpc_ct_fallback": "tab:purple",
    "mpc_ilqr_ct_fallback": "tab:purple",
    "mpc_qp_ct_fallback": "tab:pink",
    "mpc_ilqr_no_inverse_warm_start": "tab:olive",
    "mpc_ffnn": "tab:cyan",
    "oracle": "tab:gray",
}
REFERENCE_STYLE: dict[str, Any] = {"color": "black", "ls": "--", "lw": 0.9}
_SPARE_COLORS = ("#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e", "#e6ab02", "#a6761d", "#666666")


def controller_color(name: str) -> str:
    """The colour of controller ``name``: :data:`CONTROLLER_COLORS`, else one picked by a stable
    hash of the name (the same in every run and every plot)."""
    import zlib

    return CONTROLLER_COLORS.get(name) or _SPARE_COLORS[zlib.crc32(name.encode()) % len(_SPARE_COLORS)]


def _shared_x_axes(subfig: Any, n: int, share: Any) -> list[Any]:
    axes = [subfig.add_subplot(n, 1, i + 1) for i in range(n)]
    for ax in axes:
        ax.sharex(share)
        ax.grid(alpha=0.3, lw=0.5)
        ax.locator_params(axis="y", nbins=4 if n <= 4 else 3)
    for ax in axes[:-1]:
        ax.tick_params(labelbottom=False)
    return axes


def _row_major(n: int, ncol: int) -> list[int]:
    """The order to hand ``n`` entries to a legend of ``ncol`` columns so that they read by rows."""
    nrow = -(-n // ncol)
    return [r * ncol + c for c in range(ncol) for r in range(nrow) if r * ncol + c < n]


def plot_comparison(
    results: dict[str, Any],
    path: Path,
    title: str = "",
    labels: dict[str, str] | None = None,
    action_names: Sequence[str] | None = None,
) -> Path:
    """Write :func:`comparison_figure` to the PNG ``path``; returns ``path``."""
    fig = comparison_figure(results, title, labels, action_names)
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def comparison_figure(
    results: dict[str, Any],
    title: str = "",
    labels: dict[str, str] | None = None,
    action_names: Sequence[str] | None = None,
) -> Any:
    """Several controllers on one reference, one matplotlib figure.

    Top: the largest joint error over time (log scale). Below, left: per joint the reference
    (black, dashed) against each controller's joint angle; right: per actuator the command each
    controller sent. One legend for the figure, above the axes; each controller keeps its
    :func:`controller_color`.

    Args:
        results: :class:`sim.runner.ClosedLoopResult` per controller short name (e.g. ``"mpc"``),
            all on the same reference, in legend order.
        title: figure title (default: the robot's name).
        labels: legend text per short name (default: the name).
        action_names: one name per command, e.g. a robot's ``action_names`` (default: u1, u2, ...).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = labels or {}
    first = next(iter(results.values()))
    n_joints = first.reference.q.shape[1]
    n_act = max((res.actions.shape[1] for res in results.values() if res.actions.ndim == 2), default=0)
    names = list(action_names) if action_names is not None else [f"u{i + 1}" for i in range(n_act)]
    rows = max(n_joints, (n_act + 1) // 2, 1)
    fig = plt.figure(figsize=(14, 1.25 * rows + 3.6), layout="constrained")
    fig.suptitle(title or f"{first.robot}: reference against actual joints")
    axes = _comparison_axes(fig, rows, n_joints, n_act)
    medians = [_draw_run(axes, key, res, labels.get(key, key)) for key, res in results.items()]
    _label_comparison(axes, first, names, floor=max(1e-6, 0.1 * min(medians)))
    return fig


class _ComparisonAxes(NamedTuple):
    top: Any  # the error panel's subfigure (it holds the legend)
    left: Any
    right: Any
    err: Any
    q: list[Any]
    u: list[Any]


def _comparison_axes(fig: Any, rows: int, n_joints: int, n_act: int) -> _ComparisonAxes:
    """The error panel on top; joints (left) and commands (right) below, all sharing time."""
    outer = fig.add_gridspec(2, 1, height_ratios=[2.2, 1.25 * rows])
    top, bottom = fig.add_subfigure(outer[0]), fig.add_subfigure(outer[1])
    ax_err = top.add_subplot(1, 1, 1)
    ax_err.grid(alpha=0.3, lw=0.5, which="both")
    inner = bottom.add_gridspec(1, 2, width_ratios=[1.0, 1.0] if n_act else [1.0, 0.01])
    left, right = bottom.add_subfigure(inner[0]), bottom.add_subfigure(inner[1])
    ax_q = _shared_x_axes(left, n_joints, ax_err)
    ax_u = _shared_x_axes(right, n_act, ax_err) if n_act else []
    return _ComparisonAxes(top, left, right, ax_err, ax_q, ax_u)


def _draw_run(axes: _ComparisonAxes, key: str, res: Any, label: str) -> float:
    """One controller's error, joints and commands in its colour; returns its median error."""
    color = controller_color(key)
    q = res.obs[:, res.position_slice]
    err = np.abs(q - res.reference.q[: len(q)]).max(axis=1)
    m = res.metrics
    text = f"{label}: RMSE {m['rmse']:.4f}, max {m['max_error']:.4f} rad"
    axes.err.plot(res.t[: len(err)], err, color=color, lw=1.1, label=text + ("" if res.error is None else ", diverged"))
    for j, ax in enumerate(axes.q):
        ax.plot(res.t[: len(q)], q[:, j], color=color, lw=1.0)
    k = len(res.actions)
    for i, ax in enumerate(axes.u[: res.actions.shape[1] if k else 0]):
        ax.plot(res.t[:k], res.actions[:, i], color=color, lw=0.8, drawstyle="steps-post")
    return float(np.nanmedian(err)) if len(err) else 0.0


def _label_comparison(axes: _ComparisonAxes, first: Any, names: list[str], floor: float) -> None:
    """The reference, axis labels and the one legend (above the error panel, read by rows)."""
    axes.err.set_yscale("log")
    axes.err.set_ylim(bottom=floor)
    axes.err.set_ylabel("largest joint\nerror (rad)")
    axes.err.set_xlabel("t (s)")
    t_ref = np.arange(len(first.t)) * first.dt
    for j, ax in enumerate(axes.q):
        ax.plot(t_ref, first.reference.q[: len(t_ref), j], zorder=3, **REFERENCE_STYLE)
        ax.set_ylabel(f"q{j + 1} (rad)")
    axes.q[-1].set_xlabel("t (s)")
    axes.left.suptitle("joint angles (dashed: reference)", fontsize="medium")
    for i, ax in enumerate(axes.u):
        ax.set_ylabel(names[i] if i < len(names) else f"u{i + 1}")
    if axes.u:
        axes.u[-1].set_xlabel("t (s)")
        axes.right.suptitle("commands sent", fontsize="medium")
    handles, texts = axes.err.get_legend_handles_labels()
    (ref_line,) = axes.err.plot([], [], **REFERENCE_STYLE)
    handles, texts = [ref_line, *handles], ["reference", *texts]
    ncol = min(len(texts), 3)
    order = _row_major(len(texts), ncol)  # matplotlib fills legend columns first; read it by rows
    axes.top.legend(
        [handles[i] for i in order], [texts[i] for i in order], loc="outside upper center", ncol=ncol, fontsize="small"
    )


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
