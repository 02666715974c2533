"""Did a change move any number? Compare two result directories figure by figure.

Each directory holds what the results scripts wrote for one code version (run both on the same
machine: the closed loops are deterministic there, not across CPUs):

    DIR/demo/summary.json            acrkn-mpc demo --no-video --out DIR/demo
    DIR/results/mpc_timing.json      python -m scripts.bench_mpc --no-mpc-pytorch --no-ipopt \
                                         --out DIR/results/mpc_timing
    DIR/results/tracking.json        python -m scripts.tracking --perturbed-runs 0 --cache DIR/cache --out DIR [...]

    python -m scripts.compare_runs OLD_DIR NEW_DIR [--tolerance 0]

Prints every figure present in both with its relative difference and exits 1 when one differs
by more than the tolerance (default 0: bit for bit).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def _load(root: Path, part: str) -> dict[str, Any] | None:
    path = root / part
    return json.loads(path.read_text()) if path.is_file() else None


def demo_figures(doc: dict[str, Any]) -> Iterator[tuple[str, float]]:
    for name, row in doc["rows"].items():
        for field in ("rmse", "max_error"):
            yield f"demo {name} {field}", row[field]


def bench_figures(doc: dict[str, Any]) -> Iterator[tuple[str, float]]:
    for row in doc["rows"]:
        yield f"bench H{row['horizon']} {row['solver']} cost", row["cost"]
    for row in doc.get("details", []):
        for solver in ("ilqr", "qp", "ilqr_converged"):
            if solver in row:
                yield f"bench H{row['horizon']} sample {row['sample']} {solver}", row[solver]


def tracking_figures(doc: dict[str, Any]) -> Iterator[tuple[str, float]]:
    for robot, rows in doc["robots"].items():
        robot_seeds = [s["seed"] for s in doc.get("scenarios", []) if s.get("robot") == robot]
        for name, row in rows.items():
            for field in ("rmse_per_seed", "max_error_per_seed"):
                for i, value in enumerate(row[field]):
                    seed = robot_seeds[i] if i < len(robot_seeds) else i + 1
                    yield f"tracking {robot} {name} {field.removesuffix('_per_seed')} ref {seed}", value


SOURCES = (
    ("demo/summary.json", demo_figures),
    ("results/mpc_timing.json", bench_figures),
    ("results/tracking.json", tracking_figures),
)


def compare(old: Path, new: Path) -> list[tuple[str, float, float, float]]:
    """``(figure, old, new, relative difference)`` for every figure both directories have."""
    rows = []
    for part, figures in SOURCES:
        a, b = _load(old, part), _load(new, part)
        if a is None or b is None:
            continue
        theirs = dict(figures(b))
        for key, x in figures(a):
            if key in theirs:
                y = theirs[key]
                rows.append((key, x, y, abs(x - y) / max(abs(x), 1e-300)))
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("old", type=Path, help="results of the old code")
    p.add_argument("new", type=Path, help="results of the new code")
    p.add_argument("--tolerance", type=float, default=0.0, help="largest relative difference (default: %(default)s)")
    args = p.parse_args(argv)
    rows = compare(args.old, args.new)
    if not rows:
        print("no figure in both directories")
        return 1
    for key, x, y, rel in rows:
        flag = "  <-- differs" if rel > args.tolerance else ""
        print(f"{key:60s} {x:.6g} {y:.6g} rel {rel:.1e}{flag}")
    worst = max(rel for *_, rel in rows)
    moved = sum(rel > args.tolerance for *_, rel in rows)
    print(f"{len(rows)} figures compared, {moved} differ by more than {args.tolerance:g}; worst {worst:.1e}")
    return 1 if moved else 0


if __name__ == "__main__":
    raise SystemExit(main())
