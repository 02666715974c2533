"""The adapter from a trained ac-RKN to a ``controllers.Dynamics``.

The MPC state of the learned model (``../shared/docs/architecture.md``) is the belief mean plus
the observation memory, ``x = [z (2m) ; mem (d_o)]``. Over the horizon there are no
observations, so the posterior equals the prior and

    z_{k+1}   = A(z_k) z_k + b(u_k)
    mem_{k+1} = mem_k + denorm(dec(z_{k+1}))       (the predicted observation)
    y_k       = mem_k[output_index]

The covariances do not change the mean and are left out of the planning state. Everything runs
in float64 on a frozen copy of the model in eval mode (no dropout, deterministic Jacobians);
the Jacobians along a whole horizon come from one ``vmap``-ed ``jacrev`` call
(:class:`controllers.TorchDynamics`).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numpy as np
import torch

from acrkn_mpc.acrkn_jacobians import step_jacobians
from acrkn_mpc.acrkn_numpy import NumpyACRKNStep
from controllers import LinearizedDynamics, TorchDynamics
from learned_models.acrkn import ACRKN


class ACRKNDynamics(TorchDynamics):
    """A trained :class:`~learned_models.acrkn.ACRKN` as planning dynamics.

    Args:
        model: the trained model (not modified; a float64 copy is used).
        output_index: which observation entries are the MPC outputs (default: all).
    """

    def __init__(self, model: ACRKN, output_index: Sequence[int] | None = None) -> None:
        if not isinstance(model, ACRKN):
            raise TypeError(f"ACRKNDynamics needs an ACRKN model, got {type(model).__name__}")
        self.model = copy.deepcopy(model).double().eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.lod = self.model.config.lod
        self.obs_dim = self.model.obs_dim
        self.output_index = list(range(self.obs_dim)) if output_index is None else list(output_index)
        n_z = 2 * self.lod
        index = torch.tensor(self.output_index)
        model_ = self.model
        use_action = model_.control is not None

        def step_fn(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
            z, mem = x[..., :n_z], x[..., n_z:]  # (B, 2m), (B, d_o)
            u_n = model_.normalizer.norm("act", u) if use_action else None
            z_next = model_.transition_mean(z, u_n)
            mem_next = mem + model_.normalizer.denorm("obs_diff", model_.decoder(z_next))
            return torch.cat([z_next, mem_next], dim=-1)

        def output_fn(x: torch.Tensor) -> torch.Tensor:
            return x[..., n_z:].index_select(-1, index)

        super().__init__(step_fn, output_fn, n_z + self.obs_dim, self.model.act_dim, len(self.output_index))
        self.accumulator_dim = self.obs_dim  # mem' = mem + g(z, u): A's mem columns are [0; I]
        self.output_state_index = n_z + np.asarray(self.output_index, dtype=np.intp)  # y = mem[output_index]
        C = np.zeros((len(self.output_index), self.state_dim))
        C[np.arange(len(self.output_index)), self.output_state_index] = 1.0
        self._C = C
        self._numpy_step = NumpyACRKNStep(self.model)

    def step_numpy(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """:meth:`step` on numpy ``x (B, nx)``, ``u (B, nu)`` (the solvers' rollouts use it)."""
        return self._numpy_step(np.asarray(x, dtype=np.float64), np.asarray(u, dtype=np.float64))

    def rollout_numpy(self, x0: np.ndarray, us: np.ndarray) -> np.ndarray:
        """States ``(B, T+1, nx)`` from ``x0 (B, nx)`` under ``us (B, T, nu)`` (what
        :meth:`step_numpy` gives step by step; the open-loop rollouts of the solvers use it)."""
        return self._numpy_step.rollout(np.asarray(x0, dtype=np.float64), np.asarray(us, dtype=np.float64))

    def output_numpy(self, x: np.ndarray) -> np.ndarray:
        """:meth:`output` on numpy ``x (B, nx)`` -> ``(B, ny)``."""
        return x @ self._C.T

    def linearize(self, xs: np.ndarray, us: np.ndarray) -> LinearizedDynamics:
        """Analytic Jacobians along ``xs (T+1, nx)``, ``us (T, nu)`` in one batched pass
        (:mod:`acrkn_mpc.acrkn_jacobians`); :meth:`autograd_linearize` gives the same numbers."""
        x = np.asarray(xs[:-1], dtype=np.float64)
        f, A, B = step_jacobians(self._numpy_step, x, np.asarray(us, dtype=np.float64))
        T = us.shape[0]
        C = np.broadcast_to(self._C, (T, *self._C.shape))
        y = xs[1:] @ self._C.T
        return LinearizedDynamics.from_jacobians(xs, us, A, B, f, C, y)

    def autograd_linearize(self, xs: np.ndarray, us: np.ndarray) -> LinearizedDynamics:
        """The same linearisation by ``torch.func`` (vmap of jacrev), for checking."""
        return super().linearize(xs, us)

    def to_casadi(self):
        """The same step as a ``casadi.Function('f', [x, u], [x_next])`` built from the weights
        (for the IPOPT reference solver); see :func:`acrkn_mpc.casadi_export.acrkn_step_function`."""
        from acrkn_mpc.casadi_export import acrkn_step_function

        return acrkn_step_function(self.model)


class FFNNDynamics(TorchDynamics):
    """A trained :class:`~learned_models.baselines.FFNN` as planning dynamics (the "MPC on
    another learned model" baseline): the state is the observation, ``x' = x + denorm(net(x, u))``,
    Jacobians by ``torch.func`` over the horizon."""

    def __init__(self, model, output_index: Sequence[int] | None = None) -> None:
        from learned_models.baselines import FFNN

        if not isinstance(model, FFNN):
            raise TypeError(f"FFNNDynamics needs an FFNN model, got {type(model).__name__}")
        self.model = copy.deepcopy(model).double().eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.obs_dim = self.model.obs_dim
        self.output_index = list(range(self.obs_dim)) if output_index is None else list(output_index)
        index = torch.tensor(self.output_index)
        model_ = self.model

        def step_fn(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
            return x + model_.normalizer.denorm("obs_diff", model_.step_diff(x, u))

        def output_fn(x: torch.Tensor) -> torch.Tensor:
            return x.index_select(-1, index)

        super().__init__(step_fn, output_fn, self.obs_dim, self.model.act_dim, len(self.output_index))

    def step_numpy(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.step(
                torch.from_numpy(np.asarray(x, dtype=np.float64)), torch.from_numpy(np.asarray(u, dtype=np.float64))
            ).numpy()
