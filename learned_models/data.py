"""Episode data sets: loading (generic episode files and the real PAM recordings), splitting by
episode, windowing.

The episode file format is documented in ``docs/architecture.md``: one ``.npz`` with ``obs (N, d_o)``,
``action (N, d_a)``, ``episode_offsets (E+1,)`` and a JSON ``metadata`` string.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from learned_models.errors import DataError

PAM_ENV = "ACRKN_PAM_DATA"
PAM_DEFAULT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "pam" / "pam_episodes.npz"
PAM_ACTION_INPUTS = ("pressure", "action", "action_cumsum")


@dataclass(frozen=True)
class Episodes:
    """A list of episodes of observations and actions (physical units).

    Attributes:
        obs: list of ``(T_e, d_o)`` float32 arrays.
        act: list of ``(T_e, d_a)`` float32 arrays; ``act[e][t]`` acts between ``t`` and ``t+1``.
        metadata: the data set's metadata (robot, dt, names, limits, ...).
    """

    obs: list[np.ndarray]
    act: list[np.ndarray]
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.obs) != len(self.act):
            raise DataError(f"{len(self.obs)} observation episodes but {len(self.act)} action episodes")
        for e, (o, a) in enumerate(zip(self.obs, self.act, strict=True)):
            if o.ndim != 2 or a.ndim != 2 or len(o) != len(a):
                raise DataError(f"episode {e}: obs {o.shape} and act {a.shape} must be (T, d) with the same T")

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def obs_dim(self) -> int:
        return self.obs[0].shape[1]

    @property
    def act_dim(self) -> int:
        return self.act[0].shape[1]

    def subset(self, index: np.ndarray) -> Episodes:
        return Episodes([self.obs[i] for i in index], [self.act[i] for i in index], self.metadata)


@dataclass(frozen=True)
class Split:
    """Train / validation / test episodes, split by episode with a fixed seed."""

    train: Episodes
    val: Episodes
    test: Episodes
    seed: int


def _offsets_to_episodes(obs: np.ndarray, act: np.ndarray, offsets: np.ndarray) -> tuple[list, list]:
    if offsets[0] != 0 or offsets[-1] != len(obs) or np.any(np.diff(offsets) <= 0):
        raise DataError(f"episode_offsets must rise strictly from 0 to N={len(obs)}")
    pairs = [(obs[a:b], act[a:b]) for a, b in zip(offsets[:-1], offsets[1:], strict=True)]
    return [p[0] for p in pairs], [p[1] for p in pairs]


def load_episodes(path: str | Path) -> Episodes:
    """Load an episode file (``docs/architecture.md``), as written by ``acrkn-mpc collect``."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"episode file not found: {path}")
    with np.load(path, allow_pickle=False) as f:
        missing = {"obs", "action", "episode_offsets"} - set(f.files)
        if missing:
            raise DataError(f"{path} lacks {sorted(missing)}; it has {sorted(f.files)}")
        obs, act = f["obs"].astype(np.float32), f["action"].astype(np.float32)
        meta = json.loads(str(f["metadata"])) if "metadata" in f.files else {}
        obs_l, act_l = _offsets_to_episodes(obs, act, f["episode_offsets"])
    return Episodes(obs_l, act_l, meta)


def pam_path(path: str | Path | None = None) -> Path:
    """The PAM file: ``path``, else ``$ACRKN_PAM_DATA``, else ``../shared/data/pam`` beside the repo."""
    return Path(path or os.environ.get(PAM_ENV) or PAM_DEFAULT)


def load_pam(path: str | Path | None = None, action_input: str = "pressure", drop_last: bool = True) -> Episodes:
    """The real pneumatic-muscle-arm recordings (``../shared/data/pam/README.md``).

    Args:
        path: the ``pam_episodes.npz`` file (see :func:`pam_path`).
        action_input: "pressure" (measured muscle pressures ``ob[:, 8:16]``, the physical
            driver of motion), "action" (the policy's 8 commands), or "action_cumsum" (the
            authors' loader: cumulative sum over the 8 channels).
        drop_last: drop each episode's last step (a reset artefact in 1773 of 2769 episodes).
    """
    if action_input not in PAM_ACTION_INPUTS:
        raise DataError(f"action_input must be one of {PAM_ACTION_INPUTS}, got {action_input!r}")
    p = pam_path(path)
    if not p.is_file():
        raise DataError(f"PAM data not found at {p}; pass a path or set {PAM_ENV}")
    with np.load(p, allow_pickle=False) as f:
        ob, action, offsets = f["ob"], f["action"], f["episode_offsets"]
    act = {
        "pressure": lambda: ob[:, 8:16],
        "action": lambda: action,
        "action_cumsum": lambda: np.cumsum(action, axis=1),
    }[action_input]()
    obs_l, act_l = _offsets_to_episodes(ob[:, 0:4].astype(np.float32), act.astype(np.float32), offsets)
    if drop_last:
        obs_l, act_l = [o[:-1] for o in obs_l], [a[:-1] for a in act_l]
    meta = {
        "robot": "pam_real",
        "dt": 0.01,
        "action_input": action_input,
        "drop_last": drop_last,
        "obs_names": [f"q{i}" for i in range(4)],
        "action_names": [f"{action_input}{i}" for i in range(8)],
        "source": str(p),
    }
    return Episodes(obs_l, act_l, meta)


def split_episodes(episodes: Episodes, seed: int = 0, fractions: tuple[float, float, float] = (0.7, 0.1, 0.2)) -> Split:
    """Split by episode (never a window across splits) with a seeded permutation."""
    if abs(sum(fractions) - 1.0) > 1e-9 or min(fractions) < 0:
        raise DataError(f"fractions must be non-negative and sum to 1, got {fractions}")
    n = len(episodes)
    perm = np.random.default_rng(seed).permutation(n)
    n_train, n_val = int(round(fractions[0] * n)), int(round(fractions[1] * n))
    parts = np.split(perm, [n_train, n_train + n_val])
    if any(len(p) == 0 for p in parts):
        raise DataError(f"{n} episodes are too few for a {fractions} split")
    train, val, test = (episodes.subset(np.sort(p)) for p in parts)
    return Split(train, val, test, seed=seed)


def make_windows(episodes: Episodes, length: int, stride: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Cut windows of ``length`` steps from each episode (non-overlapping unless ``stride`` < length).

    Returns:
        ``obs (N, length, d_o)``, ``act (N, length, d_a)``, float32.
    """
    stride = stride or length
    obs_w, act_w = [], []
    for o, a in zip(episodes.obs, episodes.act, strict=True):
        for s in range(0, len(o) - length + 1, stride):
            obs_w.append(o[s : s + length])
            act_w.append(a[s : s + length])
    if not obs_w:
        raise DataError(f"no episode is at least {length} steps long")
    return np.stack(obs_w).astype(np.float32), np.stack(act_w).astype(np.float32)


def load_dataset(source: str, action_input: str = "pressure", pam_file: str | Path | None = None) -> Episodes:
    """``"pam"`` (the real PAM recordings, see :func:`load_pam`) or the path of an episode file."""
    if source == "pam":
        return load_pam(pam_file, action_input=action_input)
    return load_episodes(source)
