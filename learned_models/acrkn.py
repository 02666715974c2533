"""The action-conditional Recurrent Kalman Network (forward model + optional inverse head).

Single-step API (batched, differentiable, physical units at the boundary):

* ``initial_belief(batch)``
* ``filter(belief, obs, valid)``: Kalman update with ``o_t`` (missing or NaN: prior kept);
  the observation memory becomes ``o_t`` where valid.
* ``predict(belief, action)``: prior of the next step, ``z- = A(z+) z+ + b(a)``; the memory
  becomes the predicted observation ``mem + denorm(dec(z-))``.
* ``decode(belief)``: predicted difference ``o_{t+1} - o_t`` (physical) and its variance.
* ``action(belief, desired_next_obs, last_action)``: the inverse head's ``a_t`` (posterior).

The sequence ``forward`` is built from exactly these calls. The same class with
``control_model="none"`` and ``action_in_encoder=True`` is the RKN baseline (actions
concatenated to the observation; a missing observation loses its action too).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import nn
from torch.nn import functional as F

from learned_models.acrkn_cell import ControlModel, LatentBelief, Transition, kalman_update
from learned_models.base import (
    SequenceModel,
    SequenceOutput,
    accumulate_memory,
    check_sequence_inputs,
)
from learned_models.errors import ShapeError
from learned_models.nets import elup1, mlp

R_FLOOR = 1e-4  # added to the encoder's observation variance r_t (avoids division trouble)


INVERSE_TARGETS = ("difference", "absolute")


@dataclass(frozen=True)
class ACRKNConfig:
    """Sizes and options of an ac-RKN (defaults: the paper's pneumatic-arm forward model).

    Attributes:
        obs_dim, act_dim: observation and action sizes.
        lod: latent observation size m (state size 2m).
        num_basis: K basis matrices of the transition.
        bandwidth: band half-width of each transition block.
        encoder_hidden, decoder_hidden: ReLU hidden layers of encoder and decoder.
        control_model: "nonlinear" (MLP), "linear", "locally_linear", or "none".
        control_hidden: hidden layers of the non-linear control model.
        action_in_encoder: concatenate the action to the observation at the encoder (RKN baseline).
        variance_decoder: also decode the predicted variance from the prior covariance.
        inverse: add the inverse head (target encoder + action decoder).
        action_decoder_hidden: hidden layers of the action decoder.
        inverse_weight: lambda in ``L = RMSE(action diffs) + lambda * L_fwd``.
        inverse_target: what the action decoder predicts: "difference" (the paper's
            ``a_t - a_{t-1}``, the head returns ``a_{t-1} + delta``) or "absolute" (``a_t``
            itself; the loss is then the RMSE of normalised actions). An absolute head gives
            a feed-forward term that does not have to be summed up over time.
        initial_cov: initial ``s_u = s_l``.
        noise_init: initial transition noise.
        transition_norm_bound: None (the paper's unconstrained transition) or the bound on the
            spectral norm of every ``A(z)`` (see :class:`~learned_models.acrkn_cell.Transition`);
            1.0 makes open-loop predictions unable to blow up.
    """

    obs_dim: int
    act_dim: int
    lod: int = 60
    num_basis: int = 15
    bandwidth: int = 3
    encoder_hidden: tuple[int, ...] = (120,)
    decoder_hidden: tuple[int, ...] = (120,)
    control_model: str = "nonlinear"
    control_hidden: tuple[int, ...] = (120, 120, 120)
    action_in_encoder: bool = False
    variance_decoder: bool = True
    inverse: bool = False
    action_decoder_hidden: tuple[int, ...] = (240,)
    inverse_weight: float = 0.158
    inverse_target: str = "difference"
    initial_cov: float = 10.0
    noise_init: float = 0.1
    transition_norm_bound: float | None = None

    def __post_init__(self) -> None:
        if self.control_model not in ControlModel.KINDS + ("none",):
            raise ValueError(
                f"control_model must be one of {ControlModel.KINDS + ('none',)}, got {self.control_model!r}"
            )
        if self.inverse_target not in INVERSE_TARGETS:
            raise ValueError(f"inverse_target must be one of {INVERSE_TARGETS}, got {self.inverse_target!r}")
        if min(self.obs_dim, self.act_dim, self.lod, self.num_basis) < 1 or self.bandwidth < 0:
            raise ValueError(f"sizes must be positive: {self}")


class Belief(NamedTuple):
    """The ac-RKN's belief plus the observation memory.

    Attributes:
        latent: the factorised latent Gaussian (:class:`LatentBelief`).
        mem: ``(B, d_o)`` last observation, or the model's own prediction when it was missing.
    """

    latent: LatentBelief
    mem: torch.Tensor


class ACRKN(SequenceModel):
    """ac-RKN forward model, with the inverse head when ``config.inverse``."""

    model_type = "acrkn"
    config_class = ACRKNConfig

    def __init__(self, config: ACRKNConfig) -> None:
        super().__init__(config)
        c, m = config, config.lod
        enc_in = c.obs_dim + (c.act_dim if c.action_in_encoder else 0)
        self.encoder = mlp(enc_in, c.encoder_hidden[:-1], c.encoder_hidden[-1]) if c.encoder_hidden else nn.Identity()
        h = c.encoder_hidden[-1] if c.encoder_hidden else enc_in
        self.enc_w = nn.Linear(h, m)
        self.enc_r = nn.Linear(h, m)
        self.transition = Transition(m, c.num_basis, c.bandwidth, c.noise_init, c.transition_norm_bound)
        self.control = (
            None
            if c.control_model == "none"
            else ControlModel(c.control_model, c.act_dim, 2 * m, c.num_basis, c.control_hidden)
        )
        self.decoder = mlp(2 * m, c.decoder_hidden, c.obs_dim)
        self.var_decoder = mlp(3 * m, c.decoder_hidden, c.obs_dim) if c.variance_decoder else None
        if c.inverse:
            self.target_encoder = mlp(c.obs_dim, c.encoder_hidden, m)
            self.action_decoder = mlp(3 * m, c.action_decoder_hidden, c.act_dim)

    # ------------------------------------------------------------------ single steps
    def initial_belief(self, batch: int, dtype: torch.dtype | None = None) -> Belief:
        """``z = 0``, ``s_u = s_l = initial_cov``, ``s_s = 0``, ``mem = 0``."""
        m = self.config.lod
        p = self.enc_w.weight
        dtype = dtype or p.dtype
        zeros = torch.zeros(batch, m, dtype=dtype, device=p.device)
        latent = LatentBelief(
            mean=torch.zeros(batch, 2 * m, dtype=dtype, device=p.device),
            cov_u=zeros + self.config.initial_cov,
            cov_l=zeros + self.config.initial_cov,
            cov_s=zeros,
        )
        return Belief(latent, torch.zeros(batch, self.obs_dim, dtype=dtype, device=p.device))

    def encode(self, obs_norm: torch.Tensor, act_norm: torch.Tensor | None = None):
        """Encoder: normalised ``(B, d_o)`` (and action if RKN) -> ``w (B, m)`` (unit norm), ``r (B, m)``."""
        x = obs_norm if act_norm is None else torch.cat([obs_norm, act_norm], dim=-1)
        h = self.encoder(x)
        if self.config.encoder_hidden:
            h = F.relu(h)
        w = F.normalize(self.enc_w(h), p=2, dim=-1, eps=1e-8)
        r = elup1(self.enc_r(h)) + R_FLOOR
        return w, r

    def filter(
        self,
        belief: Belief,
        obs: torch.Tensor,
        valid: torch.Tensor | None = None,
        action: torch.Tensor | None = None,
    ) -> Belief:
        """Kalman update with the observation ``obs (B, d_o)`` (physical units).

        Args:
            belief: the prior of this step.
            obs: ``(B, d_o)``; a row with NaN or inf is treated as missing.
            valid: ``(B,)`` bool, default all True. Missing rows keep the prior and the memory.
            action: ``(B, d_a)``, only for the RKN baseline (``action_in_encoder``).
        """
        if obs.ndim != 2 or obs.shape[-1] != self.obs_dim:
            raise ShapeError(f"obs must be (B, {self.obs_dim}), got {tuple(obs.shape)}")
        ok = torch.isfinite(obs).all(-1)
        valid = ok if valid is None else (valid.bool().reshape(-1) & ok)
        if valid.shape != obs.shape[:1]:
            raise ShapeError(f"valid must be (B,) = ({obs.shape[0]},), got {tuple(valid.shape)}")
        clean = torch.where(valid[:, None], obs, torch.zeros_like(obs))  # finite before the encoder
        act_norm = None
        if self.config.action_in_encoder:
            if action is None:
                raise ShapeError("the RKN baseline (action_in_encoder) needs the action in filter()")
            act_norm = self.normalizer.norm("act", action)
        w, r = self.encode(self.normalizer.norm("obs", clean), act_norm)
        latent = kalman_update(belief.latent, w, r, valid)
        mem = torch.where(valid[:, None], clean, belief.mem)
        return Belief(latent, mem)

    def transition_mean(self, z: torch.Tensor, act_norm: torch.Tensor | None) -> torch.Tensor:
        """Prior mean ``A(z) z + b(a)`` from posterior mean ``z (B, 2m)`` and normalised action
        ``(B, d_a)`` (or None: no control term). A pure function of its inputs, for autograd."""
        mean = self.transition.mean(self.transition.blocks(z), z)
        if self.control is not None and act_norm is not None:
            mean = mean + self.control(act_norm, z)
        return mean

    def _predict_latent(
        self,
        post: LatentBelief,
        act_norm: torch.Tensor | None,
        control_term: torch.Tensor | None = None,
        basis: torch.Tensor | None = None,
    ) -> LatentBelief:
        """Mean and covariance of the prior. ``control_term (B, 2m)`` may be precomputed (for
        control models that do not depend on z) and ``basis`` from ``masked_basis()``."""
        blocks = self.transition.blocks(post.mean, basis)
        mean = self.transition.mean(blocks, post.mean)
        if control_term is not None:
            mean = mean + control_term
        elif self.control is not None and act_norm is not None:
            mean = mean + self.control(act_norm, post.mean)
        return LatentBelief(mean, *self.transition.covariance(blocks, post))

    def decode_normalized(self, latent: LatentBelief) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Decoder on a prior: normalised difference ``(B, d_o)`` and its variance (or None)."""
        diff = self.decoder(latent.mean)
        var = None
        if self.var_decoder is not None:
            var = elup1(self.var_decoder(torch.cat([latent.cov_u, latent.cov_l, latent.cov_s], -1)))
        return diff, var

    def decode(self, belief: Belief) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Predicted ``o_{t+1} - o_t`` (physical, ``(B, d_o)``) and its variance from a prior belief."""
        diff, var = self.decode_normalized(belief.latent)
        phys_var = None if var is None else self.normalizer.denorm_var("obs_diff", var)
        return self.normalizer.denorm("obs_diff", diff), phys_var

    def predict(self, belief: Belief, action: torch.Tensor | None) -> Belief:
        """Prior of the next step; the memory becomes the predicted next observation.

        Args:
            belief: posterior of this step.
            action: ``(B, d_a)`` physical action applied now (ignored without a control model).
        """
        if action is not None and (action.ndim != 2 or action.shape[-1] != self.act_dim):
            raise ShapeError(f"action must be (B, {self.act_dim}), got {tuple(action.shape)}")
        act_norm = None if action is None else self.normalizer.norm("act", action)
        prior = self._predict_latent(belief.latent, act_norm)
        diff, _ = self.decode_normalized(prior)
        return Belief(prior, belief.mem + self.normalizer.denorm("obs_diff", diff))

    def _action_head(
        self, latent_mean: torch.Tensor, mem: torch.Tensor, desired_next_obs: torch.Tensor
    ) -> torch.Tensor:
        """The action decoder's normalised output from the posterior mean ``(B, 2m)``: an action
        difference or, with ``inverse_target="absolute"``, the action."""
        target = self.normalizer.norm("obs_diff", desired_next_obs - mem)
        w_star = F.normalize(self.target_encoder(target), p=2, dim=-1, eps=1e-8)
        return self.action_decoder(torch.cat([latent_mean, w_star], dim=-1))

    def action(self, belief: Belief, desired_next_obs: torch.Tensor, last_action: torch.Tensor) -> torch.Tensor:
        """Inverse head: ``a_t = a_{t-1} + denorm(MLP_act([z+_t ; w*_t]))``, ``(B, d_a)``
        (``inverse_target="absolute"``: ``a_t = denorm(MLP_act([z+_t ; w*_t]))``).

        Args:
            belief: posterior of the current step (after :meth:`filter`).
            desired_next_obs: ``(B, d_o)`` the observation wanted at the next step.
            last_action: ``(B, d_a)`` the action applied at the previous step (unused by an
                absolute head).
        """
        if not self.config.inverse:
            raise ShapeError("this ac-RKN has no inverse head (config.inverse=False)")
        out = self._action_head(belief.latent.mean, belief.mem, desired_next_obs)
        if self.config.inverse_target == "absolute":
            return self.normalizer.denorm("act", out)
        return last_action + self.normalizer.denorm("act_diff", out)

    # ------------------------------------------------------------------ sequences
    def forward(self, obs: torch.Tensor, act: torch.Tensor, valid: torch.Tensor | None = None) -> SequenceOutput:
        """Filter and predict along ``(B, T, .)`` sequences; output ``t`` predicts ``o_{t+1}``.

        A fused version of ``filter`` / ``predict`` / ``decode`` / ``action`` that gives the same
        numbers (tested): everything that does not depend on the recurrence (encoder, control
        model without z, decoders, inverse head) runs once on all time steps; only the Kalman
        update and the transition run in the time loop.

        The inverse head (if any) predicts ``a_t`` from the posterior at ``t`` and the true
        ``o_{t+1}`` as the desired observation (teacher forcing, as in the paper's training);
        ``a_{-1}`` is taken as ``a_0``, so step 0's action is not a prediction (the loss skips it).
        """
        valid = check_sequence_inputs(obs, act, valid, self.obs_dim, self.act_dim)
        B, T, _ = obs.shape
        c = self.config
        clean = torch.where(valid[..., None], obs, torch.zeros_like(obs))  # finite before the encoder
        act_norm = self.normalizer.norm("act", act)
        w, r = self.encode(self.normalizer.norm("obs", clean), act_norm if c.action_in_encoder else None)
        control_all = None
        if self.control is not None and self.control.kind != "locally_linear":
            control_all = self.control(act_norm, None)  # (B, T, 2m): b(a) does not depend on z
        basis = self.transition.masked_basis()
        latent = self.initial_belief(B, obs.dtype).latent
        posts, priors = [], []
        for t in range(T):
            latent = kalman_update(latent, w[:, t], r[:, t], valid[:, t])
            posts.append(latent.mean)
            ctrl = None if control_all is None else control_all[:, t]
            latent = self._predict_latent(latent, act_norm[:, t] if self.control is not None else None, ctrl, basis)
            priors.append(latent)
        prior_all = LatentBelief(*(torch.stack(x, 1) for x in zip(*priors, strict=True)))  # (B, T, .)
        diff, var = self.decode_normalized(prior_all)
        pred_obs = accumulate_memory(self, obs, valid, diff)
        if not c.inverse:
            return SequenceOutput(pred_obs, diff, var)
        post_mean = torch.stack(posts, 1)  # (B, T, 2m)
        mem = torch.cat([clean[:, :1], pred_obs[:, :-1]], 1)  # memory after filtering step t
        mem = torch.where(valid[..., None], clean, mem)
        desired = torch.cat([obs[:, 1:], obs[:, -1:]], 1)  # o_{t+1}; the last step has none
        out = self._action_head(post_mean, mem, torch.nan_to_num(desired))
        last = torch.cat([act[:, :1], act[:, :-1]], dim=1)
        if c.inverse_target == "absolute":
            action = self.normalizer.denorm("act", out)
            return SequenceOutput(pred_obs, diff, var, action, self.normalizer.norm("act_diff", action - last))
        return SequenceOutput(pred_obs, diff, var, last + self.normalizer.denorm("act_diff", out), out)
