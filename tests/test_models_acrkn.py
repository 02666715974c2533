"""ac-RKN model properties: step API == fused sequence pass, positive covariances, save/load,
gradients, bad input, NaN handling."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from learned_models.acrkn import ACRKN, ACRKNConfig
from learned_models.base import SequenceModel
from learned_models.errors import CheckpointError, ShapeError
from learned_models.registry import MODEL_NAMES, ModelSizes, build_model
from learned_models.train import sequence_loss

SMALL = ModelSizes(lod=6, num_basis=3, encoder_hidden=(16,), decoder_hidden=(16,), control_hidden=(16, 16))
D_O, D_A = 3, 2


def _data(B=4, T=12, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.cumsum(torch.randn(B, T, D_O, generator=g) * 0.1, 1)
    act = torch.randn(B, T, D_A, generator=g)
    valid = torch.rand(B, T, generator=g) > 0.4
    valid[:, :2] = True
    return obs, act, valid


def _fitted(name: str, seed: int = 0, **options) -> SequenceModel:
    torch.manual_seed(seed)
    model = build_model(name, D_O, D_A, SMALL, **options)
    obs, act, _ = _data(B=16, T=20, seed=seed + 1)
    model.normalizer.fit(obs.numpy(), act.numpy())
    return model.eval()


@pytest.mark.parametrize(
    "name, options",
    [
        ("acrkn", {}),
        ("acrkn_locally_linear", {}),
        ("acrkn_linear", {}),
        ("rkn", {}),
        ("acrkn_inverse", {}),
        ("acrkn_inverse", {"inverse_target": "absolute"}),
    ],
)
def test_step_api_gives_the_fused_sequence_numbers(name, options):
    model = _fitted(name, **options)
    obs, act, valid = _data()
    out = model(obs, act, valid)
    belief = model.initial_belief(obs.shape[0])
    preds, actions = [], []
    for t in range(obs.shape[1]):
        belief = model.filter(belief, obs[:, t], valid[:, t], act[:, t] if model.config.action_in_encoder else None)
        if model.config.inverse and t + 1 < obs.shape[1]:
            actions.append(model.action(belief, obs[:, t + 1], act[:, t - 1] if t else act[:, 0]))
        belief = model.predict(belief, act[:, t])
        preds.append(belief.mem)
    torch.testing.assert_close(out.pred_obs, torch.stack(preds, 1), rtol=1e-5, atol=1e-6)
    if model.config.inverse:
        torch.testing.assert_close(out.pred_action[:, :-1], torch.stack(actions, 1), rtol=1e-5, atol=1e-6)


def test_decode_is_the_predicted_difference():
    model = _fitted("acrkn")
    obs, act, _ = _data()
    belief = model.filter(model.initial_belief(obs.shape[0]), obs[:, 0])
    prior = model.predict(belief, act[:, 0])
    diff, var = model.decode(prior)
    torch.testing.assert_close(prior.mem, obs[:, 0] + diff)
    assert var is not None and bool((var > 0).all())


@pytest.mark.parametrize("observe_every", [0, 7])
def test_covariances_stay_positive_over_1000_steps(observe_every):
    torch.manual_seed(3)
    model = build_model("acrkn", D_O, D_A, SMALL).double()
    with torch.no_grad():  # away from the initialisation, mildly unstable like a trained model can be
        model.transition.basis.add_(torch.randn_like(model.transition.basis) * 0.03)
        model.transition.coefficients.weight.normal_(0.0, 1.0)
    belief = model.initial_belief(8)
    g = torch.Generator().manual_seed(4)
    with torch.no_grad():
        for t in range(1000):
            if observe_every and t % observe_every == 0:
                belief = model.filter(belief, torch.randn(8, D_O, generator=g, dtype=torch.float64))
            belief = model.predict(belief, torch.randn(8, D_A, generator=g, dtype=torch.float64))
            lat = belief.latent
            assert bool((lat.cov_u > 0).all()) and bool((lat.cov_l > 0).all()), f"step {t}"
            # each 2x2 block [[s_u, s_s], [s_s, s_l]] stays positive definite
            assert bool((lat.cov_u * lat.cov_l - lat.cov_s**2 > 0).all()), f"step {t}"
    assert torch.isfinite(belief.latent.mean).all()
    assert bool(belief.latent.cov_u.max() > 1.0)  # the rollout really grew the uncertainty


@pytest.mark.parametrize("name", [n for n in MODEL_NAMES if n != "copy_last"])
def test_save_load_round_trip_is_identical(name, tmp_path):
    model = _fitted(name)
    obs, act, valid = _data()
    path = model.save(tmp_path / f"{name}.pt", robot="test")
    loaded = SequenceModel.load(path)
    assert type(loaded) is type(model) and loaded.config == model.config
    assert loaded.metadata["robot"] == "test"
    a, b = model(obs, act, valid), loaded(obs, act, valid)
    assert torch.equal(a.pred_obs, b.pred_obs)
    for key in ("obs_mean", "obs_std", "act_diff_std"):  # normalisation travels with the weights
        assert torch.equal(getattr(loaded.normalizer, key), getattr(model.normalizer, key))


def test_corrupted_or_foreign_checkpoint_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="corrupted"):
        SequenceModel.load(bad)
    with pytest.raises(CheckpointError, match="not found"):
        SequenceModel.load(tmp_path / "missing.pt")
    torch.save({"something": 1}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not an"):
        SequenceModel.load(tmp_path / "foreign.pt")


@pytest.mark.parametrize("name", [n for n in MODEL_NAMES if n != "copy_last"])
def test_gradients_reach_every_parameter(name):
    model = _fitted(name)
    model.train()
    obs, act, valid = _data(B=8, T=10)
    loss = sequence_loss(model, model(obs, act, valid), obs, act, variance_weight=0.1)
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not bool((p.grad != 0).any())]
    assert not missing, f"no gradient reaches {missing}"


def test_wrong_shapes_give_clear_errors():
    model = _fitted("acrkn")
    obs, act, valid = _data()
    with pytest.raises(ShapeError, match=r"obs must be \(B, T, 3\)"):
        model(obs[..., :2], act, valid)
    with pytest.raises(ShapeError, match="act must be"):
        model(obs, act[:, :-1], valid)
    with pytest.raises(ShapeError, match="valid must be"):
        model(obs, act, valid[:, :-1])
    with pytest.raises(ShapeError, match="obs must be"):
        model.filter(model.initial_belief(4), obs[:, 0, :2])
    with pytest.raises(ShapeError, match="action must be"):
        model.predict(model.initial_belief(4), act[:, 0, :1])
    with pytest.raises(ShapeError, match="NaN"):
        model(obs, act.masked_fill(torch.ones_like(act, dtype=torch.bool), float("nan")), valid)
    with pytest.raises(ValueError, match="control_model"):
        ACRKNConfig(obs_dim=2, act_dim=1, control_model="magic")


def test_nan_observation_is_treated_as_missing_never_propagated():
    model = _fitted("acrkn")
    obs, act, valid = _data()
    nan_obs = obs.clone()
    nan_obs[1, 5] = float("nan")
    nan_obs[2, 7, 0] = float("inf")
    marked = valid.clone()
    marked[1, 5] = False
    marked[2, 7] = False
    out_nan = model(nan_obs, act, valid)
    out_marked = model(obs, act, marked)
    assert torch.isfinite(out_nan.pred_obs).all()
    torch.testing.assert_close(out_nan.pred_obs, out_marked.pred_obs)
    # the single-step API does the same
    b = model.filter(model.initial_belief(4), nan_obs[:, 5])
    assert torch.isfinite(b.latent.mean).all() and torch.isfinite(b.mem).all()
    # and a NaN observation leaves no NaN gradient behind
    model.train()
    loss = sequence_loss(model, model(nan_obs, act, valid), obs, act)  # targets: the true values
    loss.backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


def test_absolute_inverse_head_ignores_the_last_action_and_a_difference_head_adds_it():
    obs, act, _ = _data()
    for target in ("difference", "absolute"):
        model = _fitted("acrkn_inverse", inverse_target=target)
        belief = model.filter(model.initial_belief(4), obs[:, 0])
        with torch.no_grad():
            a0 = model.action(belief, obs[:, 1], act[:, 0])
            a1 = model.action(belief, obs[:, 1], act[:, 0] + 1.0)
        shift = 0.0 if target == "absolute" else 1.0
        torch.testing.assert_close(a1 - a0, torch.full_like(a0, shift))


def test_absolute_inverse_loss_is_the_rmse_of_normalised_actions():
    """Against a hand computation from the fitted statistics (numpy), not the code's own norm()."""
    model = _fitted("acrkn_inverse", inverse_target="absolute", inverse_weight=0.0)
    obs, act, valid = _data()
    out = model(obs, act, valid)
    mean, std = model.normalizer.act_mean.numpy(), model.normalizer.act_std.numpy()
    pred = (out.pred_action.detach().numpy()[:, 1:-1] - mean) / std
    true = (act.numpy()[:, 1:-1] - mean) / std
    expected = np.sqrt(np.mean((pred - true) ** 2))
    assert float(sequence_loss(model, out, obs, act).detach()) == pytest.approx(expected, rel=1e-5)


def test_unknown_inverse_target_is_rejected():
    with pytest.raises(ValueError, match="inverse_target"):
        ACRKNConfig(obs_dim=2, act_dim=1, inverse=True, inverse_target="relative")


def test_inverse_head_requires_an_inverse_model():
    model = _fitted("acrkn")
    obs, act, _ = _data()
    with pytest.raises(ShapeError, match="no inverse head"):
        model.action(model.initial_belief(4), obs[:, 1], act[:, 0])


def test_model_is_deterministic_in_eval_mode():
    model = _fitted("acrkn_inverse")
    obs, act, valid = _data()
    assert torch.equal(model(obs, act, valid).pred_obs, model(obs, act, valid).pred_obs)
    assert isinstance(model, ACRKN) and not any(isinstance(m, torch.nn.Dropout) for m in model.modules())
    assert np.isfinite(model(obs, act, valid).pred_action.detach().numpy()).all()


def test_a_checkpoint_loads_in_a_fresh_interpreter(tmp_path):
    """load() must not depend on the caller having imported the model modules."""
    import subprocess
    import sys

    path = _fitted("acrkn_inverse").save(tmp_path / "m.pt")
    code = f"from learned_models.base import SequenceModel; print(SequenceModel.load({str(path)!r}).model_type)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "acrkn"


def _crafted(tmp_path, change) -> str:
    """A checkpoint of a small fitted ac-RKN with a valid header whose content ``change`` edits."""
    good = _fitted("acrkn").save(tmp_path / "good.pt")
    payload = torch.load(good, weights_only=True)
    change(payload)
    torch.save(payload, tmp_path / "crafted.pt")
    return str(tmp_path / "crafted.pt")


def _set(key, value):
    return lambda p: p.__setitem__(key, value)


def _set_tensor(name, fill):
    def change(p):
        p["state_dict"][name] = p["state_dict"][name].clone().fill_(fill)

    return change


@pytest.mark.parametrize(
    ("change", "what"),
    [
        (lambda p: p.pop("config"), "no 'config'"),
        (_set("config", [1, 2]), "config"),
        (lambda p: p["config"].update(hidden_size=3), "config"),
        (lambda p: p["config"].update(obs_dim="three"), "config"),
        (lambda p: p.pop("state_dict"), "no 'state_dict'"),
        (_set("state_dict", 5), "state_dict"),
        (lambda p: p["state_dict"].update({"encoder.0.weight": "weights"}), "weights do not match"),
        (_set("metadata", 3), "metadata"),
        (_set_tensor("encoder.0.weight", float("nan")), "encoder.0.weight.*not finite"),
        (_set_tensor("transition.basis", float("inf")), "transition.basis.*not finite"),
        (_set_tensor("normalizer.obs_mean", float("nan")), "normalizer.obs_mean.*not finite"),
        (_set_tensor("normalizer.act_diff_std", float("inf")), "normalizer.act_diff_std.*not finite"),
        (_set_tensor("normalizer.obs_std", 0.0), "normalizer.obs_std.*> 0"),
    ],
)
def test_crafted_checkpoint_content_is_a_checkpoint_error_naming_the_file(tmp_path, change, what):
    """Behind a valid header, malformed content (missing or ill-typed entries, NaN / inf weights or
    normalisers) is a CheckpointError naming the file and what is wrong, not a KeyError /
    TypeError or a model that predicts NaN."""
    path = _crafted(tmp_path, change)
    with pytest.raises(CheckpointError, match=f"(?s){re.escape(path)}.*{what}"):
        SequenceModel.load(path)


def test_a_pickle_that_torch_refuses_is_a_checkpoint_error_without_the_advice_to_unpickle_it(tmp_path):
    """A file with arbitrary Python objects is refused; the message must not pass on torch's
    advice to load it with ``weights_only=False`` (that would run the file's code)."""
    path = tmp_path / "pickled.pt"
    torch.save({"format": "acrkn-mpc-model", "object": _Pickled()}, path)
    with pytest.raises(CheckpointError, match="Python objects") as info:
        SequenceModel.load(path)
    assert str(path) in str(info.value)
    assert "weights_only=False" not in str(info.value).replace(" ", "").replace("`", "")
    assert "weights_onlysettoFalse" not in str(info.value).replace(" ", "").replace("`", "")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="corrupted") as info:
        SequenceModel.load(bad)
    assert "False" not in str(info.value)


class _Pickled:
    """An object that ``torch.load(weights_only=True)`` refuses to rebuild."""
