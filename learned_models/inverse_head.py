"""Refit an ac-RKN's inverse head alone, with the forward model frozen.

The inverse head (``target_encoder`` + ``action_decoder``) maps the posterior belief at ``t``
and the observation wanted at ``t+1`` to the action ``a_t``. Trained with the paper's joint
loss on data whose command noise is band-limited (the shipped collections: 10 Hz at 200 Hz
sampling), the head may predict ``a_t`` from the belief's memory of the previous commands,
since these data's commands change little from step to step; used as a feed-forward term along a
reference, that memory would hold the head's own previous outputs. Refitting on data with white
command noise, where the previous commands say nothing about the noise of this one, removes that
shortcut (measurements: ``python -m scripts.inverse_head_study``, docs/notebook/2026-12-inverse-feedforward.md).

The forward model does not change, so the beliefs the head sees are computed once: each episode
is filtered from the model's initial belief with the single-step API (``filter`` /
``predict``), observations dropped at random as in training (``imputation``), and the head is
fitted on the resulting ``(belief mean, memory, o_{t+1}) -> a_t`` samples with Adam. The loss
is the inverse term of :func:`learned_models.train.sequence_loss`: the RMSE of the normalised
actions (absolute head) or action differences (difference head).
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from learned_models.acrkn import ACRKN
from learned_models.data import Episodes
from learned_models.errors import ShapeError

HEAD_MODULES = ("target_encoder", "action_decoder")


@dataclass(frozen=True)
class InverseHeadFitConfig:
    """Settings of :func:`fit_inverse_head`.

    Attributes:
        epochs: passes over the training samples.
        batch_size: samples per Adam step.
        lr: Adam learning rate.
        imputation: share of observations dropped at random when the beliefs are computed
            (set it to the model's training imputation, so the head sees beliefs like those it
            was trained on).
        skip: the first steps of every episode (always observed) give no samples.
        seed: seeds the head's fresh initialisation, the masks and the batch order.
        progress: print one line per epoch.
    """

    epochs: int = 30
    batch_size: int = 512
    lr: float = 1e-3
    imputation: float = 0.75
    skip: int = 5
    seed: int = 0
    progress: bool = False


@dataclass(frozen=True)
class HeadSamples:
    """Inputs and targets of the inverse head, one row per (episode, step), float64.

    Attributes:
        latent: ``(N, 2m)`` posterior belief mean at ``t``.
        target: ``(N, d_o)`` the head's normalised target input ``o_{t+1} - mem_t``.
        label: ``(N, d_a)`` what the head's output should be: the normalised action, or action
            difference for a difference head.
    """

    latent: torch.Tensor
    target: torch.Tensor
    label: torch.Tensor

    def __len__(self) -> int:
        return len(self.label)


@dataclass(frozen=True)
class InverseHeadFitResult:
    """What :func:`fit_inverse_head` did: head losses on the validation samples (the refitted
    head, and the head it replaced), the training loss of the last epoch, sample counts, time."""

    val_loss: float
    val_loss_before: float
    train_loss: float
    epochs: int
    train_samples: int
    val_samples: int
    seconds: float


def _check(model: ACRKN) -> None:
    if not isinstance(model, ACRKN) or not model.config.inverse:
        raise ShapeError("fit_inverse_head needs an ac-RKN with an inverse head (config.inverse=True)")


@torch.no_grad()
def head_samples(model: ACRKN, episodes: Episodes, imputation: float, skip: int, seed: int) -> HeadSamples:
    """The head's samples along ``episodes``: steps ``skip .. T-2`` of each (``o_{t+1}`` must
    exist), beliefs filtered with a share ``imputation`` of the observations dropped (the first
    ``skip`` steps always observed), each episode from the initial belief.

    Raises:
        ShapeError: not an ac-RKN with an inverse head, or episodes too short for ``skip``.
    """
    _check(model)
    if not 0.0 <= imputation < 1.0:
        raise ValueError(f"imputation must be in [0, 1), got {imputation}")
    ref = copy.deepcopy(model).double().eval()
    gen = torch.Generator().manual_seed(int(seed))
    by_length: dict[int, list[int]] = {}
    for e, o in enumerate(episodes.obs):
        if len(o) < skip + 2:
            raise ShapeError(f"episode {e} has {len(o)} steps; at least skip + 2 = {skip + 2} needed")
        by_length.setdefault(len(o), []).append(e)
    latents, targets, labels = [], [], []
    nz, absolute = ref.normalizer, ref.config.inverse_target == "absolute"
    for T, idx in sorted(by_length.items()):
        obs = torch.from_numpy(np.stack([episodes.obs[e] for e in idx]).astype(np.float64))
        act = torch.from_numpy(np.stack([episodes.act[e] for e in idx]).astype(np.float64))
        valid = torch.rand(len(idx), T, generator=gen) >= imputation
        valid[:, :skip] = True
        belief = ref.initial_belief(len(idx))
        for t in range(T - 1):
            belief = ref.filter(belief, obs[:, t], valid[:, t])
            if t >= skip:
                latents.append(belief.latent.mean)
                targets.append(nz.norm("obs_diff", obs[:, t + 1] - belief.mem))
                a = nz.norm("act", act[:, t]) if absolute else nz.norm("act_diff", act[:, t] - act[:, t - 1])
                labels.append(a)
            belief = ref.predict(belief, act[:, t])
    return HeadSamples(torch.cat(latents), torch.cat(targets), torch.cat(labels))


def _head_output(encoder, decoder, samples: HeadSamples, rows=slice(None)) -> torch.Tensor:
    w_star = F.normalize(encoder(samples.target[rows]), p=2, dim=-1, eps=1e-8)  # as ACRKN._action_head
    return decoder(torch.cat([samples.latent[rows], w_star], dim=-1))


def head_loss(model: ACRKN, samples: HeadSamples) -> float:
    """The RMSE of ``model``'s head on ``samples`` (normalised units, as its training loss)."""
    _check(model)
    enc, dec = (copy.deepcopy(getattr(model, name)).double() for name in HEAD_MODULES)
    with torch.no_grad():
        return float(torch.sqrt(torch.mean((_head_output(enc, dec, samples) - samples.label) ** 2)))


def fit_inverse_head(
    model: ACRKN, train: Episodes, val: Episodes, config: InverseHeadFitConfig = InverseHeadFitConfig()
) -> InverseHeadFitResult:
    """Replace ``model``'s inverse head by one fitted on ``train`` from a fresh initialisation
    (in place); every other parameter and the normaliser stay as they are.

    Returns:
        The :class:`InverseHeadFitResult` (``val`` losses of the old and the new head).
    """
    _check(model)
    t0 = time.perf_counter()
    train_s = head_samples(model, train, config.imputation, config.skip, config.seed)
    val_s = head_samples(model, val, config.imputation, config.skip, config.seed + 1)
    before = head_loss(model, val_s)
    torch.manual_seed(config.seed)
    enc, dec = (copy.deepcopy(getattr(model, name)).double() for name in HEAD_MODULES)
    for layer in (*enc, *dec):
        if hasattr(layer, "reset_parameters"):
            layer.reset_parameters()
    opt = torch.optim.Adam([*enc.parameters(), *dec.parameters()], lr=config.lr)
    gen = torch.Generator().manual_seed(int(config.seed))
    train_loss = float("nan")
    for epoch in range(config.epochs):
        order, total = torch.randperm(len(train_s), generator=gen), 0.0
        for start in range(0, len(train_s), config.batch_size):
            rows = order[start : start + config.batch_size]
            loss = torch.sqrt(torch.mean((_head_output(enc, dec, train_s, rows) - train_s.label[rows]) ** 2))
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(rows)
        train_loss = total / len(train_s)
        if config.progress:
            print(f"  inverse head epoch {epoch + 1}/{config.epochs}: train loss {train_loss:.4f}", flush=True)
    for name, fitted in zip(HEAD_MODULES, (enc, dec), strict=True):
        target = getattr(model, name)
        target.load_state_dict({k: v.to(next(target.parameters()).dtype) for k, v in fitted.state_dict().items()})
    return InverseHeadFitResult(
        val_loss=head_loss(model, val_s),
        val_loss_before=before,
        train_loss=train_loss,
        epochs=config.epochs,
        train_samples=len(train_s),
        val_samples=len(val_s),
        seconds=time.perf_counter() - t0,
    )
