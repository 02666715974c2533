"""Writer (and a plain reader) of the one episode-file format (``docs/architecture.md``)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

FORMAT, VERSION = "acrkn-episodes", 1


def write_episodes(
    path: str | Path,
    obs: Sequence[np.ndarray],
    actions: Sequence[np.ndarray],
    metadata: Mapping[str, Any],
    extras: Mapping[str, Sequence[np.ndarray]] | None = None,
) -> Path:
    """Write episodes to one compressed ``.npz``.

    Args:
        path: output file (``.npz``).
        obs: per episode, observations (T_e, d_o); row t is before ``actions[e][t]``.
        actions: per episode, applied commands (T_e, d_a).
        metadata: JSON-serialisable; must hold the keys of the format (``robot``, ``dt``,
            ``seed``, ``obs_names``, ``action_names``, ``action_low``, ``action_high``,
            ``parameters``); ``format`` and ``version`` are set here.
        extras: optional per-step arrays, per episode (T_e, ...), e.g. ``qacc``, ``torque``.
    """
    if len(obs) != len(actions) or not len(obs):
        raise ValueError(
            f"need the same, non-zero number of obs and action episodes, got {len(obs)} and {len(actions)}"
        )
    lengths = [len(o) for o in obs]
    for e, (o, a) in enumerate(zip(obs, actions, strict=True)):
        if len(a) != len(o):
            raise ValueError(f"episode {e}: {len(o)} observations but {len(a)} actions")
    meta = {"format": FORMAT, "version": VERSION, **metadata}
    meta["format"], meta["version"] = FORMAT, VERSION
    arrays: dict[str, Any] = {  # (Any: savez_compressed's stub types **kwds as its keyword flags)
        "obs": np.concatenate(obs).astype(np.float32),
        "action": np.concatenate(actions).astype(np.float32),
        "episode_offsets": np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        "metadata": np.array(json.dumps(meta)),
    }
    for key, value in (extras or {}).items():
        if [len(v) for v in value] != lengths:
            raise ValueError(f"extra {key!r} must have the episode lengths {lengths}")
        arrays[key] = np.concatenate(value).astype(np.float32)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    return path


def read_episodes(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Load a file with plain numpy: the arrays and the parsed metadata."""
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files if k != "metadata"}
        meta = json.loads(str(data["metadata"]))
    return arrays, meta
