"""The factorised ac-RKN cell against an ordinary dense Kalman filter (float64)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from learned_models.acrkn_cell import LatentBelief, Transition, kalman_update
from learned_models.banded import band_to_dense


@pytest.fixture(autouse=True)
def _float64():
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(old)


def _random_belief(B: int, m: int, gen: torch.Generator) -> LatentBelief:
    # A valid factorised covariance: s_s^2 < s_u s_l keeps each 2x2 block positive definite.
    cov_u = torch.rand(B, m, generator=gen, dtype=torch.float64) * 3 + 0.1
    cov_l = torch.rand(B, m, generator=gen, dtype=torch.float64) * 3 + 0.1
    cov_s = (torch.rand(B, m, generator=gen, dtype=torch.float64) * 1.8 - 0.9) * torch.sqrt(cov_u * cov_l)
    return LatentBelief(torch.randn(B, 2 * m, generator=gen, dtype=torch.float64), cov_u, cov_l, cov_s)


def _dense_cov(b: LatentBelief, i: int) -> torch.Tensor:
    top = torch.cat([torch.diag(b.cov_u[i]), torch.diag(b.cov_s[i])], 1)
    bottom = torch.cat([torch.diag(b.cov_s[i]), torch.diag(b.cov_l[i])], 1)
    return torch.cat([top, bottom], 0)


def test_update_equals_dense_kalman_filter():
    gen = torch.Generator().manual_seed(0)
    B, m = 4, 6
    prior = _random_belief(B, m, gen)
    w = torch.randn(B, m, generator=gen, dtype=torch.float64)
    r = torch.rand(B, m, generator=gen, dtype=torch.float64) + 0.05
    post = kalman_update(prior, w, r, torch.ones(B, dtype=torch.bool))
    H = torch.cat([torch.eye(m), torch.zeros(m, m)], 1)
    for i in range(B):
        S = _dense_cov(prior, i)
        K = S @ H.T @ torch.linalg.inv(H @ S @ H.T + torch.diag(r[i]))
        mean = prior.mean[i] + K @ (w[i] - H @ prior.mean[i])
        S_post = (torch.eye(2 * m) - K @ H) @ S
        torch.testing.assert_close(post.mean[i], mean, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(_dense_cov(post, i), S_post, rtol=1e-12, atol=1e-12)


def test_predict_equals_dense_kalman_filter_blocks():
    gen = torch.Generator().manual_seed(1)
    B, m, bw, K = 3, 9, 3, 4
    trans = Transition(m, K, bw).double()
    with torch.no_grad():  # move away from the structured initialisation
        trans.basis.normal_(0.0, 0.3, generator=gen)
        trans.coefficients.weight.normal_(0.0, 1.0, generator=gen)
    post = _random_belief(B, m, gen)
    blocks = trans.blocks(post.mean)
    mean = trans.mean(blocks, post.mean)
    cov_u, cov_l, cov_s = trans.covariance(blocks, post)
    dense = band_to_dense(blocks, bw)  # (B, 4, m, m)
    q = trans.noise().detach()
    for i in range(B):
        A = torch.cat([torch.cat([dense[i, 0], dense[i, 1]], 1), torch.cat([dense[i, 2], dense[i, 3]], 1)], 0)
        # the band really is a band: nothing outside |a - b| <= bw
        rows, cols = torch.meshgrid(torch.arange(m), torch.arange(m), indexing="ij")
        assert torch.all(dense[i][:, (rows - cols).abs() > bw] == 0)
        S_next = A @ _dense_cov(post, i) @ A.T + torch.diag(q)
        torch.testing.assert_close(mean[i], A @ post.mean[i], rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(cov_u[i], torch.diagonal(S_next[:m, :m]), rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(cov_l[i], torch.diagonal(S_next[m:, m:]), rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(cov_s[i], torch.diagonal(S_next[:m, m:]), rtol=1e-12, atol=1e-12)


def test_missing_observation_keeps_prior():
    gen = torch.Generator().manual_seed(2)
    prior = _random_belief(5, 4, gen)
    w = torch.randn(5, 4, generator=gen, dtype=torch.float64)
    r = torch.rand(5, 4, generator=gen, dtype=torch.float64) + 0.1
    valid = torch.tensor([True, False, True, False, False])
    post = kalman_update(prior, w, r, valid)
    for a, b in zip(post, prior, strict=True):
        assert torch.equal(a[~valid], b[~valid])
        assert not torch.allclose(a[valid], b[valid])


def test_initialisation_matches_paper():
    trans = Transition(5, 3, 2)
    dense = band_to_dense(trans.blocks(torch.zeros(1, 10)), 2)[0]
    torch.testing.assert_close(dense[0], torch.eye(5))  # I + A11, A11 = 0
    torch.testing.assert_close(dense[1], 0.2 * torch.eye(5))
    torch.testing.assert_close(dense[2], -0.2 * torch.eye(5))
    torch.testing.assert_close(dense[3], torch.eye(5))
    torch.testing.assert_close(trans.noise(), torch.full((10,), 0.1))


def _dense_full(blocks: torch.Tensor, bandwidth: int) -> torch.Tensor:
    """``(..., 4, m, W)`` band blocks -> ``(..., 2m, 2m)`` dense matrices."""
    d = band_to_dense(blocks, bandwidth)
    return torch.cat(
        [torch.cat([d[..., 0, :, :], d[..., 1, :, :]], -1), torch.cat([d[..., 2, :, :], d[..., 3, :, :]], -1)], -2
    )


def test_spectral_norms_of_band_storage():
    from learned_models.acrkn_cell import spectral_norms
    from learned_models.banded import band_validity

    gen = torch.Generator().manual_seed(3)
    basis = torch.randn(5, 4, 7, 5, generator=gen) * band_validity(7, 2)
    dense = _dense_full(basis, 2).numpy()
    expected = [np.linalg.svd(a, compute_uv=False)[0] for a in dense]  # numpy's SVD, independent
    assert spectral_norms(basis).numpy() == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("bound", [1.0, 0.8])
def test_norm_bound_holds_for_every_blend(bound):
    torch.manual_seed(0)
    m, w = 8, 2
    free = Transition(m, 6, w)
    tr = Transition(m, 6, w, norm_bound=bound)
    with torch.no_grad():
        free.basis.normal_(0.0, 0.6)  # far outside the bound: unconstrained spectral radii > 1
        tr.basis.copy_(free.basis)
        for t in (free, tr):
            t.coefficients.weight.normal_(0.0, 3.0)
    z = torch.randn(200, 2 * m) * 5
    dense = _dense_full(tr.blocks(z), w)
    radius = torch.linalg.eigvals(dense).abs().amax(-1)
    assert torch.all(torch.linalg.matrix_norm(dense, ord=2) <= bound + 1e-12)
    assert torch.all(radius <= bound + 1e-12)
    assert torch.linalg.eigvals(_dense_full(free.blocks(z), w)).abs().amax(-1).max() > 1.5  # the test can fail
    # An open-loop rollout of the mean without inputs cannot grow.
    x = z[:5]
    start = x.norm(dim=-1)
    for _ in range(500):
        x = tr.mean(tr.blocks(x), x)
    assert torch.all(x.norm(dim=-1) <= start * bound + 1e-9)


def test_norm_bound_leaves_small_matrices_alone():
    tr = Transition(6, 3, 1, norm_bound=10.0)
    free = Transition(6, 3, 1)
    assert torch.equal(tr.masked_basis(), free.masked_basis())
    with pytest.raises(ValueError, match="norm_bound"):
        Transition(6, 3, 1, norm_bound=0.0)
