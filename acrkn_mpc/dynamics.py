"""Trained models as ``controllers.Dynamics``: the ac-RKN and the FFNN baseline.

The MPC state of the ac-RKN is the belief mean plus the observation memory,
``x = [z (2m) ; mem (d_o)]``. Over the horizon there are no observations, so the posterior
equals the prior and

    z_{k+1}   = A(z_k) z_k + b(u_k)
    mem_{k+1} = mem_k + denorm(dec(z_{k+1}))       (the predicted observation)
    y_k       = mem_k[output_index]

The covariances do not change the mean and are left out of the planning state (docs/architecture.md).
Steps, rollouts and Jacobians run in numpy on the model's float64 weights
(:mod:`learned_models.acrkn_numpy`, :mod:`learned_models.acrkn_jacobians`); the torch side of a
planning copy of the model serves the autograd check and the CasADi export.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from controllers import DynamicsBase, DynamicsStructure, LinearizedDynamics, TorchDynamics
from learned_models.acrkn import ACRKN
from learned_models.acrkn_jacobians import step_jacobians
from learned_models.acrkn_numpy import NumpyACRKNStep
from learned_models.base import planning_copy
from learned_models.baselines import FFNN


def _output_index(obs_dim: int, output_index: Sequence[int] | None) -> list[int]:
    return list(range(obs_dim)) if output_index is None else [int(i) for i in output_index]


class ACRKNDynamics(DynamicsBase):
    """A trained :class:`~learned_models.acrkn.ACRKN` as planning dynamics.

    Args:
        model: the trained model (not modified; its planning copy is used, see
            :func:`learned_models.base.planning_copy`).
        output_index: which observation entries are the MPC outputs (default: all).
    """

    def __init__(self, model: ACRKN, output_index: Sequence[int] | None = None) -> None:
        if not isinstance(model, ACRKN):
            raise TypeError(f"ACRKNDynamics needs an ACRKN model, got {type(model).__name__}")
        self.model = planning_copy(model)
        self.lod = self.model.config.lod
        self.obs_dim = self.model.obs_dim
        self.output_index = _output_index(self.obs_dim, output_index)
        n_z = 2 * self.lod
        self.state_dim = n_z + self.obs_dim
        self.action_dim = self.model.act_dim
        self.output_dim = len(self.output_index)
        selection = n_z + np.asarray(self.output_index, dtype=np.intp)  # y = mem[output_index]
        # mem' = mem + g(z, u): A's memory columns are [0; I]
        self.structure = DynamicsStructure(self.obs_dim, tuple(int(i) for i in selection)).checked(
            self.state_dim, self.output_dim
        )
        C = np.zeros((self.output_dim, self.state_dim))
        C[np.arange(self.output_dim), selection] = 1.0
        self._C = C
        self.numpy_step = NumpyACRKNStep(self.model)  # the one weight extraction of this model
        self._torch: TorchDynamics | None = None

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``x (B, nx)``, ``u (B, nu)`` -> ``(B, nx)``."""
        return self.numpy_step(np.asarray(x, dtype=np.float64), np.asarray(u, dtype=np.float64))

    def rollout(self, x0: np.ndarray, us: np.ndarray) -> np.ndarray:
        """States ``(B, T+1, nx)`` from ``x0 (B, nx)`` under ``us (B, T, nu)`` (what :meth:`step`
        gives step by step, with the decoder run once over the horizon)."""
        return self.numpy_step.rollout(np.asarray(x0, dtype=np.float64), np.asarray(us, dtype=np.float64))

    def output(self, x: np.ndarray) -> np.ndarray:
        """``x (..., nx)`` -> ``(..., ny)``."""
        return x @ self._C.T

    def linearize(self, xs: np.ndarray, us: np.ndarray) -> LinearizedDynamics:
        """Analytic Jacobians along ``xs (T+1, nx)``, ``us (T, nu)`` in one batched pass;
        :meth:`autograd_linearize` gives the same numbers."""
        x = np.asarray(xs[:-1], dtype=np.float64)
        f, A, B = step_jacobians(self.numpy_step, x, np.asarray(us, dtype=np.float64))
        T = us.shape[0]
        C = np.broadcast_to(self._C, (T, *self._C.shape))
        y = xs[1:] @ self._C.T
        return LinearizedDynamics.from_jacobians(xs, us, A, B, f, C, y)

    @property
    def torch_dynamics(self) -> TorchDynamics:
        """The same step written in torch on the planning copy (for autograd checks)."""
        if self._torch is None:
            self._torch = _torch_acrkn(self.model, self.lod, self.output_index)
        return self._torch

    def autograd_linearize(self, xs: np.ndarray, us: np.ndarray) -> LinearizedDynamics:
        """The linearisation by ``torch.func`` (vmap of jacrev), for checking."""
        return self.torch_dynamics.linearize(xs, us)

    def to_casadi(self):
        """The same step as a ``casadi.Function('f', [x, u], [x_next])`` built from the weights
        (for the IPOPT reference solver); see :func:`learned_models.acrkn_casadi.acrkn_step_function`."""
        from learned_models.acrkn_casadi import acrkn_step_function

        return acrkn_step_function(self.model)


def _torch_acrkn(model: ACRKN, lod: int, output_index: list[int]) -> TorchDynamics:
    n_z = 2 * lod
    index = torch.tensor(output_index)
    use_action = model.control is not None

    def step_fn(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        z, mem = x[..., :n_z], x[..., n_z:]  # (B, 2m), (B, d_o)
        u_n = model.normalizer.norm("act", u) if use_action else None
        z_next = model.transition_mean(z, u_n)
        mem_next = mem + model.normalizer.denorm("obs_diff", model.decoder(z_next))
        return torch.cat([z_next, mem_next], dim=-1)

    def output_fn(x: torch.Tensor) -> torch.Tensor:
        return x[..., n_z:].index_select(-1, index)

    return TorchDynamics(step_fn, output_fn, n_z + model.obs_dim, model.act_dim, len(output_index))


class FFNNDynamics(TorchDynamics):
    """A trained :class:`~learned_models.baselines.FFNN` as planning dynamics (the "MPC on
    another learned model" baseline): the state is the observation, ``x' = x + denorm(net(x, u))``,
    Jacobians by ``torch.func`` over the horizon."""

    def __init__(self, model: FFNN, output_index: Sequence[int] | None = None) -> None:
        if not isinstance(model, FFNN):
            raise TypeError(f"FFNNDynamics needs an FFNN model, got {type(model).__name__}")
        self.model = planning_copy(model)
        self.obs_dim = self.model.obs_dim
        self.output_index = _output_index(self.obs_dim, output_index)
        index = torch.tensor(self.output_index)
        model_ = self.model

        def step_fn(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
            return x + model_.normalizer.denorm("obs_diff", model_.step_diff(x, u))

        def output_fn(x: torch.Tensor) -> torch.Tensor:
            return x.index_select(-1, index)

        super().__init__(step_fn, output_fn, self.obs_dim, self.model.act_dim, len(self.output_index))
