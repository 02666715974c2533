"""Issue 29's verdict table: lost references and mean RMSE per robot over fresh references.

Reads fragments written by ``scripts.tracking`` (``docs/results/<name>.json``, one run per
model variant) and writes ``docs/results/tracking_fresh.{json,md}``::

    python -m scripts.tracking_fresh --sources tracking_fresh_shipped tracking_fresh_stable=_stable_model

``NAME=SUFFIX`` appends SUFFIX to the controller names of that fragment (so that the same
controller on another model gets its own row). The JSON is ``{"robots": {robot: {controller:
{"rmse", "max_error", "lost", "references", ...}}}}``: ``rmse`` the mean over the references (a
lost one counts), ``max_error`` the worst over them, ``lost`` how many exceed the fragment's
``lost_above`` (0.05 rad; fragments that disagree on it are an error).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "pd_rbd_ff"  # computed torque: PD plus the rigid-body model's feed-forward


def summarise(fragment: dict, suffix: str) -> dict[str, dict[str, dict]]:
    """Per robot and controller (name + suffix): the verdict figures of one fragment."""
    out: dict[str, dict[str, dict]] = {}
    for robot, rows in fragment["robots"].items():
        seeds = [s["seed"] for s in fragment["scenarios"] if s["robot"] == robot]  # the runs' order
        for name, r in rows.items():
            rmse, max_err = np.asarray(r["rmse_per_seed"]), np.asarray(r["max_error_per_seed"])
            out.setdefault(robot, {})[name + suffix] = {
                "controller": name,
                "rmse": float(rmse.mean()),
                "max_error": float(max_err.max()),
                "lost": len(r["lost_seeds"]),
                "references": len(rmse),
                "lost_seeds": r["lost_seeds"],
                "worst_seed": int(seeds[int(np.argmax(max_err))]),
                "max_error_per_seed": r["max_error_per_seed"],
                "model": fragment["models"][robot]["acrkn"]["checkpoint"] if name != BASELINE else None,
                "source": fragment["name"],
                "command": fragment["command"],
            }
    return out


def plot(doc: dict, path: Path) -> None:
    """Per robot, each controller's max errors sorted from best to worst, log scale, with the
    loss line: how many references a controller loses, and by how much, at a glance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sim.plots import controller_color

    robots = list(doc["robots"])
    fig, axes = plt.subplots(1, len(robots), figsize=(4.2 * len(robots), 3.4), squeeze=False)
    for ax, robot in zip(axes[0], robots, strict=True):
        for name, r in doc["robots"][robot].items():
            style = "-" if name == r["controller"] else "--"  # a suffixed row: another model or machine
            ax.plot(
                np.sort(r["max_error_per_seed"]), style, color=controller_color(r["controller"]), label=name, lw=1.4
            )
        ax.axhline(doc["lost_above"], color="k", lw=0.8, ls=":")
        ax.set(yscale="log", title=robot, xlabel="references, sorted by max error", ylabel="max joint error (rad)")
    legend = {}
    for ax in axes[0]:
        legend.update(zip(*reversed(ax.get_legend_handles_labels()), strict=True))  # label -> handle
    labels, handles = list(legend), list(legend.values())
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 4), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown(doc: dict) -> str:
    lines = [
        "## Fresh references: lost references and mean RMSE (`tracking_fresh`)",
        "",
        "Closed-loop tracking on references nobody tuned on (seeds per row below), the plain MPC "
        "without a supervisor at the tracking table's horizon. RMSE: mean over the references of "
        "the joint RMSE (rad; a lost reference counts); max error: the worst over them; lost: "
        f"references whose max error exceeds {doc['lost_above']:g} rad; `x CT`: the mean RMSE as a multiple of "
        "computed torque's (`pd_rbd_ff`). `*_no_trust_region`: the same MPC without its model's pull "
        "toward the inverse head (docs/evaluation.md; on the hydraulic arm, which has none, the same runs). "
        "Rows with a suffix run another model or BLAS kernel; `model` "
        "names it (a model that is not shipped by the path it ran from: the notebook entry of that run "
        "says how it was made, [../notebook/README.md](../notebook/README.md)).",
        "",
        "![max error per reference, sorted](tracking_fresh.png)",
        "",
    ]
    for robot, rows in doc["robots"].items():
        base = rows.get(BASELINE, {}).get("rmse")
        lines += [
            f"### {robot}",
            "",
            "| controller | model | references | lost | RMSE | x CT | max error |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, r in rows.items():
            lost = f"{r['lost']}" + (f" ({', '.join(map(str, r['lost_seeds']))})" if r["lost_seeds"] else "")
            ratio = f"{r['rmse'] / base:.2f}" if base else ""
            model = f"`{r['model']}`" if r["model"] else "rigid-body"
            lines.append(
                f"| {name} | {model} | {r['references']} | {lost} | {r['rmse']:.4f} | {ratio} | {r['max_error']:.3f} |"
            )
        lines.append("")
    lines += ["Commands (one per source fragment):", ""]
    lines += [f"- `{c}`" for c in doc["commands"]]
    lines += ["- `python -m scripts.tracking_fresh --sources " + " ".join(doc["sources"]) + "`", ""]
    lines += [f"Machine: {'; '.join(doc['machines'])}.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sources", nargs="+", required=True, metavar="NAME[=SUFFIX]")
    p.add_argument("--results", type=Path, default=ROOT / "docs" / "results")
    args = p.parse_args(argv)
    doc: dict = {"robots": {}, "sources": args.sources, "commands": [], "machines": [], "lost_above": None}
    for item in args.sources:
        name, _, suffix = item.partition("=")
        path = args.results / f"{name}.json"
        if not path.is_file():
            p.error(f"no fragment {path}: run scripts.tracking --name {name} first")
        fragment = json.loads(path.read_text())
        if doc["lost_above"] not in (None, fragment["lost_above"]):
            p.error(
                f"{name} counts references lost above {fragment['lost_above']}, the others above {doc['lost_above']}"
            )
        doc["lost_above"] = fragment["lost_above"]
        for robot, rows in summarise(fragment, suffix).items():
            doc["robots"].setdefault(robot, {}).update(rows)
        doc["commands"].append(fragment["command"])
        if fragment["machine"] not in doc["machines"]:
            doc["machines"].append(fragment["machine"])
    (args.results / "tracking_fresh.json").write_text(json.dumps(doc, indent=1) + "\n")
    (args.results / "tracking_fresh.md").write_text(markdown(doc))
    plot(doc, args.results.parent / "tracking_fresh.png")
    print(f"wrote {args.results / 'tracking_fresh.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
