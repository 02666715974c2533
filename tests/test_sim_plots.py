"""sim.plots.comparison_figure: error, joint and command panels, one legend off the axes, and a
fixed colour per controller name."""

from __future__ import annotations

from types import SimpleNamespace

import matplotlib
import numpy as np

matplotlib.use("Agg")
from matplotlib.colors import to_hex  # noqa: E402

from sim.plots import CONTROLLER_COLORS, comparison_figure, controller_color, plot_comparison  # noqa: E402


def _result(offset: float, n_joints: int = 2, n_act: int = 3, steps: int = 50) -> SimpleNamespace:
    t = np.arange(steps + 1) * 0.01
    q_ref = np.stack([np.sin(t + j) for j in range(n_joints)], axis=1)
    obs = np.concatenate([q_ref + offset, np.zeros_like(q_ref)], axis=1)
    return SimpleNamespace(
        robot="toy",
        dt=0.01,
        t=t,
        obs=obs,
        actions=np.full((steps, n_act), offset),
        reference=SimpleNamespace(q=q_ref),
        metrics={"rmse": offset, "max_error": offset},
        error=None,
        position_slice=slice(0, n_joints),
    )


def _colors(ax) -> set[str]:
    return {to_hex(line.get_color()) for line in ax.get_lines()}


def test_comparison_figure_has_a_command_panel_per_actuator_and_one_legend_off_the_axes(tmp_path):
    import matplotlib.pyplot as plt

    results = {"pd": _result(0.05), "mpc": _result(0.01)}
    fig = comparison_figure(results, "toy", {"pd": "PD", "mpc": "MPC"}, ("valve1", "valve2", "valve3"))
    axes = {ax.get_ylabel(): ax for ax in fig.get_axes()}
    assert {"valve1", "valve2", "valve3", "q1 (rad)", "q2 (rad)"} <= set(axes)
    expected = {to_hex(controller_color("pd")), to_hex(controller_color("mpc"))}
    for name in ("valve1", "valve2", "valve3"):
        assert _colors(axes[name]) == expected
        assert np.allclose(sorted(line.get_ydata()[0] for line in axes[name].get_lines()), [0.01, 0.05])
    assert expected < _colors(axes["q1 (rad)"])  # and the reference
    assert all(ax.get_legend() is None for ax in fig.get_axes())  # no legend on the data
    legends = [leg for sub in fig.subfigs for leg in sub.legends] + fig.legends
    assert len(legends) == 1
    texts = [t.get_text() for t in legends[0].get_texts()]
    assert texts[0] == "reference" and any(t.startswith("MPC: RMSE 0.0100") for t in texts)
    plt.close(fig)
    assert plot_comparison(results, tmp_path / "c.png").stat().st_size > 10_000


def test_each_controller_keeps_its_colour_in_every_plot():
    assert controller_color("mpc") == CONTROLLER_COLORS["mpc"] != controller_color("pd")
    assert controller_color("my_controller") == controller_color("my_controller")
    import matplotlib.pyplot as plt

    one = comparison_figure({"pd": _result(0.05), "mpc": _result(0.01)})
    other = comparison_figure({"mpc": _result(0.02)})
    assert _colors(other.get_axes()[0]) <= _colors(one.get_axes()[0])
    plt.close("all")
