"""What every sub-command shares: argument types, the help formatter and the names the parser offers.

Nothing here imports numpy, torch or mujoco: the parser must build in milliseconds. The name
lists below mirror the library's registries (``sim.registry.ROBOTS``,
``learned_models.registry.MODEL_NAMES``, ``learned_models.data.PAM_ACTION_INPUTS``);
``tests/test_cli.py`` checks that they agree.
"""

from __future__ import annotations

import argparse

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
    """An argparse ``type`` for counts that may be zero (untimed warm-up steps): an integer >= 0."""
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


def fraction(text: str) -> float:
    """An argparse ``type`` for a share that must leave something: a number in [0, 1)."""
    value = _finite(text, "a number in [0, 1)")
    if not 0 <= value < 1:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1), got {text!r}")
    return value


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
