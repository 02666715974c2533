"""The numpy belief filter of the control loop against the model's own torch predict / filter."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from acrkn_mpc.belief import BeliefTracker
from learned_models.acrkn_filter_numpy import NumpyFilter
from learned_models.registry import ModelSizes, build_model

N_J = 2


def _model(name: str, encoder_hidden=(24,), seed: int = 0):
    torch.manual_seed(seed)
    sizes = ModelSizes(lod=8, num_basis=4, encoder_hidden=encoder_hidden, decoder_hidden=(24,), control_hidden=(24, 24))
    model = build_model(name, 2 * N_J, N_J, sizes)
    g = np.random.default_rng(seed)
    obs = np.cumsum(g.normal(size=(16, 30, 2 * N_J)) * 0.05, 1).astype(np.float32)
    act = g.uniform(-1, 1, size=(16, 30, N_J)).astype(np.float32)
    model.normalizer.fit(obs, act)
    with torch.no_grad():  # away from the structured initialisation, noise and covariances included
        model.transition.basis.add_(torch.randn_like(model.transition.basis) * 0.1)
        model.transition.log_noise.add_(torch.randn_like(model.transition.log_noise) * 0.3)
    return model.double().eval()


def _torch_run(model, obs_seq, act_seq, valid_seq):
    """The loop the tracker ran before, on the model's torch predict / filter: (z, cov, mem) per step."""
    out = []
    with torch.no_grad():
        b = model.initial_belief(1, torch.float64)
        for k, (o, v) in enumerate(zip(obs_seq, valid_seq, strict=True)):
            if k:
                b = model.predict(b, torch.from_numpy(act_seq[k - 1][None]))
            clean = np.where(np.isfinite(o), o, 0.0)
            b = model.filter(b, torch.from_numpy(clean[None]), torch.tensor([bool(v) and np.isfinite(o).all()]))
            lat = b.latent
            cov = torch.cat([lat.cov_u, lat.cov_l, lat.cov_s]).numpy()
            out.append((lat.mean[0].numpy().copy(), cov.copy(), b.mem[0].numpy().copy()))
    return out


@pytest.mark.parametrize(
    "name,encoder_hidden",
    [
        ("acrkn_inverse", (24,)),
        ("acrkn", ()),
        ("acrkn_linear", (24, 12)),
        ("acrkn_locally_linear", (24,)),
        ("acrkn_inverse_no_feedback", (24,)),
    ],
)
def test_numpy_filter_equals_the_models_predict_and_filter(name, encoder_hidden):
    model = _model(name, encoder_hidden)
    g = np.random.default_rng(5)
    L = 40
    obs = np.cumsum(g.normal(size=(L, 2 * N_J)) * 0.1, 0)
    act = g.uniform(-1.5, 1.5, size=(L, N_J))
    valid = g.random(L) > 0.2
    obs[7, 1] = np.nan  # a NaN entry counts as missing, as in the model
    ref = _torch_run(model, obs, act, valid)
    f = NumpyFilter(model)
    b = f.initial()
    n_missing = 0
    for k in range(L):
        if k:
            b = f.predict(b, act[k - 1])
        b = f.filter(b, obs[k], bool(valid[k]))
        z, cov, mem = ref[k]
        np.testing.assert_allclose(b.mean, z, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(b.cov, cov, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(b.mem, mem, rtol=1e-12, atol=1e-12)
        n_missing += not (valid[k] and np.isfinite(obs[k]).all())
    assert 3 <= n_missing < L // 2  # the missing-observation path ran, and not only it
    assert np.ptp(ref[-1][1]) > 1e-3  # covariances far from their initial values: a real check


def test_tracker_gives_the_models_belief():
    model = _model("acrkn_inverse")
    tracker = BeliefTracker(model, np.zeros(N_J))
    g = np.random.default_rng(2)
    obs = np.cumsum(g.normal(size=(12, 2 * N_J)) * 0.1, 0)
    act = g.uniform(-1, 1, size=(12, N_J))
    valid = np.ones(12, dtype=bool)
    valid[4] = False
    ref = _torch_run(model, obs, act, valid)
    for k in range(12):
        tracker.update(obs[k], bool(valid[k]))
        tracker.applied(act[k])
        np.testing.assert_allclose(tracker.state(), np.concatenate([ref[k][0], ref[k][2]]), rtol=1e-12, atol=1e-12)
        b = tracker.belief  # the torch view the inverse head reads
        np.testing.assert_allclose(b.latent.cov_s[0].numpy(), ref[k][1][2], rtol=1e-12, atol=1e-14)
    assert tracker.missing_count == 1


def test_numpy_filter_rejects_the_rkn_baseline():
    sizes = ModelSizes(lod=8, num_basis=4, encoder_hidden=(24,), decoder_hidden=(24,))
    with pytest.raises(ValueError, match="RKN"):
        NumpyFilter(build_model("rkn", 2 * N_J, N_J, sizes))
