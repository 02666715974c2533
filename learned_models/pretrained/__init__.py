"""Shipped pretrained checkpoints: ``<robot>_<kind>.pt`` (the weights) with, beside it, the
runtime settings tuned for it (``<robot>_<kind>.settings.json``) and a model card
(``<robot>_<kind>.json`` for programs, ``<robot>_<kind>.md`` for people).

``kind`` is ``acrkn`` (an ac-RKN forward + inverse model) or a baseline (``ffnn``). A name and a
kind are plain names (letters, digits, ``_``, ``-`` and single dots, no path separators, no
``..``), so they only ever pick a file of the folder searched; anything else is a
``CheckpointError`` that lists the names there. The settings
file holds ``{"mpc": {<MPCConfig field>: value}, "feedforward": {...}, "monitor": {"nis_threshold": ...}}``
(each entry optional);
:func:`load_pretrained` puts its entries into ``model.metadata``, where ``MPC(model)`` and
``InverseFeedForward.for_robot`` read them. Every file here is written by
``python -m scripts.make_pretrained``; this module only finds and loads them (it knows nothing
about the simulator that produced the data).
"""

from __future__ import annotations

import difflib
import json
import re
from pathlib import Path
from typing import Any

from learned_models.base import SequenceModel, is_file
from learned_models.errors import CheckpointError

PRETRAINED_DIR = Path(__file__).resolve().parent
REBUILD = "python -m scripts.make_pretrained --robots {robot}"
# the entries of a settings file, each put into the loaded model's metadata under its name
SETTINGS_KEYS = ("mpc", "feedforward", "monitor")
_PLAIN = re.compile(r"[A-Za-z0-9_-]+(\.[A-Za-z0-9_-]+)*")


def is_plain_name(name: object) -> bool:
    """Whether ``name`` is a plain name: letters, digits, ``_``, ``-``, single dots between them
    (no path separator, no ``..``, not empty)."""
    return isinstance(name, str) and _PLAIN.fullmatch(name) is not None


def _check_names(name: object, kind: object, directory: str | Path | None) -> None:
    """``CheckpointError`` listing the plain names in ``directory`` unless ``name`` and ``kind`` are plain."""
    if is_plain_name(name) and is_plain_name(kind):
        return
    shipped = [s.rsplit("_", 1) for s in available(directory) if "_" in s]
    names = sorted({n for n, k in shipped if is_plain_name(n) and is_plain_name(k)})
    kinds = sorted({k for n, k in shipped if is_plain_name(n) and is_plain_name(k)})
    listing = f"the names are {', '.join(names)} (kinds: {', '.join(kinds)})" if names else "there are none"
    raise CheckpointError(
        f"pretrained names and kinds are plain names (letters, digits, _ - and single dots; no path "
        f"separators, no '..'), got name={name!r}, kind={kind!r}; {listing} in {Path(directory or PRETRAINED_DIR)}"
    )


def pretrained_path(name: str, kind: str = "acrkn", directory: str | Path | None = None) -> Path:
    """The checkpoint file of ``name`` (a robot, e.g. ``"panda"``) and ``kind``, both plain names.

    Raises:
        CheckpointError: ``name`` or ``kind`` is not a plain name (:func:`is_plain_name`).
    """
    _check_names(name, kind, directory)
    return Path(directory or PRETRAINED_DIR) / f"{name}_{kind}.pt"


def settings_path(name: str, kind: str = "acrkn", directory: str | Path | None = None) -> Path:
    """The runtime settings file of ``name`` and ``kind`` (beside its checkpoint), both plain names.

    Raises:
        CheckpointError: ``name`` or ``kind`` is not a plain name (:func:`is_plain_name`).
    """
    _check_names(name, kind, directory)
    return Path(directory or PRETRAINED_DIR) / f"{name}_{kind}.settings.json"


def load_settings(name: str, kind: str = "acrkn", directory: str | Path | None = None) -> dict[str, dict[str, Any]]:
    """The runtime settings tuned for a shipped model (``{}`` where it has no settings file);
    see :func:`read_settings`."""
    return read_settings(settings_path(name, kind, directory))


def read_settings(path: str | Path) -> dict[str, dict[str, Any]]:
    """A settings file ``{"mpc": {...}, "feedforward": {...}}`` (``{}`` where there is none).

    Raises:
        CheckpointError: the file is not JSON, not an object of objects, or has an entry other
            than :data:`SETTINGS_KEYS`.
    """
    path = Path(path)
    if not is_file(path):
        return {}
    try:
        settings = json.loads(path.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"settings file {path} is not valid JSON: {exc}") from exc
    except RecursionError as exc:
        raise CheckpointError(f"settings file {path} is not valid JSON: nested too deeply") from exc
    except OSError as exc:
        raise CheckpointError(f"settings file {path} cannot be read: {exc}") from exc
    if not isinstance(settings, dict) or not all(isinstance(v, dict) for v in settings.values()):
        raise CheckpointError(f'settings file {path} must hold an object of objects, e.g. {{"mpc": {{...}}}}')
    unknown = set(settings) - set(SETTINGS_KEYS)
    if unknown:
        raise CheckpointError(f"settings file {path} has unknown entries {sorted(unknown)}; known: {SETTINGS_KEYS}")
    return settings


def load_model(checkpoint: str | Path) -> SequenceModel:
    """A checkpoint and the settings file beside it (``<stem>.settings.json``, if there is one)
    in its metadata: what ``acrkn-mpc demo --model`` and ``bench --model`` load."""
    path = Path(checkpoint)
    model = SequenceModel.load(path)
    model.metadata.update(read_settings(path.with_name(f"{path.stem}.settings.json")))
    return model


def available(directory: str | Path | None = None) -> list[str]:
    """``"<robot>_<kind>"`` of every shipped checkpoint."""
    return sorted(p.stem for p in Path(directory or PRETRAINED_DIR).glob("*.pt"))


def load_card(name: str, kind: str = "acrkn", directory: str | Path | None = None) -> dict[str, Any]:
    """The model card of a shipped checkpoint (data, training command, figures)."""
    path = pretrained_path(name, kind, directory).with_suffix(".json")
    if not is_file(path):
        raise CheckpointError(f"model card not found: {path}; rebuild it with `{REBUILD.format(robot=name)}`")
    return json.loads(path.read_text())


def load_pretrained(name: str, kind: str = "acrkn", directory: str | Path | None = None) -> SequenceModel:
    """Load a shipped model, e.g. ``load_pretrained("panda")`` (the ac-RKN) or
    ``load_pretrained("panda", "ffnn")``. Its metadata carries the robot's control period, action
    limits and observation/action names, and the entries of its settings file (:func:`load_settings`:
    ``"mpc"``, ``"feedforward"``), so ``acrkn_mpc.MPC(model)`` needs nothing else.

    Raises:
        CheckpointError: a name or kind that is not a plain name, an unknown name, or a missing
            or corrupted file (the message names the file and the command that rebuilds it).
    """
    path = pretrained_path(name, kind, directory)
    rebuild = REBUILD.format(robot=name)
    if not is_file(path):  # (a name too long for the file system is a name that is not there)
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
        return load_model(path)
    except CheckpointError as exc:
        raise CheckpointError(f"{exc}. Rebuild the file with `{rebuild}`") from exc
