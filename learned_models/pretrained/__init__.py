"""Shipped pretrained checkpoints: ``<robot>_<kind>.pt`` with a model card beside it
(``<robot>_<kind>.json`` for programs, ``<robot>_<kind>.md`` for people).

``kind`` is ``acrkn`` (an ac-RKN forward + inverse model) or a baseline (``ffnn``). Every file
here is written by ``python scripts/make_pretrained.py``; this module only finds and loads them
(it knows nothing about the simulator that produced the data).
"""

from __future__ import annotations

import difflib
import json
from pathlib import Path
from typing import Any

from learned_models.base import SequenceModel
from learned_models.errors import CheckpointError

PRETRAINED_DIR = Path(__file__).resolve().parent
REBUILD = "python scripts/make_pretrained.py --robots {robot}"


def pretrained_path(name: str, kind: str = "acrkn", directory: str | Path | None = None) -> Path:
    """The checkpoint file of ``name`` (a robot, e.g. ``"panda"``) and ``kind``."""
    return Path(directory or PRETRAINED_DIR) / f"{name}_{kind}.pt"


def available(directory: str | Path | None = None) -> list[str]:
    """``"<robot>_<kind>"`` of every shipped checkpoint."""
    return sorted(p.stem for p in Path(directory or PRETRAINED_DIR).glob("*.pt"))


def load_card(name: str, kind: str = "acrkn", directory: str | Path | None = None) -> dict[str, Any]:
    """The model card of a shipped checkpoint (data, training command, figures)."""
    path = pretrained_path(name, kind, directory).with_suffix(".json")
    if not path.is_file():
        raise CheckpointError(f"model card not found: {path}; rebuild it with `{REBUILD.format(robot=name)}`")
    return json.loads(path.read_text())


def load_pretrained(name: str, kind: str = "acrkn", directory: str | Path | None = None) -> SequenceModel:
    """Load a shipped model, e.g. ``load_pretrained("panda")`` (the ac-RKN) or
    ``load_pretrained("panda", "ffnn")``. Its metadata carries the robot's control period, action
    limits and observation/action names, so ``acrkn_mpc.MPC(model)`` needs nothing else.

    Raises:
        CheckpointError: unknown name, or a missing or corrupted file (the message names the file
            and the command that rebuilds it).
    """
    path = pretrained_path(name, kind, directory)
    rebuild = REBUILD.format(robot=name)
    if not path.is_file():
        shipped = available(directory)
        names = sorted({s.rsplit("_", 1)[0] for s in shipped})
        if name in names or not names:  # a known robot's file of this kind is missing (or all are): rebuild
            hint = f"build it with `{rebuild}`"
        else:  # most likely a typo
            close = difflib.get_close_matches(name.lower(), names, n=1)
            hint = f"did you mean {close[0]!r}?" if close else f"the names are {', '.join(names)}"
        raise CheckpointError(
            f"no pretrained model {name!r} ({kind}) at {path} (shipped: {', '.join(shipped) or 'none'}); {hint}"
        )
    try:
        return SequenceModel.load(path)
    except CheckpointError as exc:
        raise CheckpointError(f"{exc}. Rebuild the file with `{rebuild}`") from exc
