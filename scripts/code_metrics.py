"""Readability figures of the library packages: measured figures left in docstrings and comments,
and the longest functions.

A "figure" is a decimal number, or an integer with a unit (ms, us, s, %, x, rad, Nm, min), in a
docstring or a comment of ``acrkn_mpc``, ``learned_models``, ``controllers`` or ``sim``; model
parameters, shapes and defaults count too, so the count is an upper bound on measurements.

    python -m scripts.code_metrics [--root DIR]
"""

from __future__ import annotations

import argparse
import ast
import io
import re
import tokenize
from pathlib import Path

PACKAGES = ("acrkn_mpc", "learned_models", "controllers", "sim")
UNIT = r"(?:(?:ms|us|µs|s|x|rad|Nm|MFLOP|GFLOP|min|minutes)\b|%)"
FIGURE = re.compile(rf"(?<![\w.])(\d+\.\d+|\d+\s?{UNIT})")
ROOT = Path(__file__).resolve().parents[1]


def _texts(source: str) -> list[str]:
    """The docstrings and comments of a module."""
    texts = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                texts.append(doc)
    texts += [t.string for t in tokenize.generate_tokens(io.StringIO(source).readline) if t.type == tokenize.COMMENT]
    return texts


def figures(root: Path) -> dict[str, int]:
    """Figures per file (files with none left out)."""
    counts = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            n = sum(len(FIGURE.findall(t)) for t in _texts(path.read_text()))
            if n:
                counts[str(path.relative_to(root))] = n
    return counts


def longest_functions(root: Path, n: int = 5) -> list[tuple[int, str]]:
    """The ``n`` longest functions, ``(lines, "path:name")``."""
    found = []
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno:
                    found.append((node.end_lineno - node.lineno + 1, f"{path.relative_to(root)}:{node.name}"))
    return sorted(found, reverse=True)[:n]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", type=Path, default=ROOT, help="a checkout (default: this one)")
    args = p.parse_args(argv)
    counts = figures(args.root)
    print(f"figures in docstrings and comments: {sum(counts.values())}")
    for name, count in sorted(counts.items(), key=lambda kv: -kv[1]):
        print(f"  {count:4d} {name}")
    print("longest functions:")
    for lines, name in longest_functions(args.root):
        print(f"  {lines:4d} {name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
