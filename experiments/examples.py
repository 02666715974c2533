"""What the examples share beyond the public API: the model they run on."""

from __future__ import annotations

from pathlib import Path

from experiments.pipeline import RobotModelSpec, collect_and_train
from learned_models.base import SequenceModel
from learned_models.pretrained import load_model, load_pretrained


def model_for_example(robot: str, checkpoint: str | Path | None, out_dir: str | Path, smoke: bool) -> SequenceModel:
    """The examples' model: ``checkpoint`` if given, else the shipped pretrained model of
    ``robot``; with ``smoke`` a tiny one collected and trained in seconds (checks the pipeline)."""
    if checkpoint:
        return load_model(checkpoint)  # with the settings file beside it, if any
    if not smoke:
        return load_pretrained(robot)
    print("smoke run: a tiny model collected and trained in seconds, so the figures below mean nothing", flush=True)
    return collect_and_train(RobotModelSpec(robot=robot).smoke(), Path(out_dir) / "smoke").model
