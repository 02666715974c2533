"""The shipped models' recipes as data: ``learned_models/pretrained/<robot>_acrkn.spec.json``.

A :class:`~experiments.pipeline.RobotModelSpec` (with its collection, training, fine-tune and
inverse-head stages) is written as JSON, each dataclass an object with a ``"__type__"`` key, each
tuple a list; :func:`read_spec` rebuilds the equal spec. The FFNN baseline's spec is derived from
the ac-RKN's (``experiments.pretrained.spec_for``), so only the ac-RKN's is a file.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from acrkn_mpc.mpc_collect import MPCCollectConfig
from experiments.pipeline import FineTune, InverseHeadStage, RobotModelSpec
from learned_models.inverse_head import InverseHeadFitConfig
from learned_models.pretrained import PRETRAINED_DIR
from learned_models.registry import ModelSizes
from learned_models.train import TrainConfig
from sim.collect import CollectConfig

TYPES: dict[str, type] = {
    cls.__name__: cls
    for cls in (
        RobotModelSpec,
        FineTune,
        InverseHeadStage,
        CollectConfig,
        MPCCollectConfig,
        ModelSizes,
        TrainConfig,
        InverseHeadFitConfig,
    )
}
TYPE_KEY = "__type__"


def spec_path(robot: str, directory: str | Path = PRETRAINED_DIR) -> Path:
    """The recipe file of ``robot``'s shipped ac-RKN."""
    return Path(directory) / f"{robot}_acrkn.spec.json"


def to_data(value: Any) -> Any:
    """JSON-ready data of a spec (dataclasses tagged with their type name, tuples as lists)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        name = type(value).__name__
        if name not in TYPES:
            raise TypeError(f"{name} is not a spec type ({sorted(TYPES)})")
        fields = {f.name: to_data(getattr(value, f.name)) for f in dataclasses.fields(value)}
        return {TYPE_KEY: name, **fields}
    if isinstance(value, (tuple, list)):
        return [to_data(v) for v in value]
    if isinstance(value, dict):
        return {str(k): to_data(v) for k, v in value.items()}
    return value


def from_data(data: Any) -> Any:
    """The inverse of :func:`to_data` (every list back to a tuple)."""
    if isinstance(data, dict) and TYPE_KEY in data:
        cls = TYPES.get(data[TYPE_KEY])
        if cls is None:
            raise ValueError(f"unknown spec type {data[TYPE_KEY]!r} (known: {sorted(TYPES)})")
        return cls(**{k: from_data(v) for k, v in data.items() if k != TYPE_KEY})
    if isinstance(data, list):
        return tuple(from_data(v) for v in data)
    if isinstance(data, dict):
        return {k: from_data(v) for k, v in data.items()}
    return data


def write_spec(spec: RobotModelSpec, directory: str | Path = PRETRAINED_DIR) -> Path:
    path = spec_path(spec.robot, directory)
    path.write_text(json.dumps(to_data(spec), indent=1) + "\n")
    return path


def read_spec(robot: str, directory: str | Path = PRETRAINED_DIR) -> RobotModelSpec:
    """The recipe of ``robot``'s shipped ac-RKN.

    Raises:
        FileNotFoundError: no recipe file for ``robot``.
    """
    spec = from_data(json.loads(spec_path(robot, directory).read_text()))
    if not isinstance(spec, RobotModelSpec):
        raise ValueError(f"{spec_path(robot, directory)} does not hold a RobotModelSpec")
    return spec


def shipped_robots(directory: str | Path = PRETRAINED_DIR) -> list[str]:
    """The robots with a recipe file."""
    return sorted(p.name.removesuffix("_acrkn.spec.json") for p in Path(directory).glob("*_acrkn.spec.json"))
