"""The dependency rule (architecture.md): learned_models, controllers and sim do not import each
other; only acrkn_mpc joins them. None of the four (the runtime a user imports) imports the
experiment pipeline (``experiments``) or the scripts; those may import all four."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("learned_models", "controllers", "sim")
RUNTIME = ("acrkn_mpc", *LAYERS)
NOT_RUNTIME = ("experiments", "scripts")  # the pipeline that rebuilds the shipped models and results


@pytest.mark.parametrize("layer", LAYERS)
def test_a_layer_imports_no_other_layer(layer):
    others = tuple(x for x in (*LAYERS, "acrkn_mpc", *NOT_RUNTIME) if x != layer)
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


def _imported_names(path: Path) -> list[tuple[int, str]]:
    """Every absolute import in a file, with its line: top-level and inside functions alike."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
    return found


@pytest.mark.parametrize("package", RUNTIME)
def test_the_runtime_never_imports_the_experiments(package):
    """Read from the source, so that an import inside a function (a CLI branch) counts too."""
    bad = [
        f"{path.relative_to(ROOT)}:{line} imports {name}"
        for path in sorted((ROOT / package).rglob("*.py"))
        for line, name in _imported_names(path)
        if name.split(".")[0] in NOT_RUNTIME
    ]
    assert not bad, "\n".join(bad)


PACKAGES = (*RUNTIME, *NOT_RUNTIME, "examples", "tests")


def _private_imports(source: str, own: str) -> list[tuple[int, str]]:
    """``from other_package.module import _name`` or ``import other_package._module`` in
    ``source`` (a file of the top-level package ``own``): what another package keeps to itself."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            modules, names = [node.module], [alias.name for alias in node.names]
        elif isinstance(node, ast.Import):
            modules, names = [alias.name for alias in node.names], []
        else:
            continue
        for module in modules:
            parts = module.split(".")
            if parts[0] == own or parts[0] not in PACKAGES:
                continue
            hidden = [p for p in parts[1:] if p.startswith("_") and not p.startswith("__")]
            found += [(node.lineno, module) for _ in hidden[:1]]
            found += [(node.lineno, f"{module}.{n}") for n in names if n.startswith("_") and not n.startswith("__")]
    return found


@pytest.mark.parametrize("package", (*RUNTIME, *NOT_RUNTIME, "examples"))
def test_no_module_imports_a_private_name_of_another_package(package):
    bad = [
        f"{path.relative_to(ROOT)}:{line} imports {name}"
        for path in sorted((ROOT / package).rglob("*.py"))
        for line, name in _private_imports(path.read_text(), package)
    ]
    assert not bad, "\n".join(bad)


def test_the_private_import_check_finds_them():
    """The check itself: private names of other packages are found, the package's own are not."""
    source = (
        "from learned_models.acrkn_numpy import _row_band, softmax\n"
        "from acrkn_mpc.mpc import _limits\n"
        "import sim._gl\n"
        "from controllers import __all__\n"
    )
    found = [name for _, name in _private_imports(source, "acrkn_mpc")]
    assert found == ["learned_models.acrkn_numpy._row_band", "sim._gl"]
