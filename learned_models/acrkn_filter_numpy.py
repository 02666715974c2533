"""The ac-RKN's belief filter (predict + Kalman update, batch 1) in plain numpy, for the control loop.

At these sizes torch's per-op overhead dominates a filter step, so the control loop filters in
numpy. :class:`NumpyFilter` computes the same
numbers as :meth:`learned_models.acrkn.ACRKN.predict` and :meth:`~learned_models.acrkn.ACRKN.filter`
(tested to 1e-12) on numpy copies of the weights: the mean and the memory with the planning step
:class:`~learned_models.acrkn_numpy.NumpyACRKNStep` (they are the same recursion), the factorised
covariance and the update with the cell's equations (``learned_models/acrkn_cell.py``), in the same
order of operations.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from learned_models.acrkn import ACRKN, R_FLOOR, Belief
from learned_models.acrkn_cell import LatentBelief
from learned_models.acrkn_numpy import NumpyACRKNStep, mlp_apply, mlp_layers, softmax


class NumpyBelief(NamedTuple):
    """The belief of one filter: ``mean (2m,)``, ``cov (3, m)`` (the diagonals ``s_u, s_l, s_s``
    of the factorised covariance), ``mem (d_o,)``."""

    mean: np.ndarray
    cov: np.ndarray
    mem: np.ndarray


def _elup1(x: np.ndarray) -> np.ndarray:
    return np.where(x > 0, x + 1.0, np.expm1(np.minimum(x, 0.0)) + 1.0)  # F.elu(x) + 1


class NumpyFilter:
    """Predict and filter an ac-RKN belief (batch 1) on float64 numpy copies of ``model``'s weights.

    Args:
        model: an :class:`~learned_models.acrkn.ACRKN` (not the RKN baseline, whose encoder also
            takes the action).
        step: the mean step's weights when they were already extracted from ``model`` (e.g. by
            the planning dynamics); default: extracted here.
    """

    def __init__(self, model: ACRKN, step: NumpyACRKNStep | None = None) -> None:
        c = model.config
        if c.action_in_encoder:
            raise ValueError("NumpyFilter does not cover the RKN baseline (action_in_encoder)")
        self.step = NumpyACRKNStep(model) if step is None else step
        f64 = lambda t: t.detach().double().numpy().copy()  # noqa: E731
        tr = model.transition
        self.m, self.bandwidth = c.lod, tr.bandwidth
        self.initial_cov = float(c.initial_cov)
        self.obs_dim = model.obs_dim
        with torch.no_grad():
            self.basis = f64(tr.masked_basis())  # (K, 4, m, 2w+1)
            self.noise = f64(tr.noise())  # (2m,)
        self.coef_W, self.coef_b = self.step.coef_W, self.step.coef_b  # the step's weights, shared
        norm = model.normalizer
        self.obs_mean, self.obs_std = f64(norm.obs_mean), f64(norm.obs_std)
        self.encoder = mlp_layers(model.encoder) if c.encoder_hidden else []
        if self.encoder:  # ACRKN.encode applies a ReLU after the encoder MLP
            W, b, _ = self.encoder[-1]
            self.encoder[-1] = (W, b, True)
        self.enc_w = (f64(model.enc_w.weight).T, f64(model.enc_w.bias))
        self.enc_r = (f64(model.enc_r.weight).T, f64(model.enc_r.bias))
        w = self.bandwidth
        self._window = np.arange(self.m)[:, None] + np.arange(2 * w + 1)[None, :]  # into the padded vector

    def initial(self) -> NumpyBelief:
        """``z = 0``, ``s_u = s_l = initial_cov``, ``s_s = 0``, ``mem = 0`` (``ACRKN.initial_belief``)."""
        m = self.m
        cov = np.zeros((3, m))
        cov[:2] = self.initial_cov
        return NumpyBelief(np.zeros(2 * m), cov, np.zeros(self.obs_dim))

    def _shifted(self, v: np.ndarray) -> np.ndarray:
        """``(..., m) -> (..., m, 2w+1)`` neighbourhoods, zero outside (``banded.shifted``)."""
        w = self.bandwidth
        padded = np.pad(v, [(0, 0)] * (v.ndim - 1) + [(w, w)])
        return padded[..., self._window]

    def predict(self, belief: NumpyBelief, action: np.ndarray) -> NumpyBelief:
        """The prior of the next step under ``action (d_a,)`` (physical units)."""
        x = np.concatenate([belief.mean, belief.mem])[None]
        x_next = self.step(x, np.asarray(action, dtype=np.float64)[None])[0]
        n = 2 * self.m
        alpha = softmax(belief.mean @ self.coef_W + self.coef_b)  # (K,)
        f11, f12, f21, f22 = np.tensordot(alpha, self.basis, axes=1)  # 4 x (m, 2w+1)
        su, sl, ss = self._shifted(belief.cov)
        u_in = f11 * su + f12 * ss
        l_in = f21 * ss + f22 * sl
        q, m = self.noise, self.m
        cov = np.stack(
            [
                (f11 * (u_in + f12 * ss) + f12 * (f12 * sl)).sum(-1) + q[:m],
                (f22 * (l_in + f21 * ss) + f21 * (f21 * su)).sum(-1) + q[m:],
                (f21 * u_in + f22 * (f11 * ss + f12 * sl)).sum(-1),
            ]
        )
        return NumpyBelief(x_next[:n], cov, x_next[n:])

    def filter(self, belief: NumpyBelief, obs: np.ndarray, valid: bool = True) -> NumpyBelief:
        """The posterior after ``obs (d_o,)``; an invalid or non-finite observation keeps the prior."""
        return self.filter_with_nis(belief, obs, valid)[0]

    def filter_with_nis(
        self, belief: NumpyBelief, obs: np.ndarray, valid: bool = True
    ) -> tuple[NumpyBelief, float | None]:
        """The posterior after ``obs`` and the normalised innovation statistic of the update,
        ``mean_i (w_i - z_u,i)^2 / (s_u,i + r_i)`` over the ``m`` latent observation entries
        (``w``: the encoded observation, ``r`` its variance; ``z_u``, ``s_u``: the prior's
        observed half and its variance): how far the observation lies from what the model
        predicted, in the model's own predicted spread (about constant while the model explains
        the data; it rises where the model is wrong). None with an unusable observation."""
        obs = np.asarray(obs, dtype=np.float64)
        if not (valid and np.isfinite(obs).all()):
            return belief, None
        h = mlp_apply(self.encoder, (obs - self.obs_mean) / self.obs_std)
        wv = h @ self.enc_w[0] + self.enc_w[1]
        w = wv / max(float(np.sqrt(wv @ wv)), 1e-8)
        r = _elup1(h @ self.enc_r[0] + self.enc_r[1]) + R_FLOOR
        m = self.m
        cov_u, cov_l, cov_s = belief.cov
        z_u, z_l = belief.mean[:m], belief.mean[m:]
        denom = cov_u + r
        q_u, q_l = cov_u / denom, cov_s / denom
        e = w - z_u
        mean = np.concatenate([z_u + q_u * e, z_l + q_l * e])
        cov = np.stack([(1.0 - q_u) * cov_u, cov_l - q_l * cov_s, (1.0 - q_u) * cov_s])
        return NumpyBelief(mean, cov, obs.copy()), float(np.mean(e * e / denom))

    @staticmethod
    def to_torch(belief: NumpyBelief) -> Belief:
        """The same belief as the model's :class:`~learned_models.acrkn.Belief` (batch 1, float64)."""
        t = lambda a: torch.from_numpy(np.array(a, dtype=np.float64)[None])  # noqa: E731
        cov_u, cov_l, cov_s = belief.cov
        return Belief(LatentBelief(t(belief.mean), t(cov_u), t(cov_l), t(cov_s)), t(belief.mem))
