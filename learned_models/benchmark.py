"""Training throughput (time steps per second, forward + backward) of the ac-RKN against
``torch.nn.LSTM`` with the same state size, measured in the same run."""

from __future__ import annotations

import statistics
import time

import torch

from learned_models.registry import ModelSizes, build_model
from learned_models.train import sequence_loss


def _steps_per_second(model, obs, act, valid, repeats: int) -> float:
    model.train()
    times = []
    for i in range(repeats + 1):
        t0 = time.perf_counter()
        loss = sequence_loss(model, model(obs, act, valid), obs, act)
        model.zero_grad(set_to_none=True)
        loss.backward()
        if i:  # the first pass warms up the allocator
            times.append(time.perf_counter() - t0)
    return obs.shape[0] * obs.shape[1] / statistics.median(times)


def training_throughput(
    lods=(15, 30, 60), batch: int = 256, length: int = 150, obs_dim: int = 4, act_dim: int = 8, repeats: int = 5
) -> list[dict]:
    """Rows ``{"lod", "acrkn_steps_per_s", "lstm_steps_per_s", "ratio"}``; medians of
    ``repeats`` forward + backward passes, the two models alternating within each lod.

    The LSTM is the project's LSTM baseline (``torch.nn.LSTM``, hidden size ``2 * lod`` = the
    ac-RKN's latent state size, the same encoder and decoder sizes).
    """
    g = torch.Generator().manual_seed(0)
    obs = torch.cumsum(torch.randn(batch, length, obs_dim, generator=g) * 0.05, 1)
    act = torch.randn(batch, length, act_dim, generator=g)
    valid = torch.rand(batch, length, generator=g) > 0.75
    valid[:, :5] = True
    rows = []
    for lod in lods:
        torch.manual_seed(0)
        models = {name: build_model(name, obs_dim, act_dim, ModelSizes(lod=lod)) for name in ("acrkn", "lstm")}
        for m in models.values():
            m.normalizer.fit(obs.numpy(), act.numpy())
        rates = {name: _steps_per_second(m, obs, act, valid, repeats) for name, m in models.items()}
        rows.append(
            {
                "lod": lod,
                "acrkn_steps_per_s": rates["acrkn"],
                "lstm_steps_per_s": rates["lstm"],
                "ratio": rates["acrkn"] / rates["lstm"],
            }
        )
    return rows
