"""The command line: ``acrkn-mpc demo | collect | train | evaluate | bench``.

Each sub-command lives in its own module ``acrkn_mpc/cli_<name>.py`` with two functions,
``add_arguments(parser)`` and ``run(args) -> int``. This module only dispatches; library code
never sees argparse.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = {
    "demo": "closed-loop tracking demo on a shipped pretrained model",
    "collect": "collect episodes from a simulated robot",
    "train": "train a learned dynamics model",
    "evaluate": "k-step prediction RMSE of a trained model",
    "bench": "MPC step time of a shipped model on this machine (per horizon and solver)",
}


def positive_int(text: str) -> int:
    """An argparse ``type`` for counts (steps, episodes, horizons): an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def _load(name: str):
    try:
        return importlib.import_module(f"acrkn_mpc.cli_{name}")
    except ModuleNotFoundError as exc:
        if exc.name == f"acrkn_mpc.cli_{name}":
            return None
        raise


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="acrkn-mpc", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    modules = {}
    for name, help_text in COMMANDS.items():
        module = _load(name)
        p = sub.add_parser(name, help=help_text if module else f"{help_text} (not yet available)")
        if module is not None:
            module.add_arguments(p)
        modules[name] = module
    args = parser.parse_args(argv)
    module = modules[args.command]
    if module is None:
        available = ", ".join(n for n, m in modules.items() if m is not None) or "none"
        print(
            f"acrkn-mpc {args.command}: not implemented yet in this version "
            f"(available: {available}). See README.md, 'Status'.",
            file=sys.stderr,
        )
        return 2
    from controllers.errors import ControllerError
    from learned_models.errors import ModelError
    from sim.errors import SimError

    try:
        return int(module.run(args) or 0)
    except (ModelError, SimError, ControllerError) as exc:  # a user's mistake: say what, no traceback
        print(f"acrkn-mpc {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
