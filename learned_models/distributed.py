"""Data-parallel training over processes (``torch.distributed``, launched by ``torchrun``).

Every process holds the whole model and the whole data set, draws the same batch order and
imputation masks from the same seed, trains on its share of each batch (rows ``rank::world``)
and averages the gradients with one all-reduce before the step (the scheme of
``DistributedDataParallel``, without its wrapper, so that parameters a loss leaves unused need
no special handling). The weights therefore stay identical on every process. Backend: gloo on
CPU, NCCL on CUDA.

The loss of a batch is an RMSE, so the mean of the shards' gradients is not exactly the gradient
of the whole batch's RMSE: the loss curve matches one process at the same global batch to a
tolerance (tests/test_train_distributed.py), not to rounding.
"""

from __future__ import annotations

import os

import torch
import torch.distributed as dist


def world() -> tuple[int, int]:
    """``(rank, world_size)``; ``(0, 1)`` outside a process group."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def init_from_environment(device: torch.device) -> bool:
    """Join the process group ``torchrun`` describes (``WORLD_SIZE`` > 1 in the environment);
    False, and nothing done, for a single process. NCCL for a CUDA device, else gloo."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1 or (dist.is_available() and dist.is_initialized()):
        return dist.is_available() and dist.is_initialized()
    if not dist.is_available():
        raise RuntimeError("WORLD_SIZE > 1 but this torch build has no torch.distributed")
    backend = "nccl" if device.type == "cuda" else "gloo"
    if device.type == "cuda":
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    dist.init_process_group(backend)
    return True


def average_gradients(params: list[torch.nn.Parameter]) -> None:
    """Replace every gradient by its mean over the processes (one all-reduce of all of them;
    a parameter without a gradient counts as a zero gradient). A no-op for one process."""
    rank, size = world()
    if size == 1:
        return
    grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
    flat = torch.cat([g.reshape(-1) for g in grads])
    dist.all_reduce(flat, op=dist.ReduceOp.SUM)
    flat /= size
    offset = 0
    for p in params:
        n = p.numel()
        mean = flat[offset : offset + n].view_as(p)
        if p.grad is None:
            p.grad = mean
        else:
            p.grad.copy_(mean)
        offset += n


def weighted_mean(total: float, count: int) -> float:
    """``sum(total) / sum(count)`` over the processes (``total / count`` for one)."""
    _, size = world()
    if size == 1:
        return total / count
    both = torch.tensor([total, float(count)], dtype=torch.float64)
    dist.all_reduce(both, op=dist.ReduceOp.SUM)
    return float(both[0] / both[1])


def shard(rows: torch.Tensor) -> torch.Tensor:
    """This process's share of a batch's row indices (``rows[rank::world]``)."""
    rank, size = world()
    return rows[rank::size]
