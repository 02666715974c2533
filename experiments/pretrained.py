"""The shipped pretrained models: what each one is trained on (one :class:`RobotModelSpec` per
robot), how it is rebuilt from nothing, and its model card.

``python -m scripts.make_pretrained`` calls :func:`build_pretrained`; ``learned_models.pretrained``
loads the files (``load_pretrained``, which also reads the runtime settings tuned for each model
from ``<robot>_<kind>.settings.json``: data, not constants here); ``tests/test_pretrained.py``
checks every shipped model against its card on freshly collected data (:func:`fresh_rmse`).
"""

from __future__ import annotations

import dataclasses
import json
import platform
import shutil
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from acrkn_mpc.mpc_collect import MPCCollectConfig, mpc_collect_command, mpc_collection_name
from experiments.pipeline import (
    RobotModelSpec,
    collect_and_train,
    collect_command,
    collection_name,
)
from experiments.spec_files import read_spec, shipped_robots
from learned_models.base import SequenceModel
from learned_models.data import load_episodes, make_windows
from learned_models.evaluate import k_step_rmse
from learned_models.pretrained import (
    PRETRAINED_DIR,
    REBUILD,
    SETTINGS_KEYS,
    load_settings,
    pretrained_path,
    settings_path,
)
from sim import collect_episodes, robot_config
from sim.collect import CollectConfig

# Per robot, the ac-RKN (forward + inverse head) that the demo, the tracking table and the inverse
# feed-forward use: hydraulic the pipeline's defaults with an absolute inverse head; pam more data,
# lod 32 and an equal forward weight (what MPC needed); panda data collected like its task, two
# stages with data aggregation, a refitted head and a second aggregation round. Why, with the
# figures: docs/notebook/2026-12-19-pretrained-spec-notes.md.
# The recipe of each shipped ac-RKN is data: learned_models/pretrained/<robot>_acrkn.spec.json
# (experiments.spec_files), its FFNN baseline derived from it (spec_for).
PRETRAINED_SPECS: dict[str, RobotModelSpec] = {robot: read_spec(robot) for robot in shipped_robots()}
# The MPC and feed-forward settings of the shipped models are data: the "mpc" and "feedforward"
# entries of learned_models/pretrained/<robot>_<kind>.settings.json (into the model's metadata by
# ``load_pretrained``; read by ``MPC(model)`` and ``InverseFeedForward.for_robot``), for both kinds
# so that the FFNN baseline plans with the same cost. How they were chosen, on references 11-13
# and not on the tables' 1-5: docs/notebook/2026-12-19-pretrained-spec-notes.md.
CARRIED_KEYS = SETTINGS_KEYS  # the settings file's entries (never in the weights file)
# What a card says about where its weights came from, where a rebuild from nothing does not give
# them bit for bit (ac-RKN cards; written by a build and by --settings-only).
PRETRAINED_NOTES: dict[str, str] = {
    "panda": "Stages 1-3 are the weights shipped before the aggregation round was added (trained on an "
    "earlier machine); rebuilt from nothing on the machine of that round they came out different, and so "
    "did the round's result (docs/notebook/2026-12-panda-model.md, 'The second round of data aggregation'). With that "
    "stage-3 file in the cache as `.cache/pretrained/panda/panda_acrkn_inverse_seed0_finetuned_head.pt`, "
    "the rebuild made this file's weights bit for bit.",
}
KINDS = ("acrkn", "ffnn")
# Fresh data for the cards and the test: a seed the training data never used.
FRESH_SEED = 1000
FRESH_EPISODES = 30


def spec_for(robot: str, kind: str = "acrkn") -> RobotModelSpec:
    """The spec of a shipped model: ``kind`` ``acrkn`` (ac-RKN + inverse head) or ``ffnn`` (the
    feed-forward baseline on the same data, same layer widths, no imputation; without the
    aggregation round: run with its own MPC, it made the FFNN's MPC worse, docs/notebook/2026-12-panda-model.md
    "The FFNN baseline and the second round")."""
    if robot not in PRETRAINED_SPECS:
        raise ValueError(f"no pretrained spec for robot {robot!r}; known: {sorted(PRETRAINED_SPECS)}")
    spec = PRETRAINED_SPECS[robot]
    if kind == "acrkn":
        return spec
    if kind == "ffnn":
        finetune = spec.finetune and replace(spec.finetune, train=replace(spec.finetune.train, imputation=0.0))
        return replace(
            spec,
            model="ffnn",
            train=replace(spec.train, imputation=0.0),
            finetune=finetune,
            inverse_head=None,
            aggregate=None,  # tried with the FFNN's own MPC: its Panda MPC went 0.037 -> 0.081 rad (docstring)
        )
    raise ValueError(f"unknown kind {kind!r}; known: {KINDS}")


def fresh_rmse(
    model: SequenceModel, spec: RobotModelSpec, seed: int = FRESH_SEED, episodes: int = FRESH_EPISODES
) -> dict[int, float]:
    """k-step RMSE (``spec.ks``) of ``model`` on ``episodes`` newly collected episodes (``seed``),
    with the excitation of the spec's first collection."""
    config = spec.collect or CollectConfig()
    with tempfile.TemporaryDirectory() as tmp:
        path = collect_episodes(
            spec.robot, episodes, spec.steps, seed, Path(tmp) / "fresh.npz", progress=False, config=config
        )
        obs, act = make_windows(load_episodes(path), spec.window, spec.stride)
    return {int(k): float(v) for k, v in k_step_rmse(model, obs, act, ks=spec.ks).rmse.items()}


def _timing_words(stages: list[dict[str, Any]], spec: RobotModelSpec) -> str:
    """What a card's rebuild time sums (the times the checkpoint recorded) and what it leaves out;
    ``stages``: the first stage's record, then the second's and the aggregation round's, if any."""
    untimed = [st.get("collect_seconds") is None for st in stages]
    words = f"the recorded {'training' if all(untimed) else 'collection and training'} times"
    later = [(n, st) for n, st in (("second stage", spec.finetune), ("aggregation round", spec.aggregate)) if st]
    if not later:
        return words + (", the collection not timed" if untimed[0] else "")
    missing = ["the first collection"] if untimed[0] else []
    for (name, stage), record, none in zip(later, stages[1:], untimed[1:], strict=True):
        n_extra = len(stage.collections)
        cached = record.get("collections_untimed", n_extra if none else 0)
        if cached:
            missing.append(f"{cached} of the {name}'s {n_extra} collections (cached)")
    scope = " of both stages" if len(stages) == 2 else f" of all {len(stages)} stages"
    return words + scope + (f", {' and '.join(missing)} not timed" if missing else "")


def build_pretrained(
    robot: str, kind: str, cache: str | Path, out_dir: str | Path = PRETRAINED_DIR, progress: bool = True
) -> dict[str, Any]:
    """Collect, train (both cached in ``cache``), score on fresh data and write
    ``<robot>_<kind>.pt`` with its cards into ``out_dir``, and beside it the shipped settings file
    (:func:`carried_settings`; the tuned settings are data, a rebuild keeps them). Returns the card."""
    spec = spec_for(robot, kind)
    t0 = time.perf_counter()
    trained = collect_and_train(spec, Path(cache) / robot, progress=progress)
    wall = time.perf_counter() - t0
    fresh = fresh_rmse(trained.model, spec)
    target = pretrained_path(robot, kind, out_dir)
    target.parent.mkdir(parents=True, exist_ok=True)
    meta = trained.model.metadata
    timing = None  # wall time of this run
    if spec.finetune is not None or spec.aggregate is not None or trained.train is None:  # the times recorded
        stages = [meta.get("train") or {}]
        if spec.finetune is not None:
            stages.insert(0, (meta.get("first_stage") or {}).get("train") or {})
        if spec.aggregate is not None:
            stages.append((meta.get("aggregate") or {}).get("train") or {})
        wall = sum((st.get("seconds") or 0.0) + (st.get("collect_seconds") or 0.0) for st in stages) or None
        timing = _timing_words(stages, spec)
    heads = [meta.get("inverse_head"), (meta.get("aggregate") or {}).get("base_inverse_head")]
    heads = [h for h in heads if h] if spec.inverse_head is not None else []
    if heads:  # the inverse-head stage(s) always read from the checkpoint
        wall = (wall or 0.0) + sum((h.get("seconds") or 0.0) + (h.get("collect_seconds") or 0.0) for h in heads)
        cached = all(h.get("collect_seconds") is None for h in heads)
        several = len(heads) > 1
        timing = (timing or "the collection and training time of this run") + (
            f", plus the inverse-head stage{'s' if several else ''}"
            + (f" ({'their' if several else 'its'} data cached)" if cached else "")
        )
    shutil.copyfile(trained.checkpoint, target)
    carried = carried_settings(robot, kind)
    write_settings(robot, kind, carried, out_dir)
    card = {
        "name": f"{robot}_{kind}",
        "file": target.name,
        "model": spec.model,
        "robot": robot,
        "robot_parameters": dataclasses.asdict(robot_config(robot)),
        "control_period_s": meta.get("dt"),
        "obs_names": meta.get("obs_names"),
        "action_names": meta.get("action_names"),
        "data": {
            "episodes": spec.episodes,
            "steps_per_episode": spec.steps,
            "seed": spec.data_seed,
            "file": trained.data.name,
            "command": collect_command(robot, spec.data_seed, spec.episodes, spec.steps, spec.collect),
            "split": "by episode 70/10/20, seed 0",
            "windows": {"length": spec.window, "stride": spec.stride},
        },
        "sizes": dataclasses.asdict(spec.sizes),
        "train_config": dataclasses.asdict(spec.train),
        "inverse_weight": getattr(trained.model.config, "inverse_weight", None),
        "inverse_target": getattr(trained.model.config, "inverse_target", None),
        "model_seed": spec.model_seed,
        "training": meta.get("train"),
        "finetune": _finetune_card(spec, meta),
        "aggregate": _aggregate_card(spec, meta),
        "inverse_head": _inverse_head_card(spec, meta),
        "mpc": carried.get("mpc"),
        "feedforward": carried.get("feedforward"),
        "rebuild": REBUILD.format(robot=robot),
        "note": PRETRAINED_NOTES.get(robot) if kind == "acrkn" else None,
        "rebuild_wall_s": wall,
        "rebuild_timing": timing,
        "validation_loss": (meta.get("train") or {}).get("best_val"),
        "test_rmse": {str(k): v for k, v in (meta.get("test_rmse") or {}).items()},
        "fresh": {"seed": FRESH_SEED, "episodes": FRESH_EPISODES, "rmse": {str(k): v for k, v in fresh.items()}},
        "size_bytes": target.stat().st_size,
        "machine": f"{platform.node()} ({platform.system()} {platform.release()}, {platform.machine()})",
        "versions": _versions(),
    }
    target.with_suffix(".json").write_text(json.dumps(card, indent=1) + "\n")
    target.with_suffix(".md").write_text(card_markdown(card))
    return card


def carried_settings(robot: str, kind: str, directory: str | Path = PRETRAINED_DIR) -> dict[str, dict[str, Any]]:
    """The runtime settings tuned for a shipped model: the entries of its settings file in
    ``directory`` (the shipped ones by default; empty ones left out)."""
    return {k: v for k, v in load_settings(robot, kind, directory).items() if v}


def write_settings(robot: str, kind: str, settings: dict[str, dict[str, Any]], out_dir: str | Path) -> Path | None:
    """Write ``settings`` as the settings file of ``<robot>_<kind>`` in ``out_dir`` (None and no
    file where there are none; a stale file is removed)."""
    path = settings_path(robot, kind, out_dir)
    if not settings:
        path.unlink(missing_ok=True)
        return None
    unknown = set(settings) - set(SETTINGS_KEYS)
    if unknown:
        raise ValueError(f"unknown settings entries {sorted(unknown)}; known: {SETTINGS_KEYS}")
    path.write_text(json.dumps(settings, indent=1) + "\n")
    return path


def strip_carried_settings(path: Path) -> bool:
    """Drop the settings entries (:data:`CARRIED_KEYS`) from a checkpoint's metadata, the weights
    and every other entry untouched (the file rewritten only where it held one). True if it did."""
    payload = torch.load(path, map_location="cpu", weights_only=True)
    metadata = payload.get("metadata", {})
    if not any(key in metadata for key in CARRIED_KEYS):
        return False
    payload["metadata"] = {k: v for k, v in metadata.items() if k not in CARRIED_KEYS}
    torch.save(payload, path)
    return True


def update_carried_settings(robot: str, kind: str, out_dir: Path = PRETRAINED_DIR) -> dict[str, Any]:
    """Bring a shipped model's card up to date with its settings file (and drop any settings its
    weights file still carries from before there were settings files), the weights and every other
    card entry untouched: how an edit of ``<robot>_<kind>.settings.json`` reaches the card
    (``python -m scripts.make_pretrained --settings-only``). Returns the updated card."""
    target = Path(out_dir) / f"{robot}_{kind}.pt"
    carried = carried_settings(robot, kind, out_dir)
    strip_carried_settings(target)
    card = json.loads(target.with_suffix(".json").read_text())
    card.update({key: carried.get(key) for key in CARRIED_KEYS}, size_bytes=target.stat().st_size)
    card["note"] = PRETRAINED_NOTES.get(robot) if kind == "acrkn" else None
    card["rebuild"] = REBUILD.format(robot=robot)
    target.with_suffix(".json").write_text(json.dumps(card, indent=1) + "\n")
    target.with_suffix(".md").write_text(card_markdown(card))
    return card


def _pd_collection_card(spec: RobotModelSpec, seed: int, config: CollectConfig) -> dict[str, Any]:
    """A card's entry for one more PD collection (``spec.episodes x spec.steps``)."""
    return {
        "seed": seed,
        "excitation": dataclasses.asdict(config),
        "file": collection_name(spec.robot, seed, spec.episodes, spec.steps, config),
        "command": collect_command(spec.robot, seed, spec.episodes, spec.steps, config),
    }


def _stage_collection_card(spec: RobotModelSpec, seed: int, config: Any, mpc_model: str) -> dict[str, Any]:
    """A card's entry for one collection of a training stage (MPC ones run ``mpc_model``)."""
    if isinstance(config, MPCCollectConfig):
        return {
            "seed": seed,
            "excitation": dataclasses.asdict(config) | {"controller": "mpc", "model": mpc_model},
            "file": mpc_collection_name(spec.robot, spec.model, seed, spec.steps, config),
            "command": mpc_collect_command(spec.robot, mpc_model, seed, spec.steps, config),
        }
    return _pd_collection_card(spec, seed, config)


def _finetune_card(spec: RobotModelSpec, meta: dict[str, Any]) -> dict[str, Any] | None:
    """The second training stage of a card: extra data sets, settings, both stages' figures."""
    if spec.finetune is None:
        return None
    first = f"{spec.robot}_{spec.model}_seed{spec.model_seed}.pt"  # the first stage's checkpoint
    return {
        "collections": [_stage_collection_card(spec, seed, c, first) for seed, c in spec.finetune.collections],
        "train_config": dataclasses.asdict(spec.finetune.train),
        "first_stage": meta.get("first_stage"),
        "test_rmse_first_data": meta.get("test_rmse_first_data"),
    }


def _aggregate_card(spec: RobotModelSpec, meta: dict[str, Any]) -> dict[str, Any] | None:
    """The aggregation round of a card: its data sets, settings, figures before and after."""
    if spec.aggregate is None:
        return None
    record = meta.get("aggregate") or {}
    base = record.get("base", "?")  # the checkpoint whose MPC collected
    return {
        "collections": [_stage_collection_card(spec, seed, c, base) for seed, c in spec.aggregate.collections],
        "train_config": dataclasses.asdict(spec.aggregate.train),
        "train": record.get("train"),
        "test_rmse_before": record.get("test_rmse_before"),
        "test_rmse_first_data": record.get("test_rmse_first_data"),
    }


def _inverse_head_card(spec: RobotModelSpec, meta: dict[str, Any]) -> dict[str, Any] | None:
    """The inverse-head stage of a card: its data sets, the fit's settings and losses."""
    if spec.inverse_head is None:
        return None
    return {
        "collections": [_pd_collection_card(spec, seed, config) for seed, config in spec.inverse_head.collections],
        "fit_config": dataclasses.asdict(replace(spec.inverse_head.fit, seed=spec.model_seed)),
        "result": meta.get("inverse_head"),
    }


def _inverse_head_lines(card: dict[str, Any]) -> list[str]:
    ih = card.get("inverse_head")
    if not ih:
        return []
    r = ih.get("result") or {}
    when = "Then" if card.get("aggregate") else "Last"
    lines = [
        f"- {when}, the inverse head alone, fitted again from a fresh initialisation with the forward model frozen "
        "(`learned_models.inverse_head`), on new data with white command noise:",
    ]
    lines += [f"  - `{c['command']}`" for c in ih["collections"]]
    lines.append(
        f"  with {_fmt(ih['fit_config'])}. Head loss (normalised RMSE) on the validation split "
        f"{_num(r.get('val_loss'))} (the replaced head: {_num(r.get('val_loss_before'))}), test split "
        f"{_num(r.get('test_loss'))}; {_num(r.get('seconds'), '.0f')} s. "
        "The forward model's figures below do not change."
    )
    return lines


def _aggregate_lines(card: dict[str, Any]) -> list[str]:
    ag = card.get("aggregate")
    if not ag:
        return []
    t = ag.get("train") or {}
    ks = list(ag.get("test_rmse_before") or {})
    before = ", ".join(f"k={k} {_num(ag['test_rmse_before'][k])}" for k in ks)
    after = ", ".join(f"k={k} {_num(card['test_rmse'][k])}" for k in ks if k in card["test_rmse"])
    lines = [
        "- Then a round of data aggregation: that model (head included) with its own MPC in the loop, and from "
        "its weights (normaliser kept) on the first data plus:",
    ]
    lines += [f"  - `{c['command']}`" for c in ag["collections"]]
    lines += [
        f"  with {_fmt(ag['train_config'])}: {t.get('epochs_run')} epochs, best validation loss "
        f"{_num(t.get('best_val'))} at epoch {t.get('best_epoch')} (stopped by {t.get('stopped_by', '?')}, "
        f"{_num(t.get('seconds'), '.0f')} s). Its test split (below) before the round: {before}; after: {after}.",
        "- Last, the inverse head refitted again as above, on the same data; the head's figures above are of this fit.",
    ]
    return lines


def _finetune_lines(card: dict[str, Any]) -> list[str]:
    ft = card.get("finetune")
    if not ft:
        return []
    first = (ft.get("first_stage") or {}).get("train") or {}
    lines = [
        f"- Two stages. First: the data above, {first.get('epochs_run')} epochs (best validation loss "
        f"{_num(first.get('best_val'))}, stopped by {first.get('stopped_by', '?')}, "
        f"{_num(first.get('seconds'), '.0f')} s). Then, from those weights with the normaliser kept, on that "
        f"data plus {len(ft['collections'])} more collection(s):",
    ]
    lines += [f"  - `{c['command']}`" for c in ft["collections"]]
    lines.append(f"  with {_fmt(ft['train_config'])}. Each data set is split by episode on its own.")
    return lines


def card_markdown(card: dict[str, Any]) -> str:
    """The model card for people (the ``.json`` beside it holds the same figures)."""
    t, d = card.get("training") or {}, card["data"]
    ks = list(card["test_rmse"])
    settings_name = f"`{card['name']}.settings.json`"
    lines = [
        f"# {card['name']}: {card['model']} on the simulated `{card['robot']}`",
        "",
        f"- File: `{card['file']}` ({card['size_bytes'] / 1e3:.0f} kB), control period {card['control_period_s']} s.",
        f"- Data: {d['episodes']} episodes x {d['steps_per_episode']} control steps, seed {d['seed']} "
        f"(`{d['command']}`), split {d['split']}, windows of {d['windows']['length']} steps.",
        f"- Robot parameters: the defaults of `sim.robot_config({card['robot']!r})` (in the JSON card).",
        f"- Sizes: {_fmt(card['sizes'])}; inverse weight (lambda) {card['inverse_weight']}"
        + (
            f"; inverse head target: {INVERSE_TARGET_WORDS[card['inverse_target']]}."
            if card.get("inverse_target")
            else "."
        ),
        f"- Training: {_fmt(card['train_config'])}; model seed {card['model_seed']}.",
        *_finetune_lines(card),
        f"- {_stage_words(card)} {t.get('epochs_run')} epochs, "
        f"best validation loss {_num(t.get('best_val'))} at epoch "
        f"{t.get('best_epoch')} (stopped by {t.get('stopped_by', '?')}, "
        f"{_num(t.get('seconds'), '.0f')} s of training).",
        *_inverse_head_lines(card),
        *_aggregate_lines(card),
        *(
            [f"- MPC settings ({settings_name}, used by `MPC(model)` unless a config is given): {_fmt(card['mpc'])}."]
            if card.get("mpc")
            else []
        ),
        *(
            [
                f"- Feed-forward settings ({settings_name}, used by `InverseFeedForward.for_robot`): "
                f"{_fmt(card['feedforward'])}."
            ]
            if card.get("feedforward")
            else []
        ),
        *(
            [
                f"- Model-consistency monitor ({settings_name}, read by `MPC(model)`; "
                f"`python -m scripts.calibrate_monitor`): {_fmt(card['monitor'])}."
            ]
            if card.get("monitor")
            else []
        ),
        f"- Rebuild from nothing: `{card['rebuild']}`"
        + (
            f" ({card['rebuild_wall_s'] / 60:.1f} min here"
            + (f", {card['rebuild_timing']}" if card.get("rebuild_timing") else "")
            + ")."
            if card.get("rebuild_wall_s")
            else "."
        ),
        *([f"- Note: {card['note']}"] if card.get("note") else []),
        f"- Machine: {card['machine']}; {_fmt(card['versions'])}.",
        "",
        "k-step RMSE over all observation dimensions (positions rad, velocities rad/s), k in control steps:",
        "",
        "| data | " + " | ".join(f"k={k}" for k in ks) + " |",
        "|---|" + "---|" * len(ks),
        f"| test split (20 % of the training collection{'s' if card.get('finetune') else ''}) | "
        + " | ".join(_num(card["test_rmse"][k]) for k in ks)
        + " |",
        *_first_data_row(card, ks),
        f"| fresh: {card['fresh']['episodes']} new episodes, seed {card['fresh']['seed']} | "
        + " | ".join(_num(card["fresh"]["rmse"][k]) for k in ks)
        + " |",
        "",
        "`tests/test_pretrained.py` collects other fresh episodes and checks the model stays within 1.5x of the",
        "fresh figures above.",
        "",
    ]
    return "\n".join(lines)


def _stage_words(card: dict[str, Any]) -> str:
    """Which stage the card's ``training`` figures are of."""
    if card.get("aggregate"):  # its own figures are in its lines
        return "The second stage ran" if card.get("finetune") else "The first stage ran"
    if card.get("inverse_head"):
        return "The last forward-model stage ran" if card.get("finetune") else "The first stage ran"
    return "The last stage ran" if card.get("finetune") else "Ran"


INVERSE_TARGET_WORDS = {"difference": "action differences (the paper's)", "absolute": "absolute actions"}


def _first_data_row(card: dict[str, Any], ks: list[str]) -> list[str]:
    first = (card.get("aggregate") or card.get("finetune") or {}).get("test_rmse_first_data")
    if not first:
        return []
    return ["| test split of the first collection only | " + " | ".join(_num(first[k]) for k in ks) + " |"]


def _num(v: Any, fmt: str = ".4g") -> str:
    return "n/a" if v is None else format(float(v), fmt)


def _fmt(d: dict[str, Any]) -> str:
    """``key value, ...``; a list (a tuple read back from the JSON card) printed as the tuple."""
    return ", ".join(f"{k} {tuple(v) if isinstance(v, list) else v}" for k, v in d.items() if k not in ("progress",))


def _versions() -> dict[str, str]:
    import mujoco

    return {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
    }
