"""Learned dynamics models: the ac-RKN (forward + inverse), baselines, data, training, evaluation.

from learned_models import ACRKN, ACRKNConfig, build_model, load_model
"""

from learned_models.acrkn import ACRKN, ACRKNConfig, Belief
from learned_models.base import SequenceModel, SequenceOutput
from learned_models.pretrained import load_model  # a checkpoint with the settings file beside it
from learned_models.registry import MODEL_NAMES, ModelSizes, build_model

__all__ = [
    "ACRKN",
    "ACRKNConfig",
    "Belief",
    "SequenceModel",
    "SequenceOutput",
    "MODEL_NAMES",
    "ModelSizes",
    "build_model",
    "load_model",
]
