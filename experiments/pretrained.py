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
    FineTune,
    InverseHeadStage,
    RobotModelSpec,
    collect_and_train,
    collect_command,
    collection_name,
)
from learned_models.base import SequenceModel
from learned_models.data import load_episodes, make_windows
from learned_models.evaluate import k_step_rmse
from learned_models.inverse_head import InverseHeadFitConfig
from learned_models.pretrained import (
    PRETRAINED_DIR,
    REBUILD,
    SETTINGS_KEYS,
    load_settings,
    pretrained_path,
    settings_path,
)
from learned_models.registry import ModelSizes
from learned_models.train import TrainConfig
from sim import collect_episodes, robot_config
from sim.collect import CollectConfig

# Per robot, the ac-RKN (forward + inverse head) that the demo, the tracking table and the
# inverse feed-forward use. The choices and why:
# - hydraulic: the pipeline's defaults (60 x 200 steps, lod 16) already plan well. Its inverse
#   head predicts the absolute action (inverse_target="absolute"), not the paper's action
#   difference, which has to be summed up into a feed-forward term and drifts
#   (docs/notebook/2026-12-inverse-feedforward.md, "The inverse head as a feed-forward term"):
#   PD + feed-forward 0.0053 rad against 0.048 over
#   references 1-5, with the same MPC tracking (iLQR 0.0037 against 0.0035).
# - pam: 60 x 200 steps and lod 16 gave a forward model too poor to plan on (MPC 0.33 rad);
#   200 x 200 steps, lod 32 and an equally weighted forward loss (lambda 1) are what MPC needs.
#   An absolute inverse head on the same spec gave a better feed-forward (0.062 against 0.207
#   rad, PD 0.040) but a forward model that plans worse (MPC QP 0.046 / iLQR 0.076 against
#   0.014 / 0.024), so pam keeps the paper's difference head.
# - panda: one stage on data collected like the tracking it is used for: PD + gravity on
#   references at 15-45 % of the limits with 15 % / 10 Hz command noise and no open-loop
#   segments (which let the arm fall at 4-8 rad/s, far from any tracking task), and an absolute
#   inverse head. On references 11-13 (full length) against the earlier two-stage model
#   (default excitation, then 15 % / 10 Hz noise with open loop; difference head), each with
#   its own MPC settings: QP-MPC 0.0088 against 0.0215 rad (0.0153-0.0162 with rate 10-100 alone),
#   PD + inverse head 0.063 against 0.21 (PD 0.045, computed torque 0.007). Then a second
#   stage on data collected with that model's own MPC in the loop (data aggregation): QP-MPC
#   0.0059 on references 11-13, below computed torque's 0.0073 (0.0044 with the position
#   weight retuned on it). Then the PD excitation again from random start poses in the same
#   second stage: 0.0042 (see the MPC settings below); docs/notebook/2026-12-panda-model.md.
#   Then a second round of data aggregation with that model's MPC at horizon 15 (`aggregate`):
#   on references 21-50 the model before it lost 4 of 30 with either solver (max error above
#   0.05 rad; two at 0.2-0.7 rad RMSE), after it iLQR 1 and the QP 3; references 11-20 iLQR /
#   QP 0.0032 / 0.0033 -> 0.0027 / 0.0026 (computed torque 0.0073). It ran on the weights
#   shipped before it, which a rebuild from nothing no longer reproduces on this machine
#   (docs/notebook/2026-12-panda-model.md, "The second round of data aggregation"). The MPC settings were
#   not retuned on it.
# The panda's PD excitation: the first collection, and again from random start poses in the
# second stage.
PANDA_COLLECT = CollectConfig(speed=(0.15, 0.45), noise_frac=0.15, noise_cutoff_hz=10.0, open_loop_share=0.0)
# The MPC settings the panda second-stage data was collected with (the shipped settings then);
# kept as they were so that the shipped model rebuilds bit-identically (on one machine: across
# machines the training is not, see PRETRAINED_NOTES).
PANDA_COLLECT_MPC = {"position_weight": 1e5, "terminal_factor": 1.0, "rate_weight": 100.0}
# The MPC of the panda's aggregation round: the settings shipped when it was added, at the demo's
# horizon then (acrkn_mpc.demo.DEFAULT_HORIZON); written out so that the rebuild stays the same.
PANDA_AGGREGATE_MPC = {"position_weight": 2e5, "terminal_factor": 1.0, "rate_weight": 100.0, "horizon": 15}
# The inverse-head stage of pam and panda: PD (+ gravity) tracking from random start poses, the
# command noise white (a 1000 Hz cutoff at 100-200 Hz control rates: consecutive noise samples
# are independent), two collections of the first one's size; the head is refitted on them with
# the forward model frozen, at the model's training imputation
# (docs/notebook/2026-12-inverse-feedforward.md, "The inverse head refitted on white-noise data").
# Rebuilt this way, PD + inverse head on references 11-13 with
# the belief on the reference: pam 0.0163, panda 0.0162 rad. The study runs behind the choice
# (one-off scripts, the same fit on 90 % of each collection's episodes): panda 0.030 -> 0.015-0.017 rad over
# two fit seeds (PD 0.045; 0.017-0.022 with one collection, 0.018 with four; the noise at 25 %
# instead of 15 %: 0.020; the beliefs without dropped observations: 0.029), pam 0.024 ->
# 0.016 (PD 0.040; one collection 0.018-0.019; 5 % noise 0.024, 25 % 0.025). Refitted the same
# way on the first collection (band-limited noise) instead: panda 0.0345 / pam 0.0218, with no
# observation dropped 0.0328 / 0.0175 (scripts/inverse_head_study.py). The panda MPC on
# references 11-13 with the refitted head (which gives its warm start): iLQR 0.0041 against 0.0042.
WHITE_NOISE_HZ = 1000.0
PANDA_WHITE = replace(PANDA_COLLECT, noise_cutoff_hz=WHITE_NOISE_HZ, start="random")
PAM_WHITE = CollectConfig(noise_frac=0.15, noise_cutoff_hz=WHITE_NOISE_HZ, start="random")
PRETRAINED_SPECS: dict[str, RobotModelSpec] = {
    "hydraulic": RobotModelSpec(robot="hydraulic", inverse_target="absolute"),
    "pam": RobotModelSpec(
        robot="pam",
        episodes=200,
        steps=200,
        inverse_weight=1.0,
        sizes=ModelSizes(lod=32, num_basis=15, encoder_hidden=(128,), decoder_hidden=(128,), control_hidden=(128, 128)),
        train=TrainConfig(epochs=40, batch_size=32, lr=2e-3, imputation=0.5, max_minutes=14),
        inverse_head=InverseHeadStage(
            collections=((51, PAM_WHITE), (52, PAM_WHITE)), fit=InverseHeadFitConfig(epochs=30, imputation=0.5)
        ),
    ),
    "panda": RobotModelSpec(
        robot="panda",
        episodes=240,
        steps=400,
        data_seed=21,
        collect=PANDA_COLLECT,
        window=60,
        stride=30,
        ks=(1, 10, 50),
        inverse_weight=1.0,
        inverse_target="absolute",
        sizes=ModelSizes(lod=32, num_basis=15, encoder_hidden=(128,), decoder_hidden=(128,), control_hidden=(128, 128)),
        # all 80 epochs ran in 21 min here, inside the 25 min cap (a slower machine may hit it)
        train=TrainConfig(epochs=80, batch_size=32, lr=2e-3, imputation=0.75, max_minutes=25),
        # data aggregation: the first stage's own MPC (PANDA_COLLECT_MPC) in the loop on 16
        # references, and the first collection's PD excitation again from random start poses
        # (2 s episodes from home stay within about a radian of it: joint 2 below 0.46 rad in
        # 99 % of the first data, while the references reach 1.1), then 30 more epochs on all
        # three data sets (docs/notebook/2026-12-panda-model.md)
        finetune=FineTune(
            collections=(
                (31, MPCCollectConfig(references=16, steps=1600, mpc=PANDA_COLLECT_MPC)),
                (41, replace(PANDA_COLLECT, start="random")),
            ),
            train=TrainConfig(epochs=30, batch_size=32, lr=1e-3, imputation=0.75, max_minutes=40, patience=30),
        ),
        inverse_head=InverseHeadStage(
            collections=((51, PANDA_WHITE), (52, PANDA_WHITE)), fit=InverseHeadFitConfig(epochs=30, imputation=0.75)
        ),
        # a second round of data aggregation: the model of the stages above (head refitted) with
        # its shipped MPC in the loop on 32 more references, then 30 epochs on the first data, the
        # random-start PD data and those; the head refitted again (docs/notebook/2026-12-panda-model.md, "The
        # second round of data aggregation", for the figures and for which weights it ran on)
        aggregate=FineTune(
            collections=(
                (41, replace(PANDA_COLLECT, start="random")),
                (61, MPCCollectConfig(references=32, steps=1600, mpc=PANDA_AGGREGATE_MPC)),
            ),
            train=TrainConfig(epochs=30, batch_size=32, lr=1e-3, imputation=0.75, max_minutes=40, patience=30),
        ),
    ),
}
# The MPC settings of the shipped models are data: the "mpc" entry of
# learned_models/pretrained/<robot>_<kind>.settings.json (put into the model's metadata by
# ``load_pretrained``, read by ``MPC(model)`` unless a config is given), for both kinds so that the
# FFNN baseline plans with the same cost (without the effort term's pull toward an inverse head it
# does not have). How they were chosen, on references 11-13, not on the tables' 1-5:
# - panda: position_weight 2e5 (default 1e4), terminal_factor 1 (5), rate_weight 100 (0.1).
#   Terminal and rate weights were chosen on the first-stage model (QP on references 11-13,
#   PD 0.045, computed torque 0.0073: 0.0088 rad, against 0.0153 at rate 10 with the other
#   defaults); without a heavy rate weight the plan is bang-bang at the torque limits, far
#   outside the training data (docs/notebook/2026-12-panda-model.md). The position weight
#   is tuned on the shipped second-stage model (iLQR, references 11-13, horizon 20,
#   ``python -m scripts.tune_mpc --horizon 20``):
#   1e5 0.0045, 2e5 0.0042, 3e5 0.0041, 5e5 0.0058 (reference 13 starts to break, 0.0116),
#   1e6 0.0093 (0.0205). 2e5 keeps a factor 2.5 from that edge. (On the model before the
#   random-start data: 1e5 0.0059, 3e5 0.0047, 5e5 0.0044, 1e6 0.0043, 2e6 0.0090; at 1e5 a
#   higher velocity or rate weight was worse, velocity 30 / 100: 0.0072 / 0.0107, rate 300 /
#   1000: 0.0064 / 0.0074, a lower one a little better, velocity 3 / 1: 0.0052 / 0.0051.)
#   rate_weight 300, tried and taken back: at the demo's horizon of 15
#   (acrkn_mpc.demo.DEFAULT_HORIZON), on references 11-20 (``python -m scripts.tune_mpc --robot panda
#   --solver ilqr|qp --seeds 11 ... 20``, RMSE rad, command change RMS of the half range;
#   computed torque 0.0073, 0.0044): iLQR 100: 0.0032, 0.032 (largest single change 0.91 of the
#   half range, max error 0.048); 300: 0.0035, 0.012 (0.55, 0.051); 1000: 0.0040, 0.0051; QP 100
#   (the runs of references 11-13 and 14-20 behind acrkn_mpc.demo.DEFAULT_HORIZON, taken
#   together): 0.0033, 0.032; 300: 0.0035, 0.013; 1000: 0.0040, 0.0058. On the tracking
#   table's references 1-5 (scripts/tracking.py at 3e0bc27, settings hash e248751f3f in the run
#   cache) 300 did not keep that promise: iLQR 0.0041 against 0.0030 (reference 1 0.0056 against
#   0.0037; max error, mean over the references, 0.039 against 0.019), command change 0.027
#   against 0.034 RMS and the largest single change no smaller (0.65 against 0.61 of the half
#   range; about 1-1.5 on references 1 and 5, around stops in extreme poses,
#   docs/notebook/2026-12-command-chatter.md); QP 0.0040 against 0.0048. So the Panda keeps 100 (a choice made after
#   seeing references 1-5, said here so that nobody reads it as a tuning result).
# - hydraulic and pam: rate_weight (default 0.1). With the default the plans switch between the
#   actuator limits from one control step to the next (command change RMS 0.33 / 0.41-0.69 of the
#   half range per step, against 0.003-0.005 for PD and computed torque), which the plant
#   filters but a real valve or muscle would not take. On references 11-13 (``python -m scripts.tune_mpc``,
#   RMSE rad, command change RMS): hydraulic iLQR 0.1: 0.0040, 0.33; 1: 0.0045, 0.13; 10: 0.0044,
#   0.025; 100: 0.0051, 0.0072; QP 0.1: 0.0046, 0.33; 10: 0.0049, 0.034; 30: 0.0049, 0.014. So 10:
#   7-10 % more tracking error for 10-13x smoother commands. pam QP 0.1: 0.0168, 0.41; 1: 0.0108,
#   0.17; 10: 0.0225, 0.13; 100: 0.0137, 0.025; iLQR 0.1: 0.0251, 0.69; 1: 0.0243, 0.35; 100:
#   0.0188, 0.040. So 100: better tracking and 16-17x smoother (pam's loop amplifies rounding, so
#   single RMSE figures there move by about 10 %, docs/notebook/2026-12-inverse-feedforward.md).
# - pam: effort_reference "inverse" with effort_weight 30 (default "zero", 0.01): the effort term
#   pulls the plan toward the inverse head's feed-forward along the reference, which fixes the
#   co-contraction that the tracking cost leaves free. References 11-13 (``python -m scripts.tune_mpc``,
#   rate_weight 100, RMSE rad): iLQR zero 0.0167; inverse 1: 0.0115, 3: 0.0082, 10: 0.0067, 30:
#   0.0064 (0.0067 / 0.0062 / 0.0064), 100: 0.0077; QP zero 0.0117; inverse 3: 0.0062, 10: 0.0064,
#   30: 0.0063 (0.0064 / 0.0063 / 0.0063). 30: the most even over the references. The panda and the
#   hydraulic arm keep "zero" (panda iLQR 0.0041 -> 0.0041 / 0.0043 at 10 / 100; hydraulic 0.0044
#   -> 0.0045 / 0.0055 at 1 / 10; the same tune_mpc.py runs with --robot panda / hydraulic).
# The feed-forward settings of the shipped ac-RKNs are data too: the "feedforward" entry of the
# settings file (read by ``InverseFeedForward.for_robot``). Chosen on references 11-13 (PD + inverse head, joint RMSE):
# pam 0.024 with the belief driven by the reference against 0.203 driven by the robot (PD 0.040),
# panda 0.051 against 0.069 (PD 0.045); the hydraulic arm keeps the robot-driven belief (0.0057
# against 0.036). See ``acrkn_mpc.feedforward.InverseFeedForward``. (Those figures are of the heads
# before the inverse-head stage.) The panda's refitted head alternates from step to step (command
# change RMS 0.15-0.49 of the half range on references 11-13); a centred mean over 5 steps of the
# chain, run ahead on the reference, cuts that 7-10x for 2 % more error (0.0162 -> 0.0165 rad; 3
# steps: 0.0164, 3.5x). pam's term is smooth already (0.013; 5 steps would not change its error).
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
