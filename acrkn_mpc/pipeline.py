"""Collect data on a simulated robot and train a model on it, cached: the glue that examples,
tests and the pretrained-model scripts share (it joins ``sim`` and ``learned_models``)."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import torch

from learned_models.base import SequenceModel
from learned_models.data import load_episodes, make_windows, split_episodes
from learned_models.evaluate import KStepResult, k_step_rmse
from learned_models.registry import ModelSizes, build_model
from learned_models.train import TrainConfig, TrainResult, train_model
from sim import collect_episodes


@dataclass(frozen=True)
class RobotModelSpec:
    """What to collect and train.

    Attributes:
        robot: ``sim`` robot name.
        model: ``learned_models.registry`` model name.
        episodes, steps: data set size (episodes x control steps).
        data_seed: seed of the collection; model_seed: seed of the initialisation.
        window, stride: training windows (steps).
        sizes, train: model sizes and training settings.
        ks: k-step horizons scored on the test split.
        inverse_weight: for ac-RKN inverse models, lambda of the forward term (None: the config's
            default 0.158; planning needs a good forward model, so MPC may want more).
        inverse_target: for ac-RKN inverse models, "difference" (the paper's, None = default)
            or "absolute" (see ``ACRKNConfig.inverse_target``).
    """

    robot: str = "hydraulic"
    model: str = "acrkn_inverse"
    episodes: int = 60
    steps: int = 200
    data_seed: int = 0
    model_seed: int = 0
    window: int = 50
    stride: int = 25
    sizes: ModelSizes = ModelSizes(
        lod=16, num_basis=8, encoder_hidden=(64,), decoder_hidden=(64,), control_hidden=(64,)
    )
    train: TrainConfig = field(default_factory=lambda: TrainConfig(epochs=30, batch_size=32, lr=3e-3, imputation=0.5))
    ks: tuple[int, ...] = (1, 10, 20)
    inverse_weight: float | None = None
    inverse_target: str | None = None

    def smoke(self) -> RobotModelSpec:
        """A tiny variant (seconds to collect and train) that only checks a pipeline runs."""
        return replace(
            self,
            episodes=6,
            steps=120,
            window=40,
            stride=40,
            ks=(1,),
            sizes=SMOKE_SIZES,
            train=replace(self.train, epochs=1),
        )


SMOKE_SIZES = ModelSizes(lod=4, num_basis=2, encoder_hidden=(8,), decoder_hidden=(8,), control_hidden=(8,))


@dataclass
class TrainedModel:
    model: SequenceModel
    checkpoint: Path
    data: Path
    train: TrainResult | None
    test: KStepResult | None


def collect_and_train(spec: RobotModelSpec, out_dir: str | Path, progress: bool = True) -> TrainedModel:
    """Collect ``spec.episodes`` on the robot and train ``spec.model``; files in ``out_dir``.

    An existing data file or checkpoint with the same name is reused (delete it to redo).
    The checkpoint's metadata carries the robot's (``dt``, action limits, names), so
    ``acrkn_mpc.MPC(model)`` needs nothing else.
    """
    if max(spec.ks) + 5 >= spec.window:  # k_step_rmse needs 5 steps of context: fail before training
        raise ValueError(
            f"k-step horizons {spec.ks} need windows longer than {max(spec.ks) + 5} steps (window {spec.window})"
        )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = out / f"{spec.robot}_seed{spec.data_seed}_{spec.episodes}x{spec.steps}.npz"
    collect_s = None
    if not data.is_file():
        t0 = time.perf_counter()
        collect_episodes(spec.robot, spec.episodes, spec.steps, spec.data_seed, data, progress=progress)
        collect_s = time.perf_counter() - t0
    ckpt = out / f"{spec.robot}_{spec.model}_seed{spec.model_seed}.pt"
    episodes = load_episodes(data)
    split = split_episodes(episodes, seed=0)
    windows = [make_windows(p, spec.window, spec.stride) for p in (split.train, split.val, split.test)]
    if ckpt.is_file():
        return TrainedModel(SequenceModel.load(ckpt), ckpt, data, None, None)
    torch.manual_seed(spec.model_seed)
    options = {}
    if spec.model.startswith("acrkn"):
        options = {
            k: v for k, v in (("inverse_weight", spec.inverse_weight), ("inverse_target", spec.inverse_target)) if v
        }
    model = build_model(spec.model, episodes.obs_dim, episodes.act_dim, spec.sizes, **options)
    cfg = TrainConfig(**{**asdict(spec.train), "seed": spec.model_seed, "progress": progress})
    result = train_model(model, windows[0], windows[1], cfg)
    score = k_step_rmse(model, *windows[2], ks=spec.ks)
    meta = {
        k: episodes.metadata[k]
        for k in ("robot", "dt", "action_low", "action_high", "obs_names", "action_names")
        if k in episodes.metadata
    }
    model.save(
        ckpt,
        **meta,
        data=str(data.name),
        model_name=spec.model,
        seed=spec.model_seed,
        test_rmse={str(k): v for k, v in score.rmse.items()},
        train={
            "best_val": result.best_val,
            "best_epoch": result.best_epoch,
            "epochs_run": result.epochs_run,
            "stopped_by": result.stopped_by,
            "seconds": result.seconds,
            "collect_seconds": collect_s,
        },
    )
    model.metadata.update(SequenceModel.load(ckpt).metadata)
    return TrainedModel(model, ckpt, data, result, score)


def model_for_example(robot: str, checkpoint: str | Path | None, out_dir: str | Path, smoke: bool) -> SequenceModel:
    """The examples' model: ``checkpoint`` if given, else the shipped pretrained model of
    ``robot``; with ``smoke`` a tiny one collected and trained in seconds (checks the pipeline)."""
    if checkpoint:
        return SequenceModel.load(checkpoint)
    if not smoke:
        from learned_models.pretrained import load_pretrained

        return load_pretrained(robot)
    return collect_and_train(RobotModelSpec(robot=robot).smoke(), Path(out_dir) / "smoke").model
