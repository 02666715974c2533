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


def _desired_diff(model: SequenceModel, obs: torch.Tensor) -> torch.Tensor:
    """Normalised desired differences ``o_{t+1} - o_t`` (the last step repeats the previous)."""
    nxt = torch.cat([obs[:, 1:], obs[:, -1:]], dim=1)
    return model.normalizer.norm("obs_diff", nxt - obs)


def _action_outputs(model: SequenceModel, act: torch.Tensor, act_diff: torch.Tensor):
    """``(pred_action, pred_action_diff)`` from normalised action differences ``(B, T, d_a)``."""
    last = torch.cat([act[:, :1], act[:, :-1]], dim=1)
    return last + model.normalizer.denorm("act_diff", act_diff), act_diff


@dataclass(frozen=True)
class FFNNInverseConfig:
    """A feed-forward inverse model ``(o_t, o*_{t+1} - o_t, a_{t-1}) -> a_t - a_{t-1}``."""

    obs_dim: int
    act_dim: int
    hidden: tuple[int, ...] = (120, 120)


class FFNNInverse(SequenceModel):
    """Feed-forward inverse dynamics (the paper's FFNN inverse baseline, given the previous
    action like the ac-RKN's inverse head). Forward predictions are copy-last (it has none)."""

    model_type = "ffnn_inverse"
    config_class = FFNNInverseConfig
    uses_imputation = False

    def __init__(self, config: FFNNInverseConfig) -> None:
        super().__init__(config)
        self.net = mlp(2 * config.obs_dim + config.act_dim, config.hidden, config.act_dim)

    def forward(self, obs: torch.Tensor, act: torch.Tensor, valid: torch.Tensor | None = None) -> SequenceOutput:
        valid = check_sequence_inputs(obs, act, valid, self.obs_dim, self.act_dim)
        last = torch.cat([act[:, :1], act[:, :-1]], dim=1)
        x = torch.cat(
            [self.normalizer.norm("obs", obs), _desired_diff(self, obs), self.normalizer.norm("act", last)], -1
        )
        zero = self.normalizer.norm("obs_diff", torch.zeros_like(obs))
        return SequenceOutput(
            accumulate_memory(self, obs, valid, zero), zero, None, *_action_outputs(self, act, self.net(x))
        )


class RecurrentInverse(SequenceModel):
    """LSTM / GRU inverse model: the cell reads ``[o_t, valid_t, a_{t-1}]``; the action head
    reads ``[h_t ; target_encoder(o*_{t+1} - o_t)]`` (the same structure as the ac-RKN's head)."""

    model_type = "recurrent_inverse"
    config_class = RecurrentConfig
    uses_imputation = False

    def __init__(self, config: RecurrentConfig) -> None:
        super().__init__(config)
        c = config
        d_in = c.obs_dim + 1 + c.act_dim
        self.encoder = mlp(d_in, c.encoder_hidden, c.encoder_hidden[-1] if c.encoder_hidden else d_in)
        rnn = nn.LSTM if c.cell == "lstm" else nn.GRU
        self.rnn = rnn(self.encoder[-1].out_features, c.hidden_size, batch_first=True)
        self.target_encoder = mlp(c.obs_dim, c.encoder_hidden, c.hidden_size)
        self.action_decoder = mlp(2 * c.hidden_size, c.decoder_hidden, c.act_dim)

    def forward(self, obs: torch.Tensor, act: torch.Tensor, valid: torch.Tensor | None = None) -> SequenceOutput:
        valid = check_sequence_inputs(obs, act, valid, self.obs_dim, self.act_dim)
        clean = torch.where(valid[..., None], obs, torch.zeros_like(obs))
        last = torch.cat([act[:, :1], act[:, :-1]], dim=1)
        obs_n = torch.where(valid[..., None], self.normalizer.norm("obs", clean), torch.zeros_like(obs))
        h, _ = self.rnn(
            torch.relu(
                self.encoder(torch.cat([obs_n, valid[..., None].to(obs.dtype), self.normalizer.norm("act", last)], -1))
            )
        )
        head = self.action_decoder(torch.cat([h, self.target_encoder(_desired_diff(self, clean))], -1))
        zero = self.normalizer.norm("obs_diff", torch.zeros_like(obs))
        return SequenceOutput(accumulate_memory(self, obs, valid, zero), zero, None, *_action_outputs(self, act, head))
