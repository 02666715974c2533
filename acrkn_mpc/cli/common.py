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


def positive_int(text: str) -> int:
    """An argparse ``type`` for counts (steps, episodes, horizons): an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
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
