"""Collect data on a simulated robot and train a model on it, cached: the glue that examples,
tests and the pretrained-model scripts share (it joins ``sim`` and ``learned_models``)."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import torch

from acrkn_mpc.mpc_collect import MPCCollectConfig, collect_mpc_episodes, file_sha256, mpc_collection_name
from learned_models.base import SequenceModel
from learned_models.data import Episodes, Split, load_episodes, make_windows, split_episodes
from learned_models.evaluate import KStepResult, k_step_rmse
from learned_models.inverse_head import InverseHeadFitConfig, fit_inverse_head, head_loss, head_samples
from learned_models.registry import ModelSizes, build_model
from learned_models.train import TrainConfig, TrainResult, train_model
from sim import collect_episodes
from sim.collect import CollectConfig


@dataclass(frozen=True)
class FineTune:
    """A second training stage: continue from the first stage's weights (normaliser kept) on the
    first stage's data plus more data sets. A ``CollectConfig`` collection is
    ``spec.episodes x spec.steps`` with other excitation; an ``MPCCollectConfig`` collection
    runs the first stage's own MPC in the loop (data aggregation, :mod:`acrkn_mpc.mpc_collect`),
    cut into episodes of ``spec.steps``. Every data set is split by episode on its own (seed 0)
    and the splits are joined, so no test episode of the first stage is trained on.

    Attributes:
        collections: ``(seed, CollectConfig | MPCCollectConfig)`` per extra data set.
        train: the second stage's settings.
    """

    collections: tuple[tuple[int, CollectConfig | MPCCollectConfig], ...]
    train: TrainConfig


@dataclass(frozen=True)
class InverseHeadStage:
    """A last stage for an ac-RKN with an inverse head: the head alone is fitted again, from a
    fresh initialisation, on new data sets (``spec.episodes x spec.steps`` each, split by episode
    like the others), with the forward model frozen (:mod:`learned_models.inverse_head`). Meant
    for data with white command noise, from which the head cannot predict a command from the
    previous ones. The forward model's figures do not change.

    Attributes:
        collections: ``(seed, CollectConfig)`` per data set.
        fit: the head's fit (its ``seed`` is replaced by the spec's model seed).
    """

    collections: tuple[tuple[int, CollectConfig], ...]
    fit: InverseHeadFitConfig


def collection_name(robot: str, seed: int, episodes: int, steps: int, config: CollectConfig | None = None) -> str:
    """The data file's name; a non-default excitation is spelled out in it."""
    if config is not None and config.segment_s != CollectConfig().segment_s:
        raise ValueError("a non-default CollectConfig.segment_s has no place in the file name or the collect command")
    name = f"{robot}_seed{seed}_{episodes}x{steps}"
    if config is not None and config != CollectConfig():
        name += f"_noise{config.noise_frac:g}_{config.noise_cutoff_hz:g}hz_open{config.open_loop_share:g}"
        if config.speed != CollectConfig().speed:
            name += f"_speed{config.speed[0]:g}-{config.speed[1]:g}"
        if config.start != CollectConfig().start:
            name += f"_start-{config.start}"
    return name + ".npz"


def collect_command(robot: str, seed: int, episodes: int, steps: int, config: CollectConfig | None = None) -> str:
    """The ``acrkn-mpc collect`` command that writes the same data."""
    cmd = f"acrkn-mpc collect --robot {robot} --episodes {episodes} --steps {steps} --seed {seed}"
    if config is not None and config != CollectConfig():
        cmd += (
            f" --noise-frac {config.noise_frac:g} --noise-cutoff-hz {config.noise_cutoff_hz:g}"
            f" --open-loop-share {config.open_loop_share:g}"
        )
        if config.speed != CollectConfig().speed:
            cmd += f" --speed {config.speed[0]:g} {config.speed[1]:g}"
        if config.start != CollectConfig().start:
            cmd += f" --start {config.start}"
    return cmd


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
        collect: the first collection's excitation (None: ``CollectConfig()``, the defaults).
        finetune: an optional second stage (:class:`FineTune`).
        inverse_head: an optional stage that refits the inverse head alone
            (:class:`InverseHeadStage`).
        aggregate: an optional further round of data aggregation after those (a
            :class:`FineTune` whose MPC collections run the model the earlier stages made, head
            refitted included, and which trains on the first data plus its own collections);
            with ``inverse_head`` the head is refitted again after it.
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
    finetune: FineTune | None = None
    collect: CollectConfig | None = None
    inverse_head: InverseHeadStage | None = None
    aggregate: FineTune | None = None

    def smoke(self) -> RobotModelSpec:
        """A tiny variant (seconds to collect and train) that only checks a pipeline runs."""
        inverse_head = self.inverse_head and replace(self.inverse_head, fit=replace(self.inverse_head.fit, epochs=1))
        return replace(
            self,
            episodes=6,
            steps=120,
            window=40,
            stride=40,
            ks=(1,),
            sizes=SMOKE_SIZES,
            train=replace(self.train, epochs=1),
            finetune=_smoke_stage(self.finetune),
            inverse_head=inverse_head,
            aggregate=_smoke_stage(self.aggregate),
        )


def _smoke_stage(stage: FineTune | None) -> FineTune | None:
    """A training stage with tiny MPC collections and one epoch."""
    return stage and replace(
        stage,
        collections=tuple(
            (seed, replace(c, references=2, steps=360) if isinstance(c, MPCCollectConfig) else c)
            for seed, c in stage.collections
        ),
        train=replace(stage.train, epochs=1),
    )


SMOKE_SIZES = ModelSizes(lod=4, num_basis=2, encoder_hidden=(8,), decoder_hidden=(8,), control_hidden=(8,))


@dataclass
class TrainedModel:
    """What :func:`collect_and_train` made: ``data`` is the first data file (a fine-tuning stage's
    are in the checkpoint's ``finetune_data``); ``train`` / ``test`` are None when the
    checkpoint was reused."""

    model: SequenceModel
    checkpoint: Path
    data: Path
    train: TrainResult | None
    test: KStepResult | None


def _collect(spec: RobotModelSpec, out: Path, seed: int, config: CollectConfig | None, progress: bool):
    """The data file of one collection (collected unless it exists) and its collect time."""
    path = out / collection_name(spec.robot, seed, spec.episodes, spec.steps, config)
    if path.is_file():
        return path, None
    t0 = time.perf_counter()
    collect_episodes(
        spec.robot, spec.episodes, spec.steps, seed, path, progress=progress, config=config or CollectConfig()
    )
    return path, time.perf_counter() - t0


def joined_split(sets: list[Episodes]) -> Split:
    """Each data set split by episode on its own (seed 0), the parts joined: no test episode of one
    set is trained on by a stage that adds another."""
    splits = [split_episodes(e, seed=0) for e in sets]

    def join(part: str) -> Episodes:
        parts = [getattr(sp, part) for sp in splits]
        return Episodes(sum((p.obs for p in parts), []), sum((p.act for p in parts), []), parts[0].metadata)

    return Split(join("train"), join("val"), join("test"), seed=0)


def _result_meta(result: TrainResult, collect_s: float | None, untimed: int | None = None) -> dict:
    """What a checkpoint records of its training; ``untimed``: how many of a second stage's
    collections came from the cache (not in ``collect_seconds``)."""
    out = {
        "best_val": result.best_val,
        "best_epoch": result.best_epoch,
        "epochs_run": result.epochs_run,
        "stopped_by": result.stopped_by,
        "seconds": result.seconds,
        "collect_seconds": collect_s,
    }
    if untimed is not None:
        out["collections_untimed"] = untimed
    return out


def collect_and_train(spec: RobotModelSpec, out_dir: str | Path, progress: bool = True) -> TrainedModel:
    """Collect ``spec.episodes`` on the robot and train ``spec.model``; files in ``out_dir``.
    With ``spec.finetune`` a second stage follows (see :class:`FineTune`), with
    ``spec.inverse_head`` one that refits the head (:class:`InverseHeadStage`), with
    ``spec.aggregate`` a round of data aggregation with that model (and the head refitted again);
    the last stage's checkpoint is the result and the earlier ones stay in ``out_dir``.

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
    trained = _forward_stages(spec, out, progress)
    if spec.inverse_head is not None:
        trained = _inverse_head_stage(spec, trained, out, progress)
    if spec.aggregate is None:
        return trained
    trained = _aggregate_stage(spec, trained, out, progress)
    return trained if spec.inverse_head is None else _inverse_head_stage(spec, trained, out, progress)


def _forward_stages(spec: RobotModelSpec, out: Path, progress: bool) -> TrainedModel:
    """The first stage and, with ``spec.finetune``, the second (cached)."""
    data, collect_s = _collect(spec, out, spec.data_seed, spec.collect, progress)
    ckpt = out / f"{spec.robot}_{spec.model}_seed{spec.model_seed}.pt"
    final = ckpt.with_name(ckpt.stem + "_finetuned.pt") if spec.finetune else ckpt
    if final.is_file():
        return TrainedModel(_cached(final, data, _stage_names(spec, spec.finetune)), final, data, None, None)
    episodes = load_episodes(data)
    meta = {
        k: episodes.metadata[k]
        for k in ("robot", "dt", "action_low", "action_high", "obs_names", "action_names")
        if k in episodes.metadata
    }
    if ckpt.is_file():  # a finished first stage (only reached with a fine-tuning stage to run)
        model = _cached(ckpt, data)
    else:
        model, result, score = _train_first_stage(spec, episodes, ckpt, meta, data, collect_s, progress)
        if spec.finetune is None:
            return TrainedModel(model, ckpt, data, result, score)
    return _finetune(spec, model, episodes, out, ckpt, final, meta, data, progress)


def _stage_names(spec: RobotModelSpec, stage: FineTune | InverseHeadStage | None) -> list[str] | None:
    """The file names of a training stage's data sets (None without the stage)."""
    if stage is None:
        return None
    return [
        mpc_collection_name(spec.robot, spec.model, seed, spec.steps, c)
        if isinstance(c, MPCCollectConfig)
        else collection_name(spec.robot, seed, spec.episodes, spec.steps, c)
        for seed, c in stage.collections
    ]


def _cached(path: Path, data: Path, finetune_data: list[str] | None = None) -> SequenceModel:
    """A checkpoint from an earlier run, if it was trained on ``data`` (and, for a second stage,
    on ``finetune_data``); else an error: the file name does not say which data a stale
    checkpoint saw."""
    model = SequenceModel.load(path)
    seen = (model.metadata.get("data"), model.metadata.get("finetune_data"))
    if seen != (data.name, finetune_data):
        raise ValueError(
            f"{path} was trained on {seen[0]!r} + {seen[1]!r}, not {data.name!r} + {finetune_data!r}: "
            "delete it to retrain"
        )
    return model


def _train_first_stage(spec, episodes, ckpt, meta, data, collect_s, progress):
    split = split_episodes(episodes, seed=0)
    windows = [make_windows(p, spec.window, spec.stride) for p in (split.train, split.val, split.test)]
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
    model.save(
        ckpt,
        **meta,
        data=str(data.name),
        model_name=spec.model,
        seed=spec.model_seed,
        test_rmse={str(k): v for k, v in score.rmse.items()},
        train=_result_meta(result, collect_s),
    )
    model.metadata.update(SequenceModel.load(ckpt).metadata)
    return model, result, score


def _collect_with_mpc(spec, out: Path, seed: int, config: MPCCollectConfig, first: Path, progress: bool):
    """The data file of an MPC-in-the-loop collection with the model ``first`` (collected
    unless it exists; an existing one made with another model is an error) and its time."""
    path = out / mpc_collection_name(spec.robot, spec.model, seed, spec.steps, config)
    if path.is_file():
        made_with = load_episodes(path).metadata.get("collection", {}).get("model_sha256")
        if made_with != file_sha256(first):
            raise ValueError(f"{path} was collected with another model than {first}: delete it to recollect")
        return path, None
    t0 = time.perf_counter()
    collect_mpc_episodes(first, spec.robot, seed, spec.steps, path, config, progress=progress)
    return path, time.perf_counter() - t0


def _stage_collections(spec, stage: FineTune | InverseHeadStage, out: Path, mpc_model: Path, progress: bool):
    """A training stage's data files (collected unless they exist; MPC collections with
    ``mpc_model``), their summed collect time (None when every one was cached) and how many were
    cached."""
    paths, collect_s, untimed = [], 0.0, 0
    for seed, config in stage.collections:
        if isinstance(config, MPCCollectConfig):
            path, seconds = _collect_with_mpc(spec, out, seed, config, mpc_model, progress)
        else:
            path, seconds = _collect(spec, out, seed, config, progress)
        paths.append(path)
        collect_s += seconds or 0.0
        untimed += seconds is None
    return paths, (collect_s if untimed < len(paths) else None), untimed


def _train_stage(
    spec, model, episodes, extra: list[Path], train: TrainConfig, progress: bool, before=None, select=None
):
    """Continue training ``model`` (normaliser kept) on the first data ``episodes`` plus the
    ``extra`` data sets; returns the result and the k-step scores on the joined test split and on
    the first data's. ``before``: a dict that gets the joined test split's scores before training.
    ``select``: ``Episodes -> Episodes`` applied to each extra data set before it is split."""
    sets = [load_episodes(p) for p in extra]
    split = joined_split([episodes] + ([select(e) for e in sets] if select else sets))
    windows = [make_windows(p, spec.window, spec.stride) for p in (split.train, split.val, split.test)]
    if before is not None:
        before.update(_rmse(k_step_rmse(model, *windows[2], ks=spec.ks)))
    model.train()
    cfg = TrainConfig(**{**asdict(train), "seed": spec.model_seed, "progress": progress})
    result = train_model(model, windows[0], windows[1], cfg, fit_normalizer=False)
    score = k_step_rmse(model, *windows[2], ks=spec.ks)
    base_test = make_windows(split_episodes(episodes, seed=0).test, spec.window, spec.stride)
    base_score = k_step_rmse(model, *base_test, ks=spec.ks)
    return result, score, base_score


def _rmse(score: KStepResult) -> dict[str, float]:
    return {str(k): v for k, v in score.rmse.items()}


def _finetune(spec, model, episodes, out, first, final, meta, data, progress) -> TrainedModel:
    extra, collect_s, untimed = _stage_collections(spec, spec.finetune, out, first, progress)
    first = {"test_rmse": model.metadata.get("test_rmse"), "train": model.metadata.get("train")}
    result, score, base_score = _train_stage(spec, model, episodes, extra, spec.finetune.train, progress)
    model.save(
        final,
        **meta,
        data=str(data.name),
        finetune_data=[p.name for p in extra],
        model_name=spec.model,
        seed=spec.model_seed,
        test_rmse=_rmse(score),
        test_rmse_first_data=_rmse(base_score),
        first_stage=first,
        train=_result_meta(result, collect_s, untimed),
    )
    model.metadata.update(SequenceModel.load(final).metadata)
    return TrainedModel(model, final, data, result, score)


def _reuse(final: Path, key: str, base: TrainedModel, names: list[str], verb: str, redo: str) -> TrainedModel | None:
    """A later stage's cached checkpoint ``final``, if its metadata entry ``key`` says it was made
    from ``base`` on the data sets ``names``; None if there is none; an error if it was made
    otherwise (the file name does not say from what)."""
    if not final.is_file():
        return None
    model = SequenceModel.load(final)
    seen = model.metadata.get(key) or {}
    if (seen.get("base"), seen.get("data")) != (base.checkpoint.name, names):
        raise ValueError(
            f"{final} {verb} {seen.get('base')!r} on {seen.get('data')!r}, not {base.checkpoint.name!r} on "
            f"{names!r}: delete it to {redo}"
        )
    return TrainedModel(model, final, base.data, None, None)


def _aggregate_stage(spec: RobotModelSpec, base: TrainedModel, out: Path, progress: bool) -> TrainedModel:
    """Collect with ``base``'s own MPC (and the stage's other data sets), then train ``base`` on
    them and the first data (cached as ``<base>_aggregated.pt``; one made from another base or
    other data is an error). The checkpoint's ``aggregate`` entry records the stage, its
    ``test_rmse`` is the joined test split's; the earlier stages' entries stay."""
    stage = spec.aggregate
    final = base.checkpoint.with_name(base.checkpoint.stem + "_aggregated.pt")
    names = _stage_names(spec, stage)
    cached = _reuse(final, "aggregate", base, names, "continues", "retrain")
    if cached is not None:
        return cached
    extra, collect_s, untimed = _stage_collections(spec, stage, out, base.checkpoint, progress)
    model = SequenceModel.load(base.checkpoint)  # as written: a refitted head leaves the forward weights frozen
    first_head = model.metadata.pop("inverse_head", None)  # trained on with the rest: no longer that fit's head
    before: dict[str, float] = {}
    episodes = load_episodes(base.data)
    result, score, base_score = _train_stage(spec, model, episodes, extra, stage.train, progress, before)
    record = {
        "base": base.checkpoint.name,
        "data": names,
        "test_rmse_before": before,
        "test_rmse_first_data": _rmse(base_score),
        "train": _result_meta(result, collect_s, untimed),
        "base_inverse_head": first_head,
    }
    model.save(final, aggregate=record, test_rmse=_rmse(score))
    model.metadata.update(SequenceModel.load(final).metadata)
    return TrainedModel(model, final, base.data, result, score)


def _inverse_head_stage(spec: RobotModelSpec, base: TrainedModel, out: Path, progress: bool) -> TrainedModel:
    """Refit the inverse head of ``base``'s model on the stage's data sets (cached as
    ``<base>_head.pt``; one made from another base or other data is an error)."""
    stage = spec.inverse_head
    final = base.checkpoint.with_name(base.checkpoint.stem + "_head.pt")
    names = _stage_names(spec, stage)
    cached = _reuse(final, "inverse_head", base, names, "refits", "refit")
    if cached is not None:
        return cached
    paths, collect_s, _ = _stage_collections(spec, stage, out, base.checkpoint, progress)
    split = joined_split([load_episodes(p) for p in paths])
    fit = replace(stage.fit, seed=spec.model_seed, progress=progress)
    model = base.model
    result = fit_inverse_head(model, split.train, split.val, fit)
    test = head_samples(model, split.test, fit.imputation, fit.skip, fit.seed + 2)
    model.save(
        final,
        inverse_head={
            "base": base.checkpoint.name,
            "data": names,
            "val_loss": result.val_loss,
            "val_loss_before": result.val_loss_before,
            "test_loss": head_loss(model, test),
            "train_loss": result.train_loss,
            "samples": {"train": result.train_samples, "val": result.val_samples, "test": len(test)},
            "seconds": result.seconds,
            "collect_seconds": collect_s,
        },
    )
    model.metadata.update(SequenceModel.load(final).metadata)
    return TrainedModel(model, final, base.data, None, None)
