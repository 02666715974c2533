"""Make a trained ac-RKN's transition stable and train it over open-loop rollouts.

The stage takes any trained ac-RKN checkpoint (a shipped model, or a pipeline's last stage),
bounds the spectral norm of its transition (``ACRKNConfig.transition_norm_bound``: every basis
matrix is scaled down to the bound, so every blend ``A(z)`` obeys it), and continues training on
the robot's first data set plus the stage's collections with the rollout loss
(``TrainConfig.rollout_steps``): the last H observations of each window hidden and the open-loop
error over them added to the loss. The inverse head trains along (its loss is part of the
objective) and is then refitted as in the pipeline's inverse-head stage when the spec has one.

Why: an unconstrained transition may expand, and then open-loop predictions (a plan) diverge;
the measurements on the shipped Panda model are in ``docs/notebook/2026-12-20-stable-model.md``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from acrkn_mpc.mpc_collect import MPCCollectConfig
from experiments.pipeline import (
    RobotModelSpec,
    TrainedModel,
    _collect,
    _inverse_head_stage,
    _result_meta,
    _rmse,
    _stage_collections,
    _train_stage,
    joined_split,
)
from learned_models.acrkn import ACRKN
from learned_models.base import SequenceModel
from learned_models.data import Episodes, load_episodes, make_windows
from learned_models.evaluate import k_step_rmse
from learned_models.train import TrainConfig
from sim.collect import CollectConfig


@dataclass(frozen=True)
class StabiliseStage:
    """The stage's settings.

    Attributes:
        collections: ``(seed, CollectConfig | MPCCollectConfig)`` data sets beside the first data
            (MPC collections run the base model's own MPC: the states its planner visits).
        train: training settings; ``rollout_steps`` should be the planning horizon.
        norm_bound: the bound on ``||A(z)||_2`` (None: the transition left unbounded, the
            rollout loss alone).
        earlier_data: names of data files in the stage's folder from earlier rounds (an MPC
            collection made by the model before this round's base), trained on as well.
        max_obs_z: drop the episodes of the added data sets with an observation further than
            this many of the base's normaliser standard deviations from its mean (None: keep
            all): where a loop has thrown the arm the states are far outside anything a
            tracked reference visits, and an unbounded transition's predictions overflow there.
    """

    collections: tuple[tuple[int, CollectConfig | MPCCollectConfig], ...]
    train: TrainConfig
    norm_bound: float | None = 1.0
    earlier_data: tuple[str, ...] = ()
    max_obs_z: float | None = None


def within_z(episodes: Episodes, mean: np.ndarray, std: np.ndarray, max_z: float) -> tuple[Episodes, int]:
    """The episodes whose every observation lies within ``max_z`` standard deviations
    (``|o - mean| / std``, per entry) of the normaliser, and how many were dropped."""
    keep = [i for i, o in enumerate(episodes.obs) if np.max(np.abs((o - mean) / std)) <= max_z]
    return episodes.subset(np.asarray(keep, dtype=np.int64)), len(episodes) - len(keep)


def bounded_copy(model: SequenceModel, norm_bound: float | None) -> ACRKN:
    """The same ac-RKN (weights, normaliser, metadata) with its transition bounded."""
    if not isinstance(model, ACRKN):
        raise TypeError(f"only an ac-RKN has a transition to bound, got {type(model).__name__}")
    bounded = ACRKN(replace(model.config, transition_norm_bound=norm_bound))
    bounded.load_state_dict(model.state_dict())
    bounded.metadata = dict(model.metadata)
    return bounded


def stabilise(
    spec: RobotModelSpec, base: Path, stage: StabiliseStage, out_dir: str | Path, progress: bool = True
) -> TrainedModel:
    """Run the stage on the checkpoint ``base``; files (data, ``<base>_stable_<key>.pt``, its
    refitted head ``..._head.pt``) in ``out_dir``, the key made of the bound and the training
    settings. A stage checkpoint of the same key from the same base and data is reused.

    The checkpoint's ``stabilise`` entry records the base, the data, the k-step scores of the
    joined test split before (the base unchanged and the base merely bounded) and after."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = stage.train
    bound = "none" if stage.norm_bound is None else f"{stage.norm_bound:g}"
    final = out / f"{base.stem}_stable_b{bound}_h{t.rollout_steps}_e{t.epochs}_lr{t.lr:g}.pt"
    data, _ = _collect(spec, out, spec.data_seed, spec.collect, progress)
    extra, collect_s, untimed = _stage_collections(spec, stage, out, base, progress)
    for name in stage.earlier_data:
        if not (out / name).is_file():
            raise FileNotFoundError(f"earlier round's data {out / name} not found")
        extra.append(out / name)
    names = [data.name] + [p.name for p in extra]
    if final.is_file():
        cached = SequenceModel.load(final)
        seen = cached.metadata.get("stabilise") or {}
        if (seen.get("base"), seen.get("data")) != (base.name, names):
            raise ValueError(
                f"{final} was made from {seen.get('base')!r} on {seen.get('data')!r}: delete it to retrain"
            )
        trained = TrainedModel(cached, final, data, None, None)
        return trained if spec.inverse_head is None else _inverse_head_stage(spec, trained, out, progress)
    final.with_name(final.stem + "_head.pt").unlink(missing_ok=True)  # a head refitted on other weights
    original = SequenceModel.load(base)
    model = bounded_copy(original, stage.norm_bound)
    episodes = load_episodes(data)
    test = joined_split([episodes] + [load_episodes(p) for p in extra]).test
    unbounded_score = k_step_rmse(original, *make_windows(test, spec.window, spec.stride), ks=spec.ks)
    before: dict[str, float] = {}
    dropped: list[int] = []
    select = None
    if stage.max_obs_z is not None:
        norm = original.normalizer
        mean, std = norm.obs_mean.numpy().astype(np.float64), norm.obs_std.numpy().astype(np.float64)

        def select(e: Episodes) -> Episodes:
            kept, n = within_z(e, mean, std, stage.max_obs_z)
            dropped.append(n)
            return kept

    result, score, base_score = _train_stage(spec, model, episodes, extra, stage.train, progress, before, select)
    record = {
        "base": base.name,
        "norm_bound": stage.norm_bound,
        "data": names,
        "test_rmse_base": _rmse(unbounded_score),
        "test_rmse_bounded_before_training": before,
        "test_rmse_first_data": _rmse(base_score),
        "train_config": dataclasses.asdict(stage.train),
        "max_obs_z": stage.max_obs_z,
        "episodes_dropped": dropped,
        "train": _result_meta(result, collect_s, untimed),
    }
    model.metadata.pop("inverse_head", None)  # trained on with the rest: no longer that fit's head
    model.save(final, stabilise=record, test_rmse=_rmse(score))
    model.metadata.update(SequenceModel.load(final).metadata)
    trained = TrainedModel(model, final, data, result, score)
    if spec.inverse_head is None:
        return trained
    return _inverse_head_stage(spec, trained, out, progress)
