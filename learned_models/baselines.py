"""The paper's baselines, with the same encoder and decoder sizes as the ac-RKN.

* :class:`RecurrentBaseline` (``lstm`` / ``gru``): the recurrent cell replaces the RKN cell; the
  input at step t is ``[o_t (zeroed where missing), valid_t, a_t]`` (normalised).
* :class:`FFNN`: Markov regression ``(o_t, a_t) -> o_{t+1} - o_t``; multi-step by feeding back its
  own predictions where observations are missing. Trained one-step (no imputation), as in the paper.
* :class:`CopyLast`: predicts no change (``o^_{t+1} = mem_t``).
* The RKN baseline is :class:`learned_models.acrkn.ACRKN` with ``control_model="none"`` and
  ``action_in_encoder=True`` (see :func:`learned_models.registry.build_model`).

Every model keeps the same observation memory as the ac-RKN: ``mem_t = o_t`` where observed,
else the model's own previous prediction, and ``pred_obs_t = mem_t + denorm(pred_diff_t)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from learned_models.base import (
    SequenceModel,
    SequenceOutput,
    accumulate_memory,
    check_sequence_inputs,
)
from learned_models.nets import mlp


@dataclass(frozen=True)
class RecurrentConfig:
    """An LSTM or GRU forward model.

    Attributes:
        cell: "lstm" or "gru".
        hidden_size: recurrent state size (use ``2 * lod`` of the ac-RKN it is compared with).
        encoder_hidden, decoder_hidden: same sizes as the ac-RKN's.
    """

    obs_dim: int
    act_dim: int
    cell: str = "lstm"
    hidden_size: int = 120
    encoder_hidden: tuple[int, ...] = (120,)
    decoder_hidden: tuple[int, ...] = (120,)

    def __post_init__(self) -> None:
        if self.cell not in ("lstm", "gru"):
            raise ValueError(f"cell must be 'lstm' or 'gru', got {self.cell!r}")


class RecurrentBaseline(SequenceModel):
    """LSTM / GRU forward model (one fused ``torch.nn.LSTM``/``GRU`` call per sequence)."""

    model_type = "recurrent"
    config_class = RecurrentConfig

    def __init__(self, config: RecurrentConfig) -> None:
        super().__init__(config)
        c = config
        d_in = c.obs_dim + 1 + c.act_dim
        self.encoder = mlp(d_in, c.encoder_hidden[:-1], c.encoder_hidden[-1]) if c.encoder_hidden else nn.Identity()
        h = c.encoder_hidden[-1] if c.encoder_hidden else d_in
        rnn = nn.LSTM if c.cell == "lstm" else nn.GRU
        self.rnn = rnn(h, c.hidden_size, batch_first=True)
        self.decoder = mlp(c.hidden_size, c.decoder_hidden, c.obs_dim)

    def forward(self, obs: torch.Tensor, act: torch.Tensor, valid: torch.Tensor | None = None) -> SequenceOutput:
        valid = check_sequence_inputs(obs, act, valid, self.obs_dim, self.act_dim)
        obs_n = torch.where(valid[..., None], self.normalizer.norm("obs", torch.nan_to_num(obs)), torch.zeros_like(obs))
        x = torch.cat([obs_n, valid[..., None].to(obs.dtype), self.normalizer.norm("act", act)], dim=-1)
        h = self.encoder(x)
        if self.config.encoder_hidden:
            h = torch.relu(h)
        out, _ = self.rnn(h)
        diff = self.decoder(out)
        return SequenceOutput(accumulate_memory(self, obs, valid, diff), diff)


@dataclass(frozen=True)
class FFNNConfig:
    """A feed-forward Markov model ``(o_t, a_t) -> o_{t+1} - o_t``."""

    obs_dim: int
    act_dim: int
    hidden: tuple[int, ...] = (120, 120)


class FFNN(SequenceModel):
    """Feed-forward forward model; rolls out on its own predictions where observations are missing."""

    model_type = "ffnn"
    config_class = FFNNConfig
    uses_imputation = False

    def __init__(self, config: FFNNConfig) -> None:
        super().__init__(config)
        self.net = mlp(config.obs_dim + config.act_dim, config.hidden, config.obs_dim)

    def step_diff(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Normalised difference from physical ``obs (..., d_o)`` and ``act (..., d_a)``."""
        return self.net(torch.cat([self.normalizer.norm("obs", obs), self.normalizer.norm("act", act)], -1))

    def forward(self, obs: torch.Tensor, act: torch.Tensor, valid: torch.Tensor | None = None) -> SequenceOutput:
        valid = check_sequence_inputs(obs, act, valid, self.obs_dim, self.act_dim)
        if bool(valid.all()):  # one batched call when everything is observed
            diff = self.step_diff(obs, act)
            return SequenceOutput(obs + self.normalizer.denorm("obs_diff", diff), diff)
        clean = torch.where(valid[..., None], obs, torch.zeros_like(obs))
        mem = clean[:, 0]
        diffs, preds = [], []
        for t in range(obs.shape[1]):
            mem = torch.where(valid[:, t, None], clean[:, t], mem)
            d = self.step_diff(mem, act[:, t])
            mem = mem + self.normalizer.denorm("obs_diff", d)
            diffs.append(d)
            preds.append(mem)
        return SequenceOutput(torch.stack(preds, 1), torch.stack(diffs, 1))


@dataclass(frozen=True)
class CopyLastConfig:
    obs_dim: int
    act_dim: int


class CopyLast(SequenceModel):
    """Predicts that nothing changes: the reference floor of every table."""

    model_type = "copy_last"
    config_class = CopyLastConfig
    uses_imputation = False

    def forward(self, obs: torch.Tensor, act: torch.Tensor, valid: torch.Tensor | None = None) -> SequenceOutput:
        valid = check_sequence_inputs(obs, act, valid, self.obs_dim, self.act_dim)
        zero_norm = self.normalizer.norm("obs_diff", torch.zeros_like(obs))
        return SequenceOutput(accumulate_memory(self, obs, valid, zero_norm), zero_norm)
