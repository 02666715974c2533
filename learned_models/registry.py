"""Build any model by name with shared sizes, so every model in a table uses the same
encoder and decoder sizes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from learned_models.acrkn import ACRKN, ACRKNConfig
from learned_models.base import SequenceModel
from learned_models.baselines import (
    FFNN,
    CopyLast,
    CopyLastConfig,
    FFNNConfig,
    FFNNInverse,
    FFNNInverseConfig,
    RecurrentBaseline,
    RecurrentConfig,
    RecurrentInverse,
)


@dataclass(frozen=True)
class ModelSizes:
    """Sizes shared by all models of one comparison (defaults: the paper's PAM forward model)."""

    lod: int = 60
    num_basis: int = 15
    encoder_hidden: tuple[int, ...] = (120,)
    decoder_hidden: tuple[int, ...] = (120,)
    control_hidden: tuple[int, ...] = (120, 120, 120)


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


def build_model(
    name: str, obs_dim: int, act_dim: int, sizes: ModelSizes = ModelSizes(), **acrkn_options
) -> SequenceModel:
    """A fresh, untrained model.

    Args:
        name: one of :data:`MODEL_NAMES`. ``acrkn`` is the non-linear control model; ``rkn`` has
            actions concatenated at the encoder and no control model; ``lstm``/``gru`` have state
            size ``2 * lod``; ``ffnn`` has hidden layers ``encoder_hidden + decoder_hidden``;
            ``lstm_inverse`` / ``ffnn_inverse`` are the inverse-dynamics baselines.
        acrkn_options: extra :class:`ACRKNConfig` fields for the ac-RKN variants.
    """
    common = dict(obs_dim=obs_dim, act_dim=act_dim)
    rkn: dict[str, Any] = dict(
        common,
        lod=sizes.lod,
        num_basis=sizes.num_basis,
        encoder_hidden=sizes.encoder_hidden,
        decoder_hidden=sizes.decoder_hidden,
        control_hidden=sizes.control_hidden,
    )
    variants: dict[str, dict[str, Any]] = {
        "acrkn": {},
        "acrkn_linear": {"control_model": "linear"},
        "acrkn_locally_linear": {"control_model": "locally_linear"},
        "acrkn_inverse": {"inverse": True},
        "acrkn_inverse_no_feedback": {"inverse": True, "control_model": "none"},
        "rkn": {"control_model": "none", "action_in_encoder": True},
    }
    if name in variants:
        return ACRKN(ACRKNConfig(**{**rkn, **variants[name], **acrkn_options}))
    if acrkn_options:
        raise ValueError(f"options {sorted(acrkn_options)} apply only to ac-RKN variants, not {name!r}")
    if name in ("lstm", "gru"):
        return RecurrentBaseline(
            RecurrentConfig(
                **common,
                cell=name,
                hidden_size=2 * sizes.lod,
                encoder_hidden=sizes.encoder_hidden,
                decoder_hidden=sizes.decoder_hidden,
            )
        )
    if name == "lstm_inverse":
        return RecurrentInverse(
            RecurrentConfig(
                **common,
                cell="lstm",
                hidden_size=2 * sizes.lod,
                encoder_hidden=sizes.encoder_hidden,
                decoder_hidden=sizes.decoder_hidden,
            )
        )
    if name == "ffnn_inverse":
        return FFNNInverse(FFNNInverseConfig(**common, hidden=sizes.encoder_hidden + sizes.decoder_hidden))
    if name == "ffnn":
        return FFNN(FFNNConfig(**common, hidden=sizes.encoder_hidden + sizes.decoder_hidden))
    if name == "copy_last":
        return CopyLast(CopyLastConfig(**common))
    raise ValueError(f"unknown model {name!r}; known: {', '.join(MODEL_NAMES)}")
