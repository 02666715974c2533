"""The dependency rule (architecture.md): learned_models, controllers and sim do not import each
other; only acrkn_mpc joins them."""

from __future__ import annotations

import subprocess
import sys

import pytest

LAYERS = ("learned_models", "controllers", "sim")


@pytest.mark.parametrize("layer", LAYERS)
def test_a_layer_imports_no_other_layer(layer):
    others = tuple(x for x in (*LAYERS, "acrkn_mpc") if x != layer)
    code = (
        f"import pkgutil, importlib, sys, {layer}\n"
        f"for m in pkgutil.walk_packages({layer}.__path__, '{layer}.'):\n"
        "    importlib.import_module(m.name)\n"
        f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {others!r})\n"
        "print(bad)\n"
        "sys.exit(1 if bad else 0)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
