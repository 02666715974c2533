"""What every sequence model shares: the output record, input checks, save and load.

Every model maps ``(obs (B, T, d_o), act (B, T, d_a), valid (B, T))`` to predictions of the next
observation at each step: output ``t`` predicts ``o_{t+1}``, from ``o_{<=t}`` (where valid) and
``a_{<=t}``. All inputs and the returned ``pred_obs`` are in physical units; the model
normalises internally with the statistics it carries as buffers.
"""

from __future__ import annotations

import copy
import dataclasses
import re
from pathlib import Path
from typing import Any, ClassVar, NamedTuple, TypeVar

import torch
from torch import nn

from learned_models.errors import CheckpointError, ShapeError
from learned_models.normalization import Normalizer

_PLANNING_COPY = "_is_planning_copy"

FORMAT = "acrkn-mpc-model"
FORMAT_VERSION = 1


class SequenceOutput(NamedTuple):
    """What a sequence forward pass returns (output ``t`` is about step ``t + 1``).

    Attributes:
        pred_obs: ``(B, T, d_o)`` predicted next observation, physical units.
        pred_diff: ``(B, T, d_o)`` predicted normalised difference ``o_{t+1} - o_t``.
        pred_var: ``(B, T, d_o)`` variance of ``pred_diff`` (normalised units), or None.
        pred_action: ``(B, T, d_a)`` inverse model's action for step ``t`` (physical), or None.
        pred_action_diff: ``(B, T, d_a)`` its normalised action difference, or None.
    """

    pred_obs: torch.Tensor
    pred_diff: torch.Tensor
    pred_var: torch.Tensor | None = None
    pred_action: torch.Tensor | None = None
    pred_action_diff: torch.Tensor | None = None


def check_sequence_inputs(
    obs: torch.Tensor, act: torch.Tensor, valid: torch.Tensor | None, obs_dim: int, act_dim: int
) -> torch.Tensor:
    """Check shapes and finiteness; return ``valid`` with non-finite observations marked missing.

    Raises:
        ShapeError: wrong ranks or sizes, or a non-finite action.
    """
    if obs.ndim != 3 or obs.shape[-1] != obs_dim:
        raise ShapeError(f"obs must be (B, T, {obs_dim}), got {tuple(obs.shape)}")
    if act.ndim != 3 or act.shape[:2] != obs.shape[:2] or act.shape[-1] != act_dim:
        raise ShapeError(
            f"act must be (B, T, {act_dim}) with obs's B, T = {tuple(obs.shape[:2])}, got {tuple(act.shape)}"
        )
    if not torch.isfinite(act).all():
        raise ShapeError("act holds NaN or infinite values; actions are known inputs and must be finite")
    if valid is None:
        valid = torch.ones(obs.shape[:2], dtype=torch.bool, device=obs.device)
    if valid.shape != obs.shape[:2]:
        raise ShapeError(f"valid must be (B, T) = {tuple(obs.shape[:2])}, got {tuple(valid.shape)}")
    # A NaN or infinite observation is treated as missing (documented), never propagated.
    return valid.bool() & torch.isfinite(obs).all(-1)


def accumulate_memory(model: SequenceModel, obs: torch.Tensor, valid: torch.Tensor, diff: torch.Tensor) -> torch.Tensor:
    """``pred_obs (B, T, d_o)`` from normalised differences with the observation memory."""
    delta = model.normalizer.denorm("obs_diff", diff)
    clean = torch.where(valid[..., None], obs, torch.zeros_like(obs))
    mem = clean[:, 0]
    preds = []
    for t in range(obs.shape[1]):
        mem = torch.where(valid[:, t, None], clean[:, t], mem)
        mem = mem + delta[:, t]
        preds.append(mem)
    return torch.stack(preds, 1)


class SequenceModel(nn.Module):
    """Base class: a config dataclass, a :class:`Normalizer`, ``forward`` and save/load."""

    model_type: ClassVar[str] = ""
    config_class: ClassVar[type] = object
    uses_imputation: ClassVar[bool] = True  # train with observations masked out at random
    registry: ClassVar[dict[str, type[SequenceModel]]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.model_type:
            SequenceModel.registry[cls.model_type] = cls

    def __init__(self, config: Any) -> None:
        super().__init__()
        self.config = config
        self.normalizer = Normalizer(config.obs_dim, config.act_dim)
        self.metadata: dict[str, Any] = {}

    @property
    def obs_dim(self) -> int:
        return self.config.obs_dim

    @property
    def act_dim(self) -> int:
        return self.config.act_dim

    def forward(self, obs: torch.Tensor, act: torch.Tensor, valid: torch.Tensor | None = None) -> SequenceOutput:
        raise NotImplementedError

    # ------------------------------------------------------------------ save / load
    def save(self, path: str | Path, **metadata: Any) -> Path:
        """Write a self-describing checkpoint: format version, model type, config, weights with
        normalisation buffers, and ``metadata`` (plus :attr:`metadata`), as plain types."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        payload = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "model_type": self.model_type,
            "config": dataclasses.asdict(self.config),
            "state_dict": {k: v.detach().cpu() for k, v in self.state_dict().items()},
            "metadata": {**self.metadata, **metadata},
        }
        torch.save(payload, path)
        return path

    @staticmethod
    def load(path: str | Path) -> SequenceModel:
        """Rebuild any saved model from its file alone (``torch.load(weights_only=True)``).

        Raises:
            CheckpointError: missing or unreadable file, unknown format, version or model type,
                malformed content (a missing or ill-typed ``config``, ``state_dict`` or
                ``metadata``; weights that do not fit the config), or weights and normalisation
                statistics that are not finite (or a standard deviation that is not > 0). The
                message names the file and what is wrong.
        """
        import learned_models.registry  # noqa: F401  (imports, and so registers, every model type)

        path = Path(path)
        if not is_file(path):
            raise CheckpointError(f"checkpoint not found: {path}")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001 - any unpickling failure means a bad file
            raise CheckpointError(_unreadable(path, exc)) from exc
        # (the header's values are compared by type first: a crafted file may hold a tensor or a list there)
        if not isinstance(payload, dict) or not isinstance(payload.get("format"), str) or payload["format"] != FORMAT:
            raise CheckpointError(f"{path} is not an {FORMAT} checkpoint")
        version = payload.get("version")
        if type(version) is not int or version != FORMAT_VERSION:
            raise CheckpointError(f"{path} has format version {version!r:.40}, expected {FORMAT_VERSION}")
        model_type = payload.get("model_type", "")
        cls = SequenceModel.registry.get(model_type) if isinstance(model_type, str) else None
        if cls is None:
            raise CheckpointError(
                f"{path}: unknown model type {model_type!r:.40}; known: {sorted(SequenceModel.registry)}"
            )
        for key in ("config", "state_dict", "metadata"):  # (metadata is optional)
            if key not in payload and key != "metadata":
                raise CheckpointError(f"{path} has no {key!r} (an {FORMAT} checkpoint holds config and state_dict)")
            if not isinstance(payload.get(key, {}), dict):
                raise CheckpointError(f"{path}: {key!r} must be a dict, got {type(payload[key]).__name__}")
        odd = sorted(str(k) for k, v in payload["config"].items() if not _plain(v))
        if odd:  # (save writes dataclasses.asdict of a config: numbers, strings, bools, None and tuples of them)
            raise CheckpointError(f"{path}: config fields {odd} must be numbers, strings or lists of them")
        try:
            config = cls.config_class(**_tuples(payload["config"]))
            model = cls(config)
        except Exception as exc:  # noqa: BLE001 - a config the model cannot be built from is a bad file
            raise CheckpointError(
                f"{path}: the config does not describe a {cls.model_type!r} model ({type(exc).__name__}: {exc})"
            ) from exc
        try:
            model.load_state_dict(payload["state_dict"])
        except Exception as exc:  # noqa: BLE001 - wrong names, shapes or types of the weights
            raise CheckpointError(f"{path}: weights do not match the config: {exc}") from exc
        _check_finite_weights(path, model.state_dict())
        model.metadata = dict(payload.get("metadata", {}))
        _check_runs(path, model.eval())
        return model


def _unreadable(path: Path, exc: Exception) -> str:
    """The message for a file ``torch.load(weights_only=True)`` refused, without torch's advice
    to load it with ``weights_only=False`` (which would run whatever code the file holds)."""
    text = str(exc)
    if "Weights only load failed" not in text:
        return f"checkpoint {path} is corrupted or not a torch file: {text}"
    refused = re.search(r"Unsupported global: GLOBAL (\S+)", text)
    if refused:
        return (
            f"checkpoint {path} holds Python objects ({refused.group(1)}), not only tensors and plain "
            f"types; it is not an {FORMAT} checkpoint and is not loaded (that could run its code)"
        )
    detail = re.search(r"WeightsUnpickler error:\s*(.+?)\s*(?:\n\n|$)", text, re.S)
    reason = f" ({detail.group(1).strip()})" if detail else ""
    return f"checkpoint {path} is corrupted or not a torch file{reason}"


def _check_finite_weights(path: Path, state: dict[str, Any]) -> None:
    """``CheckpointError`` naming every weight or buffer of ``state`` with NaN / inf, or a
    normalisation standard deviation that is not > 0."""
    bad = [name for name, value in state.items() if value.is_floating_point() and not torch.isfinite(value).all()]
    if bad:
        raise CheckpointError(f"{path}: {', '.join(bad)} not finite (NaN or inf), as weights and normalisers must be")
    flat = [
        name
        for name, value in state.items()
        if name.startswith("normalizer.") and name.endswith("_std") and not (value > 0).all()
    ]
    if flat:
        raise CheckpointError(f"{path}: {', '.join(flat)} must be > 0 (normalisation standard deviations)")


def is_file(path: Path) -> bool:
    """``path.is_file()``, False where the name cannot even be looked up (too long, a NUL byte)."""
    try:
        return path.is_file()
    except (OSError, ValueError):
        return False


def _plain(value: Any) -> bool:
    """A value a saved config holds: None, a bool, int, float or str, or a list / tuple of them."""
    if isinstance(value, (list, tuple)):
        return all(_plain(v) for v in value)
    return value is None or isinstance(value, (bool, int, float, str))


@torch.no_grad()
def _check_runs(path: Path, model: SequenceModel) -> None:
    """``CheckpointError`` unless ``model`` predicts two steps at its mean observation and action
    with finite outputs: a config value of the wrong kind that only the forward pass reads (e.g.
    ``initial_cov: None``), or weights that overflow, would otherwise load and fail (or send NaN
    into a controller) at the first use."""
    norm = model.normalizer
    obs = norm.obs_mean.detach().reshape(1, 1, -1).repeat(1, 2, 1)
    act = norm.act_mean.detach().reshape(1, 1, -1).repeat(1, 2, 1)
    try:
        out = model(obs, act)
    except Exception as exc:  # noqa: BLE001 - whatever stops the model from running is a bad file
        raise CheckpointError(f"{path}: the model does not run ({type(exc).__name__}: {exc})") from exc
    bad = [name for name, v in out._asdict().items() if isinstance(v, torch.Tensor) and not torch.isfinite(v).all()]
    if bad:
        raise CheckpointError(f"{path}: the model's {', '.join(bad)} are not finite at its mean observation and action")


def _tuples(config: dict[str, Any]) -> dict[str, Any]:
    """JSON-like lists back to the tuples the frozen configs use."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in config.items()}


_ModuleT = TypeVar("_ModuleT", bound=nn.Module)


def planning_copy(model: _ModuleT) -> _ModuleT:
    """A frozen float64 eval-mode copy of ``model`` for control (no gradients, no dropout).

    Idempotent: a planning copy is returned as it is, so the parts of one controller (dynamics,
    filter, inverse chain) can share the one copy their constructor made.
    """
    frozen_already = getattr(model, _PLANNING_COPY, False) and not model.training
    if frozen_already and all(p.dtype == torch.float64 and not p.requires_grad for p in model.parameters()):
        return model
    frozen = copy.deepcopy(model).double().eval()
    for p in frozen.parameters():
        p.requires_grad_(False)
    object.__setattr__(frozen, _PLANNING_COPY, True)
    return frozen
