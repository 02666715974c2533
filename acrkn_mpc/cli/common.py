"""What every sub-command shares: argument types, the help formatter and the names the parser offers.

Nothing here imports numpy, torch or mujoco: the parser must build in milliseconds. The name
lists below mirror the library's registries (``sim.registry.ROBOTS``,
``learned_models.registry.MODEL_NAMES``, ``learned_models.data.PAM_ACTION_INPUTS``);
``tests/test_cli.py`` checks that they agree.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

ROBOTS = ("hydraulic", "pam", "panda")
MODEL_NAMES = (
    "acrkn",
    "acrkn_linear",
    "acrkn_locally_linear",
    "acrkn_inverse",
    "acrkn_inverse_no_feedback",
    "rkn",
    "lstm",
    "gru",
    "ffnn",
    "copy_last",
    "lstm_inverse",
    "ffnn_inverse",
)
PAM_ACTION_INPUTS = ("pressure", "action", "action_cumsum")
SOLVERS = ("ilqr", "qp")


class UsageError(Exception):
    """A mistake in the command line that only a sub-command's ``run`` can see (two flags that
    do not go together, a k-step horizon longer than the window), raised before any work starts.
    ``acrkn_mpc.cli.main`` reports it as argparse reports its own: the sub-command's usage and
    one ``acrkn-mpc CMD: error: ...`` line on stderr, exit status 2."""


def _int_at_least(text: str, low: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {value}")
    return value


def positive_int(text: str) -> int:
    """An argparse ``type`` for counts (steps, episodes, horizons): an integer >= 1."""
    return _int_at_least(text, 1)


def nonnegative_int(text: str) -> int:
    """An argparse ``type`` for counts that may be zero (untimed warm-up steps) and for numpy
    seeds (``default_rng`` and ``SeedSequence`` take no negative one): an integer >= 0."""
    return _int_at_least(text, 0)


def _finite(text: str, wanted: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {wanted}, got {text!r}") from None
    if value != value or value in (float("inf"), float("-inf")):  # (no math import: keep the parser light)
        raise argparse.ArgumentTypeError(f"expected {wanted}, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """An argparse ``type`` for rates and budgets (learning rate, minutes): a finite number > 0."""
    value = _finite(text, "a finite number > 0")
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def nonnegative_float(text: str) -> float:
    """An argparse ``type`` for an amount that may be zero (a noise level): a finite number >= 0."""
    value = _finite(text, "a finite number >= 0")
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return value


def fraction(text: str) -> float:
    """An argparse ``type`` for a share that must leave something: a number in [0, 1)."""
    value = _finite(text, "a number in [0, 1)")
    if not 0 <= value < 1:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1), got {text!r}")
    return value


def share(text: str) -> float:
    """An argparse ``type`` for a share that may be all or nothing (of segments): a number in [0, 1]."""
    value = _finite(text, "a number in [0, 1]")
    if not 0 <= value <= 1:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}")
    return value


def positive_fraction(text: str) -> float:
    """An argparse ``type`` for a share of a limit that must move something (a reference speed,
    of the velocity / acceleration / jerk limits): a number in (0, 1]."""
    value = _finite(text, "a number in (0, 1]")
    if not 0 < value <= 1:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1], got {text!r}")
    return value


def _nearest_existing(path: Path) -> Path:
    """``path`` itself, or the nearest of its parents that exists."""
    for candidate in (path, *path.parents):
        if os.path.lexists(candidate):
            return candidate
    return Path(path.anchor or ".")


def _cannot_write(path: Path, directory: bool) -> str | None:
    """Why ``path`` (a file to write, or a folder to write into when ``directory``) cannot be
    written, or None. Nothing is created: the nearest existing folder is probed with an anonymous
    temporary file, which also catches what permission bits do not (a read-only or virtual file
    system, a root user)."""
    try:
        return _probe(Path(os.path.abspath(path)), directory)
    except OSError as exc:  # (e.g. a folder on the way that may not be searched)
        return f"{path} cannot be reached ({exc.strerror})"


def _probe(path: Path, directory: bool) -> str | None:
    import tempfile

    if path.exists():
        if directory != path.is_dir():
            return f"{path} is {'not a folder' if directory else 'a folder, not a file'}"
        if not directory:
            try:
                os.close(os.open(path, os.O_WRONLY | os.O_APPEND))  # (opens without changing it)
            except OSError as exc:
                return f"{path} is not writable ({exc.strerror})"
            return None
    folder = _nearest_existing(path if directory else path.parent)
    if not folder.is_dir():
        return f"{folder} is not a folder"
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        return f"cannot create files in {folder} ({exc.strerror})"
    return None


def _writable(text: str, directory: bool) -> Path:
    path = Path(text)
    if not text:
        raise argparse.ArgumentTypeError("expected a path, got ''")
    reason = _cannot_write(path, directory)
    if reason:
        raise argparse.ArgumentTypeError(f"cannot write {text!r}: {reason}")
    return path


def writable_file(text: str) -> Path:
    """An argparse ``type`` for a file the command writes (a checkpoint, a JSON): its folder must
    exist or be creatable and take new files, so that a bad path is a usage error at once, not a
    traceback after the work."""
    return _writable(text, directory=False)


def writable_folder(text: str) -> Path:
    """An argparse ``type`` for a folder the command writes into (created if missing), checked as
    :func:`writable_file`."""
    return _writable(text, directory=True)


def writable_output(text: str) -> Path:
    """An argparse ``type`` for ``collect --out``: a ``.npz`` file, else a folder to write into."""
    return _writable(text, directory=Path(text).suffix != ".npz")


def _show(value: object) -> str:
    if isinstance(value, (list, tuple)):
        return " ".join(str(v) for v in value) or "none"
    return str(value)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Appends ``(default: ...)`` to every option's help line.

    A help text that already says ``(default: ...)`` is kept as it is (for defaults such as ``None``
    that mean something, e.g. "the shipped model"); flags show ``(default: off)``; lists are shown
    as typed on the command line.
    """

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if not action.option_strings or action.default is argparse.SUPPRESS or "(default: " in text:
            return text
        if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
            shown = "on" if action.default else "off"
        else:
            shown = _show(action.default)
        return f"{text} (default: {shown.replace('%', '%%')})".lstrip()


def add_parser(sub: argparse._SubParsersAction, name: str, help_text: str, description: str) -> argparse.ArgumentParser:
    """A sub-command parser with the shared formatter."""
    return sub.add_parser(name, help=help_text, description=description, formatter_class=HelpFormatter)
