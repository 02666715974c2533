"""The command line: ``acrkn-mpc demo | collect | train | evaluate | bench``.

Each sub-command is a module ``acrkn_mpc.cli.<name>`` with ``HELP`` (its one line in
``acrkn-mpc --help``), ``add_arguments(parser)`` and ``run(args) -> int``. Building the parser
imports argparse definitions only; each ``run`` imports the library it needs, so ``--help`` and
usage errors answer at once. Library code never sees argparse.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from types import ModuleType

from acrkn_mpc.cli.common import HelpFormatter, UsageError, add_parser, positive_int

COMMANDS = ("demo", "collect", "train", "evaluate", "bench")
#: the commands that run an MPC loop: its small matrix products are fastest on one BLAS thread,
#: and several threads contend badly on a loaded machine (docs/notebook/2026-12-20-speed-rate-limits.md)
SINGLE_BLAS_THREAD = ("demo", "collect", "bench")

__all__ = ["COMMANDS", "UsageError", "build_parser", "main", "positive_int"]


def _command(name: str) -> ModuleType:
    return importlib.import_module(f"acrkn_mpc.cli.{name}")


def build_parser() -> argparse.ArgumentParser:
    """The ``acrkn-mpc`` parser with every sub-command (cheap: no numpy, torch or mujoco)."""
    from acrkn_mpc import __version__

    parser = argparse.ArgumentParser(
        prog="acrkn-mpc",
        description="Model predictive control on learned action-conditional Recurrent Kalman Networks (ac-RKN).",
        epilog="Run 'acrkn-mpc COMMAND --help' for a command's options.",
        formatter_class=HelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        module = _command(name)
        description = (module.__doc__ or module.HELP).replace("``", "'")
        module.add_arguments(add_parser(sub, name, module.HELP, description))
    return parser


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` (default: ``sys.argv[1:]``) and run the sub-command; returns the exit code.

    A usage error, the parser's or a :class:`~acrkn_mpc.cli.common.UsageError` of a
    sub-command's own checks (made before any work), prints the sub-command's usage and one
    ``acrkn-mpc CMD: error: ...`` line on stderr and exits with status 2 (``SystemExit``). A
    user's mistake the library reports during the work (a ``ModelError``, ``SimError`` or
    ``ControllerError``) prints one line on stderr and returns 1, without a traceback.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command in SINGLE_BLAS_THREAD:  # (read when numpy loads; a value already set wins)
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    try:
        return int(_command(args.command).run(args) or 0)
    except UsageError as exc:
        _subparser(parser, args.command).error(str(exc))  # (exits 2)
        raise AssertionError("argparse's error() returned") from exc
    except Exception as exc:
        if not _is_user_error(exc):
            raise
        print(f"acrkn-mpc {args.command}: error: {exc}", file=sys.stderr)
        return 1


def _subparser(parser: argparse.ArgumentParser, name: str) -> argparse.ArgumentParser:
    """The parser of sub-command ``name`` (its usage and ``prog``, ``acrkn-mpc NAME``)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices[name]
    raise KeyError(name)


# The layers' user-error bases: an error of a layer the command never imported cannot occur, so
# they are looked up in sys.modules instead of imported up front.
_USER_ERRORS = (
    ("controllers.errors", "ControllerError"),
    ("learned_models.errors", "ModelError"),
    ("sim.errors", "SimError"),
)


def _is_user_error(exc: Exception) -> bool:
    for module_name, class_name in _USER_ERRORS:
        module = sys.modules.get(module_name)
        if module is not None and isinstance(exc, getattr(module, class_name)):
            return True
    return False
