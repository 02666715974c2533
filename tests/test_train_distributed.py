"""Training that survives an interruption (resume files) and runs data-parallel over processes.

The reference for both is the plain single-process run of the same data, model and seed: a
resumed run must reproduce it exactly, two gloo processes at the same global batch to a stated
tolerance (the batch loss is an RMSE, so averaging the shards' gradients is not the whole
batch's gradient; learned_models/distributed.py).
"""

from __future__ import annotations

import os
import socket

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from learned_models.errors import CheckpointError
from learned_models.registry import ModelSizes, build_model
from learned_models.train import TrainConfig, train_model

SMALL = ModelSizes(lod=6, num_basis=3, encoder_hidden=(16,), decoder_hidden=(16,), control_hidden=(16,))
#: the loss curve of two processes against one, relative, per epoch
DDP_TOLERANCE = 0.02  # (measured: 0.6 % at most over the 4 epochs of the test)


def _windows(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    act = rng.normal(size=(n, 12, 1)).astype(np.float32)
    obs = np.cumsum(np.concatenate([act * 0.1, rng.normal(size=(n, 12, 1)).astype(np.float32) * 0.05], -1), 1)
    return obs.astype(np.float32), act


def _run(epochs: int, resume=None, seed: int = 0):
    torch.manual_seed(seed)
    model = build_model("acrkn", 2, 1, SMALL)
    cfg = TrainConfig(epochs=epochs, batch_size=8, lr=1e-2, imputation=0.5, patience=100, progress=False, seed=1)
    result = train_model(model, _windows(24, 1), _windows(8, 2), cfg, resume=resume)
    return model, result


def test_an_interrupted_run_resumed_from_its_file_equals_the_uninterrupted_run(tmp_path):
    whole, whole_result = _run(5)
    path = tmp_path / "run.resume.pt"
    _run(2, resume=path)  # "interrupted" after two epochs: the file holds them
    assert path.exists()
    resumed, resumed_result = _run(5, resume=path)  # a fresh model: everything comes from the file
    assert resumed_result.history == whole_result.history
    assert (resumed_result.best_epoch, resumed_result.epochs_run) == (whole_result.best_epoch, 5)
    for (k, a), b in zip(whole.state_dict().items(), resumed.state_dict().values(), strict=True):
        assert torch.equal(a, b), k
    # a run that has ended resumes to its result without training again
    again, again_result = _run(5, resume=path)
    assert again_result.history == whole_result.history
    assert torch.equal(next(iter(again.state_dict().values())), next(iter(whole.state_dict().values())))


def test_a_resume_file_of_another_run_is_refused(tmp_path):
    path = tmp_path / "run.resume.pt"
    _run(1, resume=path)
    torch.manual_seed(0)
    other = build_model("acrkn", 2, 1, SMALL)
    cfg = TrainConfig(epochs=2, batch_size=8, lr=5e-3, imputation=0.5, progress=False, seed=1)  # another lr
    with pytest.raises(CheckpointError, match="another training run"):
        train_model(other, _windows(24, 1), _windows(8, 2), cfg, resume=path)
    path.write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError, match="not a readable resume file"):
        train_model(other, _windows(24, 1), _windows(8, 2), cfg, resume=path)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _worker(rank: int, world: int, port: int, out: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world))
    torch.set_num_threads(1)
    torch.distributed.init_process_group("gloo", rank=rank, world_size=world)
    try:
        model, result = _run(4)
        torch.save({"history": result.history, "state": model.state_dict()}, f"{out}.{rank}")
    finally:
        torch.distributed.destroy_process_group()


def test_two_gloo_processes_train_like_one_at_the_same_global_batch(tmp_path):
    single, single_result = _run(4)
    port, out = _free_port(), str(tmp_path / "rank")
    mp.spawn(_worker, args=(2, port, out), nprocs=2, join=True)
    ranks = [torch.load(f"{out}.{r}", weights_only=True) for r in range(2)]
    # the weights stay identical on both processes (one all-reduce of the gradients per step)
    for k, v in ranks[0]["state"].items():
        assert torch.equal(v, ranks[1]["state"][k]), k
    assert ranks[0]["history"] == ranks[1]["history"]
    two = np.array([row[1:] for row in ranks[0]["history"]])  # (epoch, train, val) -> train, val
    one = np.array([row[1:] for row in single_result.history])
    np.testing.assert_allclose(two, one, rtol=DDP_TOLERANCE)
    assert not np.allclose(two, one, rtol=1e-9, atol=0), "two processes ran the single-process computation"
